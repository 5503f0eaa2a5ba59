"""A PALRO-class humanoid as a table, and the URDF generated from it.

`python -m palro_sim.humanoid` writes `palro_svc/robot/palro.urdf`
(deterministic: the same table always gives the same bytes, so the committed
file can be checked for staleness). `palro_svc.robot.palro.load_model()` reads
that file back as the `RobotModel` every palro process agrees on; the home
pose is `palro_svc.robot.palro.HOME`.

Frames
------
URDF/REP-103 convention: x forward, y to the robot's left, z up. Every link
frame is parallel to the torso frame in the zero pose (all joints 0: legs
straight, arms hanging straight down, head level), so "about +y" below means
about the torso's left-pointing axis in the zero pose.

Sign conventions
----------------
Mirror rule: pitch axes are shared by both sides (+y), so the same value
moves a left and a right limb the same way (forward/back). Roll and yaw axes
of the right side are negated, so the same value gives the mirror-image pose
(e.g. l_shoulder_roll = r_shoulder_roll = 1.0: both arms out sideways). The
elbows use -y so that + bends for both, like the knees.

=================  ======  ===================================================
joint              axis    positive value means
=================  ======  ===================================================
head_pan           +z      look to the robot's left
head_tilt          +y      look down (nose down); - looks up
l_shoulder_pitch   +y      arm backward; - swings the arm forward and up
                           (-1.57 points it straight forward, -3.0 overhead)
l_shoulder_roll    +x      arm out sideways, away from the body (to the left);
                           - brings it across toward the midline
l_elbow            -y      bend the elbow (forearm forward/up when the arm
                           hangs); 0 is a straight arm
r_shoulder_pitch   +y      arm backward; - forward and up (same as left)
r_shoulder_roll    -x      arm out sideways, away from the body (to the right)
r_elbow            -y      bend the elbow (same as left)
l_hip_yaw          +z      left leg turns toes-out (toes point to the left)
l_hip_roll         +x      left leg swings out sideways (to the left)
l_hip_pitch        +y      leg backward; - lifts the thigh forward
l_knee             +y      bend the knee (shin backward); 0 is a straight leg
l_ankle_pitch      +y      toes down; - toes up
l_ankle_roll       +x      outer (left) edge of the left foot up, sole turns
                           inward
r_hip_yaw          -z      right leg turns toes-out (toes point to the right)
r_hip_roll         -x      right leg swings out sideways (to the right)
r_hip_pitch        +y      leg backward; - thigh forward (same as left)
r_knee             +y      bend the knee (same as left)
r_ankle_pitch      +y      toes down (same as left)
r_ankle_roll       -x      outer (right) edge of the right foot up
=================  ======  ===================================================

Recipes that follow from the table (radians):

- turn the head to the robot's left/right: head_pan = +a / -a.
- raise the left hand overhead: l_shoulder_pitch = -2.8, l_elbow ~ 0.2.
  Forward, as for a handshake: r_shoulder_pitch = -1.2, r_elbow = 0.5.
- handclap: both shoulder_pitch = -1.4, elbows 0.2, both shoulder_roll =
  -0.37 (the hands just touch in front of the chest; the emulator has no
  self-collision, so more negative values pass through); open with
  shoulder_roll = 0.2.
- turn the body to the robot's LEFT by a, feet planted:
  l_hip_yaw = -a, r_hip_yaw = +a (each foot turns right relative to the
  torso, so the torso turns left relative to the feet). Turn right: swap
  the signs. The feet twist a little on the floor, so a = 0.5 turns the
  emulated torso by ~0.37 rad.
- squat: hip_pitch = -t, knee = +2t, ankle_pitch = -t keeps the torso
  upright and the feet flat (this is how HOME bends the knees).
- lean the body sideways over the left foot with the feet flat:
  l_hip_roll = -s, r_hip_roll = +s, l_ankle_roll = +s, r_ankle_roll = -s.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

from palro_svc.robot.model import JOINT_NAMES
# load_model stays importable from here for the callers that build the
# emulated robot (tests, benches); it lives with the model in palro_svc.robot.
from palro_svc.robot.palro import HOME, URDF_PATH, load_model  # noqa: F401

ROBOT_NAME = "palro"

# -- colours (rgba): left limbs blue, right limbs red, so a picture or the GUI
# shows at once which side moved.
WHITE = (0.92, 0.92, 0.92, 1.0)
GREY = (0.35, 0.35, 0.38, 1.0)
DARK = (0.08, 0.08, 0.10, 1.0)
BLUE = (0.20, 0.40, 0.90, 1.0)
RED = (0.90, 0.22, 0.20, 1.0)

# Geometric inertia of the smallest links is tiny (~1e-6 kg·m²); a geared
# servo's reflected rotor inertia is larger than that, and a floor keeps the
# 240 Hz solver well conditioned.
INERTIA_FLOOR = 2e-5  # kg·m²


@dataclass(frozen=True)
class Shape:
    kind: str                    # "box" (size = x, y, z), "cylinder" (radius, length, along z), "sphere" (radius,)
    size: tuple[float, ...]      # m
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)  # centre in the link frame, m
    rgba: tuple[float, float, float, float] | None = None  # None: the link's colour
    collide: bool = True         # False: visual only (e.g. the eyes)


@dataclass(frozen=True)
class Link:
    name: str
    mass: float                  # kg; the inertia is that of shapes[0] with this mass
    rgba: tuple[float, float, float, float]
    shapes: tuple[Shape, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class Joint:
    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]  # child frame origin in the parent frame, m
    axis: tuple[int, int, int]
    lower: float                 # rad
    upper: float                 # rad
    velocity: float              # rad/s
    effort: float                # N·m
    damping: float = 0.02        # N·m·s/rad, servo gear losses


# -- dimensions (m). Zero pose: sole at z=0, ankle axes 0.03, knee 0.115, hip
# pitch/roll 0.20, hip yaw 0.225 = torso bottom, torso top 0.33 = head pan,
# head top 0.40.
FOOT = (0.10, 0.06, 0.02)      # flat box: large support polygon for standing
ANKLE_HEIGHT = 0.03            # ankle axes above the sole
SHIN = 0.085
THIGH = 0.085
HIP_YAW_DROP = 0.025           # hip yaw axis to hip roll/pitch axes
HIP_Y = 0.037                  # hip (and foot centre) lateral offset
TORSO = (0.065, 0.10, 0.105)
SHOULDER_Y = 0.058             # shoulder pitch axis from the midline
SHOULDER_Z = 0.035             # above the torso centre
SHOULDER_ROLL_Y = 0.012        # pitch axis to roll axis, outward
UPPER_ARM = 0.07
NECK = 0.015

# Axis limits per joint kind: (lower, upper, velocity, effort). Small
# hobby-servo figures: ~6 rad/s, 1.0-1.5 N·m upper body, 2.0-2.5 N·m legs.
HEAD_PAN = (-1.4, 1.4, 6.5, 1.0)
HEAD_TILT = (-0.6, 0.6, 6.5, 1.0)
SHOULDER_PITCH = (-3.1, 1.0, 6.0, 1.5)
SHOULDER_ROLL = (-0.6, 2.0, 6.0, 1.5)
ELBOW = (0.0, 2.2, 6.0, 1.2)
HIP_YAW = (-0.9, 0.9, 5.5, 1.5)
HIP_ROLL = (-0.3, 0.6, 5.5, 2.5)
HIP_PITCH = (-1.8, 0.6, 5.5, 2.5)
KNEE = (0.0, 2.2, 5.5, 2.5)
ANKLE_PITCH = (-1.0, 1.0, 5.5, 2.5)
ANKLE_ROLL = (-0.5, 0.5, 5.5, 2.0)


def _arm(side: str, sign: int, rgba) -> tuple[list[Link], list[Joint]]:
    s = side
    links = [
        Link(f"{s}_shoulder", 0.025, GREY, (Shape("box", (0.025, 0.02, 0.025)),)),
        Link(f"{s}_upper_arm", 0.06, rgba, (
            Shape("cylinder", (0.014, 0.065), (0.0, 0.0, -0.0325)),)),
        Link(f"{s}_forearm", 0.055, rgba, (
            Shape("cylinder", (0.013, 0.07), (0.0, 0.0, -0.035)),
            Shape("sphere", (0.017,), (0.0, 0.0, -0.078), WHITE),)),
    ]
    joints = [
        Joint(f"{s}_shoulder_pitch", "torso", f"{s}_shoulder",
              (0.0, sign * SHOULDER_Y, SHOULDER_Z), (0, 1, 0), *SHOULDER_PITCH),
        Joint(f"{s}_shoulder_roll", f"{s}_shoulder", f"{s}_upper_arm",
              (0.0, sign * SHOULDER_ROLL_Y, 0.0), (sign, 0, 0), *SHOULDER_ROLL),
        Joint(f"{s}_elbow", f"{s}_upper_arm", f"{s}_forearm",
              (0.0, 0.0, -UPPER_ARM), (0, -1, 0), *ELBOW),
    ]
    return links, joints


def _leg(side: str, sign: int, rgba) -> tuple[list[Link], list[Joint]]:
    s = side
    links = [
        Link(f"{s}_hip_yaw_link", 0.03, GREY, (
            Shape("box", (0.03, 0.03, HIP_YAW_DROP), (0.0, 0.0, -HIP_YAW_DROP / 2)),)),
        Link(f"{s}_hip_roll_link", 0.04, GREY, (Shape("box", (0.035, 0.035, 0.03)),)),
        Link(f"{s}_thigh", 0.09, rgba, (
            Shape("cylinder", (0.018, THIGH), (0.0, 0.0, -THIGH / 2)),)),
        Link(f"{s}_shin", 0.08, rgba, (
            Shape("cylinder", (0.016, SHIN), (0.0, 0.0, -SHIN / 2)),)),
        Link(f"{s}_ankle", 0.03, GREY, (Shape("box", (0.03, 0.03, 0.025)),)),
        # The ankle sits 1 cm behind the foot centre: more toe than heel, as
        # the body leans forward when it moves its arms out in front.
        Link(f"{s}_foot", 0.07, rgba, (
            Shape("box", FOOT, (0.01, 0.0, FOOT[2] / 2 - ANKLE_HEIGHT)),)),
    ]
    joints = [
        Joint(f"{s}_hip_yaw", "torso", f"{s}_hip_yaw_link",
              (0.0, sign * HIP_Y, -TORSO[2] / 2), (0, 0, sign), *HIP_YAW),
        Joint(f"{s}_hip_roll", f"{s}_hip_yaw_link", f"{s}_hip_roll_link",
              (0.0, 0.0, -HIP_YAW_DROP), (sign, 0, 0), *HIP_ROLL),
        Joint(f"{s}_hip_pitch", f"{s}_hip_roll_link", f"{s}_thigh",
              (0.0, 0.0, 0.0), (0, 1, 0), *HIP_PITCH),
        Joint(f"{s}_knee", f"{s}_thigh", f"{s}_shin",
              (0.0, 0.0, -THIGH), (0, 1, 0), *KNEE),
        Joint(f"{s}_ankle_pitch", f"{s}_shin", f"{s}_ankle",
              (0.0, 0.0, -SHIN), (0, 1, 0), *ANKLE_PITCH),
        Joint(f"{s}_ankle_roll", f"{s}_ankle", f"{s}_foot",
              (0.0, 0.0, 0.0), (sign, 0, 0), *ANKLE_ROLL),
    ]
    return links, joints


def robot_table() -> tuple[list[Link], list[Joint]]:
    """All links (torso first) and the 20 joints in canonical order."""
    links = [
        # Battery and electronics: half the mass, low in the body.
        Link("torso", 0.50, WHITE, (Shape("box", TORSO),)),
        Link("neck", 0.02, GREY, (Shape("cylinder", (0.012, NECK), (0.0, 0.0, NECK / 2)),)),
        Link("head", 0.13, WHITE, (
            Shape("sphere", (0.035,), (0.0, 0.0, 0.02)),
            # A dark visor on the face so pictures show where the head looks.
            Shape("box", (0.01, 0.05, 0.018), (0.031, 0.0, 0.024), DARK, collide=False),)),
    ]
    joints = [
        Joint("head_pan", "torso", "neck", (0.0, 0.0, TORSO[2] / 2), (0, 0, 1), *HEAD_PAN),
        Joint("head_tilt", "neck", "head", (0.0, 0.0, NECK), (0, 1, 0), *HEAD_TILT),
    ]
    for part in (_arm("l", 1, BLUE), _arm("r", -1, RED), _leg("l", 1, BLUE), _leg("r", -1, RED)):
        links += part[0]
        joints += part[1]
    return links, joints


# -- URDF text ------------------------------------------------------------------

def _f(x: float) -> str:
    # Fixed formatting so the output is byte-for-byte reproducible.
    s = f"{x:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _v(xs) -> str:
    return " ".join(_f(x) for x in xs)


def inertia(shape: Shape, mass: float) -> tuple[float, float, float]:
    """Principal moments (ixx, iyy, izz) about the shape's centre, kg·m²."""
    if shape.kind == "box":
        x, y, z = shape.size
        moments = (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12)
    elif shape.kind == "cylinder":
        r, h = shape.size
        side = mass * (3 * r * r + h * h) / 12
        moments = (side, side, mass * r * r / 2)
    elif shape.kind == "sphere":
        (r,) = shape.size
        i = 2 * mass * r * r / 5
        moments = (i, i, i)
    else:
        raise ValueError(f"unknown shape kind {shape.kind!r}")
    return tuple(max(m, INERTIA_FLOOR) for m in moments)


