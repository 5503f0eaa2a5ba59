"""`palro demo`, the main job, on a reduced budget: it runs to the end, writes
the report, and leaves no process behind — also when interrupted."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from palro_svc.lifecycle import PARENT_ENV
from tests.conftest import ROOT


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purpose.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def started_pids(out: Path) -> list[int]:
    path = out / "logs" / "pids.txt"
    return [int(line.split()[1]) for line in path.read_text().splitlines()] if path.exists() else []


def demo_env(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               # it stops with this worker however the worker ends (a killed suite leaves no demo running)
               **{PARENT_ENV: str(os.getpid())}, PALRO_DATA=str(tmp_path / "data"))
    for k in ("PALRO_CONNECT", "PALRO_LISTEN", "PALRO_MODE", "PALRO_ZENOH_CONFIG"):
        env.pop(k, None)
    return env


@pytest.mark.timeout(400)
def test_demo_runs_to_the_end_and_stops_everything(tmp_path):
    out = tmp_path / "report"
    r = subprocess.run(
        [sys.executable, "-m", "palro_cli.main", "demo", "--out", str(out), "--iterations", "200",
         "--seconds-per-take", "2"],
        cwd=ROOT, env=demo_env(tmp_path), capture_output=True, text=True, timeout=380,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for name in ("summary.md", "summary.json", "fig4a_learning_curve.png", "fig4b_pb_values.png",
                 "fig5b_dance_angles.png", "dance.gif", "robot.png"):
        assert (out / name).stat().st_size > 0, name
    assert len(list(out.glob("fig4[c-f]_*_r0.3.png"))) == 4 and len(list(out.glob("fig4[c-f]_*_r0.png"))) == 4
    summary = (out / "summary.md").read_text()
    for p in ("exp1_a_turn_left_shake_hands", "exp1_b_turn_right_shake_hands", "exp1_c_", "exp1_d_raise_left_hand_pose"):
        assert p in summary
    assert "Dance 3-1-2-3-4" in summary
    # The learned motions keep the free-standing robot on its feet.
    import json

    facts = json.loads((out / "summary.json").read_text())
    assert facts["facts"]["dance_upright"], facts["facts"]
    assert all(row["upright"] for row in facts["rows"]), facts["rows"]
    pids = started_pids(out)
    assert len(pids) == 7  # router, sim, recorder, trainer, generator, coordinator, instructor
    time.sleep(0.5)
    assert not [p for p in pids if alive(p)], "the demo left processes behind"


@pytest.mark.timeout(120)
def test_ctrl_c_stops_every_process_the_demo_started(tmp_path):
    out = tmp_path / "report"
    proc = subprocess.Popen(
        [sys.executable, "-m", "palro_cli.main", "demo", "--out", str(out), "--iterations", "200"],
        cwd=ROOT, env=demo_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(started_pids(out)) < 6:
        time.sleep(0.2)
    time.sleep(3.0)  # in the middle of recording
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(40)
    pids = started_pids(out)
    assert len(pids) == 6  # the instructor starts only after training
    time.sleep(0.5)
    assert not [p for p in pids if alive(p)], "Ctrl-C left processes behind"
    assert proc.returncode != 0


@pytest.mark.timeout(120)
def test_palro_up_runs_a_local_stack_and_sigterm_stops_all_of_it(tmp_path):
    from tests.conftest import free_port, wait_for

    port = free_port()
    env = demo_env(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "palro_cli.main", "up", "--port", str(port)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    logs = tmp_path / "data" / "logs"
    wait_for(lambda: (logs / "pids.txt").exists() and len((logs / "pids.txt").read_text().split("\n")) > 5,
             60, 0.2, "five processes started")
    r = subprocess.run([sys.executable, "-m", "palro_cli.main", "status", "--once", "-e", f"tcp/127.0.0.1:{port}"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    time.sleep(5)
    r = subprocess.run([sys.executable, "-m", "palro_cli.main", "status", "--once", "-e", f"tcp/127.0.0.1:{port}"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    for service in ("router", "sim", "recorder", "trainer", "generator"):
        assert service in r.stdout, r.stdout
    pids = started_pids(tmp_path / "data")
    os.killpg(proc.pid, signal.SIGTERM)
    proc.wait(30)
    time.sleep(0.5)
    assert not [p for p in pids if alive(p)], "palro up left processes behind"
