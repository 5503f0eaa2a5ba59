"""Keyframe choreographies: the format, the shipped behaviours, and the physics.

The physics tests play each shipped choreography into the free-standing
PyBullet emulator the way follow mode does (a goal from `sample(t)` at 100 Hz,
through the SafetyFilter, physics at 240 Hz, headless and unpaced) and require
the robot to stay upright and the measured joints to follow the choreography
with an RMSE below TRACKING_RMSE over the joints it moves.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palro_svc.recorder import choreo
from palro_svc.errors import BadRequest
from palro_svc.robot.model import JOINT_NAMES
from palro_svc.robot.safety import SafetyFilter

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted((ROOT / "choreo").glob("*.toml"))
EXP1 = [p for p in SHIPPED if p.name.startswith("exp1_")]
EXP2 = [p for p in SHIPPED if p.name.startswith("exp2_")]
EXP2_JOINTS = {"head_pan", "head_tilt", "l_shoulder_pitch", "l_shoulder_roll", "l_elbow",
               "r_shoulder_pitch", "r_shoulder_roll", "r_elbow"}
# Tracking bound, rad: the servo lags a moving goal by a few physics steps, so
# the error on the moved joints is ~0.01 rad; 0.05 rad (3 deg) leaves room for
# gain changes but fails on a fall, a stuck joint or a clamped goal.
TRACKING_RMSE = 0.05
LIMIT_MARGIN = 0.05     # rad inside each joint limit, for every shipped file
VELOCITY_SHARE = 0.8    # at most this share of each joint's max velocity
HOME = np.linspace(-0.2, 0.2, len(JOINT_NAMES))  # a distinct value per joint


def idx(name: str) -> int:
    return JOINT_NAMES.index(name)


@pytest.fixture(scope="module")
def model():
    from palro_sim.humanoid import load_model

    return load_model()


SIMPLE = """
name = "simple"
duration = 4.0
[[keyframe]]
t = 1.0
r_elbow = 1.0
head_pan = 0.5
[[keyframe]]
t = 2.0
r_elbow = 0.4
[[keyframe]]
t = 3.0
r_elbow = 1.2
head_pan = -0.3
"""


# -- format and interpolation -------------------------------------------------
@pytest.mark.timeout(10)
def test_keyframe_values_are_hit_exactly_at_their_times_and_tracks_start_home():
    c = choreo.parse(SIMPLE, home=HOME)
    assert c.name == "simple" and c.duration == 4.0
    assert c.joint_names == ("head_pan", "r_elbow")
    q = c.sample_times([0.0, 1.0, 2.0, 3.0, 4.0])
    assert q.shape == (5, 20)
    np.testing.assert_allclose(q[:, idx("r_elbow")], [HOME[idx("r_elbow")], 1.0, 0.4, 1.2, 1.2])
    # head_pan has no key at t=2: its track goes straight from 0.5 to -0.3.
    np.testing.assert_allclose(q[[0, 1, 3, 4], idx("head_pan")], [HOME[idx("head_pan")], 0.5, -0.3, -0.3])
    np.testing.assert_array_equal(c.sample(1.0), q[1])
    np.testing.assert_array_equal(c.sample(-1.0), q[0])  # clamped into [0, duration]


@pytest.mark.timeout(10)
def test_joints_never_mentioned_hold_the_home_pose():
    q = choreo.parse(SIMPLE, home=HOME).sample_times(np.linspace(0, 4, 81))
    still = [i for i, n in enumerate(JOINT_NAMES) if n not in ("head_pan", "r_elbow")]
    np.testing.assert_array_equal(q[:, still], np.tile(HOME[still], (81, 1)))


@pytest.mark.timeout(10)
def test_velocity_is_continuous_zero_at_rest_keys_and_the_path_never_overshoots():
    c = choreo.parse(SIMPLE, home=HOME)
    dt = 1e-4
    ts = np.arange(0.0, 4.0 + dt / 2, dt)
    y = c.sample_times(ts)[:, idx("r_elbow")]
    v = np.diff(y) / dt
    # Continuous: no jump in velocity anywhere, keys included.
    assert np.abs(np.diff(v)).max() < 0.01
    # At rest at the start, where the joint turns back (t=1, 2), and at the last key.
    for t in (0.0, 1.0, 2.0, 3.0):
        k = int(round(t / dt))
        assert abs(v[max(k - 1, 0)]) < 0.01 and abs(v[k]) < 0.01, t
    assert y.min() >= HOME[idx("r_elbow")] - 1e-12 and y.max() <= 1.2 + 1e-12
    # A key passed through in one direction is not a stop.
    c2 = choreo.parse("[[keyframe]]\nt = 1\nl_knee = 1.0\n[[keyframe]]\nt = 2\nl_knee = 2.0\n")
    y2 = c2.sample_times([0.999, 1.001])[:, idx("l_knee")]
    assert (y2[1] - y2[0]) / 0.002 > 0.5


@pytest.mark.timeout(10)
def test_groups_both_degrees_repeat_home_and_hold():
    c = choreo.parse("""
