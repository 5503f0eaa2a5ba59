"""Physics-level tests of the emulated humanoid (no bus).

They protect what the rest of palro relies on: the URDF's joints and limits,
a robot that stands on its own, servos that track and respect their limits,
a teach mode that a hand (or gravity) can move, pictures, and stepping fast
enough for headless training runs.
"""

from __future__ import annotations

import io
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from PIL import Image

from palro.v1 import robot_pb2
from palro_svc.robot.camera import Camera
from palro_svc.robot.model import JOINT_NAMES
from palro_svc.robot.safety import SafetyFilter
from palro_sim import humanoid
from palro_sim.pybullet_backend import PyBulletBackend

DT = 1.0 / 240.0


@pytest.fixture(scope="module")
def model():
    return humanoid.load_model()


@pytest.fixture
def pinned(model):
    b = PyBulletBackend(model, fixed_base=True)
    yield b
    b.close()


@pytest.fixture
def standing(model):
    b = PyBulletBackend(model)
    yield b
    b.close()


def drive(backend, model, goal, seconds, start=None):
    """Move toward `goal` the way the robot node does: through a
    SafetyFilter at the physics rate. Returns the positions read (T, N)."""
    sf = SafetyFilter(model.lower, model.upper, model.max_velocity)
    sf.reset(backend.read().position if start is None else start)
    sf.set_goal(np.asarray(goal, dtype=float))
    seen = []
    for _ in range(int(round(seconds / DT))):
        backend.command(sf.step(DT))
        backend.advance(DT)
        seen.append(backend.read().position)
    return np.array(seen)


def with_joints(model, **values):
    q = model.home.copy()
    for name, v in values.items():
        q[model.index(name)] = v
    return q


# -- the model ----------------------------------------------------------------

@pytest.mark.timeout(20)
def test_urdf_has_the_20_joints_in_order_with_sane_limits(model):
    root = ET.fromstring(model.urdf)
    revolute = [j.get("name") for j in root.iter("joint") if j.get("type") == "revolute"]
    assert tuple(revolute) == JOINT_NAMES
    assert model.names == JOINT_NAMES
    for j in model.joints:
        assert -np.pi <= j.lower < j.upper <= np.pi, j
        assert j.lower <= j.home <= j.upper, j
        assert 4.0 <= j.max_velocity <= 8.0, j
        assert 0.8 <= j.max_effort <= 3.0, j
    # Left and right are mirror images: the same limits on both sides.
    for name in JOINT_NAMES:
        if name.startswith("l_"):
            left, right = model.joints[model.index(name)], model.joints[model.index("r_" + name[2:])]
            assert (left.lower, left.upper, left.home) == (right.lower, right.upper, right.home)


@pytest.mark.timeout(20)
def test_total_mass_and_standing_height_are_palro_like(model):
    assert 1.5 <= humanoid.total_mass() <= 1.7
    with PyBulletBackend(model) as b:
        assert 1.5 <= b.total_mass() <= 1.7
        low, high = b.aabb()
        assert 0.38 <= high[2] - low[2] <= 0.42
        assert abs(low[2]) < 0.002  # spawned with the soles on the floor


@pytest.mark.timeout(20)
def test_committed_urdf_is_what_the_generator_writes():
    assert humanoid.URDF_PATH.read_text() == humanoid.urdf_text(), (
        "palro_svc/robot/palro.urdf is stale: run `python -m palro_sim.humanoid`"
    )


# -- standing -------------------------------------------------------------------

@pytest.mark.timeout(60)
def test_free_standing_in_home_stays_upright_for_10_s(standing, model):
    worst = 0.0
    for _ in range(int(10.0 / DT)):
        standing.command(model.home)
        standing.advance(DT)
        worst = max(worst, standing.read().torso_tilt)
    assert worst < 0.1, f"torso tilted {worst:.3f} rad"
    pos, _ = standing.base_pose()
    assert np.hypot(pos[0], pos[1]) < 0.02, f"robot crept to {pos}"


