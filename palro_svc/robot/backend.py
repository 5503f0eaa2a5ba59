"""The robot contract: one class that the emulator and any hardware adapter implement.

`palro_svc.robot.node` speaks the bus protocol (modes, safety, watchdog,
states, status) for any `RobotBackend`. The PyBullet emulator
(`palro_sim.pybullet_backend`) and the numpy skeleton
(`palro_svc.robot.skeleton`) implement it; a hardware adapter implements the
four required methods against its servos and reuses the node unchanged.

Everything an adapter must or may provide is declared here:
- attributes, set by the adapter's constructor or as class attributes;
- required methods (abstract): `read`, `command`, `set_compliant`, `advance`;
- optional methods, whose default raises `Unsupported`: `render_png`,
  `set_guide`; and `close`, whose default does nothing. The node asks
  `supports(name)` before offering an optional capability on the bus.
- optional methods with a working default: `faults` (none), `estop`
  (compliant, as in teach), `clear_faults` (nothing).

`palro sim --backend NAME` finds backends by name in the `palro.backends`
entry point group (`palro_svc.robot.registry`): each names a callable that
takes the `BackendOptions` below and returns a `RobotBackend`.
"""

from __future__ import annotations

import os
import typing
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Mapping

import numpy as np

from palro_svc.errors import Unsupported
from palro_svc.robot.model import RobotModel


@dataclass
class Measured:
    position: np.ndarray  # (N,) rad
    velocity: np.ndarray  # (N,) rad/s
    effort: np.ndarray    # (N,) N·m
    torso_tilt: float     # rad from vertical; nan when the robot has no IMU


@dataclass(frozen=True)
class BackendOptions:
    """What `palro sim` tells the backend it opens; each backend takes what
    applies to it (hardware ignores `gui`, the skeleton `fixed_base`)."""

    robot_id: str
    # The name the backend is registered under, for RobotModel.backend.
    backend: str
    # The physics rate of an emulator, or the control rate of an adapter, Hz.
    rate_hz: float = 240.0
    # Emulators: the torso pinned in the air, and a window to watch.
    fixed_base: bool = False
    gui: bool = False
    # Joints made compliant in teach mode (None: the backend's default).
    teach_joints: tuple[str, ...] | None = None
    # The backend's own settings, KEY -> text (`palro sim --backend-option
    # KEY=VALUE`): a serial port, a baud rate, a map file. Each backend reads
    # them with `typed_settings`, which refuses an unknown key or a bad value.
    settings: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class ServoFault:
    """Why one servo is not doing what it is told (`RobotBackend.faults`)."""

    joint: str        # the palro joint it drives
    servo: int        # its id on the bus
    # no_answer, crc, hardware_error, out_of_limit, port (see proto/README.md, RobotStatus)
    kind: str
    message: str      # one line for a person: "servo 5 (r_elbow): overload"
    since_ns: int     # wall clock when it began


def typed_settings(cls, settings: Mapping[str, str], env_prefix: str = ""):
    """An instance of the dataclass `cls` from text settings: each field is
    KEY (its name, `_` or `-`) from `settings`, else the environment variable
    `env_prefix + NAME` (upper case), else its default; converted to the
    field's type (str, int, float, bool, Path). ValueError in one line on an
    unknown key or a value that does not convert."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    given = {k.strip().replace("-", "_"): v for k, v in settings.items()}
    unknown = sorted(set(given) - names)
    if unknown:
        raise ValueError(f"unknown option {unknown[0]!r} (use {', '.join(sorted(n.replace('_', '-') for n in names))})")
    values = {}
    for f in fields(cls):
        text = given.get(f.name)
        if text is None and env_prefix:
            text = os.environ.get(env_prefix + f.name.upper())
        if text is None:
            continue
        kind = hints[f.name]
        kind = next((a for a in typing.get_args(kind) if a is not type(None)), kind)  # Optional[X] -> X
        key = f.name.replace("_", "-")
        try:
            if kind is bool:
                if text.lower() not in ("1", "0", "true", "false", "yes", "no"):
                    raise ValueError
                values[f.name] = text.lower() in ("1", "true", "yes")
            elif kind is int:
                values[f.name] = int(text, 0)
            elif kind is float:
                values[f.name] = float(text)
            elif kind is Path:
                values[f.name] = Path(text)
            else:
                values[f.name] = str(text)
        except ValueError:
            raise ValueError(f"option {key}={text!r} is not a{'n' if kind is int else ''} {kind.__name__}") from None
    return cls(**values)


class RenderUnsupported(Unsupported):
    """This robot (or this machine) cannot render images."""


OPTIONAL = ("render_png", "set_guide")


class RobotBackend(ABC):
    """One robot. Called from a single thread (the node's control loop),
    except `render_png` (see there)."""

    # -- attributes ----------------------------------------------------------
    # The joints, limits and URDF (`RobotModel`); limits of every target come from here.
    model: RobotModel
    # Torso tilt beyond which the robot counts as fallen, rad.
    upright_threshold: float = 0.5
    # Emulators: advance() simulates time, so the node paces it against the wall
    # clock (False for hardware, whose time is the wall clock).
    simulated: bool = False
    # The physics step, for backends that have one (s); else the node's control rate.
    physics_dt: float | None = None

    # -- required ------------------------------------------------------------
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

    # -- optional --------------------------------------------------------------
    def render_png(self, width: int, height: int, yaw: float, pitch: float, distance: float) -> bytes:
        """A PNG of the robot seen from a camera orbiting its torso (degrees, metres).

        Called on a thread of its own while the control loop runs (never on
        the loop: a render may take a second, control must not wait), one
        call at a time: draw from state that is safe to read there. The
        emulator renders a snapshot of its last physics step in a separate
        process."""
        raise RenderUnsupported("this robot has no renderer")

    def set_guide(self, position: np.ndarray | None) -> None:
        """Teach mode on an emulator: where a virtual demonstrator's hand pulls
        the compliant joints (None lets go). Hardware is moved by a real hand."""
        raise Unsupported("this robot has no virtual demonstrator")

    def close(self) -> None:
        """Release the robot (servos off or holding, connections closed)."""

    def faults(self) -> list[ServoFault]:
        """The servos that are not doing what they are told, now (empty: all
        well). The node holds the pose while any is listed and publishes them
        in RobotStatus. Called every control step: return a kept list, never
        ask the bus here. Default: a robot that knows of no faults."""
        return []

    def estop(self) -> None:
        """Emergency stop: torque off on every servo at once (`palro robot
        estop`). The node calls it ahead of any other work and latches it
        until the operator sets a mode, which calls `set_compliant(False)`
        (and `set_compliant(True)` again for teach) to undo it. Default:
        `set_compliant(True)`, the robot's teach compliance (every joint of
        the skeleton; the emulator's teach joints)."""
        self.set_compliant(True)

    def clear_faults(self) -> None:
        """The operator set a mode: recover the faults that need a person
        (a servo that shut itself down: reboot it). Default: nothing."""

    def supports(self, name: str) -> bool:
        """Whether an optional method of OPTIONAL is implemented by this backend."""
        if name not in OPTIONAL:
            raise ValueError(f"{name!r} is not an optional backend method")
        return getattr(type(self), name) is not getattr(RobotBackend, name)
