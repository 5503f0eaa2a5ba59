"""The dynamixel backend: its joint map, its one tick <-> radian conversion,
and the backend itself against the emulated chain (palro_sim.dynamixel_chain)
through ROBOTIS' real dynamixel_sdk and pyserial on a pseudo-terminal — every
fault a real servo bus has, one at a time.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import pytest

from palro_sim.dynamixel_chain import EmulatedChain, ServoSpec
from palro_svc.errors import BadRequest, Busy, PalroError
from palro_svc.robot import registry
from palro_svc.robot.backend import BackendOptions
from palro_svc.robot.dynamixel import joint_map as jm
from palro_svc.robot.dynamixel.backend import PROBE_S, DynamixelBackend
from palro_svc.robot.dynamixel.control_table import CENTRE_TICK, span
from palro_svc.robot.dynamixel.faults import MIN_BAD_S, MISSES, RECOVERY
from palro_svc.robot.palro import UPPER_BODY, load_model

MODEL = load_model()
OP3_ORDER = ["r_shoulder_pitch", "l_shoulder_pitch", "r_shoulder_roll", "l_shoulder_roll", "r_elbow", "l_elbow",
             "r_hip_yaw", "l_hip_yaw", "r_hip_roll", "l_hip_roll", "r_hip_pitch", "l_hip_pitch", "r_knee", "l_knee",
             "r_ankle_pitch", "l_ankle_pitch", "r_ankle_roll", "l_ankle_roll", "head_pan", "head_tilt"]


def shipped_table() -> dict:
    import tomllib

    return tomllib.loads(jm.SHIPPED.read_text())


# -- the map and the conversion ----------------------------------------------------
def test_the_shipped_map_is_the_op3_id_order_on_palro_joints():
    m = jm.load(jm.SHIPPED, MODEL)
    by_id = {j.id: j.joint for j in m.joints}
    assert [by_id[i] for i in range(1, 21)] == OP3_ORDER
    assert [j.joint for j in m.joints] == list(MODEL.names)  # kept in the model's order
    assert m.baudrate == 2_000_000
    np.testing.assert_array_equal(m.model_with_limits(MODEL).lower, MODEL.lower)


def test_ticks_and_radians_convert_in_one_place_with_direction_and_zero_offset():
    m = jm.load(jm.SHIPPED, MODEL)
    j = m.joints[MODEL.index("r_elbow")]
    assert float(j.to_rad(CENTRE_TICK)) == 0.0
    assert math.isclose(float(j.to_rad(CENTRE_TICK + 1024)), math.pi / 2)
    flipped = jm.ServoJoint("r_elbow", 5, j.model, -1, 100, j.lower, j.upper)
    assert float(flipped.to_rad(CENTRE_TICK + 100)) == 0.0
    assert math.isclose(float(flipped.to_rad(CENTRE_TICK + 100 - 1024)), math.pi / 2)
    for q in (0.0, 0.5, 1.3, 2.2):
        assert abs(float(flipped.to_rad(flipped.to_ticks(q))) - q) <= math.pi / 4096
    # A goal past a limit becomes the limit's tick, never beyond it.
    lo, hi = flipped.tick_limits
    assert lo <= flipped.to_ticks(99.0) <= hi and lo <= flipped.to_ticks(-99.0) <= hi
    assert float(flipped.to_rad(flipped.to_ticks(99.0))) <= j.upper + 1e-9


def test_a_map_wider_than_the_urdf_is_refused_naming_the_joint():
    data = shipped_table()
    data["joints"]["l_knee"]["upper"] = 2.5  # the URDF's is 2.2
    with pytest.raises(jm.JointMapError, match=r"^<joint map>: joint l_knee: limits \[0, 2.5\] rad are wider than "
                                               r"the URDF's \[0, 2.2\]$"):
        jm.parse(data, MODEL)
    data["joints"]["l_knee"]["upper"] = 2.0  # narrower is fine, and reaches the description and its URDF
    narrowed = jm.parse(data, MODEL).model_with_limits(MODEL)
    assert narrowed.upper[MODEL.index("l_knee")] == 2.0
    assert 'upper="2.0"' in narrowed.urdf


@pytest.mark.parametrize("change, match", [
    (lambda d: d["joints"]["head_pan"].update(id=1), "joint r_shoulder_pitch: id 1 is already the servo of head_pan"),
    (lambda d: d["joints"].pop("head_tilt"), "joint head_tilt has no servo"),
    (lambda d: d["joints"].update(tail={"id": 30}), "joint 'tail' is not a joint of this robot"),
    (lambda d: d["joints"]["r_knee"].update(direction=2), "joint r_knee: direction must be 1 or -1"),
    (lambda d: d["joints"]["r_knee"].update(zero_offset=1.5), "joint r_knee: zero_offset 1.5"),
    (lambda d: d["joints"]["l_shoulder_pitch"].update(zero_offset=-100), "joint l_shoulder_pitch: .* outside the "
                                                                         "servo's 0..4095"),
    (lambda d: d["joints"]["r_knee"].update(model="XL-320"), "unknown servo model 'XL-320'"),
    (lambda d: d["joints"]["r_knee"].update(lower=float("nan")), "lower nan is not a number"),
    (lambda d: d.update(baudrate="fast"), "baudrate 'fast' is not a baud rate"),
    (lambda d: d.update(colour="red"), "unknown key"),
])
def test_a_bad_map_is_one_line_naming_what_is_wrong(change, match):
    data = shipped_table()
    change(data)
    with pytest.raises(jm.JointMapError, match=match) as info:
        jm.parse(data, MODEL)
    assert "\n" not in str(info.value)


def test_calibrated_offsets_are_written_atomically_and_read_back(tmp_path):
    m = jm.load(jm.SHIPPED, MODEL)
    out = tmp_path / "r1.toml"
    m.with_offsets({"r_elbow": 37, "head_pan": -12}).save(out)
    again = jm.load(out, MODEL)
    assert again.by_id(5).zero_offset == 37 and again.by_id(19).zero_offset == -12
    assert [p.name for p in tmp_path.iterdir()] == ["r1.toml"]  # no temporary file left behind
    with pytest.raises(jm.JointMapError, match="r_elbow"):
        m.with_offsets({"r_elbow": 4000})  # reaches past the servo's one turn: refused before writing
    assert jm.load(out, MODEL).by_id(5).zero_offset == 37


def test_the_sync_read_spans_current_velocity_and_position():
    assert span("Present_Current", "Present_Position") == (126, 10)


# -- the backend on the emulated chain ----------------------------------------------
def chain_of(n: int = 20, **kw) -> EmulatedChain:
    return EmulatedChain([ServoSpec(id=i, return_delay_us=0, **kw) for i in range(1, n + 1)]).start()


@pytest.fixture
def chain():
    c = chain_of()
    try:
        yield c
    finally:
        c.close()


def open_backend(chain, **settings) -> DynamixelBackend:
    opts = BackendOptions("r1", "dynamixel", rate_hz=100.0, settings={"port": chain.path, **settings})
    return DynamixelBackend.from_options(opts)


@pytest.fixture
def robot(chain):
    b = open_backend(chain)
    try:
        yield b
    finally:
        b.close()


def cycles(b: DynamixelBackend, n: int, target=None, dt: float = 0.01) -> None:
    for _ in range(n):
        if target is not None:
            b.command(target)
        b.advance(dt)


def until(predicate, b, timeout=5.0, target=None, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        cycles(b, 1, target)
    raise AssertionError(f"timed out waiting for {what}; faults {b.faults()}")


def settle(b):
    """One Sync Read: once it is answered, the chain has served every packet
    sent before it (writes get no answer, so they are served in the background)."""
    b.advance(0.01)


def faults_of(b):
    return {(f.servo, f.kind) for f in b.faults()}


@pytest.mark.timeout(60)
def test_the_backend_tracks_commands_and_reads_the_servos_it_moved(robot, chain):
    goal = MODEL.home.copy()
    goal[MODEL.index("l_elbow")] = 1.0
    until(lambda: np.abs(robot.read().position - goal).max() < 0.01, robot, 5, goal, "the servos at the goal")
    j = robot.map.by_id(6)  # l_elbow
    assert chain.servo(6).goal_ticks == j.to_ticks(1.0)
    assert chain.servo(6).torque_enabled
    assert robot.faults() == [] and math.isnan(robot.read().torso_tilt)  # no IMU on a servo bus


@pytest.mark.timeout(60)
def test_each_control_step_is_one_sync_read_and_at_most_one_sync_write(robot, chain):
    goal = MODEL.home.copy()
    cycles(robot, 5, goal)
    before = chain.stats.packets
    steps = 20
    for k in range(steps):
        goal[MODEL.index("head_pan")] = 0.01 * (k + 1)  # a new goal each step: a write each step
        cycles(robot, 1, goal)
    robot.advance(0.01)  # a read: the chain has served every packet before it (writes get no answer)
    assert chain.stats.packets - before == 2 * steps + 1
    before = chain.stats.packets
    cycles(robot, steps, goal)  # the same goal: the write is skipped
    assert chain.stats.packets - before == steps


@pytest.mark.timeout(60)
def test_no_goal_past_a_limit_is_sent_even_when_asked(robot, chain):
    wild = MODEL.upper + 5.0
    cycles(robot, 3, wild)
    for j in robot.map.joints:
        lo, hi = j.tick_limits
        assert lo <= chain.servo(j.id).goal_ticks <= hi, j.joint
        assert chain.servo(j.id).goal_ticks == j.to_ticks(j.upper)


@pytest.mark.timeout(60)
def test_teach_turns_the_torque_off_on_the_teach_joints_only_and_reads_the_hand(robot, chain):
    robot.set_compliant(True)
    settle(robot)
    teach = {j.id for j in robot.map.joints if j.joint in UPPER_BODY}
    for j in robot.map.joints:
        assert chain.servo(j.id).torque_enabled == (j.id not in teach), j.joint
    elbow = robot.map.by_id(5)  # r_elbow: a teach joint
    chain.move_by_hand(5, elbow.to_ticks(1.2))
    chain.move_by_hand(13, 3000)  # r_knee: not a teach joint, its torque holds it
    cycles(robot, 3)
    assert abs(robot.read().position[MODEL.index("r_elbow")] - 1.2) < 0.01
    knee = robot.read().position[MODEL.index("r_knee")]
    robot.set_compliant(False)
    settle(robot)
    # Stiff again where the hand left it: the goal is the present position, no jump back.
    assert all(chain.servo(i).torque_enabled for i in range(1, 21))
    assert abs(chain.servo(5).goal_ticks - elbow.to_ticks(1.2)) <= 1
    cycles(robot, 10)
    assert abs(robot.read().position[MODEL.index("r_elbow")] - 1.2) < 0.01
    assert abs(robot.read().position[MODEL.index("r_knee")] - knee) < 0.01


@pytest.mark.timeout(60)
def test_a_servo_that_stops_answering_is_one_fault_the_others_are_commanded_and_it_recovers(robot, chain, caplog):
    caplog.set_level(logging.INFO, logger="palro.robot.dynamixel")
    goal = MODEL.home.copy()
    cycles(robot, 3, goal)
    chain.silence(5)
    t0, reads = time.monotonic(), chain.stats.packets
    until(lambda: robot.faults(), robot, 5, goal, "the fault")
    # Not on one lost packet: MISSES reads in a row, over MIN_BAD_S.
    assert time.monotonic() - t0 >= MIN_BAD_S and chain.stats.packets - reads >= MISSES
    assert faults_of(robot) == {(5, "no_answer")}
    assert "servo 5 (r_elbow): not answering" in robot.faults()[0].message
    # The servos after it in the Sync Read still answer, and are still commanded.
    goal[MODEL.index("r_knee")] = 1.0
    stuck = chain.servo(5).goal_ticks
    until(lambda: abs(robot.read().position[MODEL.index("r_knee")] - 1.0) < 0.01, robot, 5, goal, "r_knee moved")
    goal[MODEL.index("r_elbow")] = 1.5
    cycles(robot, 20, goal)
    chain.silence(5, False)
    assert chain.servo(5).goal_ticks == stuck  # no goal reached a servo that was not answering
    until(lambda: robot.faults() == [], robot, PROBE_S + 3, goal, "servo 5 answering again")
    until(lambda: abs(robot.read().position[MODEL.index("r_elbow")] - 1.5) < 0.01, robot, 5, goal, "r_elbow moves")
    lines = [r.getMessage() for r in caplog.records if "servo 5" in r.getMessage()]
    assert len(lines) == 2, lines  # one when it stopped, one when it came back; never one per cycle
    assert "not answering" in lines[0] and "answering again" in lines[1]


@pytest.mark.timeout(60)
def test_corrupted_packets_are_a_crc_fault_until_they_are_clean_again(robot, chain, caplog):
    caplog.set_level(logging.INFO, logger="palro.robot.dynamixel")
    chain.corrupt(12, 1.0)
    until(lambda: robot.faults(), robot, 5, None, "the fault")
    assert faults_of(robot) == {(12, "crc")}
    assert "servo 12 (l_hip_pitch): corrupted packets (CRC)" in robot.faults()[0].message
    # A servo after it in the Sync Read is still read: a corrupted packet is still a packet.
    chain.move_by_hand(13, 2100)  # r_knee, torque on: it holds; its reading still arrives
    cycles(robot, 2)
    chain.corrupt(12, 0.0)
    reads = chain.stats.packets
    until(lambda: robot.faults() == [], robot, 5, None, "clean packets again")
    assert chain.stats.packets - reads >= RECOVERY  # cleared after RECOVERY good reads in a row, not one
    assert sum("servo 12" in r.getMessage() for r in caplog.records) == 2


@pytest.mark.timeout(60)
@pytest.mark.parametrize("bits, words", [(0x20, "overload"), (0x04, "overheating"),
                                         (0x01, "input voltage out of range")])
def test_a_hardware_error_holds_until_the_operator_reboots_the_servo(robot, chain, bits, words):
    cycles(robot, 2, MODEL.home)
    chain.hardware_error(7, bits)
    cycles(robot, 2, MODEL.home)
    assert faults_of(robot) == {(7, "hardware_error")}
    assert f"servo 7 (r_hip_yaw): {words} (hardware error 0x{bits:02x}" in robot.faults()[0].message
    goal = MODEL.home.copy()
    goal[MODEL.index("r_hip_yaw")] = 0.5
    stuck = chain.servo(7).goal_ticks
    cycles(robot, 20, goal)
    assert chain.servo(7).goal_ticks == stuck  # a faulted servo gets no goals
    assert faults_of(robot) == {(7, "hardware_error")}  # it does not recover by itself
    robot.clear_faults()  # the operator set a mode
    settle(robot)
    assert robot.faults() == []
    assert chain.servo(7).hardware_error == 0 and chain.servo(7).torque_enabled
    until(lambda: abs(robot.read().position[MODEL.index("r_hip_yaw")] - 0.5) < 0.01, robot, 5, goal, "moving again")


@pytest.mark.timeout(60)
def test_a_present_position_outside_its_limit_is_a_fault_and_no_goal_follows_it(robot, chain):
    knee = robot.map.by_id(14)  # l_knee, [0, 2.2] rad
    cycles(robot, 2, MODEL.home)
    before = chain.servo(14).goal_ticks
    chain.force_present(14, knee.to_ticks(knee.upper) + 200)
    cycles(robot, 2, MODEL.home)
    assert faults_of(robot) == {(14, "out_of_limit")}
    msg = robot.faults()[0].message
    assert msg.startswith("servo 14 (l_knee): present position +2.") and "outside its limits [+0.000, +2.200]" in msg
    goal = MODEL.home.copy()
    goal[MODEL.index("l_knee")] = 1.0
    cycles(robot, 10, goal)
    assert chain.servo(14).goal_ticks == before
    chain.force_present(14, None)
    cycles(robot, 3, goal)
    assert robot.faults() == []
    until(lambda: abs(robot.read().position[MODEL.index("l_knee")] - 1.0) < 0.01, robot, 5, goal, "l_knee moves")


@pytest.mark.timeout(60)
def test_an_unplugged_adapter_faults_every_servo_in_one_line_and_is_reopened(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="palro.robot.dynamixel")
    chain = EmulatedChain([ServoSpec(id=i, return_delay_us=0) for i in range(1, 21)], link=tmp_path / "ttyDXL").start()
    try:
        b = open_backend(chain)
        cycles(b, 3, MODEL.home)
        chain.unplug()
        cycles(b, 5, MODEL.home)
        assert {f.kind for f in b.faults()} == {"port"} and len(b.faults()) == 20
        assert "the serial device went away" in b.faults()[0].message
        lost = [r for r in caplog.records if "went away" in r.getMessage()]
        assert len(lost) == 1, [r.getMessage() for r in caplog.records]
        chain.replug()
        until(lambda: b.faults() == [], b, PROBE_S * 4, MODEL.home, "the port back")
        goal = MODEL.home.copy()
        goal[MODEL.index("head_tilt")] = 0.3
        until(lambda: abs(b.read().position[MODEL.index("head_tilt")] - 0.3) < 0.01, b, 5, goal, "moving again")
        b.close()
    finally:
        chain.close()


@pytest.mark.timeout(60)
def test_estop_is_one_broadcast_that_turns_every_torque_off(robot, chain):
    cycles(robot, 2, MODEL.home)
    before = chain.stats.packets
    robot.estop()
    settle(robot)
    assert chain.stats.packets - before == 2  # the broadcast, and the read that settled it
    assert not any(chain.servo(i).torque_enabled for i in range(1, 21))
    cycles(robot, 5, MODEL.home + 0.1)  # commands are ignored while stopped
    assert not any(chain.servo(i).torque_enabled for i in range(1, 21))
    robot.set_compliant(False)  # the node's release: torque on where the limbs are
    settle(robot)
    assert all(chain.servo(i).torque_enabled for i in range(1, 21))


@pytest.mark.timeout(60)
def test_the_port_is_exclusive_and_bad_settings_are_one_line(robot, chain, tmp_path):
    with pytest.raises(Busy, match="is in use by another process"):
        open_backend(chain)
    for settings, match in [({"colour": "red"}, "unknown option 'colour'"),
                            ({"baud": "fast"}, "option baud='fast' is not an int"),
                            ({"port": ""}, "needs a serial port"),
                            ({"joint-map": str(tmp_path / "none.toml")}, "no such joint map")]:
        opts = BackendOptions("r1", "dynamixel", settings={"port": chain.path, **settings})
        with pytest.raises(BadRequest, match=match) as info:
            registry.open_backend(opts)
        assert "\n" not in str(info.value)


@pytest.mark.timeout(60)
def test_opening_refuses_a_missing_servo_and_a_wrong_model():
    c = EmulatedChain([ServoSpec(id=i, return_delay_us=0, model_number=1020 if i != 3 else 1030)
                       for i in range(1, 20)]).start()
    try:
        with pytest.raises(PalroError, match=r"servo 20 \(head_tilt\) did not answer on .* `palro robot scan"):
            open_backend(c)
    finally:
        c.close()
    c = EmulatedChain([ServoSpec(id=i, return_delay_us=0, model_number=1020 if i != 3 else 1030)
                       for i in range(1, 21)]).start()
    try:
        with pytest.raises(PalroError, match=r"servo 3 \(r_shoulder_roll\) is a XM430-W210, the map says XM430-W350"):
            open_backend(c)
    finally:
        c.close()


@pytest.mark.timeout(60)
def test_no_servo_answering_at_all_is_the_bus_in_one_line_not_twenty_servos(robot, chain, caplog):
    caplog.set_level(logging.INFO, logger="palro.robot.dynamixel")
    cycles(robot, 2, MODEL.home)
    for i in range(1, 21):  # the servos' power goes off; the adapter stays
        chain.silence(i)
    until(lambda: len(robot.faults()) == 20, robot, 10, MODEL.home, "every servo faulted")
    assert {f.kind for f in robot.faults()} == {"port"}
    assert "no servo answers on" in robot.faults()[0].message
    assert not [r for r in caplog.records if "not answering" in r.getMessage()]  # no servo blamed
    assert sum("no servo answers" in r.getMessage() for r in caplog.records) == 1
    for i in range(1, 21):
        chain.silence(i, False)
    until(lambda: robot.faults() == [], robot, 5, MODEL.home, "the servos back")
    settle(robot)
    assert all(chain.servo(i).torque_enabled for i in range(1, 21))
