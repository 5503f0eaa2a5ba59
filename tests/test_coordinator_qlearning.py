"""Q-learning as section 2.2 defines it (pure: no bus)."""

import math

import numpy as np
import pytest

from palro_svc.coordinator.qlearning import (
    QConfig,
    QTable,
    StateDesign,
    TrialStepper,
    learning_curve,
    parse_target,
    q_update,
    run_trial,
    select_action,
)
from palro_svc.coordinator.table_store import TableStore, TaskParams, TaskRecord
from palro_svc.errors import BadRequest, NotFound

DANCE = [2, 0, 1, 2, 3]  # 3-1-2-3-4, 0-based


def test_table_2_is_the_default():
    c = QConfig()
    assert (c.alpha, c.gamma, c.reward_good, c.reward_bad, c.epsilon) == (0.1, 0.9, 0.1, -0.1, 0.1)


def test_epsilon_greedy_gives_the_best_1_minus_eps_plus_eps_over_a():
    rng = np.random.default_rng(0)
    row = np.array([0.0, 0.3, -0.1, 0.1])
    n = 200_000
    counts = np.bincount([select_action(row, 0.2, rng) for _ in range(n)], minlength=4) / n
    assert counts[1] == pytest.approx(1 - 0.2 + 0.2 / 4, abs=0.005)
    for a in (0, 2, 3):
        assert counts[a] == pytest.approx(0.2 / 4, abs=0.004)


def test_ties_are_broken_at_random_and_epsilon_zero_is_greedy():
    rng = np.random.default_rng(1)
    picks = {select_action(np.zeros(4), 0.0, rng) for _ in range(200)}
    assert picks == {0, 1, 2, 3}
    assert {select_action(np.array([0, 0, 1.0, 0]), 0.0, rng) for _ in range(100)} == {2}


def test_equation_6_with_and_without_a_next_state():
    q = np.zeros((3, 2))
    q[1] = [0.5, 0.2]
    v = q_update(q, 0, 1, 0.1, 1, alpha=0.1, gamma=0.9)
    assert v == pytest.approx(0.1 * (0.1 + 0.9 * 0.5)) and q[0, 1] == v
    v2 = q_update(q, 0, 1, -0.1, None, alpha=0.1, gamma=0.9)  # terminal: no future
    assert v2 == pytest.approx(v + 0.1 * (-0.1 - v))
    with pytest.raises(BadRequest):
        q_update(q, 0, 0, math.nan, None, 0.1, 0.9)
    assert q[0, 0] == 0.0


def test_state_designs_and_why_last_cannot_learn_the_dance():
    acts = ["1", "2", "3", "4"]
    last = StateDesign("last", 5, acts)
    assert len(last.states) == 5 and last.state(0, None) == 0 and last.state(3, 2) == last.state(1, 2)
    step = StateDesign("step", 5, acts)
    assert len(step.states) == 1 + 4 * 4 and step.state(1, 2) != step.state(3, 2)
    pos = StateDesign("position", 5, acts)
    assert pos.states == ["step 1", "step 2", "step 3", "step 4", "step 5"]
    assert step.next_state(4, 0) is None
    # "last": after 3 the right next is 1 the first time and 4 the second: one
    # state, two answers, so the greedy dance is never right.
    res = learning_curve(DANCE, 4, runs=5, trials=60, design="last", cfg=QConfig(seed=0))
    assert res["first_all_greedy"] is None and max(res["greedy_success_rate"]) == 0.0


@pytest.mark.parametrize("design,on_bad", [("step", "continue"), ("step", "restart"), ("position", "continue")])
def test_the_dance_is_learned_by_every_run(design, on_bad):
    res = learning_curve(DANCE, 4, runs=10, trials=40, design=design, on_bad=on_bad, cfg=QConfig(seed=3))
    assert res["first_all_greedy"] is not None and res["first_all_greedy"] <= 20
    assert res["greedy_success_rate"][-1] == 1.0
    # with ε = 0.1 a played trial is right with about (1 − ε + ε/A)^5 ≈ 0.68
    assert 0.4 < np.mean(res["success_rate"][-10:]) < 0.95


def test_the_position_design_is_as_fast_as_the_rewards_allow():
    # Each step is judged alone, so 3 wrong tries per position (A − 1) is the
    # most any learner can need; on-bad continue learns all positions at once.
    res = learning_curve(DANCE, 4, runs=10, trials=10, design="position", on_bad="continue",
                         cfg=QConfig(seed=0, epsilon=0.0))
    assert res["first_all_greedy"] <= 4


