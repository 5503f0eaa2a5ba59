"""`palro sim`: the PyBullet emulator of a PALRO-class humanoid on the bus.

The physics is `sim.pybullet_backend.PyBulletBackend`; the protocol, modes,
safety and watchdog are the shared `palro_svc.robot_node`, exactly what a
hardware adapter would run around its own backend.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from palro_svc import bus, robot_node


@dataclass
class SimConfig:
    physics_hz: float = 240.0
    fixed_base: bool = False
    gui: bool = False
    node: robot_node.NodeConfig = None  # type: ignore[assignment]
    # Joints made compliant in teach mode (None: all when the base is fixed,
    # else the head and arms, so the free-standing robot keeps standing).
    teach_joints: list[str] | None = None

    def __post_init__(self):
        if self.node is None:
            self.node = robot_node.NodeConfig()
        if self.physics_hz < self.node.state_rate_hz:
            raise ValueError("physics rate must be at least the state rate")


def run(bus_config: bus.BusConfig, config: SimConfig, stop: threading.Event) -> None:
    # Imported here so that processes which never simulate never load pybullet.
    from sim.humanoid import load_model
    from sim.pybullet_backend import PyBulletBackend

    backend = PyBulletBackend(
        load_model(bus_config.robot),
        physics_hz=config.physics_hz,
        fixed_base=config.fixed_base,
        gui=config.gui,
        teach_joints=config.teach_joints,
    )
    try:
        robot_node.run(backend, bus_config, config.node, stop)
    finally:
        backend.close()
