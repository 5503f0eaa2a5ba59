"""`palro view`: the robot drawn in a real headless browser, from the bus; the
viewer commands nothing, its death goes unnoticed, it outlives the router."""

from __future__ import annotations

import re
import signal
import time

import numpy as np
import pytest

from palro.v1 import robot_pb2
from palro_svc import bus
from palro_svc.bus import secure
from palro_svc.bus.keys import RobotKeys
from palro_svc.viewer import browser
from tests.conftest import free_port, wait_for

KEYS = RobotKeys("r1")
needs_browser = pytest.mark.skipif(browser.find_chromium() is None,
                                   reason="no chromium/chromedriver (Debian: chromium chromium-driver)")


def start_view(stack, *args):
    web, grpc = free_port(), free_port()
    svc = stack.start("view", "--port", str(web), "--grpc-port", str(grpc), "--host", "127.0.0.1", *args)
    url = wait_for(lambda: (m := re.search(r"open (http://\S+)", svc.log)) and m.group(1), 60, 0.2,
                   "the viewer's address")
    assert f":{web}/" in url and f"rerun%2Bhttp://127.0.0.1:{grpc}/proxy" in url
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/viewer") for k in bus.alive_keys(s)), 30, 0.2, "viewer alive")
    return svc, url


def start_sim(stack, *args):
    svc = stack.start("sim", *args)
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/sim") for k in bus.alive_keys(s)), 60, 0.2, "sim alive")
    return svc