@pytest.mark.timeout(90)
def test_stays_upright_through_arm_shakes_head_turns_and_hip_yaw_turns(standing, model):
    """Whole-body motions the choreographies use, at full speed."""
    sf = SafetyFilter(model.lower, model.upper, model.max_velocity)
    sf.reset(model.home)
    i = model.index
    worst = 0.0
    for k in range(int(8.0 / DT)):
        t = k * DT
        goal = model.home.copy()
        if t < 3.0:   # both arms shaken at 2 Hz over their whole useful range
            s = np.sin(2 * np.pi * 2.0 * t)
            goal[[i("l_shoulder_pitch"), i("r_shoulder_pitch")]] = -1.5 + 1.5 * s
            goal[[i("l_elbow"), i("r_elbow")]] = 1.1 + 1.1 * s
            goal[i("head_pan")] = 1.4 * np.sin(2 * np.pi * t)
        elif t < 6.0:  # turn the body left and right on the hip yaws
            a = 0.5 * np.sin(2 * np.pi * 0.5 * (t - 3.0))
            goal[i("l_hip_yaw")], goal[i("r_hip_yaw")] = -a, a
        else:          # raise the left hand
            goal[i("l_shoulder_pitch")] = -2.8
        sf.set_goal(goal)
        standing.command(sf.step(DT))
        standing.advance(DT)
        worst = max(worst, standing.read().torso_tilt)
    assert worst < standing.upright_threshold / 2, f"torso tilted {worst:.3f} rad"


# -- servos ---------------------------------------------------------------------

@pytest.mark.timeout(30)
def test_commanded_arm_joint_reaches_its_target(pinned, model):
    goal = with_joints(model, l_shoulder_pitch=-1.5, r_shoulder_roll=1.0, l_elbow=1.2)
    drive(pinned, model, goal, 1.5)
    err = np.abs(pinned.read().position - goal)
    for name in ("l_shoulder_pitch", "r_shoulder_roll", "l_elbow"):
        assert err[model.index(name)] < 0.02, (name, err[model.index(name)])


@pytest.mark.timeout(60)
def test_joints_never_pass_their_limits_when_commanded_at_them(pinned, model):
    for k, name in enumerate(model.names):
        for limit in (model.lower[k], model.upper[k]):
            seen = drive(pinned, model, with_joints(model, **{name: limit}), 0.8)[:, k]
            over = max(seen.max() - model.upper[k], model.lower[k] - seen.min())
            assert over < 0.01, f"{name} passed its limit by {over:.4f} rad"
            drive(pinned, model, model.home, 0.6)


@pytest.mark.timeout(30)
def test_effort_stays_within_the_servo_torque(pinned, model):
    drive(pinned, model, with_joints(model, l_shoulder_pitch=-1.57, r_shoulder_roll=1.5), 1.0)
    effort = np.abs(pinned.read().effort)
    assert np.all(effort <= np.array([j.max_effort for j in model.joints]) + 1e-6)
    # Holding an arm out against gravity takes real torque.
    assert effort[model.index("l_shoulder_pitch")] > 0.02


@pytest.mark.timeout(30)
def test_advance_carries_remainders_of_the_physics_step(pinned):
    for _ in range(10):
        pinned.advance(0.01)  # 2.4 physics steps each
    assert pinned.sim_time == pytest.approx(0.1, abs=pinned.physics_dt)
    pinned.advance(0.9)
    assert pinned.sim_time == pytest.approx(1.0, abs=1e-9)


# -- teach mode -----------------------------------------------------------------

def _raised_arm(model):
    return with_joints(model, l_shoulder_pitch=-1.57, l_elbow=0.0)


@pytest.mark.timeout(30)
def test_compliant_mode_lets_gravity_lower_a_raised_arm_that_stiff_mode_holds(model):
    k = model.index("l_shoulder_pitch")
    with PyBulletBackend(model, fixed_base=True, start_pose=_raised_arm(model)) as b:
        b.command(_raised_arm(model))
        b.advance(1.0)
        assert b.read().position[k] == pytest.approx(-1.57, abs=0.02)

    with PyBulletBackend(model, fixed_base=True, start_pose=_raised_arm(model)) as b:
        b.set_compliant(True)
        b.advance(1.5)
        fallen = b.read().position[k]
        assert fallen > -0.8, f"a compliant arm should fall, it is at {fallen:.2f}"
        # Stiff again: holds where it is, no jump back to the old target.
        b.set_compliant(False)
        b.advance(1.0)
        assert b.read().position[k] == pytest.approx(fallen, abs=0.03)


@pytest.mark.timeout(30)
def test_guide_pulls_a_compliant_joint_toward_the_guide_pose(pinned, model):
    k = model.index("r_shoulder_roll")
    pinned.set_compliant(True)
    guide = pinned.read().position.copy()
    guide[k] = 1.2
    pinned.set_guide(guide)
    pinned.advance(1.0)
    q = pinned.read().position
    assert q[k] == pytest.approx(1.2, abs=0.1)
    # The hand lets go: the joint is compliant again and gravity lowers it.
    pinned.set_guide(None)
    pinned.advance(1.0)
    assert pinned.read().position[k] < q[k] - 0.3


