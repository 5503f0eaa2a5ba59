"""Many hosts: the router, the robot and the workstation in network namespaces
of their own, joined by veth pairs, and the links cut and restored.

The namespaces, links and addresses (10.213.x.y) are made by the test and
exist only inside its namespaces: no traffic reaches a real network.

    [robot ns]  sim ──── veth ────┐
                                  [router ns]  router, recorder, probe
    [work ns]  trainer, generator ─ veth ┘

1. While the generator plays, the workstation's link goes down for a few
   seconds: the robot stops receiving targets and must hold its pose within
   its 0.25 s watchdog; when the link is back the stream resumes by itself.
2. The robot's own link goes down for longer than zenoh's lease (10 s): the
   robot's session is closed and it must join again by itself.
A take recorded across both cuts, and one stored before, lose nothing that
reached the recorder. The `secure` variant does it all over mutual TLS with
access control, each process with its own role's certificate. The probe (in the router's namespace) sees everything
the router routes and writes it with its arrival time; all namespaces share
the machine's clock, so the robot's own stamps compare with it.

Run the probe by hand: `python -m tests.test_netns probe OUT` (commands on stdin).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT

TAKE = "exp1_d_raise_left_hand_pose"
PORT = 7447


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def _netns_unusable() -> str | None:
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    name = f"p11probe{os.getpid()}"
    r = _ip("netns", "add", name, check=False)
    if r.returncode != 0:
        return f"`ip netns add` fails here: {r.stderr.strip()}"
    _ip("netns", "del", name, check=False)
    return None


class Net:
    """Three namespaces: router (R), robot (B), workstation (W)."""

    def __init__(self):
        tag = os.getpid() % 100000
        self.R, self.B, self.W = (f"p11{x}{tag}" for x in "rbw")
        n = 1 + (tag % 120) * 2
        self.robot_net, self.work_net = f"10.213.{n}", f"10.213.{n + 1}"
        self.links = {"robot": f"p11rb{tag}", "work": f"p11rw{tag}"}  # the router's ends
        for ns in (self.R, self.B, self.W):
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        for (name, net, other) in (("robot", self.robot_net, self.B), ("work", self.work_net, self.W)):
            r_end, o_end = self.links[name], f"{self.links[name]}o"
            _ip("link", "add", r_end, "netns", self.R, "type", "veth", "peer", "name", o_end, "netns", other)
            _ip("-n", self.R, "addr", "add", f"{net}.1/24", "dev", r_end)
            _ip("-n", other, "addr", "add", f"{net}.2/24", "dev", o_end)
            _ip("-n", self.R, "link", "set", r_end, "up")
            _ip("-n", other, "link", "set", o_end, "up")

    def set_link(self, name: str, up: bool) -> float:
        _ip("-n", self.R, "link", "set", self.links[name], "up" if up else "down")
        return time.time()

    def close(self) -> None:
        for ns in (self.R, self.B, self.W):
            _ip("netns", "del", ns, check=False)  # takes its veth ends along


class NsProc:
    """A process inside a namespace, in its own process group."""

    def __init__(self, ns: str, argv: list[str], env: dict, log: Path, stdin=None):
        self.log_path = log
        self._log = open(log, "wb")
        self.proc = subprocess.Popen(["ip", "netns", "exec", ns, *argv], env=env, cwd=ROOT, stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=stdin, start_new_session=True)

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()


@pytest.fixture
def net():
    why = _netns_unusable()
    if why:
        pytest.skip(why)
    n = Net()
    try:
        yield n
    finally:
        n.close()


def _events(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            pass  # a line cut by the probe's exit
    return out


@pytest.mark.timeout(480)
@pytest.mark.parametrize("profile", ["plain", "secure"])
def test_cut_links_the_robot_holds_and_everything_reconnects(net, tmp_path, profile):
    """`secure`: the same over mutual TLS and access control, each process
    with its own role's certificate, the router's naming its two addresses."""
    env = dict(os.environ, PALRO_DATA=str(tmp_path / "data"), PYTHONUNBUFFERED="1", PALRO_MODE="client")
    for k in ("PALRO_LISTEN", "PALRO_ZENOH_CONFIG", "PALRO_ROBOT", "PALRO_MULTICAST"):
        env.pop(k, None)
    proto = "tls" if profile == "secure" else "tcp"
    at = {net.R: f"{proto}/127.0.0.1:{PORT}", net.B: f"{proto}/{net.robot_net}.1:{PORT}",
          net.W: f"{proto}/{net.work_net}.1:{PORT}"}
    secure_dir = None
    if profile == "secure":
        from palro_svc.bus import secure

        secure_dir = secure.init(tmp_path / "secure", hosts=[f"{net.robot_net}.1", f"{net.work_net}.1"],
                                 port=PORT).dir
    procs: list[NsProc] = []

    def env_of(ns, role="operator"):
        e = dict(env, PALRO_CONNECT=at[ns])
        if secure_dir is not None:
            from palro_svc.bus import secure

            bound = secure.ROLES[role].robot_bound
            e["PALRO_ZENOH_CONFIG"] = str(secure.config_path(secure_dir, role, "r1" if bound else None))
        return e

    def start(ns, *args, name):
        p = NsProc(ns, [sys.executable, "-m", "palro_cli.main", *args], env_of(ns, args[0]),
                   tmp_path / f"{name}.log")
        procs.append(p)
        return p

    def run_in_router(*argv, timeout=120.0):
        r = subprocess.run(["ip", "netns", "exec", net.R, sys.executable, *argv], env=env_of(net.R),
                           cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        assert r.returncode == 0, f"{argv}: {r.stdout[-2000:]}{r.stderr[-2000:]}"
        return r.stdout

    probe = None
    try:
        start(net.R, "router", "--listen", f"{proto}/0.0.0.0:{PORT}", name="router")
        time.sleep(1.0)
        start(net.R, "recorder", name="recorder")
        start(net.B, "sim", "--fixed-base", name="sim")
        start(net.W, "trainer", name="trainer")
        start(net.W, "generator", name="generator")
        me = ["-m", "tests.test_netns"]
        run_in_router(*me, "wait-alive", "sim", "recorder", "trainer", "generator")
        takes_before = json.loads(run_in_router(*me, "put-take", TAKE))
        out = run_in_router("-m", "palro_cli.main", "train", TAKE, "--iterations", "150", timeout=300)
        model = out.split("model ")[1].split(":")[0].strip()

        events = tmp_path / "probe.jsonl"
        probe = NsProc(net.R, [sys.executable, *me, "probe", str(events)], env_of(net.R),
                       tmp_path / "probe.log", stdin=subprocess.PIPE)
        ask = _Asker(probe, tmp_path / "probe.log")
        ask("ready")
        ask("start across_cut")
        # A long play: the take five times over, from the workstation.
        run_in_router("-m", "palro_cli.main", "act", *[TAKE] * 5, "--model", model, "--no-wait")
        time.sleep(4.0)

        # 1. The workstation's link: the target stream stops.
        t_cut1 = net.set_link("work", up=False)
        time.sleep(4.0)
        t_up1 = net.set_link("work", up=True)
        time.sleep(5.0)
        # 2. The robot's link, longer than zenoh's 10 s lease.
        t_cut2 = net.set_link("robot", up=False)
        time.sleep(12.0)
        t_up2 = net.set_link("robot", up=True)
        alive = ask("wait-alive sim recorder trainer generator")
        t_all_alive = alive["t"]
        ask(f"wait-state {t_up2}")  # the take goes on until the robot's states are back
        meta = ask("stop")
        # The same services play again after both cuts.
        run_in_router("-m", "palro_cli.main", "act", TAKE, "--model", model, timeout=120)
        takes_after = ask("takes")
        ask("quit")
        probe.proc.wait(15)
    finally:
        if probe is not None:
            probe.stop()
        for p in reversed(procs):
            p.stop()

    ev = _events(events)
    targets = [e for e in ev if e["k"] == "target"]
    states = [e for e in ev if e["k"] == "state"]
    statuses = [e for e in ev if e["k"] == "status"]

    # -- cut 1: the robot lost its stream and held its pose -----------------
    last = max(e["t"] for e in targets if e["t"] < t_up1)
    assert t_cut1 - 0.5 < last < t_cut1 + 0.5, "the stream was not flowing when the link went down"
    holding = [e for e in statuses if e["stamp"] > last and e["holding"]]
    assert holding, "the robot never reported holding"
    hold_after = holding[0]["stamp"] - last
    # The watchdog is 0.25 s of robot time (a loaded machine runs the
    # emulator a little slower than real time); status comes at 10 Hz.
    assert hold_after <= 0.25 + 0.1 + 0.2, hold_after
    pos = np.array([e["pos"] for e in states if last + 0.3 <= e["stamp"] <= t_up1])
    drift = float(np.abs(pos - pos[0]).max())
    assert len(pos) > 200 and drift < 0.02, (len(pos), drift)
    # The pose itself: from when is every joint within 0.01 rad of where it was held?
    held = [(e["stamp"], np.abs(np.array(e["pos"]) - pos[0]).max()) for e in states if last < e["stamp"] <= t_up1]
    off = [t for t, d in held if d > 0.01]
    settled_after = (max(off) - last) if off else 0.0
    assert settled_after <= 0.25, settled_after
    resumed = [e["t"] for e in targets if e["t"] > t_up1]
    assert resumed, "the target stream did not come back"
    recover1 = resumed[0] - t_up1
    assert recover1 < 10.0

    # -- cut 2: the robot's session expired and it joined again --------------
    back = [e["t"] for e in states if e["t"] > t_up2]
    assert back, "the robot's states did not come back"
    recover2 = back[0] - t_up2
    assert recover2 < 15.0
    gap = [e["t"] for e in states if t_cut2 - 1 < e["t"] < t_up2]
    assert not gap or max(gap) < t_cut2 + 0.5, "states arrived through a cut link?"

    # -- nothing recorded lost -----------------------------------------------
    # Every state that reached the router while the take ran is in the take.
    during = [e for e in states if meta["t_start"] <= e["t"] <= meta["t_stop"]]
    assert meta["samples"] >= len(during) - 20, (meta["samples"], len(during))
    assert meta["duration_s"] > (t_up2 - meta["t_start"]) - 1.0
    assert "gap" in meta["flags"], meta  # the cut shows as a gap, marked
    assert takes_after[TAKE] == takes_before[TAKE], "the take stored before the cuts changed"
    assert takes_after["across_cut"] == meta["samples"]

    report = {"pose_held_after_last_target_s": round(settled_after, 3),
              "watchdog_flag_seen_after_s": round(hold_after, 3), "drift_while_held_rad": round(drift, 4),
              "recover_work_link_s": round(recover1, 3), "recover_robot_link_s": round(recover2, 3),
              "all_services_alive_after_s": round(t_all_alive - t_up2, 3), "take_samples": meta["samples"],
              "states_seen_by_probe": len(during)}
    print("netns:", json.dumps(report))
    (tmp_path / "netns_report.json").write_text(json.dumps(report))


class _Asker:
    """Commands to the probe on its stdin; its one-line JSON answer from its log."""

    def __init__(self, probe: NsProc, log: Path):
        self.probe, self.log, self.n = probe, log, 0

    def __call__(self, command: str, timeout: float = 60.0) -> dict:
        self.n += 1
        self.probe.proc.stdin.write(f"{self.n} {command}\n".encode())
        self.probe.proc.stdin.flush()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.log.read_text(errors="replace").splitlines():
                if line.startswith(f"@{self.n} "):
                    answer = json.loads(line.split(" ", 1)[1])
                    if "error" in answer:
                        raise AssertionError(f"probe: {command}: {answer['error']}")
                    return answer
            if self.probe.proc.poll() is not None:
                raise AssertionError(f"the probe exited: {self.log.read_text()[-2000:]}")
            time.sleep(0.1)
        raise AssertionError(f"the probe did not answer {command!r} within {timeout}s")


# ---------------------------------------------------------------------------
# Helpers run inside the router's namespace (python tests/test_netns.py ...)
# ---------------------------------------------------------------------------


def _bus_config():
    from palro_svc import bus

    return bus.BusConfig.from_env()


def _wait_alive(session, services, timeout=60.0) -> float:
    from palro_svc import bus

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        keys = bus.alive_keys(session, timeout=0.5)
        if all(any(k.endswith(f"/alive/{s}") for k in keys) for s in services):
            return time.time()
        time.sleep(0.1)
    raise TimeoutError(f"not alive after {timeout}s: {services}")


def _takes(session) -> dict:
    from palro_svc.recorder.client import TakesClient

    return {m.name: m.samples for m in TakesClient(session, "r1").list()}


def _probe(out: str) -> None:
    """Log the robot's states, status and targets with their arrival time,
    and answer commands on stdin (`N command` -> `@N {json}` on stdout)."""
    from palro.v1 import robot_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys
    from palro_svc.recorder.client import RecorderClient

    k = RobotKeys("r1")
    lock = threading.Lock()
    f = open(out, "w")

    def write(rec: dict) -> None:
        with lock:
            f.write(json.dumps(rec) + "\n")

    last_state = [0.0]

    def on_state(m) -> None:
        last_state[0] = time.time()
        write({"k": "state", "t": last_state[0], "stamp": m.stamp_ns / 1e9, "seq": m.seq, "pos": list(m.position)})

    with bus.open_session(_bus_config()) as s:
        subs = [
            bus.subscribe(s, k.state, robot_pb2.JointState, on_state),
            bus.subscribe(s, k.status, robot_pb2.RobotStatus, lambda m: write(
                {"k": "status", "t": time.time(), "stamp": m.stamp_ns / 1e9, "holding": m.watchdog_holding,
                 "accepted": m.targets_accepted, "mode": m.mode})),
            bus.subscribe(s, k.target, robot_pb2.JointTarget, lambda m: write(
                {"k": "target", "t": time.time(), "stamp": m.stamp_ns / 1e9, "seq": m.seq})),
        ]
        rec = RecorderClient(s, "r1", timeout=15.0)
        t_start = 0.0
        for line in sys.stdin:
            n, _, command = line.strip().partition(" ")
            verb, *args = command.split()
            try:
                if verb == "ready":
                    answer = {}
                elif verb == "start":
                    t_start = time.time()
                    rec.start(args[0], method="keyframes")
                    answer = {}
                elif verb == "stop":
                    t_stop = time.time()
                    last = rec.stop().last
                    answer = {"samples": last.samples, "flags": list(last.flags), "duration_s": last.duration_s,
                              "t_start": t_start, "t_stop": t_stop}
                elif verb == "wait-alive":
                    answer = {"t": _wait_alive(s, args)}
                elif verb == "wait-state":
                    deadline = time.monotonic() + 30
                    while last_state[0] <= float(args[0]) and time.monotonic() < deadline:
                        time.sleep(0.01)
                    answer = {"t": last_state[0]} if last_state[0] > float(args[0]) else {"error": "no state"}
                elif verb == "takes":
                    answer = _takes(s)
                elif verb == "quit":
                    print(f"@{n} {{}}", flush=True)
                    break
                else:
                    answer = {"error": f"unknown command {verb}"}
            except Exception as exc:  # reported to the test, which fails with it
                answer = {"error": f"{type(exc).__name__}: {exc}"}
            with lock:
                f.flush()
            print(f"@{n} {json.dumps(answer)}", flush=True)
        for h in subs:
            h.undeclare()
    f.close()


def main(argv: list[str]) -> None:
    from palro_svc import bus

    verb, *args = argv
    if verb == "probe":
        _probe(args[0])
    elif verb == "wait-alive":
        from palro_svc.errors import BusError

        deadline = time.monotonic() + 30
        while True:  # the router may still be starting
            try:
                with bus.open_session(_bus_config()) as s:
                    _wait_alive(s, args)
                return
            except BusError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
    elif verb == "put-take":
        from tests.learn_helpers import put_choreo_takes

        class _Here:
            def bus_config(self):
                return _bus_config()

        put_choreo_takes(_Here(), args, seconds=3.0)
        with bus.open_session(_bus_config()) as s:
            print(json.dumps(_takes(s)))
    else:
        raise SystemExit(f"unknown command {verb}")


if __name__ == "__main__":
    main(sys.argv[1:])