def _geometry(shape: Shape) -> str:
    if shape.kind == "box":
        return f'<box size="{_v(shape.size)}"/>'
    if shape.kind == "cylinder":
        return f'<cylinder radius="{_f(shape.size[0])}" length="{_f(shape.size[1])}"/>'
    return f'<sphere radius="{_f(shape.size[0])}"/>'


def _link_xml(link: Link) -> list[str]:
    main = link.shapes[0]
    ixx, iyy, izz = inertia(main, link.mass)
    out = [
        f'  <link name="{link.name}">',
        "    <inertial>",
        f'      <origin xyz="{_v(main.xyz)}" rpy="0 0 0"/>',
        f'      <mass value="{_f(link.mass)}"/>',
        f'      <inertia ixx="{ixx:.6e}" ixy="0" ixz="0" iyy="{iyy:.6e}" iyz="0" izz="{izz:.6e}"/>',
        "    </inertial>",
    ]
    for k, shape in enumerate(link.shapes):
        rgba = shape.rgba or link.rgba
        out += [
            "    <visual>",
            f'      <origin xyz="{_v(shape.xyz)}" rpy="0 0 0"/>',
            f"      <geometry>{_geometry(shape)}</geometry>",
            f'      <material name="{link.name}_{k}"><color rgba="{_v(rgba)}"/></material>',
            "    </visual>",
        ]
    for shape in link.shapes:
        if shape.collide:
            out += [
                "    <collision>",
                f'      <origin xyz="{_v(shape.xyz)}" rpy="0 0 0"/>',
                f"      <geometry>{_geometry(shape)}</geometry>",
                "    </collision>",
            ]
    out.append("  </link>")
    return out


