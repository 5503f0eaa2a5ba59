"""The coordinator on the real bus: emulator, recorder, trainer, generator,
coordinator and instructor as separate processes.

Plays are shortened: the takes are the first 3 s of two Experiment I
choreographies, so a step (transition + primitive) takes about 4 s.
"""

import json
import math
import signal
import threading
import time

import numpy as np
import pytest

from palro.v1 import coordinator_pb2, generator_pb2, robot_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.coordinator.client import CoordinatorClient, make_reward
from palro_svc.errors import BadRequest, Busy, BusError, Conflict, NotFound, RemoteError
from tests.conftest import Stack, wait_for
from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

PRIMS = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose"]
KEYS = RobotKeys("r1")


@pytest.fixture(scope="module")
def composed(tmp_path_factory):
    stack = Stack(tmp_path_factory.mktemp("coord"))
    try:
        start_learning_stack(stack, "sim", "recorder", "trainer")
        put_choreo_takes(stack, PRIMS, seconds=3.0)
        # (`palro train` prints "model ID (NAME): ..." for a named model)
        stack.single = train(stack, PRIMS[:1], "--name", "single", iterations=30).split()[0]
        stack.model = train(stack, PRIMS, iterations=300).split()[0]  # the latest
        start_learning_stack(stack, "generator", "coordinator")
        stack.coordinator = [s for s in stack.services if s.args[0] == "coordinator"][0]
        yield stack
    finally:
        stack.close()


@pytest.fixture(autouse=True)
def leaves_the_coordinator_idle(composed):
    """Every test leaves the shared stack as it found it, even when it fails:
    any run stopped, the coordinator idle, so one failure reads as one."""
    yield
    with bus.open_session(composed.bus_config()) as s:
        c = CoordinatorClient(s, "r1")
        if c.state().phase not in ("idle", "done"):
            c.stop()
        wait_for(lambda: c.state().phase in ("idle", "done"), 30, 0.1, "the coordinator idle after the test")


def state_or_none(c: CoordinatorClient):
    """The coordinator's state, or None while it is not (yet) on the bus."""
    try:
        return c.state()
    except BusError:
        return None


def timed_stop(c: CoordinatorClient) -> float:
    t0 = time.monotonic()
    c.stop()
    return time.monotonic() - t0


class Judge:
    """An in-test instructor that knows what the coordinator chose (only for
    the tests of the reward path: the real instructor never looks)."""

    def __init__(self, s, target: list[int], task: str, extra=None):
        self.client = CoordinatorClient(s, "r1")
        self.target, self.task, self.extra = target, task, extra
        self.seen: set = set()
        self.acks: list = []
        self.jobs: list = []
        self.lock = threading.Lock()
        self.sub = bus.subscribe(s, KEYS.coordinator("step"), coordinator_pb2.StepStatus, self._on)

    def _on(self, st):
        if st.phase == "waiting" and st.task == self.task and (st.trial, st.step) not in self.seen:
            with self.lock:
                self.seen.add((st.trial, st.step))
                self.jobs.append(st)

    def pump(self):
        with self.lock:
            jobs, self.jobs = self.jobs, []
        for st in jobs:
            if self.extra:
                self.extra(self.client, st)
            good = st.action == self.target[st.step]
            what, *_ = self.client.reward_and_wait(
                make_reward(good, "cli", task=self.task, trial=st.trial, step=st.step))
            self.acks.append((st.trial, st.step, what))
        return len(jobs)

    def close(self):
        self.sub.undeclare()


def table_file(stack, task, model):
    return stack.tmp / "data" / "r1" / "coordinator" / task / f"{model}.json"


@pytest.mark.timeout(240)
def test_bad_input_is_one_clear_line_and_changes_nothing(composed):
    with bus.open_session(composed.bus_config()) as s:
        c = CoordinatorClient(s, "r1")
        with pytest.raises(NotFound):
            c.show("nope")
        with pytest.raises(BadRequest, match="give its --length"):
            c.learn(coordinator_pb2.LearnRequest(task="t-new"))
        with pytest.raises(BadRequest, match="invalid task name"):
            c.learn(coordinator_pb2.LearnRequest(task="../x", length=2))
        with pytest.raises(BadRequest, match="at least 2"):
            c.learn(coordinator_pb2.LearnRequest(task="t1", length=2, model_id=composed.single))
        with pytest.raises(BadRequest, match="alpha"):
            c.learn(coordinator_pb2.LearnRequest(task="t1", length=2, alpha=1.5))
        with pytest.raises(BadRequest, match="state design"):
            c.learn(coordinator_pb2.LearnRequest(task="t1", length=2, state_design="mood"))
        with pytest.raises(NotFound):
            c.learn(coordinator_pb2.LearnRequest(task="t1", length=2, model_id="m9999-x"))
        assert c.tasks() == []
        # A non-finite reward is refused and counted, with no task running.
        before = c.state().counters
        c.send_reward(coordinator_pb2.Reward(value=math.nan, source="cli"))
        c.send_reward(coordinator_pb2.Reward(value=0.1, source="cli"))  # no active step
        wait_for(lambda: c.state().counters.refused > before.refused
                 and c.state().counters.no_active_step > before.no_active_step, 10, 0.1, "counted")
        with pytest.raises(BadRequest):
            make_reward(math.inf, "cli")
    for args, words in [(("compose", "show", "nope"), "no task"),
                        (("compose", "curve", "--target", "3,1,5"), "out of range"),
                        (("reward", "meh"), "good or bad"),
                        (("compose", "learn", "t2", "--length", "2", "--on-bad", "shrug"), "on-bad"),
                        (("instructor", "--target", "2,3", "--model", composed.model), "out of range")]:
        r = composed.run(*args)
        assert r.returncode == 1 and words in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
    r = composed.run("compose", "show", "t2")
    assert r.returncode == 1  # the refused learn left nothing behind


