"""`palro demo`: the main job, end to end, on a local stack.

Starts a router and the services as separate processes (or joins a running
stack with --connect), drives them only through the bus, writes a report
folder, and stops every process it started — also on Ctrl-C.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from palro_svc import bus
from palro_svc.launcher import LocalStack
from palro_svc.robot_client import RobotClient
from palro_svc.store_io import atomic_write_bytes, atomic_write_text

log = logging.getLogger("palro.demo")


@dataclass
class DemoConfig:
    out: Path = Path("demo-report")
    # Join this running stack instead of starting one (its endpoints).
    connect: list[str] | None = None
    robot: str = "r1"


def _scripted_wave(robot: RobotClient, seconds: float = 3.0, rate_hz: float = 50.0) -> float:
    """Wave the right arm; returns the largest tracking error seen (rad)."""
    model = robot.model()
    start = np.array(robot.wait_state().position)
    sp, el = model.index("r_shoulder_roll"), model.index("r_elbow")
    robot.mode("follow")
    worst = 0.0
    t0 = time.monotonic()
    n = int(seconds * rate_hz)
    for i in range(n):
        t = i / rate_hz
        ramp = min(1.0, t / 0.8)
        pose = start.copy()
        pose[sp] = start[sp] + ramp * 1.2
        pose[el] = start[el] + ramp * (0.6 + 0.5 * math.sin(2 * math.pi * 1.5 * t))
        robot.send_target(pose)
        while time.monotonic() < t0 + (i + 1) / rate_hz:
            time.sleep(0.001)
        if t > 1.0:
            worst = max(worst, abs(robot.states.peek().position[sp] - pose[sp]))
    robot.mode("hold")
    return worst


def run(config: DemoConfig) -> Path:
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    join = bool(config.connect)
    bcfg = bus.BusConfig(mode="client", connect=list(config.connect or []), robot=config.robot)
    with LocalStack(out / "logs", bcfg, start_router=not join) as stack:
        if not join:
            stack.start("sim", "--robot", config.robot)
        with bus.open_session(stack.bus_config) as session, RobotClient(session, config.robot, "demo") as robot:
            if not join:
                stack.wait_alive(session, ["sim"])
            robot.model(timeout=15)
            robot.wait_state(10)
            worst = _scripted_wave(robot)
            png = robot.render(800, 600)
            atomic_write_bytes(out / "robot.png", png)
    summary = (
        "# palro demo\n\n"
        "| step | result |\n|---|---|\n"
        f"| scripted wave, worst tracking error of r_shoulder_roll | {worst:.3f} rad |\n"
        "| picture | robot.png |\n"
    )
    atomic_write_text(out / "summary.md", summary)
    return out
