"""`palro takes ...`: the demonstration store, through the recorder on the bus."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.table import Table

from palro_cli.common import bus_command, console
from palro_cli.view_cmds import take_view
from palro_svc import bus as busmod
from palro_svc.errors import BadRequest

takes_app = typer.Typer(help="List, inspect, import, export and plot demonstrations.", no_args_is_help=True)
takes_app.command("view")(take_view)


def _client(session, bus):
    from palro_svc.recorder.client import TakesClient

    return TakesClient(session, bus.robot)


def _method(meta) -> str:
    from palro_svc.recorder.take_file import METHOD_NAMES

    return METHOD_NAMES.get(meta.method, "?")


def _created(meta) -> str:
    return dt.datetime.fromtimestamp(meta.created_ns / 1e9).strftime("%Y-%m-%d %H:%M") if meta.created_ns else ""


def _flags(meta) -> str:
    flags = list(meta.flags)
    if not meta.complete and "recovered" not in flags:
        flags.append("incomplete")
    return ", ".join(flags)


@takes_app.command("list")
@bus_command
def list_(
    as_json: Annotated[bool, typer.Option("--json", help="one JSON object per line, for scripts")] = False,
    *, bus: busmod.BusConfig,
) -> None:
    """List the takes of the robot."""
    with busmod.open_session(bus) as session:
        metas = _client(session, bus).list()
    if as_json:
        from google.protobuf.json_format import MessageToDict

        for m in metas:
            d = MessageToDict(m, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)
            d["samples"], d["created_ns"] = m.samples, m.created_ns  # numbers, not strings
            print(json.dumps(d))
        return
    table = Table()
    table.add_column("name", no_wrap=True)  # a name is what the user types next: never cut it
    for col in ("samples", "s", "Hz", "N", "method", "created", "flags", "tags"):
        table.add_column(col)
    for m in metas:
        table.add_row(m.name, str(m.samples), f"{m.duration_s:.2f}", f"{m.rate_hz:.1f}", str(len(m.joint_names)),
                      _method(m), _created(m), f"[yellow]{_flags(m)}[/]", ", ".join(m.tags))
    console.print(table if metas else "no takes")


@takes_app.command("show")
@bus_command
def show(name: Annotated[str, typer.Argument(help="the take")], *, bus: busmod.BusConfig) -> None:
    """A take's metadata and each joint's range."""
    with busmod.open_session(bus) as session:
        take = _client(session, bus).get(name)
        model = _robot_model(session, bus)
    m = take.meta
    for key, value in [("name", m.name), ("robot", m.robot_id), ("method", _method(m)), ("source", m.source),
                       ("created", _created(m)), ("samples", m.samples), ("duration", f"{m.duration_s:.3f} s"),
                       ("rate", f"{m.rate_hz:.2f} Hz"), ("complete", m.complete), ("flags", _flags(m)),
                       ("tags", ", ".join(m.tags)), ("notes", m.notes)]:
        console.print(f"[bold]{key:>9}[/] {value}", highlight=False)
    console.print(range_table(take.joint_names, take.positions, model))


def _robot_model(session, bus):
    """The robot's model for its joint limits, or None when it does not answer."""
    from palro_svc.errors import BusError
    from palro_svc.robot.client import RobotClient

    try:
        return RobotClient(session, bus.robot).model(timeout=2.0)
    except BusError:
        return None


def range_table(joint_names, positions, model) -> Table:
    """Each joint's min/max beside its limits (the robot's, when it answers);
    values at or past a limit in yellow."""
    table = Table("joint", "min rad", "max rad", "range rad", "lower", "upper",
                  caption=None if model is not None else "joint limits unknown: the robot does not answer")
    for j, joint in enumerate(joint_names):
        col = positions[:, j]
        lo = hi = None
        if model is not None and joint in model.names:
            spec = model.joints[model.index(joint)]
            lo, hi = spec.lower, spec.upper

        def cell(v, near):
            return f"[yellow]{v:+.3f}[/]" if near else f"{v:+.3f}"

        table.add_row(joint, cell(col.min(), lo is not None and col.min() <= lo + 1e-3),
                      cell(col.max(), hi is not None and col.max() >= hi - 1e-3), f"{np.ptp(col):.3f}",
                      "—" if lo is None else f"{lo:+.3f}", "—" if hi is None else f"{hi:+.3f}")
    return table