@pytest.mark.timeout(240)
def test_a_coordinator_without_a_generator_says_so(composed):
    svc = composed.start("coordinator", "--robot", "r2", name="coordinator-r2")
    try:
        with bus.open_session(composed.bus_config()) as s:
            wait_for(lambda: any(k.endswith("r2/alive/coordinator") for k in bus.alive_keys(s)), 30, 0.2, "up")
            c = CoordinatorClient(s, "r2")
            with pytest.raises(RemoteError, match="no generator"):
                c.learn(coordinator_pb2.LearnRequest(task="t", length=2, model_id=composed.model))
            assert c.state().phase == "idle"
    finally:
        svc.stop()


@pytest.mark.timeout(300)
def test_rewards_go_to_their_step_only_and_are_saved_before_the_ack(composed):
    def noise(client, st):
        # a stale one (an older trial), then a reward with no trial: the step waiting now
        # Waited for: its count must not be taken for the real reward's answer.
        what, *_ = client.reward_and_wait(make_reward(True, "cli", task="manual",
                                                      trial=st.trial - 1 if st.trial > 1 else 99, step=st.step))
        assert what in ("stale", "duplicate"), what

    with bus.open_session(composed.bus_config()) as s:
        c = CoordinatorClient(s, "r1")
        judge = Judge(s, [1, 0], "manual", noise)
        try:
            info = c.learn(coordinator_pb2.LearnRequest(task="manual", length=2, trials=2, model_id=composed.model,
                                                        seed=1, reward_timeout_s=30))
            assert info.states == ["step 1", "step 2"]  # the default state design: position
            with pytest.raises(Busy):
                c.learn(coordinator_pb2.LearnRequest(task="other", length=2))
            path = table_file(composed, "manual", composed.model)
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and c.state().phase not in ("done",):
                if judge.pump():
                    # the acknowledgement came: the update is on disk already
                    on_disk = json.loads(path.read_text())
                    assert on_disk["table"]["updates"] == len(judge.acks), judge.acks
                time.sleep(0.05)
            # A duplicate for the last step, after the fact.
            last_trial, last_step, _ = judge.acks[-1]
            what, *_ = c.reward_and_wait(make_reward(False, "cli", task="manual", trial=last_trial, step=last_step))
            assert what == "duplicate"
        finally:
            judge.close()
        st = c.state()
        assert st.phase == "done" and st.trials_done == 2
        assert [a[2] for a in judge.acks] == ["applied"] * len(judge.acks) and len(judge.acks) == 4
        # trial 1's noise names trial 99 (stale), trial 2's names trial 1, rewarded already (duplicate)
        assert st.counters.stale == 2 and st.counters.duplicate == 3 and st.counters.applied == 4
        shown = c.show("manual")
        assert shown.updates == 4 and shown.trials == 2
        # The table belongs to its model: another model is refused unless asked for.
        with pytest.raises(Conflict, match="new-model"):
            c.learn(coordinator_pb2.LearnRequest(task="manual", model_id=composed.single))
        with pytest.raises(Conflict, match="length 2"):
            c.learn(coordinator_pb2.LearnRequest(task="manual", length=3, trials=1))
        assert c.show("manual").updates == 4


