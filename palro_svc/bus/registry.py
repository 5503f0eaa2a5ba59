"""The services of the bus, declared once (bus/service.py runs them).

Each entry says what a service is: its name (its role in the secure profile,
bus/secure.py ROLES, and its liveliness name), whether there is one per
robot or one for the whole bus, the `palro` command that starts it, and
whether `palro up` and `palro demo` start it. The launcher, the demo, `palro
up`, `palro health`, the secure profile and the compose test read it here, so
adding a service is one line (docs/layout.md, "How to add a service").
Pure data: it imports nothing of the bus but its keys, so the secure profile
can read it without a cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

from palro_svc.bus.keys import RobotKeys, alive_global


@dataclass(frozen=True)
class ServiceSpec:
    name: str            # its role in the secure profile and its liveliness name
    summary: str
    robot_bound: bool    # one per robot (palro/<robot>/alive/NAME) or bus-wide (palro/alive/NAME)
    command: str = ""    # `palro COMMAND` starts it (default: the name)
    in_stack: bool = False  # `palro up` and `palro demo` start it

    @property
    def cli(self) -> str:
        return self.command or self.name

    def alive_key(self, robot: str) -> str:
        return RobotKeys(robot).alive(self.name) if self.robot_bound else alive_global(self.name)


# Every service, in the order a stack starts them (the router comes first
# and is not a service of the bus: it is the bus).
SERVICES: dict[str, ServiceSpec] = {s.name: s for s in (
    ServiceSpec("sim", "the robot: the emulator or a hardware adapter", True, in_stack=True),
    ServiceSpec("recorder", "records joint states into takes, serves the take store", True, in_stack=True),
    ServiceSpec("trainer", "trains RNNPB models from takes, serves the model store", False, in_stack=True),
    ServiceSpec("generator", "plays primitives: the joint-target stream", True, in_stack=True),
    ServiceSpec("coordinator", "Q-learning over primitives from good/bad", True, in_stack=True),
    ServiceSpec("listener", "the voice listener: spoken rewards and instructions", True, command="listen"),
    ServiceSpec("instructor", "the simulated instructor: watches the robot, sends good/bad", True),
    ServiceSpec("viewer", "the live 3D view in a browser: reads everything, commands nothing", True,
                command="view"),
)}


def stack_services() -> list[str]:
    """The services `palro up` and `palro demo` start, in order."""
    return [s.name for s in SERVICES.values() if s.in_stack]


def running_hint(service: str) -> str:
    """How a person starts `service`, for "nobody answers" messages."""
    spec = SERVICES.get(service)
    return f"is `palro {spec.cli if spec else service}` running?"