@pytest.mark.timeout(30)
def test_guide_has_no_effect_while_stiff(pinned, model):
    k = model.index("head_pan")
    pinned.set_guide(with_joints(model, head_pan=1.0))
    pinned.advance(0.5)
    assert pinned.read().position[k] == pytest.approx(0.0, abs=0.01)


# -- teach mode on a free-standing robot -----------------------------------------

def _squat(model, t):
    q = model.home.copy()
    for side in ("l", "r"):
        q[model.index(f"{side}_hip_pitch")], q[model.index(f"{side}_knee")] = -t, 2 * t
        q[model.index(f"{side}_ankle_pitch")] = -t
    return q


LEGS = slice(8, 20)  # the 12 leg joints in JOINT_NAMES order


@pytest.mark.timeout(60)
def test_free_standing_teach_keeps_the_legs_stiff_while_a_hand_moves_an_arm(standing, model):
    """A PALRO is taught standing: the head and arms go slack, the legs hold
    it up. The hand swings the left arm forward and up, then lets go of it
    while it is raised; the robot stays upright through both."""
    assert standing.teach_joints == (
        "head_pan", "head_tilt",
        "l_shoulder_pitch", "l_shoulder_roll", "l_elbow",
        "r_shoulder_pitch", "r_shoulder_roll", "r_elbow",
    )
    k = model.index("l_shoulder_pitch")
    standing.advance(0.3)
    standing.set_compliant(True)
    start = standing.read().position
    worst, lag = 0.0, []
    for step in range(int(5.0 / DT)):
        t = step * DT
        if t < 3.0:  # a hand sweeps the arm between hanging and forward-up
            guide = start.copy()
            guide[k] = -1.2 + 1.0 * np.sin(2 * np.pi * 0.5 * t - np.pi / 2)
            standing.set_guide(guide)
        elif standing._guide is not None:
            standing.set_guide(None)  # let go with the arm raised
        standing.advance(DT)
        m = standing.read()
        worst = max(worst, m.torso_tilt)
        if 0.5 < t < 3.0:
            lag.append(abs(m.position[k] - guide[k]))
        assert np.max(np.abs(m.position[LEGS] - start[LEGS])) < 0.02, f"the legs gave way at {t:.2f} s"
    assert worst < 0.1, f"torso tilted {worst:.3f} rad"
    # The hand closes a gap in ~0.04 s; at the sweep's 3 rad/s that is ~0.13 rad.
    assert max(lag) < 0.2, f"the arm lagged the hand by {max(lag):.2f} rad"
    assert standing.read().position[k] > -0.5, "the arm let go should have come down"
    pos, _ = standing.base_pose()
    assert np.hypot(pos[0], pos[1]) < 0.02, f"robot crept to {pos}"


@pytest.mark.timeout(30)
def test_command_while_teaching_drives_only_the_stiff_joints(standing, model):
    k = model.index("r_shoulder_pitch")
    standing.set_compliant(True)
    goal = _squat(model, 0.4)
    goal[k] = -2.0  # a compliant joint: ignored
    seen = drive(standing, model, goal, 1.5)
    q = standing.read().position
    assert np.max(np.abs(q[LEGS] - goal[LEGS])) < 0.02
    assert np.min(seen[:, k]) > -0.5, "the compliant arm followed a command"
    assert standing.read().torso_tilt < 0.1


@pytest.mark.timeout(30)
def test_leaving_teach_holds_every_joint_where_it_is(standing, model):
    k = model.index("l_shoulder_pitch")
    standing.set_compliant(True)
    standing.command(_squat(model, 0.35))
    guide = standing.read().position.copy()
    guide[k] = -1.5
    standing.set_guide(guide)
    standing.advance(1.5)
    before = standing.read().position
    assert before[k] == pytest.approx(-1.5, abs=0.05)
    standing.set_compliant(False)
    standing.advance(1.0)
    after = standing.read().position
    assert np.max(np.abs(after - before)) < 0.03, model.names[int(np.argmax(np.abs(after - before)))]
    # The hand let go with teach mode: teaching again starts hands-off, and
    # the raised arm sinks instead of being pulled anywhere.
    standing.set_compliant(True)
    standing.advance(2.0)
    assert standing.read().position[k] > -1.0


