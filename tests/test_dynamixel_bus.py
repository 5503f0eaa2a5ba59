"""The dynamixel backend as a real `palro sim --backend dynamixel` process on a
private bus, driving the emulated chain (palro_sim.dynamixel_chain) through
ROBOTIS' dynamixel_sdk on a pseudo-terminal: teaching by hand, a fault seen
in the status and in one log line, estop from the CLI, scan and calibrate.
"""

from __future__ import annotations

import subprocess
import time
import tomllib

import numpy as np
import pytest

from palro.v1 import robot_pb2
from palro_sim.dynamixel_chain import EmulatedChain, ServoSpec
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.robot.client import RobotClient
from palro_svc.robot.dynamixel import joint_map as jm
from palro_svc.robot.palro import load_model
from tests.conftest import PALRO, ROOT, wait_for

MODEL = load_model()
SHIPPED = jm.load(jm.SHIPPED, MODEL)


@pytest.fixture
def chain(tmp_path):
    c = EmulatedChain([ServoSpec(id=i, return_delay_us=0) for i in range(1, 21)], link=tmp_path / "ttyDXL").start()
    try:
        yield c
    finally:
        c.close()


def start_robot(stack, chain, *extra: str):
    svc = stack.start("sim", "--backend", "dynamixel", "-O", f"port={chain.path}", "--physics-hz", "100",
                      *extra, name="sim-dxl")
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: svc.proc.poll() is not None or any(k.endswith("/alive/sim") for k in bus.alive_keys(s)),
                 30, 0.2, "the dynamixel robot alive")
    assert svc.proc.poll() is None, svc.log[-2000:]
    return svc


def status_of(session, timeout=3.0) -> robot_pb2.RobotStatus:
    latest, sub = bus.subscribe_latest(session, RobotKeys("r1").status, robot_pb2.RobotStatus)
    try:
        return latest.wait(timeout)
    finally:
        sub.undeclare()


@pytest.mark.timeout(120)
def test_teaching_by_hand_through_the_bus_records_what_the_hand_did(stack, chain):
    start_robot(stack, chain)
    stack.start("recorder")
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/recorder") for k in bus.alive_keys(s)), 30, 0.2, "the recorder")
    from palro_svc.recorder.client import RecorderClient, TakesClient

    elbow = SHIPPED.by_id(5)  # r_elbow, a teach joint
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1") as robot:
        robot.wait_state(10)
        assert robot.mode("teach") == "teach"
        # Teach mode: the arms' torque goes off, the legs' stays on.
        assert not chain.servo(5).torque_enabled
        assert chain.servo(13).torque_enabled  # r_knee holds the robot up
        rc = RecorderClient(s, "r1")
        rc.start("by_hand", method="kinesthetic")
        time.sleep(0.3)
        for q in np.linspace(0.0, 1.4, 25):  # a person bends the elbow over ~1.5 s
            chain.move_by_hand(5, elbow.to_ticks(q))
            time.sleep(0.06)
        time.sleep(0.3)
        rc.stop()
        take = TakesClient(s, "r1").get("by_hand")
        assert robot.mode("hold") == "hold"
        # Leaving teach holds the arm where the hand left it: torque on at that position.
        wait_for(lambda: chain.servo(5).torque_enabled, 5, 0.05, "the arm stiff again")
        assert abs(chain.servo(5).goal_ticks - elbow.to_ticks(1.4)) <= 1
    assert take.meta.samples > 150  # ~2 s at 100 Hz
    column = take.joints(["r_elbow"])[:, 0]
    assert column.min() < 0.05 and abs(column.max() - 1.4) < 0.01, (column.min(), column.max())
    # Monotone, as the hand moved it (a tick of quantisation aside).
    assert np.all(np.diff(column) > -0.01)
    knee = take.joints(["r_knee"])[:, 0]
    assert np.ptp(knee) < 0.01  # the leg did not move