@takes_app.command("export")
@bus_command
def export(
    name: Annotated[str, typer.Argument(help="the take")],
    output: Annotated[Path, typer.Option("--output", "-o", help="file to write (.csv or .mcap)")],
    format: Annotated[Optional[str], typer.Option(help="csv or mcap (default: from the file name)")] = None,
    degrees: Annotated[bool, typer.Option("--degrees", help="CSV angles in degrees (default radians)")] = False,
    *, bus: busmod.BusConfig,
) -> None:
    """Write a take to a CSV (time + one column per joint) or an MCAP file."""
    from palro_svc.recorder import csv_io as csv_io

    fmt = format or output.suffix.lstrip(".").lower()
    if fmt not in ("csv", "mcap"):
        raise BadRequest(f"unknown format {fmt!r}: use --format csv or mcap (or a .csv/.mcap file name)")
    with busmod.open_session(bus) as session:
        take = _client(session, bus).get(name)
    if fmt == "csv":
        csv_io.write_csv(output, take.times, take.positions, take.joint_names, degrees)
    else:
        csv_io.write_mcap(output, take.to_message())
    console.print(f"wrote {output} ({len(take.stamps_ns)} samples × {len(take.joint_names)} joints)")


@takes_app.command("import")
@bus_command
def import_(
    path: Annotated[Path, typer.Argument(help="a CSV file: time column + one column per joint")],
    name: Annotated[Optional[str], typer.Option(help="the take's name (default: the file's stem)")] = None,
    degrees: Annotated[bool, typer.Option("--degrees", help="the file's angles are in degrees")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="replace a take of that name")] = False,
    notes: Annotated[str, typer.Option(help="free text stored with the take")] = "",
    tag: Annotated[Optional[list[str]], typer.Option("--tag", help="a tag (repeatable)")] = None,
    clip: Annotated[bool, typer.Option("--clip", help="clamp values outside the robot's joint limits "
                                       "instead of refusing the file")] = False,
    *, bus: busmod.BusConfig,
) -> None:
    """Import a CSV file as a take (all or nothing), checked against the robot's joint limits."""
    from palro_svc.recorder import csv_io as csv_io
    from palro_svc.recorder.take_file import check_name

    name = check_name(name or path.stem)
    with busmod.open_session(bus) as session:
        client = _client(session, bus)
        # The file is checked whole, against the robot's own limits, before anything is sent.
        model = _robot_model(session, bus)
        if model is None:
            from palro_svc.errors import BusError

            raise BusError(f"robot {bus.robot!r} does not answer: its joint limits are needed to check the file")
        table = csv_io.read_csv(path, degrees=degrees, joint_names=model.names, limits=model, clip=clip)
        meta = client.put_arrays(name, table.times, table.positions, table.joint_names, overwrite=overwrite,
                                 notes=notes, tags=tag or [], source=path.name)
    console.print(f"imported [bold]{meta.name}[/]: {meta.samples} samples, {meta.duration_s:.2f} s"
                  + (f" [yellow]flags: {', '.join(meta.flags)}[/]" if meta.flags else "")
                  + (f" [yellow]{table.clipped} values clipped into the joint limits[/]" if table.clipped else ""))


@takes_app.command("rm")
@bus_command
def rm(names: Annotated[list[str], typer.Argument(help="takes to delete")], *, bus: busmod.BusConfig) -> None:
    """Delete takes."""
    with busmod.open_session(bus) as session:
        client = _client(session, bus)
        for name in names:
            client.delete(name)
            console.print(f"deleted {name}")


@takes_app.command("mv")
@bus_command
def mv(
    name: Annotated[str, typer.Argument(help="the take")],
    new_name: Annotated[str, typer.Argument(help="its new name")],
    overwrite: Annotated[bool, typer.Option("--overwrite", help="replace a take of the new name")] = False,
    *, bus: busmod.BusConfig,
) -> None:
    """Rename a take."""
    with busmod.open_session(bus) as session:
        _client(session, bus).rename(name, new_name, overwrite)
    console.print(f"renamed {name} -> {new_name}")


@takes_app.command("plot")
@bus_command
def plot(
    name: Annotated[str, typer.Argument(help="the take")],
    output: Annotated[Optional[Path], typer.Option("--output", "-o", help="PNG to write (default NAME.png)")] = None,
    joints: Annotated[Optional[list[str]], typer.Option("--joint", help="plot this joint (repeatable; "
                      "default: every joint that moves)")] = None,
    step: Annotated[float, typer.Option(help="s per network step, for the step axis (paper: 0.1)")] = 0.1,
    *, bus: busmod.BusConfig,
) -> None:
    """Plot the joint angles over time into a PNG, like the paper's Figure 4 (c)-(f)."""
    from palro_svc.recorder import csv_io as csv_io

    with busmod.open_session(bus) as session:
        take = _client(session, bus).get(name)
    out = output or Path(f"{name}.png")
    shown = csv_io.plot_png(take, out, joints or None, step)
    console.print(f"wrote {out} ({len(shown)} joints)")