def pose(stack, *joints: str) -> None:
    out = stack.run("robot", "pose", *joints, "--timeout", "30", timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


@needs_browser
@pytest.mark.slow
@pytest.mark.timeout(420)
def test_the_browser_draws_the_robot_and_redraws_it_in_each_pose(stack, tmp_path):
    view, url = start_view(stack)
    with browser.HeadlessPage(url) as page:
        # No robot on the bus yet: the page shows the empty scene.
        time.sleep(15)
        empty = browser.robot_region(page.screenshot())
        start_sim(stack, "--fixed-base")
        drawn, frac = browser.wait_for_change(page, empty, 0.03, timeout=150)
        page.save(tmp_path / "drawn.png")
        assert frac >= 0.03, f"the robot is not drawn: {frac:.3%} of the 3D view differs from the empty scene"

        pose(stack, "l_shoulder_pitch=-2.5", "r_shoulder_roll=1.5", "l_elbow=1.5", "head_pan=1.0")
        first, frac1 = browser.wait_for_change(page, drawn, 0.01, timeout=120)
        page.save(tmp_path / "pose1.png")
        pose(stack, "l_shoulder_pitch=0.8", "r_shoulder_roll=0.0", "l_elbow=0.0", "head_pan=-1.0",
             "l_hip_pitch=-1.2", "l_knee=1.5")
        second, frac2 = browser.wait_for_change(page, first, 0.01, timeout=120)
        page.save(tmp_path / "pose2.png")
    assert frac1 >= 0.01, f"the first pose did not change the drawing ({frac1:.3%})"
    assert frac2 >= 0.01, f"the second pose did not change the drawing ({frac2:.3%}): see {tmp_path}"
    # Both poses show a robot, not an empty or broken view.
    for region in (first, second):
        assert browser.changed_fraction(region, empty) >= 0.03
    assert view.proc.poll() is None, view.log


@pytest.mark.timeout(240)
def test_killing_the_viewer_goes_unnoticed_and_it_outlives_the_router(stack, tmp_path):
    from tests.conftest import wait_port

    sim = start_sim(stack, "--fixed-base")
    saved = tmp_path / "view.rrd"
    view, _ = start_view(stack, "--save", str(saved))
    wait_for(lambda: "state stream of r1: following" in view.log, 60, 0.2, "the viewer follows the robot")
    # The router restarts: the viewer's client session reconnects by itself.
    stack.router.stop()
    time.sleep(3.0)
    stack.router = stack.start("router", "--listen", stack.endpoint, name="router2")
    wait_port(stack.port)
    wait_for(lambda: "resumed after" in view.log, 90, 0.5, "the view resumes after the router restart")
    assert view.proc.poll() is None
    view.stop()
    rows = rrd_rows(saved)
    assert rows.get("/tf/robot/head_pan", 0) >= 1 and rows.get("/robot/palro", 0) >= 1, rows

    # A second viewer is killed outright: the robot streams on, unbothered.
    view2, _ = start_view(stack)
    with bus.open_session(stack.bus_config()) as s:
        states, sub = bus.subscribe_latest(s, KEYS.state, robot_pb2.JointState)
        assert states.wait(10.0) is not None
        view2.signal(signal.SIGKILL)
        view2.proc.wait(10)
        before = states.count
        time.sleep(2.0)
        rate = (states.count - before) / 2.0
        sub.undeclare()
    assert rate > 50, f"the robot's state rate fell to {rate:.0f} Hz after the viewer died"
    assert sim.proc.poll() is None
    assert "Traceback" not in sim.log


@pytest.mark.timeout(30)
def test_the_viewer_role_reads_everything_and_commands_nothing():
    acl = secure.access_control(["r1"])
    rights = secure.rights_of("viewer", "r1")
    for key in (KEYS.state, KEYS.target, KEYS.status, KEYS.generator("status"), KEYS.coordinator("step"),
                KEYS.coordinator("trial"), KEYS.reward, KEYS.recorder_progress, KEYS.voice("utterance")):
        assert any(bus_match(p, key) for p in rights["subscribe"]), key
    assert rights.get("publish") is None and rights.get("serve") is None
    assert any(bus_match(p, KEYS.alive("viewer")) for p in rights["alive"])
    viewer_rules = {r for p in acl["policies"] if p["subjects"] == ["viewer"] for r in p["rules"]}
    for rule in acl["rules"]:
        if rule["id"] in viewer_rules and "ingress" in rule["flows"]:
            assert not {"put", "delete", "declare_queryable", "reply"} & set(rule["messages"]), rule


def rrd_rows(path) -> dict[str, int]:
    """Rows per entity of an .rrd file, read by rerun's own CLI (the wheel's `rerun`)."""
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(exe), "rrd", "print", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    rows: dict[str, int] = {}
    for m in re.finditer(r"with (\d+) rows .*? - (\S+) - data columns", out.stdout):
        rows[m.group(2)] = rows.get(m.group(2), 0) + int(m.group(1))
    return rows


def bus_match(pattern: str, key: str) -> bool:
    """zenoh's `*` (one chunk) and `**` (any chunks), enough for these keys."""
    rx = "^" + re.escape(pattern).replace(r"\*\*", ".*").replace(r"\*", "[^/]+") + "$"
    return re.match(rx, key) is not None


@pytest.mark.timeout(60)
def test_bad_view_options_are_one_line_errors(stack, tmp_path):
    for args, words in ((["--rate", "100"], "1..30 Hz"), (["--port", "7", "--grpc-port", "7"], "must differ"),
                        (["--save", str(tmp_path / "view.png")], "*.rrd"),
                        (["--save", str(tmp_path / "no" / "view.rrd")], "no folder")):
        out = stack.run("view", *args, timeout=30)
        assert out.returncode == 1, (args, out.stdout, out.stderr)
        assert words in out.stderr and "Traceback" not in out.stderr, (args, out.stderr)


@pytest.mark.timeout(120)
def test_a_take_becomes_a_recording_to_scrub(stack, tmp_path):
    from palro_svc.recorder.client import TakesClient
    from palro_svc.robot.model import JOINT_NAMES

    stack.start("recorder")
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/recorder") for k in bus.alive_keys(s)), 60, 0.2, "recorder alive")
        t = np.arange(200) / 100.0
        pos = np.zeros((len(t), len(JOINT_NAMES)))
        pos[:, JOINT_NAMES.index("l_shoulder_pitch")] = -np.sin(np.pi * t)
        TakesClient(s, "r1").put_arrays("wave", t, pos, JOINT_NAMES)
    out_file = tmp_path / "wave.rrd"
    out = stack.run("takes", "view", "wave", "--save", str(out_file), timeout=90)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "200 samples" in out.stdout and out_file.is_file()
    rows = rrd_rows(out_file)
    assert rows.get("/tf/robot/l_shoulder_pitch") == 200, rows
    # Only the joint that moves is plotted.
    assert rows.get("/joints/l_shoulder_pitch/state", 0) >= 200
    assert not any(e.startswith("/joints/head_pan") for e in rows)
    missing = stack.run("takes", "view", "nope", "--save", str(tmp_path / "x.rrd"), timeout=60)
    assert missing.returncode == 1 and "Traceback" not in missing.stderr


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_take_view_shows_the_networks_rollout_beside_the_take(stack, tmp_path):
    from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

    start_learning_stack(stack, "sim --backend skeleton", "recorder", "trainer")
    takes = ["exp1_a_turn_left_shake_hands", "exp1_c_bounce_spread_arms"]
    put_choreo_takes(stack, takes + ["exp1_d_raise_left_hand_pose"], seconds=4.0)
    model_id = train(stack, takes, iterations=60)
    out_file = tmp_path / "rollout.rrd"
    out = stack.run("takes", "view", takes[1], "--model", model_id, "--r", "0.3", "--save", str(out_file),
                    timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"by model {model_id} at r = 0.3" in out.stdout and "var kept" in out.stdout, out.stdout
    rows = rrd_rows(out_file)
    ghost = {e: n for e, n in rows.items() if e.startswith("/tf/target/")}
    assert ghost and all(n >= 30 for n in ghost.values()), ghost  # 4 s at the 0.1 s step
    assert rows.get("/status/fidelity") == 1
    # A take the model was not trained on: one line, naming the takes it was.
    other = stack.run("takes", "view", "exp1_d_raise_left_hand_pose", "--model", model_id,
                      "--save", str(tmp_path / "x.rrd"), timeout=60)
    assert other.returncode == 1 and "no primitive trained on take" in other.stderr, other.stderr
