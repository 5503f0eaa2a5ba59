"""Process lifetime: services die with their launcher, and wait for what they need.

Services started by `palro up` or `palro demo` die with their launcher.

However the launcher ends — Ctrl-C, Ctrl-C then SIGKILL a second later,
SIGKILL alone, or a signal halfway through starting the stack — no process
of its stack is left running a few seconds later. A process belongs to a
run when its environment carries that run's PALRO_DATA, so this finds every
one of them (render workers included), not only those the launcher wrote
down.

A service started before what it needs (the instructor before the trainer,
the robot or a model) says what it waits for and comes up once it is there.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import PALRO, ROOT, free_port, wait_for

# The services' parent watch polls every 0.2 s and ends a service hard 5 s
# after its parent went (palro_svc.lifecycle): 15 s is the margin on a
# loaded machine.
GONE_WITHIN_S = 15.0


def run_processes(tag: str) -> list[int]:
    """Live (not zombie) processes whose environment has PALRO_DATA=tag."""
    needle = f"PALRO_DATA={tag}\0".encode()
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as f:
                if needle not in f.read() + b"\0":
                    continue
            with open(f"/proc/{entry}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    continue
        except OSError:  # gone meanwhile, or not ours to read
            continue
        found.append(int(entry))
    return found


class Launcher:
    """`palro up` (or demo) in a subprocess of its own, PALRO_DATA = a fresh folder."""

    def __init__(self, tmp: Path, *args: str, sigint_ignored: bool = False):
        self.data = tmp / "data"
        self.env = dict(os.environ, PALRO_DATA=str(self.data), PYTHONUNBUFFERED="1")
        for k in ("PALRO_CONNECT", "PALRO_LISTEN", "PALRO_ZENOH_CONFIG", "PALRO_ROBOT", "PALRO_PARENT_PID"):
            self.env.pop(k, None)
        self.log_path = tmp / "launcher.log"
        self._log = open(self.log_path, "wb")
        # As a shell's background job starts it (`palro up &` in a script):
        # an ignored signal stays ignored across fork and exec.
        before = signal.signal(signal.SIGINT, signal.SIG_IGN) if sigint_ignored else None
        try:
            self.proc = subprocess.Popen(PALRO + list(args), env=self.env, cwd=ROOT, stdout=self._log,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        finally:
            if sigint_ignored:
                signal.signal(signal.SIGINT, before)

    @property
    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_up(self, timeout: float = 90.0) -> None:
        wait_for(lambda: "stack up" in self.log or self.proc.poll() is not None, timeout, 0.1, "the stack")
        assert self.proc.poll() is None, self.log

    def gone_after(self, sig_times: list[tuple[int, float]]) -> float:
        """Send each (signal, delay before it) to the launcher alone; returns
        the seconds from the first signal until no process of the run is left."""
        t0 = None
        for sig, delay in sig_times:
            time.sleep(delay)
            t0 = t0 or time.monotonic()
            if self.proc.poll() is None:
                self.proc.send_signal(sig)
        try:
            wait_for(lambda: not run_processes(str(self.data)), GONE_WITHIN_S, 0.05, "the stack to stop")
        finally:
            self.proc.wait(10)
            self._log.close()
        return time.monotonic() - t0

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        for pid in run_processes(str(self.data)):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.fixture
def launch(tmp_path):
    made: list[Launcher] = []

    def _launch(*args: str, sigint_ignored: bool = False) -> Launcher:
        ln = Launcher(tmp_path, *args, sigint_ignored=sigint_ignored)
        made.append(ln)
        return ln

    yield _launch
    for ln in made:
        ln.cleanup()


def _logged_pids(data: Path) -> list[int]:
    return [int(line.split()[1]) for line in (data / "logs" / "pids.txt").read_text().splitlines()]


@pytest.mark.process
@pytest.mark.timeout(150)
@pytest.mark.parametrize("started", ["from a terminal", "with SIGINT ignored"])
def test_up_sigint_stops_the_whole_stack_promptly(launch, started):
    ln = launch("up", "--port", str(free_port()), sigint_ignored=started == "with SIGINT ignored")
    ln.wait_up()
    pids = _logged_pids(ln.data)
    assert len(pids) == 5 and len(run_processes(str(ln.data))) >= 5
    took = ln.gone_after([(signal.SIGINT, 0.5)])
    print(f"SIGINT to an empty process table: {took:.2f} s")
    assert took < 10.0
    assert ln.proc.returncode == 0, ln.log
    assert "stopping" in ln.log


@pytest.mark.process
@pytest.mark.timeout(150)
@pytest.mark.parametrize("how", ["sigint-then-sigkill", "sigkill"])
def test_up_killed_leaves_no_orphan(launch, how):
    ln = launch("up", "--port", str(free_port()))
    ln.wait_up()
    sigs = [(signal.SIGINT, 0.5), (signal.SIGKILL, 1.0)] if how == "sigint-then-sigkill" else [(signal.SIGKILL, 0.5)]
    took = ln.gone_after(sigs)
    print(f"{how}: no process left after {took:.2f} s")
    if how == "sigkill":
        logs = "".join(p.read_text() for p in (ln.data / "logs").glob("*.log"))
        assert "is gone: stopping" in logs


@pytest.mark.process
@pytest.mark.timeout(150)
@pytest.mark.parametrize("delay", [0.3, 1.5])
def test_up_interrupted_while_starting_leaves_no_orphan(launch, delay):
    """Ctrl-C while services are still importing or joining, SIGKILL a second later."""
    ln = launch("up", "--port", str(free_port()))
    ln.gone_after([(signal.SIGINT, delay), (signal.SIGKILL, 1.0)])


@pytest.mark.process
@pytest.mark.timeout(180)
@pytest.mark.parametrize("how", ["sigint-then-sigkill", "sigkill"])
def test_secure_up_killed_leaves_no_orphan(launch, tmp_path, how):
    """The case the issue saw: `palro up --secure`, SIGINT, SIGKILL 1 s later."""
    sec = tmp_path / "secure"
    r = subprocess.run(PALRO + ["secure", "init", str(sec)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    ln = launch("up", "--secure", str(sec), "--port", str(free_port()))
    ln.wait_up()
    sigs = [(signal.SIGINT, 0.5), (signal.SIGKILL, 1.0)] if how == "sigint-then-sigkill" else [(signal.SIGKILL, 0.5)]
    took = ln.gone_after(sigs)
    print(f"secure {how}: no process left after {took:.2f} s")


@pytest.mark.process
@pytest.mark.timeout(150)
def test_demo_killed_leaves_no_orphan(launch, tmp_path):
    ln = launch("demo", "--no-gif", "--out", str(tmp_path / "report"))
    pids_file = tmp_path / "report" / "logs" / "pids.txt"
    # The whole stack started (router and five services), then SIGKILL.
    wait_for(lambda: pids_file.is_file() and len(pids_file.read_text().splitlines()) >= 6, 90, 0.1, "the demo's stack")
    assert ln.proc.poll() is None, ln.log
    # The demo's services get the report folder's data dir as PALRO_DATA:
    # check them by that, and by the pids the demo wrote down.
    pids = _logged_pids(tmp_path / "report")
    ln.proc.kill()
    ln.proc.wait(10)

    def alive(pid: int) -> bool:
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    tags = [str(ln.data), str((tmp_path / "report" / "data").resolve())]
    wait_for(lambda: not any(alive(p) for p in pids) and not any(run_processes(t) for t in tags), GONE_WITHIN_S,
             0.05, "the demo's stack to stop")


@pytest.mark.process
@pytest.mark.timeout(150)
def test_up_whose_launcher_is_killed_stops_its_stack(tmp_path):
    """`palro up` started by a launcher that names itself in PALRO_PARENT_PID
    (a script, a test worker) stops its stack when that launcher is SIGKILLed,
    as on Ctrl-C; before, it ran on with every service."""
    data = tmp_path / "data"
    log = tmp_path / "up.log"
    env = dict(os.environ, PALRO_DATA=str(data), PYTHONUNBUFFERED="1")
    for k in ("PALRO_CONNECT", "PALRO_LISTEN", "PALRO_ZENOH_CONFIG", "PALRO_ROBOT", "PALRO_PARENT_PID"):
        env.pop(k, None)
    # The launcher: a shell that starts `palro up` naming itself, then waits.
    cmd = " ".join(PALRO + ["up", "--port", str(free_port())])
    with open(log, "wb") as out:
        shell = subprocess.Popen(["bash", "-c", f"PALRO_PARENT_PID=$$ {cmd} & wait"], env=env, cwd=ROOT, stdout=out,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for(lambda: "stack up" in log.read_text(errors="replace") or shell.poll() is not None, 90, 0.1,
                 "the stack")
        assert shell.poll() is None, log.read_text(errors="replace")
        assert len(run_processes(str(data))) >= 6  # `palro up`, the router and its services
        shell.kill()
        shell.wait(10)
        wait_for(lambda: not run_processes(str(data)), GONE_WITHIN_S, 0.05, "the stack to stop")
        assert "stopping" in log.read_text(errors="replace")  # stopped as Ctrl-C stops it, not ended hard
    finally:
        for pid in run_processes(str(data)):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.timeout(60)
def test_parent_watch_ends_a_service_whose_parent_is_gone(tmp_path):
    """The watch itself: a parent that is not this process's parent (it
    already went) stops the service at once."""
    code = ("import os, sys, threading; "
            "from palro_svc.lifecycle import install_stop_signals; "
            "stop = install_stop_signals(); "
            "print('stopped' if stop.wait(10) else 'still running', flush=True)")
    env = dict(os.environ, PALRO_PARENT_PID="1" if os.getpid() != 1 else "2")
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.stdout.strip() == "stopped", r.stdout + r.stderr
    # Without the variable nothing watches: a service started by hand
    # outlives the shell that started it (nohup).
    env.pop("PALRO_PARENT_PID")
    code2 = code.replace("stop.wait(10)", "stop.wait(1)")
    r = subprocess.run([sys.executable, "-c", code2], env=env, cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.stdout.strip() == "still running", r.stdout + r.stderr


# -- services wait for what they need ---------------------------------------------

@pytest.mark.timeout(240)
def test_instructor_started_first_waits_for_trainer_robot_and_model(stack):
    """Started before everything it needs (as a compose or script start
    order easily does), the instructor says what it waits for and comes up
    once the trainer, the robot, the recorder and a model are there."""
    from palro_svc import bus
    from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

    takes = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose"]
    ins = stack.start("instructor", "--target", "1,2")
    wait_for(lambda: "waiting: the trainer does not answer" in ins.log, 60, 0.2, "the instructor to say it waits")
    start_learning_stack(stack, "trainer")
    wait_for(lambda: "waiting: no model yet" in ins.log, 30, 0.2, "the instructor to wait for a model")
    start_learning_stack(stack, "sim", "recorder")
    put_choreo_takes(stack, takes, seconds=2.0)
    train(stack, takes, iterations=20)
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: bus.alive_keys(s, "palro/r1/alive/instructor"), 60, 0.2, "the instructor's token")
    assert ins.proc.poll() is None, ins.log
    assert "instructor up" in ins.log


@pytest.mark.timeout(60)
def test_instructor_with_a_model_that_does_not_exist_says_so_at_once(stack):
    from tests.learn_helpers import start_learning_stack

    start_learning_stack(stack, "trainer")
    r = stack.run("instructor", "--target", "1,2", "--model", "m9999-nope", timeout=40)
    assert r.returncode != 0
    assert "no model 'm9999-nope'" in r.stdout + r.stderr


@pytest.mark.timeout(60)
def test_instructor_waiting_stops_at_once_on_sigint(stack):
    ins = stack.start("instructor", "--target", "1,2")
    wait_for(lambda: "waiting:" in ins.log, 60, 0.2, "the instructor to wait")
    t0 = time.monotonic()
    code = ins.stop(timeout=8)
    assert code == 0 and time.monotonic() - t0 < 5, ins.log
