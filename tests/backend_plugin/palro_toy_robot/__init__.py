"""A pan-tilt head of two ideal servos: the smallest robot that is not a PALRO.

Written against palro_svc.robot.backend alone, as a hardware author would:
its own joints and URDF, the four required methods, and `from_options`,
which the `palro.backends` entry point in pyproject.toml names.
"""

from __future__ import annotations

import math

import numpy as np

from palro_svc.robot.backend import BackendOptions, Measured, RobotBackend
from palro_svc.robot.model import RobotModel

JOINTS = ("pan", "tilt")
URDF = """<?xml version="1.0"?>
<robot name="pan_tilt">
  <link name="base"/><link name="yoke"/><link name="camera"/>
  <joint name="pan" type="revolute">
    <parent link="base"/><child link="yoke"/><axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" velocity="3.0" effort="0.5"/>
  </joint>
  <joint name="tilt" type="revolute">
    <parent link="yoke"/><child link="camera"/><axis xyz="0 1 0"/>
    <limit lower="-0.8" upper="0.8" velocity="3.0" effort="0.5"/>
  </joint>
</robot>
"""


class PanTiltBackend(RobotBackend):
    simulated = True  # its time is advance()'s, paced by the node

    @classmethod
    def from_options(cls, options: BackendOptions) -> "PanTiltBackend":
        model = RobotModel.from_urdf(URDF, options.robot_id, order=JOINTS, backend=options.backend)
        return cls(model, options.rate_hz)

    def __init__(self, model: RobotModel, rate_hz: float):
        self.model = model
        self.physics_dt = 1.0 / rate_hz
        self._q = model.home.copy()       # (2,) rad
        self._v = np.zeros(model.n)       # (2,) rad/s
        self._target = self._q.copy()
        self._compliant = False

    def read(self) -> Measured:
        return Measured(self._q.copy(), self._v.copy(), np.zeros(self.model.n), math.nan)

    def command(self, position: np.ndarray) -> None:
        self._target = np.clip(np.asarray(position, dtype=float), self.model.lower, self.model.upper)

    def set_compliant(self, compliant: bool) -> None:
        self._compliant = compliant
        self._target = self._q.copy()

    def advance(self, dt: float) -> None:
        if self._compliant or dt <= 0:
            self._v[:] = 0.0
            return
        step = np.clip(self._target - self._q, -self.model.max_velocity * dt, self.model.max_velocity * dt)
        self._q = self._q + step
        self._v = step / dt