@pytest.mark.timeout(120)
def test_a_servo_that_stops_answering_is_in_the_status_and_one_log_line_and_the_robot_holds(stack, chain):
    sim = start_robot(stack, chain)
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1") as robot:
        robot.model(timeout=10)
        chain.silence(5)
        st = wait_for(lambda: (st := status_of(s)).faults and st, 10, 0.1, "the fault in the status")
        assert len(st.faults) == 1, (st.faults, sim.log[-3000:])
        (fault,) = st.faults
        assert (fault.servo, fault.joint, fault.kind) == (5, "r_elbow", "no_answer")
        assert fault.message == "servo 5 (r_elbow): not answering (3 Sync Reads in a row, 0.2 s, and a ping)"
        assert st.faults_total == 1 and st.last_fault == fault.message
        # The robot holds: a target moves nothing while the fault lasts.
        knee = MODEL.index("r_knee")
        before = robot.wait_state(5).position[knee]
        robot.mode("follow")
        goal = list(robot.wait_state(5).position)
        goal[knee] = 1.0
        for _ in range(50):
            robot.send_target(goal)
            time.sleep(0.02)
        assert abs(robot.wait_state(5).position[knee] - before) < 0.01
        chain.silence(5, False)
        wait_for(lambda: not status_of(s).faults, 10, 0.1, "the fault cleared")
        reached = robot.move_to({"r_knee": 1.0}, timeout=10)
        assert abs(reached[knee] - 1.0) < 0.02
    lines = [line for line in sim.log.splitlines() if "servo 5 (r_elbow)" in line]
    assert len(lines) == 2, lines  # it stopped answering; it answers again
    assert sim.stop() == 0, sim.log[-2000:]


@pytest.mark.timeout(120)
def test_estop_from_any_terminal_turns_every_torque_off_until_a_mode_is_set(stack, chain):
    start_robot(stack, chain)
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: all(chain.servo(i).torque_enabled for i in range(1, 21)), 10, 0.05, "torque on")
        r = stack.run("robot", "estop")
        assert r.returncode == 0, r.stderr
        assert "estop, every servo's torque off (estopped)" in r.stdout
        # A write gets no answer: the chain serves it a moment after the node's reply at most.
        wait_for(lambda: not any(chain.servo(i).torque_enabled for i in range(1, 21)), 1, 0.01, "every torque off")
        assert status_of(s).estopped
        time.sleep(0.5)  # latched: nothing turns it back on by itself
        assert not any(chain.servo(i).torque_enabled for i in range(1, 21))
        r = stack.run("robot", "mode", "hold")
        assert r.returncode == 0, r.stderr
        wait_for(lambda: all(chain.servo(i).torque_enabled for i in range(1, 21)), 10, 0.05, "torque on again")
        wait_for(lambda: not status_of(s).estopped, 5, 0.1, "estop released")


@pytest.mark.timeout(120)
def test_scan_and_calibrate_open_the_port_and_refuse_it_while_the_robot_has_it(stack, chain, tmp_path):
    r = stack.run("robot", "scan", "--port", chain.path, "--ids", "1-21", timeout=60)
    assert r.returncode == 0, r.stderr
    assert "20 of 21 answered" in r.stdout
    # The person holds the robot in its zero pose: each servo a little off its centre.
    offsets = {j.joint: (j.id * 7) % 41 - 20 for j in SHIPPED.joints}
    for j in SHIPPED.joints:
        chain.move_by_hand(j.id, 2048 + offsets[j.joint])
    out = tmp_path / "r1.toml"
    r = stack.run("robot", "calibrate", "--port", chain.path, "--yes", "--out", str(out), timeout=60)
    assert r.returncode == 0, r.stderr
    written = tomllib.loads(out.read_text())["joints"]
    assert {name: v["zero_offset"] for name, v in written.items()} == offsets
    # The robot reads that pose as its zero.
    start_robot(stack, chain, "-O", f"joint-map={out}")
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1") as robot:
        assert np.abs(robot.wait_state(10).position).max() < 1e-9
    for args in (["robot", "scan", "--port", chain.path], ["robot", "calibrate", "--port", chain.path, "--yes"]):
        r = stack.run(*args, timeout=60)
        assert r.returncode == 1
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "is in use by another process" in lines[0], r.stderr


@pytest.mark.timeout(60)
@pytest.mark.parametrize("options, match", [
    (["-O", "colour=red"], "backend 'dynamixel': unknown option 'colour'"),
    (["-O", "baud=fast"], "option baud='fast' is not an int"),
    (["-O", "nonsense"], "--backend-option expects KEY=VALUE, got 'nonsense'"),
])
def test_a_bad_backend_option_is_one_line(stack, chain, options, match):
    r = stack.run("sim", "--backend", "dynamixel", "-O", f"port={chain.path}", *options, timeout=60)
    assert r.returncode == 1
    lines = (r.stdout + r.stderr).strip().splitlines()
    assert len(lines) == 1 and match in lines[0], lines