def test_a_bad_step_in_the_position_design_has_no_successor():
    # The next position is the same state after a right and a wrong primitive: bootstrapped
    # from it, a bad step's target −0.1 + 0.9·max Q(s') turns positive once max Q(s') > 0.111.
    pos, step = StateDesign("position", 5, ["1", "2", "3", "4"]), StateDesign("step", 5, ["1", "2", "3", "4"])
    assert pos.next_state(1, 0, good=False) is None and pos.next_state(1, 0, good=True) == 2
    assert step.next_state(1, 0, good=False) == step.next_state(1, 0) == step.state(2, 0)  # a state of its own
    table = QTable.zeros(pos.states, pos.actions)
    table.q[2] = [0.5, 0.0, 0.0, 0.0]  # the rest of the behaviour has value
    stepper = TrialStepper(table, pos, QConfig(epsilon=0.0), "continue", played=[0], rewards=[0.1])
    s = stepper.choose(np.random.default_rng(0))
    stepper.judged(s, False)
    assert table.q[1, s.action] == pytest.approx(-0.01)  # below the untried primitives' 0


def test_the_default_learns_16_primitives_x_20_steps_within_1_5x_the_ideal_learner():
    # Seed 2028 was in neither the DEV draw the default was chosen on (100-109) nor the
    # reported one (0-9). The ideal eliminating learner needs at most A − 1 = 15 trials here
    # (10-run max: 15 on every seed drawn); "step", the default of before, needs ~90.
    target = np.random.default_rng([16, 20, 2028]).integers(0, 16, size=20).tolist()
    res = learning_curve(target, 16, runs=10, trials=40, cfg=QConfig(seed=2028))
    assert res["state_design"] == "position"
    assert res["first_all_greedy"] is not None and res["first_all_greedy"] <= 1.5 * 15


def test_a_trial_with_restart_stops_at_the_first_bad_step():
    sd = StateDesign("step", 5, ["1", "2", "3", "4"])
    table = QTable.zeros(sd.states, sd.actions)
    log = run_trial(table, sd, QConfig(epsilon=0.0), "restart", lambda k, a: False, np.random.default_rng(0))
    assert len(log.played) == 1 and not log.success and table.trials == 1
    assert table.q[0, log.played[0]] == pytest.approx(-0.01)


def test_targets_are_checked():
    assert parse_target("3,1,2,3,4", 4) == DANCE
    assert parse_target("3-1", 4) == [2, 0]
    for bad in ("3,1,5", "0", "a,b", ""):
        with pytest.raises(BadRequest):
            parse_target(bad, 4)


def test_bad_config_is_refused():
    for kw in (dict(alpha=1.5), dict(gamma=-0.1), dict(epsilon=math.nan), dict(reward_good=-0.2),
               dict(reward_bad=math.inf)):
        with pytest.raises(BadRequest):
            QConfig(**kw).validate()


def test_the_store_round_trips_and_keeps_a_table_per_model(tmp_path):
    store = TableStore(tmp_path)
    sd = StateDesign("step", 2, ["a", "b"])
    t = QTable.zeros(sd.states, sd.actions)
    t.q[0, 1] = 0.25
    t.trials, t.trial_success = 3, [False, True, True]
    rec = TaskRecord("dance", "m0001-exp1", TaskParams(length=2), t, [[0.1, 0.2], [0.8, 0.9]], {"applied": 4})
    store.save(rec)
    back = store.load("dance")
    assert back.table.q[0, 1] == 0.25 and back.table.trials == 3 and back.counters["applied"] == 4
    rec2 = TaskRecord("dance", "m0002-exp1", TaskParams(length=2), QTable.zeros(sd.states, sd.actions), rec.pb)
    store.save(rec2)
    assert store.current_model("dance") == "m0002-exp1"
    assert store.load("dance", "m0001-exp1").table.q[0, 1] == 0.25  # the old model's table is kept
    assert store.tasks() == ["dance"]
    with pytest.raises(NotFound):
        store.load("nope")
    with pytest.raises(BadRequest):
        store.load("../etc")


def test_the_judge_names_the_nearest_take_also_for_a_shortened_motion():
    from palro_svc.coordinator.instructor import MotionJudge

    t = np.linspace(0.0, 3.0, 301)
    up = np.clip(t / 1.5, 0, 1)
    a = np.stack([up, np.zeros_like(t), 0.2 * np.sin(6 * t)], axis=1)    # joint 0 goes up, then shakes
    b = np.stack([np.zeros_like(t), -up, np.zeros_like(t)], axis=1)      # joint 1 goes down
    judge = MotionJudge([(t, a), (t, b)], ["a", "b"])
    rng = np.random.default_rng(0)
    for seconds in (3.0, 1.0):
        n = int(seconds * 100) + 1
        for want, take in ((0, a), (1, b)):
            seen = take[:n] + rng.normal(0, 0.05, take[:n].shape)          # a robot that tracks roughly
            got, conf = judge.classify(t[:n] + 12.5, seen)                # any time origin
            assert got == want and 0 < conf <= 1
    with pytest.raises(BadRequest):
        judge.classify(t[:3], a[:3])