units = "deg"
duration = 6
[groups]
turn_left = { l_hip_yaw = -1, r_hip_yaw = 1, head_pan = 2 }
[[keyframe]]
t = 1
turn_left = 10
both.shoulder_roll = 45
[[repeat]]
start = 1
period = 1
count = 2
keyframes = [ { at = 0.5, r_elbow = 90 }, { at = 1.0, r_elbow = 30 } ]
[[keyframe]]
t = 4
hold = true
[[keyframe]]
t = 5
home = true
l_hip_yaw = 5
""", home=HOME)
    d = np.pi / 180
    q1 = c.sample(1.0)
    np.testing.assert_allclose(q1[[idx("l_hip_yaw"), idx("r_hip_yaw"), idx("head_pan")]], [-10 * d, 10 * d, 20 * d])
    np.testing.assert_allclose(q1[[idx("l_shoulder_roll"), idx("r_shoulder_roll")]], [45 * d, 45 * d])
    np.testing.assert_allclose(c.tracks["r_elbow"].times, [0, 1.5, 2, 2.5, 3, 4, 5])
    np.testing.assert_allclose(c.sample_times([1.5, 2.5, 3.0])[:, idx("r_elbow")], [90 * d, 90 * d, 30 * d])
    np.testing.assert_array_equal(c.sample(4.0), c.sample(3.0))  # hold: nothing moves from 3 to 4
    q5 = c.sample(6.0)
    np.testing.assert_allclose(q5[idx("l_hip_yaw")], 5 * d)
    rest = [i for i in range(20) if JOINT_NAMES[i] != "l_hip_yaw"]
    np.testing.assert_allclose(q5[rest], HOME[rest])
    assert c.tracks["r_elbow"].labels[1] == "repeat 1 cycle 1 key 1 (t=1.5 s)"


@pytest.mark.timeout(10)
def test_both_gives_the_mirror_image_under_the_urdf_sign_convention():
    """both.<x> sets equal values; that is a mirror image only if each right
    axis is the left axis reflected through the sagittal plane (x, -y, z for
    a position, so (-ax, ay, -az) for a rotation axis)."""
    from palro_sim.humanoid import robot_table

    axes = {j.name: j.axis for j in robot_table()[1]}
    for pair in choreo.PAIRS:
        ax, ay, az = axes[f"l_{pair}"]
        assert axes[f"r_{pair}"] == (-ax, ay, -az), pair


BAD = {
    "syntax error": ("name = \"x\"\n[[keyframe]]\nt = = 1\n", "line 3"),
    "unknown joint": ("[[keyframe]]\nt = 1\nr_elbw = 0.5\n", "unknown joint 'r_elbw' (did you mean 'r_elbow'?)"),
    "time goes backwards": ("[[keyframe]]\nt = 2\nr_elbow = 0.5\n[[keyframe]]\nt = 1\nr_elbow = 0.2\n",
                            "keyframe 2 (t=1 s): time goes backwards"),
    "unknown top-level key": ("durration = 5\n", "unknown key(s) durration"),
    "joint set twice": ("[[keyframe]]\nt = 1\nl_elbow = 0.1\nboth.elbow = 0.2\n", "l_elbow is set twice"),
    "not a number": ("[[keyframe]]\nt = 1\nl_elbow = \"up\"\n", "l_elbow must be a number"),
    "missing time": ("[[keyframe]]\nl_elbow = 0.1\n", "keyframe 1: missing 't'"),
    "short duration": ("duration = 1\n[[keyframe]]\nt = 2\nl_elbow = 0.1\n", "cover the last keyframe"),
    "bad units": ("units = \"grad\"\n", "units must be"),
    "repeat key outside its period": (
        "[[repeat]]\nstart = 1\nperiod = 0.5\ncount = 2\nkeyframes = [{ at = 0.7, l_elbow = 1 }]\n",
        "repeat 1 key 1: at=0.7 s must increase"),
}


@pytest.mark.timeout(10)
@pytest.mark.parametrize("case", list(BAD))
def test_a_malformed_file_raises_bad_request_naming_file_and_problem(case, tmp_path):
    text, expected = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(BadRequest) as e:
        choreo.load(path)
    assert str(e.value).startswith(f"{path}: "), str(e.value)
    assert expected in str(e.value), str(e.value)


@pytest.mark.timeout(10)
def test_validate_names_file_keyframe_and_joint_outside_limits_or_too_fast(model):
    over = choreo.parse("[[keyframe]]\nt = 1\nr_elbow = 0.5\n[[keyframe]]\nt = 2\nr_elbow = 3.0\n",
                        source="over.toml")
    with pytest.raises(BadRequest, match=r"^over\.toml: keyframe 2 \(t=2 s\): r_elbow=3\.000 rad is outside its limits"):
        over.validate(model)
    fast = choreo.parse("[[keyframe]]\nt = 0.2\nl_shoulder_pitch = -2.8\n", source="fast.toml")
    with pytest.raises(BadRequest, match=r"^fast\.toml: start \(home pose\) -> keyframe 1 \(t=0\.2 s\): "
                                         r"l_shoulder_pitch moves at 21\.00 rad/s, over its max velocity"):
        fast.validate(model)
    choreo.parse("[[keyframe]]\nt = 1.0\nl_shoulder_pitch = -2.8\n").validate(model)


@pytest.mark.timeout(10)
def test_a_missing_file_is_a_bad_request(tmp_path):
    with pytest.raises(BadRequest, match="cannot read choreography"):
        choreo.load(tmp_path / "nope.toml")


@pytest.mark.timeout(10)
def test_the_documented_example_parses_and_validates(model):
    import re

    doc = (ROOT / "docs" / "choreo.md").read_text()
    example = re.search(r"```toml\n(.*?)```", doc, re.S).group(1)
    c = choreo.parse(example, source="docs/choreo.md", home=model.home)
    c.validate(model)
    np.testing.assert_allclose(c.sample(1.5)[[idx("head_pan"), idx("head_tilt")]], [-0.2, 0.1])


# -- the shipped behaviours ------------------------------------------------------
@pytest.mark.timeout(10)
def test_the_paper_behaviours_are_all_shipped():
    names = {p.stem for p in SHIPPED}
    assert {"exp1_a_turn_left_shake_hands", "exp1_b_turn_right_shake_hands", "exp1_d_raise_left_hand_pose",
            "exp2_a_shake_hand", "exp2_b_raise_both_hands", "exp2_c_handclap"} <= names
    assert len(EXP1) == 4 and len(EXP2) == 3


@pytest.mark.timeout(20)
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_choreography_validates_with_margin_and_starts_from_home(path, model):
    c = choreo.load(path, home=model.home)
    c.validate(model)
    assert c.name == path.stem and c.description
    assert 5.0 <= c.duration <= 10.0
    np.testing.assert_allclose(c.sample(0.0), model.home)
    dt = 1e-3
    q = c.sample_times(np.arange(0.0, c.duration + dt / 2, dt))  # (T, 20)
    moved = model.indices(c.joint_names)
    assert np.all(q[:, moved] >= model.lower[moved] + LIMIT_MARGIN - 1e-9)
    assert np.all(q[:, moved] <= model.upper[moved] - LIMIT_MARGIN + 1e-9)
    speed = np.abs(np.diff(q, axis=0)).max(axis=0) / dt
    assert np.all(speed <= VELOCITY_SHARE * model.max_velocity), dict(zip(model.names, speed.round(2)))


@pytest.mark.timeout(10)
@pytest.mark.parametrize("path", EXP2, ids=lambda p: p.stem)
def test_experiment_two_moves_only_the_head_and_arms(path, model):
    c = choreo.load(path, home=model.home)
    assert set(c.joint_names) <= EXP2_JOINTS
    q = c.sample_times(np.linspace(0, c.duration, 601))
    legs = [i for i, n in enumerate(JOINT_NAMES) if n not in EXP2_JOINTS]
    np.testing.assert_array_equal(q[:, legs], np.tile(model.home[legs], (601, 1)))


@pytest.mark.timeout(10)
def test_experiment_one_behaviours_are_far_apart_in_joint_space(model):
    """The RNNPB must separate them: at the paper's 0.1 s step, every pair
    differs by a joint-space RMS distance of at least 0.15 rad."""
    steps = {p.stem: choreo.load(p, home=model.home).sample_times(np.arange(0.0, 6.0, 0.1)) for p in EXP1}
    names = sorted(steps)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            dist = np.sqrt(np.mean((steps[a] - steps[b]) ** 2))
            assert dist > 0.15, (a, b, dist)


# -- physics: played into the free-standing emulator ------------------------------
def play(path: Path, model) -> tuple[float, float]:
    """Tracking RMSE over the moved joints (rad) and the max torso tilt (rad)."""
    from palro_sim.pybullet_backend import PyBulletBackend

    c = choreo.load(path, home=model.home)
    with PyBulletBackend(model) as backend:
        safety = SafetyFilter(model.lower, model.upper, model.max_velocity)
        safety.reset(model.home)
        dt = backend.physics_dt
        for _ in range(int(0.3 / dt)):  # settle on the floor at home
            backend.command(safety.step(dt))
            backend.advance(dt)
        moved = model.indices(c.joint_names)
        errors, tilt, tick = [], 0.0, -1
        for k in range(int(round(c.duration / dt))):
            t = k * dt
            if int(t * 100 + 1e-9) != tick:  # a new goal at 100 Hz
                tick = int(t * 100 + 1e-9)
                safety.set_goal(c.sample(tick / 100))
            backend.command(safety.step(dt))
            backend.advance(dt)
            m = backend.read()
            tilt = max(tilt, m.torso_tilt)
            errors.append(m.position[moved] - c.sample(t + dt)[moved])
        assert tilt < backend.upright_threshold, f"{path.stem}: fell over (tilt {tilt:.2f} rad)"
    return float(np.sqrt(np.mean(np.square(errors)))), tilt


@pytest.mark.timeout(30)
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_choreography_keeps_the_robot_upright_and_is_tracked(path, model):
    pytest.importorskip("pybullet")
    rmse, tilt = play(path, model)
    print(f"{path.stem}: tracking RMSE {rmse:.4f} rad, max torso tilt {tilt:.4f} rad")
    assert rmse < TRACKING_RMSE, f"{path.stem}: tracking RMSE {rmse:.3f} rad"