@pytest.mark.timeout(120)
def test_estop_on_the_skeleton_makes_it_compliant_until_a_mode_is_set(stack):
    """The key is the node's, for every backend: the skeleton goes compliant (a
    virtual hand then moves it, in hold mode), and `palro status` says ESTOP."""
    stack.start("sim", "--backend", "skeleton")
    head = MODEL.index("head_pan")
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1") as robot:
        wait_for(lambda: _answers(robot), 30, 0.2, "the skeleton")
        guide = bus.publisher(s, RobotKeys("r1").teach_guide, robot_pb2.JointTarget, bus.CONTROL)
        pose = list(robot.wait_state(5).position)
        pose[head] = 0.8

        def pull(seconds: float) -> float:
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                guide.put(robot_pb2.JointTarget(position=pose, source="test"))
                time.sleep(0.02)
            return robot.wait_state(5).position[head]

        assert abs(pull(0.5)) < 0.01  # stiff in hold: the hand cannot move it
        r = stack.run("robot", "estop")
        assert r.returncode == 0, r.stderr
        assert abs(pull(1.5) - 0.8) < 0.05  # compliant: the hand moves it
        r = stack.run("status", "--once")
        assert "ESTOP" in r.stdout, r.stdout
        assert stack.run("robot", "mode", "hold").returncode == 0
        held = robot.wait_state(5).position[head]
        pose[head] = -0.5
        assert abs(pull(0.5) - held) < 0.01  # stiff again, where it was left
        assert not status_of(s).estopped


def _answers(robot) -> bool:
    try:
        return bool(robot.model(timeout=1.0))
    except Exception:
        return False


@pytest.mark.timeout(120)
def test_hold_follow_and_the_watchdog_behave_as_on_the_emulator(stack, chain):
    start_robot(stack, chain)
    elbow = SHIPPED.by_id(6)  # l_elbow
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1") as robot:
        reached = robot.move_to({"l_elbow": 1.1}, timeout=15, then_hold=False)  # stays in follow
        assert abs(reached[MODEL.index("l_elbow")] - 1.1) < 0.02
        # The servo itself gets there (not a model of it): within 3 ticks once its lag has settled.
        wait_for(lambda: abs(chain.servo(6).present_ticks - elbow.to_ticks(1.1)) <= 3, 5, 0.05, "the servo there")
        # Targets stop: the watchdog holds the pose.
        wait_for(lambda: status_of(s).watchdog_holding, 5, 0.1, "the watchdog holding")
        held = chain.servo(6).goal_ticks
        time.sleep(0.5)
        assert chain.servo(6).goal_ticks == held
        # A target past the limit is clamped by the node, and no goal past it reaches the servo.
        goal = list(robot.wait_state(5).position)
        goal[MODEL.index("l_elbow")] = 9.0
        for _ in range(100):
            robot.send_target(goal)
            time.sleep(0.01)
        lo, hi = elbow.tick_limits
        wait_for(lambda: chain.servo(6).goal_ticks == elbow.to_ticks(elbow.upper), 10, 0.05, "at the limit")
        assert lo <= chain.servo(6).goal_ticks <= hi
        assert status_of(s).targets_clamped > 0
        assert robot.mode("hold") == "hold"


@pytest.mark.timeout(120)
def test_palro_teach_record_by_hand_on_the_servos(stack, chain):
    """The person's way: `palro teach record NAME`, keys from a plain pipe (r starts, s saves)."""
    start_robot(stack, chain)
    stack.start("recorder")
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/recorder") for k in bus.alive_keys(s)), 30, 0.2, "the recorder")
    proc = subprocess.Popen(PALRO + ["teach", "record", "cli_by_hand"], env=stack.env, cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    head = SHIPPED.by_id(19)  # head_pan, a teach joint
    wait_for(lambda: not chain.servo(19).torque_enabled, 30, 0.05, "teach mode on the head")
    proc.stdin.write("r")
    proc.stdin.flush()
    time.sleep(0.5)
    for q in np.linspace(0.0, -1.0, 20):
        chain.move_by_hand(19, head.to_ticks(q))
        time.sleep(0.05)
    time.sleep(0.3)
    proc.stdin.write("s")
    proc.stdin.flush()
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    from palro_svc.recorder.client import TakesClient

    with bus.open_session(stack.bus_config()) as s:
        take = TakesClient(s, "r1").get("cli_by_hand")
    column = take.joints(["head_pan"])[:, 0]
    assert abs(column[0]) < 0.05 and abs(column.min() + 1.0) < 0.01, (column[0], column.min())
