"""The generator against the real emulator, over the bus, from separate processes."""

import time

import numpy as np
import pytest

from palro.v1 import generator_pb2, robot_pb2
from palro_svc import bus
from palro_svc.errors import RemoteError
from palro_svc.bus.keys import RobotKeys
from palro_svc.robot.client import RobotClient
from tests.conftest import Stack, wait_for
from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

EXP1 = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose"]
EXP2 = ["exp2_b_raise_both_hands", "exp2_c_handclap"]
KEYS = RobotKeys("r1")


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """One stack with an Experiment I and an Experiment II model, for the module."""
    stack = Stack(tmp_path_factory.mktemp("gen"))
    try:
        start_learning_stack(stack, "sim", "recorder", "trainer")
        put_choreo_takes(stack, EXP1 + EXP2, seconds=3.0)
        exp2 = train(stack, EXP2, "--preset", "exp2", iterations=300)
        exp1 = train(stack, EXP1, iterations=300)
        start_learning_stack(stack, "generator --rate 100")
        stack.models = {"exp1": exp1, "exp2": exp2}
        yield stack
    finally:
        stack.close()


def play(s, **kw) -> generator_pb2.PlayReply:
    return bus.call(s, KEYS.generator("play"), generator_pb2.PlayRequest(**kw), generator_pb2.PlayReply, 60)


