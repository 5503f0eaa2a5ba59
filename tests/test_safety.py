"""The safety shared by the emulator, adapters and the generator."""

import numpy as np
import pytest

from palro_svc.robot.safety import SafetyFilter, TargetRejected, validate_target

LOWER = np.array([-1.0, -0.5, 0.0])
UPPER = np.array([1.0, 0.5, 2.0])
VMAX = np.array([2.0, 1.0, 4.0])


def test_wrong_length_and_non_finite_targets_are_refused_whole():
    with pytest.raises(TargetRejected) as e:
        validate_target([0.0, 0.0], 3)
    assert e.value.reason == "wrong_length"
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(TargetRejected) as e:
            validate_target([0.0, bad, 0.0], 3)
        assert e.value.reason == "not_finite"
    assert validate_target([0.1, 0.2, 0.3], 3).tolist() == [0.1, 0.2, 0.3]


def test_goal_is_clamped_into_limits():
    f = SafetyFilter(LOWER, UPPER, VMAX)
    assert f.set_goal(np.array([5.0, -5.0, 1.0])) is True
    assert f.goal.tolist() == [1.0, -0.5, 1.0]
    assert f.set_goal(np.array([0.5, 0.0, 1.0])) is False


def test_command_never_exceeds_velocity_or_limits():
    f = SafetyFilter(LOWER, UPPER, VMAX)
    f.reset(np.zeros(3))
    dt = 0.01
    rng = np.random.default_rng(0)
    prev = f.command.copy()
    for _ in range(2000):
        if rng.random() < 0.1:
            f.set_goal(rng.uniform(-10, 10, 3))
        cmd = f.step(dt).copy()
        assert np.all(np.abs(cmd - prev) <= VMAX * dt + 1e-12)
        assert np.all(cmd >= LOWER) and np.all(cmd <= UPPER)
        prev = cmd


def test_command_reaches_goal_and_hold_stops_motion():
    f = SafetyFilter(LOWER, UPPER, VMAX)
    f.reset(np.zeros(3))
    f.set_goal(np.array([1.0, 0.5, 2.0]))
    for _ in range(30):
        f.step(0.01)
    moving = f.command.copy()
    assert 0 < moving[0] < 1.0
    f.hold()
    for _ in range(100):
        f.step(0.01)
    assert np.allclose(f.command, moving)