@pytest.mark.timeout(300)
def test_reward_keys_and_reward_good_bad_answer_the_step_waiting(composed):
    with bus.open_session(composed.bus_config()) as s:
        c = CoordinatorClient(s, "r1")
        c.learn(coordinator_pb2.LearnRequest(task="keys", length=2, trials=1, model_id=composed.model,
                                             reward_timeout_s=60))
        wait_for(lambda: (st := c.state()).phase == "waiting" and st.step == 0, 60, 0.1, "step 1 waiting")
        # The key reader from a pipe: g is good, then q quits.
        r = composed.run("reward", "--keys", input="gq", timeout=30)
        assert r.returncode == 0, r.stderr
        assert "applied to trial 1 step 1" in r.stdout, r.stdout[-2000:]
        wait_for(lambda: (st := c.state()).phase == "waiting" and st.step == 1, 60, 0.1, "step 2 waiting")
        r = composed.run("reward", "bad")
        assert r.returncode == 0 and "applied to trial 1 step 2" in r.stdout, r.stdout + r.stderr
        wait_for(lambda: c.state().phase == "done", 30, 0.1, "the run to end")
        r = composed.run("reward", "good")
        assert r.returncode == 0 and "ignored: no active step" in r.stdout, r.stdout + r.stderr
        info = c.show("keys")
        assert info.updates == 2 and list(info.trial_success) == [False]
        q = np.array(info.q).reshape(len(info.states), len(info.actions))
        assert (q > 0).sum() == 1 and (q < 0).sum() == 1


@pytest.mark.timeout(240)
def test_kill_9_loses_no_update_and_resumes_the_trials(composed):
    with bus.open_session(composed.bus_config()) as s:
        c = CoordinatorClient(s, "r1")
        judge = Judge(s, [1, 0], "crash")
        path = table_file(composed, "crash", composed.model)
        try:
            c.learn(coordinator_pb2.LearnRequest(task="crash", length=2, model_id=composed.model, seed=2))
            wait_for(lambda: judge.pump() and len(judge.acks) >= 3 or len(judge.acks) >= 3, 90, 0.05, "3 acks")
            # Kill while the next step plays (the coordinator is mid-trial).
            wait_for(lambda: c.state().phase == "playing", 30, 0.02, "a step playing")
            before = json.loads(path.read_text())
            composed.coordinator.signal(signal.SIGKILL)
            composed.coordinator.proc.wait(10)
            after_kill = json.loads(path.read_text())
            assert after_kill["table"]["updates"] == len(judge.acks) == before["table"]["updates"]
            q_before = np.array(after_kill["table"]["q"])
            trials_before = after_kill["table"]["trials"]
            composed.coordinator = composed.start("coordinator", name="coordinator-restarted")
            wait_for(lambda: any(k.endswith("r1/alive/coordinator") for k in bus.alive_keys(s)), 30, 0.2, "back")
            # It resumes the run by itself: the trial count goes on from the file.
            st = wait_for(lambda: (x := c.state()).phase in ("playing", "waiting") and x, 60, 0.1, "resumed")
            assert st.task == "crash" and st.trial == trials_before + 1
            shown = c.show("crash")
            assert np.allclose(np.array(shown.q).reshape(q_before.shape), q_before)
            n = len(judge.acks)
            wait_for(lambda: judge.pump() and len(judge.acks) >= n + 2 or len(judge.acks) >= n + 2, 90, 0.05,
                     "rewards after the restart")
            assert json.loads(path.read_text())["table"]["updates"] == len(judge.acks)
        finally:
            judge.close()
            # Resumed after the restart, its judge gone: stop still answers at once.
            took = timed_stop(c)
        assert took < 3.0, f"stop took {took:.1f}s"
        wait_for(lambda: c.state().phase in ("idle", "done"), 5, 0.1, "the run to end")


@pytest.mark.timeout(300)
def test_stop_answers_at_once_in_every_phase(composed):
    """playing, waiting for a reward, paused, and resuming after a restart."""
    with bus.open_session(composed.bus_config()) as s:
        c = CoordinatorClient(s, "r1")
        for phase in ("playing", "waiting"):
            c.learn(coordinator_pb2.LearnRequest(task=f"stop-{phase}", length=3, model_id=composed.model,
                                                 reward_timeout_s=120))
            wait_for(lambda: c.state().phase == phase, 60, 0.02, f"a step {phase}")
            took = timed_stop(c)
            assert took < 3.0, f"stop while {phase} took {took:.1f}s"
            # The run has ended, after at most the step in progress.
            st = wait_for(lambda: (x := c.state()).phase in ("idle", "done") and x, 3, 0.05, "the run over")
            assert st.trials_done == 0
            time.sleep(1.0)
            assert c.state().phase in ("idle", "done")
        # Paused: nobody judged three steps in a row.
        c.learn(coordinator_pb2.LearnRequest(task="stop-paused", length=3, model_id=composed.model,
                                             reward_timeout_s=0.5))
        st = wait_for(lambda: (x := c.state()).phase == "done" and x, 90, 0.1, "the run to pause")
        assert "paused" in st.message
        took = timed_stop(c)
        assert took < 3.0, f"stop when paused took {took:.1f}s"

        # Resuming after a restart, the generator not there yet.
        c.learn(coordinator_pb2.LearnRequest(task="stop-resume", length=3, model_id=composed.model,
                                             reward_timeout_s=120))
        wait_for(lambda: c.state().phase == "waiting", 60, 0.05, "a step waiting")
        composed.coordinator.signal(signal.SIGKILL)
        composed.coordinator.proc.wait(10)
        generator = [x for x in composed.services if x.args[0] == "generator"][0]
        generator.stop()
        wait_for(lambda: not any(k.endswith("r1/alive/generator") for k in bus.alive_keys(s)), 30, 0.2,
                 "the generator gone")
        try:
            composed.coordinator = composed.start("coordinator", name="coordinator-resuming")
            st = wait_for(lambda: (x := state_or_none(c)) is not None and x.phase == "resuming" and x, 30, 0.1,
                          "resuming")
            assert st.task == "stop-resume"
            with pytest.raises(Busy, match="resuming"):
                c.learn(coordinator_pb2.LearnRequest(task="other", length=2, model_id=composed.model))
            took = timed_stop(c)
            assert took < 3.0, f"stop while resuming took {took:.1f}s"
        finally:
            composed.services.remove(generator)
            start_learning_stack(composed, "generator")
        # The resume was called off: with the generator back, no run starts.
        time.sleep(2.0)
        st = c.state()
        assert st.phase == "idle" and c.show("stop-resume").trials == 0, st


