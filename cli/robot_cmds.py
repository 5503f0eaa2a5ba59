"""`palro status` and `palro robot ...`: the robot from the terminal."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.live import Live
from rich.table import Table
from rich.console import Group
from rich.text import Text

from palro_cli.common import bus_command, console
from palro.v1 import robot_pb2
from palro_svc import bus as busmod
from palro_svc.errors import BadRequest
from palro_svc.bus.keys import RobotKeys, service_from_alive_key
from palro_svc.robot.node import MODE_NAMES
from palro_svc.robot.posture import upright_of

robot_app = typer.Typer(help="Command the robot through the bus.", no_args_is_help=True)


def _parse_pose(items: list[str]) -> dict[str, float]:
    pose: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise BadRequest(f"expected JOINT=RAD, got {item!r}")
        try:
            pose[name.strip()] = float(value)
        except ValueError:
            raise BadRequest(f"{name}: {value!r} is not a number of radians") from None
    return pose


@robot_app.command("mode")
@bus_command
def robot_mode(
    mode: Annotated[str, typer.Argument(help="hold, follow or teach; omit to read the mode")] = "",
    *, bus: busmod.BusConfig,
) -> None:
    """Get or set the robot's mode."""
    from palro_svc.robot.client import RobotClient

    with busmod.open_session(bus) as session, RobotClient(session, bus.robot) as robot:
        console.print(robot.mode(mode or None))


@robot_app.command("pose")
@bus_command
def robot_pose(
    pose: Annotated[list[str], typer.Argument(help="JOINT=RAD ..., e.g. l_shoulder_pitch=-1.2")],
    timeout: Annotated[float, typer.Option(help="give up after this many seconds")] = 10.0,
    *, bus: busmod.BusConfig,
) -> None:
    """Move joints to the given angles (rad); the other joints keep their place."""
    from palro_svc.robot.client import RobotClient

    goal = _parse_pose(pose)
    with busmod.open_session(bus) as session, RobotClient(session, bus.robot) as robot:
        reached = robot.move_to(goal, timeout=timeout)
        model = robot.model()
        for name, value in goal.items():
            console.print(f"{name}: {reached[model.index(name)]:+.3f} rad (asked {value:+.3f})")


@robot_app.command("render")
@bus_command
def robot_render(
    out: Annotated[Path, typer.Argument(help="PNG file to write")],
    width: int = 640, height: int = 480, yaw: float = 30.0, pitch: float = -15.0, distance: float = 1.0,
    *, bus: busmod.BusConfig,
) -> None:
    """Render the emulated robot to a PNG (headless TinyRenderer)."""
    from palro_svc.robot.client import RobotClient
    from palro_cli.common import write_output

    with busmod.open_session(bus) as session, RobotClient(session, bus.robot) as robot:
        write_output(out, robot.render(width, height, yaw, pitch, distance))
    console.print(f"wrote {out}")


def _status_view(alive, model, state, rate, status) -> Group:
    services = Table(title="services alive", expand=False)
    services.add_column("robot")
    services.add_column("service")
    for key in alive:
        parsed = service_from_alive_key(key)
        if parsed:
            services.add_row(parsed[0] or "-", parsed[1])
    head = Text()
    if status is not None:
        head.append(f"mode {MODE_NAMES.get(status.mode, '?')}  ", style="bold")
        up = upright_of(status)
        if up is None:  # no IMU: neither "FALLEN" (NaN) nor a made-up "upright"
            head.append("upright unknown (no torso tilt)", style="yellow")
        else:
            head.append("upright" if up else "FALLEN", style="green" if up else "bold red")
            head.append(f"  tilt {np.degrees(status.torso_tilt):.1f}°")
        head.append(f"  targets {status.targets_accepted} ok / "
                    f"{status.targets_rejected} refused  rtf {status.realtime_factor:.2f}")
        if status.watchdog_holding:
            head.append("  watchdog holding", style="yellow")
        if status.estopped:
            head.append("  ESTOP (torque off; set a mode to end it)", style="bold red")
        for fault in status.faults:  # a servo bus's faults (proto/README.md, RobotStatus)
            head.append(f"\nfault: {fault.message}", style="red")
    head.append(f"\nstate rate {rate:.1f} Hz")
    joints = Table(title="joints", expand=False)
    for col in ("joint", "position", "lower", "upper", "vmax"):
        joints.add_column(col, justify="right" if col != "joint" else "left")
    if model is not None:
        pos = state.position if state is not None else [float("nan")] * model.n
        for j, p in zip(model.joints, pos):
            near = min(p - j.lower, j.upper - p) < 0.05
            joints.add_row(j.name, Text(f"{p:+.3f}", style="yellow" if near else ""),
                           f"{j.lower:+.2f}", f"{j.upper:+.2f}", f"{j.max_velocity:.1f}")
    return Group(services, head, joints)


@bus_command
def status(
    once: Annotated[bool, typer.Option("--once", help="print one snapshot and exit")] = False,
    *, bus: busmod.BusConfig,
) -> None:
    """A live view: services alive, the state rate, the joints and their limits."""
    from palro_svc.robot.client import RobotClient

    keys = RobotKeys(bus.robot)
    with busmod.open_session(bus) as session, RobotClient(session, bus.robot) as robot:
        states = robot.watch_states()
        status_latest, sub = busmod.subscribe_latest(session, keys.status, robot_pb2.RobotStatus)
        try:
            model = robot.model(timeout=2.0)
        except Exception:
            model = None  # no robot: still show which services are up
        def snapshot(window: float):
            c0 = states.count
            time.sleep(window)
            rate = (states.count - c0) / window
            return _status_view(busmod.alive_keys(session), model, states.peek(), rate, status_latest.peek())
        if once:
            console.print(snapshot(1.0))
            return
        with Live(snapshot(0.5), console=console, refresh_per_second=4) as live:
            while True:
                live.update(snapshot(0.5))


# Servo-bus commands (palro_cli.hardware_cmds): scan and calibrate open the port, estop goes through the bus.
from palro_cli import hardware_cmds  # noqa: E402  (after robot_app exists)

robot_app.command("scan")(hardware_cmds.scan)
robot_app.command("calibrate")(hardware_cmds.calibrate)
robot_app.command("estop")(hardware_cmds.estop)
