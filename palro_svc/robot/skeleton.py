"""The smallest complete robot backend: numpy only, no simulator, no hardware.

Two uses:

- **The example a hardware author copies.** Each method says what a real
  adapter does in its place (marked `HARDWARE:`). Everything else — the bus,
  the modes, the safety rules, the watchdog, the status — is the shared robot
  node (`palro_svc.robot.node`), which a Python adapter reuses unchanged:

      from palro_svc import bus
      from palro_svc.robot import node
      node.run(MyBackend(...), bus.BusConfig.from_env(), node.NodeConfig(), stop)

- **A fast stand-in for tests** (`palro sim --backend skeleton`): every joint
  is an ideal position servo with a first-order lag, bounded by the joint's
  velocity limit and kept inside its limits. It never falls (there is no
  body), has no IMU (torso tilt unknown) and no camera (no renderer) — it
  exercises the optional parts of the contract from the side a robot without
  them sees.

What the contract asks of a backend is `palro_svc.robot.backend.RobotBackend`;
the bus side is proto/README.md.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from palro_svc.robot.backend import BackendOptions, Measured, RobotBackend
from palro_svc.robot.model import RobotModel
from palro_svc.robot.palro import load_model

# Servo lag: a joint closes its position error with this time constant, the
# order of a hobby servo's (~0.05 s). The node's SafetyFilter already bounds
# the command's speed; the lag is the motor's own.
SERVO_TIME_CONSTANT_S = 0.05
# Nominal proportional torque per rad of error, only to report a plausible
# effort (N·m); clipped to each joint's max_effort.
EFFORT_PER_RAD = 2.0
# A virtual hand (`set_guide`) closes the gap of a compliant joint with this
# time constant (teach mode without a person).
GUIDE_TIME_CONSTANT_S = 0.1


class SkeletonBackend(RobotBackend):
    """Ideal position servos. `model` defaults to the PALRO-class humanoid
    (`palro_svc.robot.palro.load_model`)."""

    # HARDWARE: False. A real robot's time passes by itself; the node then
    # paces its control loop against the wall clock at NodeConfig.control_hz.
    simulated = True

    @classmethod
    def from_options(cls, options: BackendOptions) -> "SkeletonBackend":
        """`palro sim --backend skeleton`: how the registry (the `palro.backends`
        entry point in pyproject.toml) opens this backend. HARDWARE: open the
        servo bus here; `options.rate_hz` is the control rate."""
        return cls(load_model(options.robot_id, backend=options.backend), control_hz=options.rate_hz)

    def __init__(
        self,
        model: RobotModel | None = None,
        *,
        control_hz: float = 200.0,
        start_pose: Sequence[float] | None = None,
        servo_time_constant_s: float = SERVO_TIME_CONSTANT_S,
    ):
        if model is None:
            model = load_model()
        if not control_hz > 0 or not servo_time_constant_s > 0:
            raise ValueError("control_hz and servo_time_constant_s must be > 0")
        self.model = model
        self.physics_dt = 1.0 / float(control_hz)
        self._tau = float(servo_time_constant_s)
        self._lower, self._upper = model.lower, model.upper
        self._vmax, self._effort_max = model.max_velocity, np.array([j.max_effort for j in model.joints])
        pose = model.home if start_pose is None else np.asarray(start_pose, dtype=float)
        if pose.shape != (model.n,):
            raise ValueError(f"start_pose has {pose.shape} values, the robot has {model.n} joints")
        # HARDWARE: read the servos' positions here; never assume a pose.
        self._q = np.clip(pose, self._lower, self._upper)      # (N,) rad
        self._v = np.zeros(model.n)                             # (N,) rad/s
        self._target = self._q.copy()                           # (N,) rad
        self._compliant = False
        self._guide: np.ndarray | None = None
        self._time = 0.0

    # -- the required part of the contract ------------------------------------
    def read(self) -> Measured:
        """HARDWARE: one synchronous read of every servo (position, velocity,
        load), converted to rad, rad/s, N·m, in the model's joint order."""
        effort = np.clip(EFFORT_PER_RAD * (self._target - self._q), -self._effort_max, self._effort_max)
        if self._compliant:
            effort = np.zeros_like(effort)
        # No IMU: the torso tilt is unknown, so the node reports it as unknown
        # (NaN tilt, upright not known) instead of inventing "upright".
        # HARDWARE with an IMU: the angle between the torso's z axis and the
        # vertical, rad.
        return Measured(position=self._q.copy(), velocity=self._v.copy(), effort=effort,
                        torso_tilt=math.nan)

    def command(self, position: np.ndarray) -> None:
        """HARDWARE: write the goal positions to the servos. They are already
        within the limits and velocity-limited by the node's SafetyFilter."""
        target = np.asarray(position, dtype=float)
        if target.shape != (self.model.n,):
            raise ValueError(f"command has {target.shape} values, the robot has {self.model.n} joints")
        self._target = np.clip(target, self._lower, self._upper)

    def set_compliant(self, compliant: bool) -> None:
        """HARDWARE: torque off (back-drivable) for teach mode, torque on
        again after it. The node then resets its command to where the limbs
        were left, so nothing jumps."""
        self._compliant = bool(compliant)
        if compliant:
            self._v[:] = 0.0
        else:
            self._guide = None
            self._target = self._q.copy()

    def advance(self, dt: float) -> None:
        """Let `dt` s pass. HARDWARE: nothing (real time passes by itself)."""
        if dt < 0:
            raise ValueError("dt must not be negative")
        if dt == 0:
            return
        self._time += dt
        if self._compliant:
            # No gravity and no hand: a compliant joint stays where it is,
            # unless the virtual hand pulls it.
            goal = self._guide if self._guide is not None else self._q
            tau = GUIDE_TIME_CONSTANT_S
        else:
            goal, tau = self._target, self._tau
        # Exact first-order step, then the motor's own speed bound; the
        # limits hold for what is reported and for the "physics" alike.
        step = (goal - self._q) * (1.0 - math.exp(-dt / tau))
        step = np.clip(step, -self._vmax * dt, self._vmax * dt)
        q = np.clip(self._q + step, self._lower, self._upper)
        self._v = (q - self._q) / dt
        self._q = q

    # -- optional parts -----------------------------------------------------------
    # render_png is not overridden: this robot has no renderer, and the
    # contract's default answers "unsupported" at once.

    def set_guide(self, position: Sequence[float] | None) -> None:
        """Emulator-only: a virtual demonstrator's hand pulling the compliant
        joints toward `position` (None: hands off). HARDWARE: delete this; a
        person moves the limbs."""
        if position is None:
            self._guide = None
            return
        guide = np.asarray(position, dtype=float)
        if guide.shape != (self.model.n,):
            raise ValueError(f"guide has {guide.shape} values, the robot has {self.model.n} joints")
        if self._compliant:
            self._guide = np.clip(guide, self._lower, self._upper)

    @property
    def sim_time(self) -> float:
        return self._time
