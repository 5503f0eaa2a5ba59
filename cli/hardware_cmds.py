"""`palro robot scan`, `calibrate` and `estop`: servos from the terminal.

scan and calibrate open the serial port themselves (refused while the robot
node has it); estop goes through the bus, so any terminal can stop the robot.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from palro_cli.common import bus_command, cli_errors, console, err_console
from palro_svc import bus as busmod

_PORT = typer.Option("--port", help="the serial port of the servo bus, e.g. /dev/ttyUSB0", envvar="PALRO_DXL_PORT")
_BAUD = typer.Option("--baud", help="baud rate (default: the joint map's)", envvar="PALRO_DXL_BAUD")
_MAP = typer.Option("--joint-map", help="the joint map (TOML; default: this robot's calibrated map, else the "
                    "shipped OP3-order one)", envvar="PALRO_DXL_JOINT_MAP")
_ROBOT = typer.Option("--robot", help="robot id: whose calibrated map (env PALRO_ROBOT; default r1)",
                      envvar="PALRO_ROBOT")


@cli_errors
def scan(
    port: Annotated[str, _PORT],
    baud: Annotated[int, _BAUD] = 0,
    ids: Annotated[str, typer.Option(help="ids to ping, e.g. 1-20 or 0-252 (default: the map's)")] = "",
    joint_map: Annotated[Optional[Path], _MAP] = None,
    robot: Annotated[str, _ROBOT] = "r1",
) -> None:
    """Ping the servos on a port: model, firmware, return delay, torque, errors; what answered and what did not."""
    from palro_svc.robot.dynamixel import tools

    jmap = tools.load_map(joint_map, robot)
    wanted = tools.parse_ids(ids) if ids else sorted(jmap.ids)
    rows = tools.scan(port, baud or jmap.baudrate, wanted, jmap)
    table = Table(title=f"servos on {port} at {baud or jmap.baudrate} baud (map: {jmap.path.name})")
    for col in ("id", "joint", "answered", "model", "firmware", "return delay", "torque", "hardware error"):
        table.add_column(col, justify="right" if col in ("id", "firmware", "return delay") else "left")
    for r in rows:
        model = r.model if r.model_ok else f"[red]{r.model} (map: another)[/]"
        table.add_row(str(r.id), r.joint or "-", "[green]yes[/]" if r.answered else "[red]no[/]", model,
                      str(r.firmware) if r.answered else "", f"{r.return_delay_us} µs" if r.return_delay_us >= 0 else "",
                      "" if r.torque is None else ("on" if r.torque else "off"),
                      f"[red]{r.hardware_error}[/]" if r.hardware_error else "")
    console.print(table)
    answered = sum(r.answered for r in rows)
    console.print(f"{answered} of {len(rows)} answered", highlight=False)


@cli_errors
def calibrate(
    port: Annotated[str, _PORT],
    baud: Annotated[int, _BAUD] = 0,
    joint_map: Annotated[Optional[Path], _MAP] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="where to write the calibrated map (default: "
                                                "--joint-map if given, else this robot's map in the data folder)")
                   ] = None,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="do not wait for Enter: the robot is in its zero pose")
                   ] = False,
    robot: Annotated[str, _ROBOT] = "r1",
) -> None:
    """Torque off; hold the robot in its zero pose (every joint at 0 rad), press Enter: the zero offsets are
    written to the joint map (atomically: the old map or the new one, never half of one)."""
    from palro_svc.robot.dynamixel import joint_map as jm
    from palro_svc.robot.dynamixel import tools

    jmap = tools.load_map(joint_map, robot)
    target = out or joint_map or jm.default_path(robot)

    def ready() -> None:
        err_console.print("torque off on every servo. Hold the robot in its zero pose (arms straight down, legs "
                          "straight, head forward: every joint at 0 rad)" + ("" if yes else ", then press Enter"))
        if not yes:
            input()

    calibrated, offsets = tools.calibrate(port, baud or jmap.baudrate, jmap, Path(target), ready)
    table = Table(title=f"zero offsets written to {target}")
    table.add_column("joint")
    table.add_column("id", justify="right")
    table.add_column("zero offset (ticks)", justify="right")
    for j in calibrated.joints:
        table.add_row(j.joint, str(j.id), f"{offsets[j.joint]:+d}")
    console.print(table)
    console.print("the torque stays off; `palro sim --backend dynamixel` holds the pose it finds", highlight=False)


@bus_command
def estop(
    timeout: Annotated[float, typer.Option(help="give up after this many seconds")] = 2.0,
    *, bus: busmod.BusConfig,
) -> None:
    """Emergency stop: every servo's torque off at once, through the bus; latched until a mode is set."""
    from palro.v1 import common_pb2, robot_pb2
    from palro_svc.bus.keys import RobotKeys

    with busmod.open_session(bus) as session:
        status = busmod.call(session, RobotKeys(bus.robot).estop, common_pb2.Empty(), robot_pb2.RobotStatus,
                             timeout, service="sim")
    console.print(f"robot {bus.robot}: estop, every servo's torque off"
                  f"{' (estopped)' if status.estopped else ''}; `palro robot mode hold` ends it", highlight=False)
    for f in status.faults:
        console.print(f"  fault: {f.message}", highlight=False)
