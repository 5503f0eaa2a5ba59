"""The robot model every palro process agrees on: joints, limits, home pose.

The emulator reads it from its URDF; any other process gets it over the bus
(`palro/<robot>/description`) and rebuilds it with `RobotModel.from_description`.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from palro.v1 import robot_pb2
from palro_svc.errors import BadRequest

# The 20 joints of a PALRO-class humanoid, in the canonical order that every
# JointState and JointTarget array follows.
JOINT_NAMES: tuple[str, ...] = (
    "head_pan", "head_tilt",
    "l_shoulder_pitch", "l_shoulder_roll", "l_elbow",
    "r_shoulder_pitch", "r_shoulder_roll", "r_elbow",
    "l_hip_yaw", "l_hip_roll", "l_hip_pitch", "l_knee", "l_ankle_pitch", "l_ankle_roll",
    "r_hip_yaw", "r_hip_roll", "r_hip_pitch", "r_knee", "r_ankle_pitch", "r_ankle_roll",
)


@dataclass(frozen=True)
class JointSpec:
    name: str
    lower: float         # rad
    upper: float         # rad
    max_velocity: float  # rad/s
    max_effort: float    # N·m
    home: float = 0.0    # rad


@dataclass(frozen=True)
class RobotModel:
    robot_id: str
    joints: tuple[JointSpec, ...]
    urdf: str = ""
    state_rate_hz: float = 100.0
    backend: str = ""

    # -- construction -----------------------------------------------------
    @classmethod
    def from_urdf(
        cls,
        urdf: str,
        robot_id: str,
        order: Sequence[str] = JOINT_NAMES,
        home: Mapping[str, float] | None = None,
        **kw,
    ) -> "RobotModel":
        """Joint limits from the URDF's `<limit>` elements, in `order`."""
        root = ET.fromstring(urdf)
        found: dict[str, JointSpec] = {}
        for j in root.iter("joint"):
            if j.get("type") not in ("revolute", "continuous"):
                continue
            lim = j.find("limit")
            if lim is None:
                raise BadRequest(f"URDF joint {j.get('name')} has no <limit>")
            name = j.get("name")
            found[name] = JointSpec(
                name=name,
                lower=float(lim.get("lower", "0")),
                upper=float(lim.get("upper", "0")),
                max_velocity=float(lim.get("velocity", "0")),
                max_effort=float(lim.get("effort", "0")),
                home=float((home or {}).get(name, 0.0)),
            )
        missing = [n for n in order if n not in found]
        if missing:
            raise BadRequest(f"URDF lacks joints: {', '.join(missing)}")
        return cls(robot_id=robot_id, joints=tuple(found[n] for n in order), urdf=urdf, **kw)

    @classmethod
    def from_description(cls, msg: robot_pb2.RobotDescription) -> "RobotModel":
        return cls(
            robot_id=msg.robot_id,
            joints=tuple(
                JointSpec(j.name, j.lower, j.upper, j.max_velocity, j.max_effort, j.home)
                for j in msg.joints
            ),
            urdf=msg.urdf,
            state_rate_hz=msg.state_rate_hz,
            backend=msg.backend,
        )

    def to_description(self) -> robot_pb2.RobotDescription:
        return robot_pb2.RobotDescription(
            robot_id=self.robot_id,
            joints=[
                robot_pb2.Joint(
                    name=j.name, lower=j.lower, upper=j.upper,
                    max_velocity=j.max_velocity, max_effort=j.max_effort, home=j.home,
                )
                for j in self.joints
            ],
            urdf=self.urdf,
            state_rate_hz=self.state_rate_hz,
            backend=self.backend,
        )

    # -- views ----------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints])

    @property
    def max_velocity(self) -> np.ndarray:
        return np.array([j.max_velocity for j in self.joints])

    @property
    def home(self) -> np.ndarray:
        return np.array([j.home for j in self.joints])

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise BadRequest(
                f"unknown joint {name!r}; joints are: {', '.join(self.names)}"
            ) from None

    def indices(self, names: Sequence[str]) -> list[int]:
        return [self.index(n) for n in names]

    def check_within_limits(self, name: str, value: float) -> None:
        j = self.joints[self.index(name)]
        if not np.isfinite(value) or not (j.lower <= value <= j.upper):
            raise BadRequest(
                f"{name}={value:g} rad is outside its limits [{j.lower:g}, {j.upper:g}]"
            )