def _joint_xml(j: Joint) -> list[str]:
    return [
        f'  <joint name="{j.name}" type="revolute">',
        f'    <parent link="{j.parent}"/>',
        f'    <child link="{j.child}"/>',
        f'    <origin xyz="{_v(j.xyz)}" rpy="0 0 0"/>',
        f'    <axis xyz="{_v(j.axis)}"/>',
        f'    <limit lower="{_f(j.lower)}" upper="{_f(j.upper)}" velocity="{_f(j.velocity)}" effort="{_f(j.effort)}"/>',
        f'    <dynamics damping="{_f(j.damping)}" friction="0"/>',
        "  </joint>",
    ]


def urdf_text() -> str:
    links, joints = robot_table()
    names = tuple(j.name for j in joints)
    assert names == JOINT_NAMES, "the table must list the joints in canonical order"
    total = sum(link.mass for link in links)
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by `python -m palro_sim.humanoid` from the table in sim/humanoid.py;",
        "     edit the table, not this file. -->",
        f'<robot name="{ROBOT_NAME}">',
        f"  <!-- {len(joints)} revolute joints, {len(links)} links, {_f(total)} kg -->",
    ]
    for link in links:
        lines += _link_xml(link)
    for j in joints:
        lines += _joint_xml(j)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def total_mass() -> float:
    return math.fsum(link.mass for link in robot_table()[0])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path = Path(argv[0]) if argv else URDF_PATH
    path.write_text(urdf_text())
    print(f"wrote {path} ({total_mass():.3f} kg, {len(JOINT_NAMES)} joints)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
