"""The emulator as a process on a private bus, driven the way users drive it."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from palro.v1 import robot_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.robot.client import RobotClient
from tests.conftest import ROOT, wait_for


def start_sim(stack, *args):
    svc = stack.start("sim", *args)
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/sim") for k in bus.alive_keys(s)), 30, 0.2, "sim alive")
    return svc


@pytest.mark.timeout(120)
def test_a_client_written_from_the_contract_alone_drives_the_robot(stack, tmp_path):
    from grpc_tools import protoc

    # What an outside developer does: compile the .proto files themselves.
    gen = tmp_path / "gen"
    gen.mkdir()
    protos = sorted((ROOT / "proto").glob("palro/v1/*.proto"))
    assert protoc.main(["protoc", f"-I{ROOT / 'proto'}", f"--python_out={gen}",
                        *[str(p.relative_to(ROOT / "proto")) for p in protos]]) == 0
    sim = start_sim(stack)
    out = subprocess.run(
        [sys.executable, "-I", str(ROOT / "tests" / "independent_client.py"), stack.endpoint, str(gen)],
        capture_output=True, text=True, timeout=90, cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["imported_project_code"] == []
    assert report["joints"] == 20
    assert "application/protobuf" in report["description_encoding"]
    assert report["mode_set"] == robot_pb2.MODE_FOLLOW
    assert report["arm_error"] < 0.05
    # Hostile targets never push a joint past its limits (physics may overshoot
    # a hair at a limit; 0.02 rad is the bound we promise).
    assert report["worst_limit_excess"] < 0.02
    assert report["head_pan_after_nan"] <= report["head_pan_upper"] + 0.02
    # Position servos with a realistic torque limit give a little as the
    # free-standing body settles: 0.02 rad (1.1°) is the bound we promise.
    assert report["hold_drift"] < 0.02
    assert report["still_streaming"] > 50
    assert sim.proc.poll() is None, "the emulator died"
    with bus.open_session(stack.bus_config()) as s:
        st, sub = bus.subscribe_latest(s, RobotKeys("r1").status, robot_pb2.RobotStatus)
        status = st.wait(3.0)
        sub.undeclare()
    assert status.targets_rejected >= 3 * 50  # NaN, short and garbage, 2 s at 50 Hz
    assert status.targets_clamped > 0
    assert status.upright


@pytest.mark.timeout(90)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sim_stops_cleanly_within_5s(stack, sig):
    sim = start_sim(stack)
    t0 = time.monotonic()
    sim.signal(sig)
    sim.proc.wait(5)
    assert time.monotonic() - t0 < 5.0
    assert sim.proc.returncode == 0, sim.log


@pytest.mark.timeout(90)
def test_watchdog_holds_the_pose_when_targets_stop(stack):
    start_sim(stack)
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1", "test") as robot:
        model = robot.model()
        st, sub = bus.subscribe_latest(s, RobotKeys("r1").status, robot_pb2.RobotStatus)
        robot.mode("follow")
        j = model.index("r_shoulder_pitch")
        pose = np.array(robot.wait_state().position)
        # A slow ramp, then silence in the middle of it.
        for i in range(50):
            pose[j] = -0.02 * i
            robot.send_target(pose)
            time.sleep(0.01)
        stopped_at = time.monotonic()
        wait_for(lambda: (m := st.peek()) is not None and m.watchdog_holding, 3, 0.02, "watchdog")
        assert time.monotonic() - stopped_at < 0.25 + 0.4
        time.sleep(0.2)
        held = np.array(robot.states.peek().position)
        time.sleep(1.0)
        later = np.array(robot.states.peek().position)
        assert np.max(np.abs(later - held)) < 0.02  # settling of a free-standing body, see above
        # A fresh target resumes following.
        for _ in range(60):
            pose[j] = -1.0
            robot.send_target(pose)
            time.sleep(0.02)
        assert abs(robot.states.peek().position[j] + 1.0) < 0.05
        assert not st.peek().watchdog_holding
        sub.undeclare()


@pytest.mark.timeout(90)
def test_teach_mode_is_compliant_and_leaves_the_pose_where_it_was(stack):
    start_sim(stack, "--fixed-base")
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1", "test") as robot:
        model = robot.model()
        j = model.index("l_shoulder_roll")
        robot.move_to({"l_shoulder_roll": 1.5}, timeout=5)
        assert robot.mode() == "hold"
        time.sleep(0.5)
        assert abs(robot.states.peek().position[j] - 1.5) < 0.05  # hold is stiff
        robot.mode("teach")
        # Gravity pulls the compliant arm down.
        wait_for(lambda: robot.states.peek().position[j] < 1.0, 5, 0.05, "arm falls in teach mode")
        # A demonstrator's hand (the emulator's guide) lifts it somewhere else.
        guide = bus.publisher(s, RobotKeys("r1").teach_guide, robot_pb2.JointTarget, bus.CONTROL)
        pose = np.array(robot.states.peek().position)
        pose[j] = 0.8
        for _ in range(100):
            guide.put(robot_pb2.JointTarget(position=pose.tolist(), source="hand"))
            time.sleep(0.02)
        placed = robot.states.peek().position[j]
        guide.put(robot_pb2.JointTarget(position=[], source="hand"))  # refused: wrong length
        robot.mode("hold")
        time.sleep(0.8)
        held = robot.states.peek().position[j]
        assert abs(held - placed) < 0.1, (placed, held)
        guide.undeclare()


@pytest.mark.timeout(90)
def test_cli_pose_mode_and_render(stack, tmp_path):
    start_sim(stack)
    r = stack.run("robot", "pose", "r_elbow=1.0", "head_pan=0.3")
    assert r.returncode == 0, r.stderr
    assert "r_elbow" in r.stdout
    assert stack.run("robot", "mode").stdout.strip() == "hold"
    assert stack.run("robot", "mode", "teach").stdout.strip() == "teach"
    r = stack.run("robot", "mode", "dance")
    assert r.returncode == 1 and "unknown mode" in r.stderr and "Traceback" not in r.stderr
    r = stack.run("robot", "pose", "r_elbow=9")
    assert r.returncode == 1 and "outside its limits" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = stack.run("robot", "pose", "nose=1")
    assert r.returncode == 1 and "unknown joint" in r.stderr
    png = tmp_path / "robot.png"
    r = stack.run("robot", "render", str(png), "--width", "320", "--height", "240")
    assert r.returncode == 0, r.stderr
    from PIL import Image

    with Image.open(png) as im:
        assert im.size == (320, 240)
        assert len(np.unique(np.asarray(im.convert("L")))) > 10  # not a blank image
    r = stack.run("status", "--once")
    assert r.returncode == 0 and "r_elbow" in r.stdout and "sim" in r.stdout


@pytest.mark.timeout(60)
def test_cli_errors_are_one_line_without_traceback(stack):
    from tests.conftest import free_port

    for args in (
        ["robot", "mode", "-e", f"tcp/127.0.0.1:{free_port()}"],
        ["robot", "mode", "-e", "nonsense"],
        ["robot", "mode", "--robot", "bad/id"],
        ["robot", "mode", "--zenoh-config", "/nonexistent.json5"],
    ):
        r = stack.run(*args, timeout=30)
        assert r.returncode != 0, args
        assert "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = stack.run("robot", "mode", timeout=30)  # router up, no robot
    assert r.returncode == 1 and "no answer" in r.stderr
