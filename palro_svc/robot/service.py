"""`palro sim`: a robot backend served on the bus by the shared robot node.

The default backend is the PyBullet emulator of a PALRO-class humanoid
(`palro_sim.pybullet_backend.PyBulletBackend`); `--backend` picks any other
registered in the `palro.backends` entry point group (`palro_svc.robot.registry`),
from palro or from another installed package. The protocol, modes, safety and
watchdog are the shared `palro_svc.robot.node`, exactly what a hardware
adapter runs around its own backend.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from palro_svc import bus
from palro_svc.errors import BadRequest
from palro_svc.robot import node as robot_node
from palro_svc.robot import registry
from palro_svc.robot.backend import BackendOptions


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
    # The backend's own settings (`--backend-option KEY=VALUE`): a port, a map file.
    backend_settings: dict[str, str] | None = None

    def __post_init__(self):
        if self.node is None:
            self.node = robot_node.NodeConfig()
        if self.physics_hz < self.node.state_rate_hz:
            raise BadRequest("physics rate must be at least the state rate")
        registry.check(self.backend)

    def options(self, robot_id: str) -> BackendOptions:
        teach = None if self.teach_joints is None else tuple(self.teach_joints)
        return BackendOptions(robot_id=robot_id, backend=self.backend, rate_hz=self.physics_hz,
                              fixed_base=self.fixed_base, gui=self.gui, teach_joints=teach,
                              settings=dict(self.backend_settings or {}))


def run(bus_config: bus.BusConfig, config: SimConfig, stop: threading.Event) -> None:
    backend = registry.open_backend(config.options(bus_config.robot))
    try:
        robot_node.run(backend, bus_config, config.node, stop)
    finally:
        backend.close()
