"""`palro sim`: a robot backend served on the bus by the shared robot node.

The default backend is the PyBullet emulator of a PALRO-class humanoid
(`palro_sim.pybullet_backend.PyBulletBackend`); `--backend` picks another
registered in BACKENDS. The protocol, modes, safety and watchdog are the
shared `palro_svc.robot.node`, exactly what a hardware adapter runs around its
own backend.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable

from palro_svc import bus
from palro_svc.errors import BadRequest
from palro_svc.robot import node as robot_node
from palro_svc.robot.backend import RobotBackend


@dataclass
class SimConfig:
    physics_hz: float = 240.0
    fixed_base: bool = False
    gui: bool = False
    node: robot_node.NodeConfig = None  # type: ignore[assignment]
    # Joints made compliant in teach mode (None: all when the base is fixed,
    # else the head and arms, so the free-standing robot keeps standing).
    teach_joints: list[str] | None = None
    backend: str = "pybullet"

    def __post_init__(self):
        if self.node is None:
            self.node = robot_node.NodeConfig()
        if self.physics_hz < self.node.state_rate_hz:
            raise BadRequest("physics rate must be at least the state rate")
        if self.backend not in BACKENDS:
            raise BadRequest(f"unknown backend {self.backend!r}: use {', '.join(sorted(BACKENDS))}")


def _pybullet(robot: str, config: SimConfig) -> RobotBackend:
    # Imported here so that processes which never simulate never load pybullet.
    from palro_sim.humanoid import load_model
    from palro_sim.pybullet_backend import PyBulletBackend

    return PyBulletBackend(
        load_model(robot),
        physics_hz=config.physics_hz,
        fixed_base=config.fixed_base,
        gui=config.gui,
        teach_joints=config.teach_joints,
    )


def _skeleton(robot: str, config: SimConfig) -> RobotBackend:
    # numpy only: ideal servos, no IMU, no renderer (the adapter example).
    from palro_sim.humanoid import load_model
    from palro_svc.robot.skeleton import SkeletonBackend

    return SkeletonBackend(load_model(robot), control_hz=config.physics_hz)


# name -> factory(robot id, config): the backends `palro sim --backend` can serve.
BACKENDS: dict[str, Callable[[str, SimConfig], RobotBackend]] = {"pybullet": _pybullet, "skeleton": _skeleton}


def run(bus_config: bus.BusConfig, config: SimConfig, stop: threading.Event) -> None:
    backend = BACKENDS[config.backend](bus_config.robot, config)
    try:
        robot_node.run(backend, bus_config, config.node, stop)
    finally:
        backend.close()