@pytest.mark.timeout(300)
def test_coordinator_generator_emulator_and_instructor_learn_a_sequence(composed):
    """End to end over the bus, the instructor judging what the robot did."""
    ins = composed.start("instructor", "--target", "2,1", "--task", "seq", name="instructor")
    try:
        with bus.open_session(composed.bus_config()) as s:
            wait_for(lambda: any(k.endswith("r1/alive/instructor") for k in bus.alive_keys(s)), 60, 0.2, "up")
        r = composed.run("compose", "learn", "seq", "--length", "2", "--model", composed.model, "--trials", "12",
                         "--stop-after", "2", "--seed", "5", "--reward-timeout", "20", timeout=280)
        assert r.returncode == 0, r.stdout + r.stderr
        with bus.open_session(composed.bus_config()) as s:
            info = CoordinatorClient(s, "r1").show("seq")
        assert list(info.greedy) == [PRIMS[1], PRIMS[0]], (list(info.greedy), ins.log[-3000:])
        assert info.trial_success[-2:] == [True, True]
        assert info.counters.timeouts == 0 and info.counters.applied >= 4
        assert "saw exp1_d_raise_left_hand_pose" in ins.log or "saw" in ins.log
        r = composed.run("compose", "show", "seq", "--out", str(composed.tmp / "fig"))
        assert r.returncode == 0, r.stderr
        assert (composed.tmp / "fig" / "seq_q.png").stat().st_size > 1000
        r = composed.run("compose", "play", "seq", "--out", str(composed.tmp / "fig"), timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        assert (composed.tmp / "fig" / "seq_dance.png").stat().st_size > 1000
    finally:
        ins.stop()


@pytest.mark.timeout(200)
def test_the_instructor_names_each_primitive_it_sees_played(composed):
    """Its accuracy on plays of each primitive, at r = 0 (the network alone)."""
    from palro_svc.coordinator.instructor import load_judge
    from palro_svc.generator.client import play

    plays = 3
    with bus.open_session(composed.bus_config()) as s:
        judge, names, joints = load_judge(s, "r1", composed.model)
        states = []
        sub = bus.subscribe(s, KEYS.state, robot_pb2.JointState,
                            lambda m: states.append((m.stamp_ns, list(m.position))))
        right, total = 0, 0
        try:
            for _ in range(plays):
                for k, name in enumerate(names):
                    _, timeline = play(s, "r1", generator_pb2.PlayRequest(model_id=composed.model, primitives=[name]))
                    t0, t1, _ = timeline.spans[0]
                    rows = [(t, p) for t, p in list(states) if t0 <= t <= t1]
                    seen, _conf = judge.classify(np.array([t for t, _ in rows]) / 1e9 - rows[0][0] / 1e9,
                                                 np.array([p for _, p in rows]))
                    right += seen == k
                    total += 1
        finally:
            sub.undeclare()
    accuracy = right / total
    print(f"instructor accuracy on {total} plays: {accuracy:.2f}")
    assert accuracy >= 5 / 6


@pytest.mark.timeout(240)
def test_compose_curve_prints_figure_5a_as_json(composed, tmp_path):
    r = composed.run("compose", "curve", "--runs", "10", "--trials", "30", "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert len(res["success_rate"]) == 30 and res["first_all_greedy"] <= 20
    assert (tmp_path / "curve_position_continue.png").exists()  # the default state design
