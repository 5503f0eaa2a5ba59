"""The robot interface shared by the emulator and any hardware adapter.

`palro_svc.robot_node` speaks the bus protocol for any `RobotBackend`: the
PyBullet emulator implements it in `sim/`, a hardware adapter implements the
same five methods against its servos and reuses the node (and its safety,
watchdog and modes) unchanged.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from palro_svc.errors import PalroError
from palro_svc.robot import RobotModel


@dataclass
class Measured:
    position: np.ndarray  # (N,) rad
    velocity: np.ndarray  # (N,) rad/s
    effort: np.ndarray    # (N,) N·m
    torso_tilt: float     # rad from vertical; nan when unknown


class RenderUnsupported(PalroError):
    code = "unsupported"


class RobotBackend(ABC):
    """One robot. Called from a single thread (the node's control loop)."""

    model: RobotModel
    # Torso tilt beyond which the robot counts as fallen, rad.
    upright_threshold: float = 0.5

    @abstractmethod
    def read(self) -> Measured:
        """The joints as measured now, in the model's joint order."""

    @abstractmethod
    def command(self, position: np.ndarray) -> None:
        """Send position targets that the node's SafetyFilter already made safe."""

    @abstractmethod
    def set_compliant(self, compliant: bool) -> None:
        """Teach mode: make joints back-drivable (True) or stiff again (False)."""

    @abstractmethod
    def advance(self, dt: float) -> None:
        """Let `dt` seconds of robot time pass. The emulator steps its physics;
        hardware does nothing, as its time passes by itself."""

    def render_png(self, width: int, height: int, yaw: float, pitch: float, distance: float) -> bytes:
        raise RenderUnsupported("this robot backend cannot render images")

    def close(self) -> None:
        pass

    # Emulator-only: whether advance() must be paced against the wall clock
    # by the node (False for hardware, whose time is the wall clock).
    simulated: bool = False
    # The physics step, for backends that have one (s).
    physics_dt: float | None = None