@pytest.mark.timeout(30)
def test_pinned_teach_makes_every_joint_compliant_by_default(pinned, model):
    assert pinned.teach_joints == model.names
    k = model.index("l_knee")
    pinned.set_compliant(True)
    pinned.set_guide(with_joints(model, l_knee=1.2))
    pinned.advance(1.0)
    assert pinned.read().position[k] == pytest.approx(1.2, abs=0.05)


@pytest.mark.timeout(30)
def test_explicit_teach_joints_leave_the_others_stiff(model):
    raised = with_joints(model, l_shoulder_pitch=-1.57, l_elbow=0.0, r_shoulder_pitch=-1.57, r_elbow=0.0)
    left, right = model.index("l_shoulder_pitch"), model.index("r_shoulder_pitch")
    with PyBulletBackend(model, fixed_base=True, start_pose=raised, teach_joints=["l_shoulder_pitch"]) as b:
        assert b.teach_joints == ("l_shoulder_pitch",)
        b.command(raised)
        b.set_compliant(True)
        guide = raised.copy()
        guide[[left, right]] = 0.0  # the hand pulls both arms down; only one is a teach joint
        b.set_guide(guide)
        b.advance(1.5)
        q = b.read().position
        assert q[left] > -0.3, "the teach joint should follow the hand down"
        assert q[right] == pytest.approx(-1.57, abs=0.02), "a stiff joint moved"


@pytest.mark.timeout(20)
@pytest.mark.parametrize("names, match", [
    (["l_wrist"], "unknown teach joint.*'l_wrist'.*joints are: head_pan"),
    ("head_pan", "sequence of joint names"),
    ([], "empty"),
])
def test_bad_teach_joints_are_a_value_error(model, names, match):
    with pytest.raises(ValueError, match=match):
        PyBulletBackend(model, teach_joints=names)


# -- pictures ---------------------------------------------------------------------

@pytest.mark.timeout(60)
def test_render_png_is_a_picture_of_the_requested_size(standing):
    png = standing.render_png(160, 120, yaw=30.0, pitch=-15.0, distance=1.0)
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    img = Image.open(io.BytesIO(png))
    assert img.size == (160, 120)
    pixels = np.asarray(img.convert("RGB"), dtype=float)
    assert pixels.std() > 10.0, "the image is blank"
    # The left (blue) and right (red) limbs are both in view.
    r, g, b_ = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    assert np.sum((b_ > r + 60) & (b_ > g + 30)) > 20
    assert np.sum((r > g + 60) & (r > b_ + 60)) > 20


@pytest.mark.timeout(20)
def test_a_camera_takes_a_render_requests_fields_and_defaults_for_the_rest():
    assert Camera.from_request(robot_pb2.RenderRequest()) == Camera(640, 480, 30.0, -15.0, 1.0)
    # yaw and pitch 0 are a camera level with the robot's front, not "unset".
    asked = Camera.from_request(robot_pb2.RenderRequest(width=320, height=200, yaw=0.0, pitch=0.0, distance=2.0))
    assert asked == Camera(320, 200, 0.0, 0.0, 2.0)
    assert isinstance(Camera(640.0, 480.0).width, int)


@pytest.mark.timeout(20)
@pytest.mark.parametrize("kw, match", [
    ({"width": 8}, "render size 8x480: at least 16x16"),
    ({"height": 2000}, "at most 1920x1080"),
    ({"width": 100.5}, "whole pixels"),
    ({"distance": 0.0}, "distance a positive length"),
    ({"yaw": float("nan")}, "finite degrees"),
])
def test_a_camera_out_of_range_is_a_value_error(kw, match):
    with pytest.raises(ValueError, match=match):
        Camera(**kw)


@pytest.mark.timeout(60)
def test_the_palro_model_and_the_skeleton_need_no_emulator():
    """A hardware adapter or the skeleton gets the humanoid from palro_svc.robot alone."""
    code = ("import sys; from palro_svc.robot.palro import load_model; "
            "from palro_svc.robot.skeleton import SkeletonBackend; "
            "m = load_model('r7', backend='x'); b = SkeletonBackend(m); "
            "print(m.robot_id, m.backend, m.n, b.read().position.shape[0], "
            "sorted(k for k in sys.modules if k.split('.')[0] in ('pybullet', 'palro_sim')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=50, check=True)
    assert out.stdout.strip().split(maxsplit=4) == ["r7", "x", "20", "20", "[]"]


# -- speed ------------------------------------------------------------------------
# The real-time factor goal (>= 10x, 240 Hz, 20 joints) is a wall-clock speed:
# bench/bench_robot.py measures it (median of rounds), since a loaded 2-core
# machine must not fail the suite on it.