def wait_finished(s, play_id: int, timeout: float = 60.0) -> generator_pb2.GeneratorStatus:
    def done():
        st = bus.call(s, KEYS.generator("state"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus)
        return st if st.last_finished_id >= play_id else None

    return wait_for(done, timeout, 0.1, f"play {play_id} to finish")


class TargetLog:
    def __init__(self, s):
        self.targets: list[tuple[int, list[float]]] = []
        self.sub = bus.subscribe(s, KEYS.target, robot_pb2.JointTarget,
                                 lambda m: self.targets.append((time.monotonic_ns(), list(m.position))))

    def close(self):
        self.sub.undeclare()
        return np.array([p for _, p in self.targets])


@pytest.mark.timeout(120)
def test_a_primitive_plays_and_the_robot_follows(learned):
    with bus.open_session(learned.bus_config()) as s, RobotClient(s, "r1", "test") as robot:
        model = robot.model()
        start = np.array(robot.wait_state().position)
        rep = play(s, model_id=learned.models["exp1"], primitives=["exp1_d_raise_left_hand_pose"])
        assert rep.primitives == ["exp1_d_raise_left_hand_pose"] and rep.duration_s > 2.0
        wait_finished(s, rep.play_id)
        end = np.array(robot.wait_state().position)
        # The left hand went up (shoulder pitch negative), as in the take.
        j = model.index("l_shoulder_pitch")
        assert end[j] < start[j] - 1.0
        assert robot.mode() == "hold"


@pytest.mark.timeout(120)
def test_a_sequence_streams_within_velocity_limits_without_jumps(learned):
    rate = 100.0
    with bus.open_session(learned.bus_config()) as s, RobotClient(s, "r1", "test") as robot:
        model = robot.model()
        log = TargetLog(s)
        rep = play(s, model_id=learned.models["exp1"], primitives=["2", "1", "2"], teacher_ratio=0.0)
        st = wait_finished(s, rep.play_id)
        targets = log.close()
    assert len(targets) > rate * 5
    step = np.abs(np.diff(targets, axis=0))
    assert np.all(step <= model.max_velocity / rate + 1e-9), "a target moved faster than its joint's limit"
    assert np.all(targets >= model.lower - 1e-9) and np.all(targets <= model.upper + 1e-9)
    assert np.all(np.isfinite(targets))
    assert st.targets_sent >= len(targets)


@pytest.mark.timeout(120)
def test_stop_ends_the_motion_at_once_and_holds_the_pose(learned):
    with bus.open_session(learned.bus_config()) as s, RobotClient(s, "r1", "test") as robot:
        rep = play(s, model_id=learned.models["exp1"], primitives=["1", "2", "1"])
        time.sleep(1.5)
        st = bus.call(s, KEYS.generator("stop"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus)
        assert st.last_stopped_id >= rep.play_id
        assert robot.mode() == "hold"
        time.sleep(0.3)
        held = np.array(robot.wait_state().position)
        time.sleep(1.0)
        assert np.max(np.abs(np.array(robot.states.peek().position) - held)) < 0.02
        st = bus.call(s, KEYS.generator("state"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus)
        assert st.state == "idle" and st.last_finished_id < rep.play_id


@pytest.mark.timeout(120)
def test_a_new_play_replaces_or_queues_as_asked(learned):
    with bus.open_session(learned.bus_config()) as s:
        first = play(s, model_id=learned.models["exp1"], primitives=["1"])
        time.sleep(0.5)
        second = play(s, model_id=learned.models["exp1"], primitives=["2"])  # replaces
        queued = play(s, model_id=learned.models["exp1"], primitives=["2"], queue=True)
        assert queued.queued_behind == 1
        wait_finished(s, queued.play_id)
        st = bus.call(s, KEYS.generator("state"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus)
        assert st.last_stopped_id >= first.play_id
        assert st.last_finished_id == queued.play_id > second.play_id


@pytest.mark.timeout(120)
def test_bad_requests_are_refused_and_the_generator_keeps_serving(learned):
    exp1 = learned.models["exp1"]
    from palro_svc.trainer.models import fetch_model

    with bus.open_session(learned.bus_config()) as s:
        n_pb = fetch_model(s, exp1).net.cfg.n_pb  # the PB dimension is the model's (config n_pb)
        for kw, words in [
            (dict(model_id=exp1, primitives=["nope"]), "no primitive"),
            (dict(model_id="m9999-x", primitives=["1"]), "no model"),
            (dict(model_id=exp1, primitives=["1"], teacher_ratio=1.5), "outside [0, 1]"),
            (dict(model_id=exp1, pb=[0.5] * (n_pb + 1)), f"{n_pb} values"),
            (dict(model_id=exp1, pb=[0.5] * (n_pb - 1) + [float("nan")]), "finite"),
            (dict(model_id=exp1), "either primitives"),
        ]:
            with pytest.raises(RemoteError) as e:
                play(s, **kw)
            assert words in str(e.value), (kw, str(e.value))
        replies = list(s.get(KEYS.generator("play"), payload=b"\x12\xff", timeout=10))
        assert replies and replies[0].err is not None
        rep = play(s, model_id=exp1, pb=[0.3, 0.7] * (n_pb // 2) + [0.5] * (n_pb % 2), steps=20)  # a raw PB plays
        wait_finished(s, rep.play_id)
    r = learned.run("act", "nope", "--model", exp1)
    assert r.returncode == 1 and "no primitive" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.timeout(120)
def test_an_eight_joint_model_moves_only_its_joints_and_holds_the_legs(learned):
    with bus.open_session(learned.bus_config()) as s, RobotClient(s, "r1", "test") as robot:
        model = robot.model()
        legs = [i for i, n in enumerate(model.names) if "hip" in n or "knee" in n or "ankle" in n]
        log = TargetLog(s)
        rep = play(s, model_id=learned.models["exp2"], primitives=["exp2_b_raise_both_hands"], teacher_ratio=0.3)
        wait_finished(s, rep.play_id)
        targets = log.close()
    assert np.ptp(targets[:, legs], axis=0).max() < 1e-9, "a leg joint was driven by an arm-and-neck model"
    arms = [model.index("l_shoulder_pitch"), model.index("r_shoulder_pitch")]
    assert np.ptp(targets[:, arms], axis=0).min() > 1.0


@pytest.mark.timeout(180)
def test_act_compare_reports_tracking_and_upright(learned):
    r = learned.run("act", "1", "2", "--compare", "--model", learned.models["exp1"], timeout=150)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "exp1_a_turn_left_shake_hands" in r.stdout and "exp1_d_raise_left_hand_pose" in r.stdout
    assert "stayed upright" in r.stdout
    # Which model played, with its primitives; the result on a line of its own.
    assert f"model {learned.models['exp1']}" in r.stdout and "primitives 1 exp1_" in r.stdout
    assert "queueddone" not in r.stdout and any(ln.startswith("done; ") for ln in r.stdout.splitlines())
