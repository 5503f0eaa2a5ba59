"""Target safety shared by the emulator, any hardware adapter and the generator.

Plain numpy, no simulator and no bus: a joint is never commanded past its
limits or faster than its velocity limit, and a malformed target is refused
whole rather than partly applied.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from palro_svc.errors import BadRequest


class TargetRejected(BadRequest):
    """A target that is refused whole (wrong length, NaN or Inf)."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def validate_target(position: Sequence[float], n_joints: int) -> np.ndarray:
    """The target as an array, or TargetRejected."""
    if len(position) != n_joints:
        raise TargetRejected(
            "wrong_length", f"target has {len(position)} values, the robot has {n_joints} joints"
        )
    arr = np.asarray(position, dtype=float)
    bad = ~np.isfinite(arr)
    if bad.any():
        raise TargetRejected("not_finite", f"target has NaN/Inf at joint index {int(np.argmax(bad))}")
    return arr


class SafetyFilter:
    """Turns goal poses into motor commands that respect limits and speeds.

    `set_goal` clamps a goal into the joint limits; each `step(dt)` moves the
    command toward the goal by at most `max_velocity * dt` per joint. The
    command therefore never jumps, whatever the goals do.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, max_velocity: np.ndarray):
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.max_velocity = np.asarray(max_velocity, dtype=float)
        if np.any(self.max_velocity <= 0) or np.any(self.upper < self.lower):
            raise ValueError("velocity limits must be positive and lower <= upper")
        self.command = np.clip(np.zeros_like(self.lower), self.lower, self.upper)
        self.goal = self.command.copy()

    def clamp(self, pose: np.ndarray) -> tuple[np.ndarray, bool]:
        clamped = np.clip(pose, self.lower, self.upper)
        return clamped, bool(np.any(clamped != pose))

    def reset(self, pose: np.ndarray) -> None:
        """Command and goal both at `pose` (clamped): no motion."""
        self.command, _ = self.clamp(np.asarray(pose, dtype=float))
        self.goal = self.command.copy()

    def hold(self) -> None:
        """Stop where the command is now."""
        self.goal = self.command.copy()

    def set_goal(self, pose: np.ndarray) -> bool:
        """Returns True when the goal had to be clamped into the limits."""
        self.goal, clamped = self.clamp(np.asarray(pose, dtype=float))
        return clamped

    def step(self, dt: float) -> np.ndarray:
        max_step = self.max_velocity * dt
        delta = np.clip(self.goal - self.command, -max_step, max_step)
        self.command = np.clip(self.command + delta, self.lower, self.upper)
        return self.command
