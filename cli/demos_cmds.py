"""`palro demos ...`: the demonstration store, through the recorder on the bus."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.table import Table

from cli.common import bus_command, console
from palro_svc import bus as busmod
from palro_svc.errors import BadRequest

demos_app = typer.Typer(help="List, inspect, import, export and plot demonstrations.", no_args_is_help=True)


def _client(session, bus):
    from palro_svc.demos_client import DemosClient

    return DemosClient(session, bus.robot)


def _method(meta) -> str:
    from palro_svc.demo_file import METHOD_NAMES

    return METHOD_NAMES.get(meta.method, "?")


def _created(meta) -> str:
    return dt.datetime.fromtimestamp(meta.created_ns / 1e9).strftime("%Y-%m-%d %H:%M") if meta.created_ns else ""


def _flags(meta) -> str:
    flags = list(meta.flags)
    if not meta.complete and "recovered" not in flags:
        flags.append("incomplete")
    return ", ".join(flags)


@demos_app.command("list")
@bus_command
def list_(
    as_json: Annotated[bool, typer.Option("--json", help="one JSON object per line, for scripts")] = False,
    *, bus: busmod.BusConfig,
) -> None:
    """List the demos of the robot."""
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
    console.print(table if metas else "no demos")


@demos_app.command("show")
@bus_command
def show(name: Annotated[str, typer.Argument(help="the demo")], *, bus: busmod.BusConfig) -> None:
    """A demo's metadata and each joint's range."""
    with busmod.open_session(bus) as session:
        demo = _client(session, bus).get(name)
    m = demo.meta
    for key, value in [("name", m.name), ("robot", m.robot_id), ("method", _method(m)), ("source", m.source),
                       ("created", _created(m)), ("samples", m.samples), ("duration", f"{m.duration_s:.3f} s"),
                       ("rate", f"{m.rate_hz:.2f} Hz"), ("complete", m.complete), ("flags", _flags(m)),
                       ("tags", ", ".join(m.tags)), ("notes", m.notes)]:
        console.print(f"[bold]{key:>9}[/] {value}", highlight=False)
    table = Table("joint", "min rad", "max rad", "range rad")
    for j, joint in enumerate(demo.joint_names):
        col = demo.positions[:, j]
        table.add_row(joint, f"{col.min():+.3f}", f"{col.max():+.3f}", f"{np.ptp(col):.3f}")
    console.print(table)


@demos_app.command("export")
@bus_command
def export(
    name: Annotated[str, typer.Argument(help="the demo")],
    output: Annotated[Path, typer.Option("--output", "-o", help="file to write (.csv or .mcap)")],
    format: Annotated[Optional[str], typer.Option(help="csv or mcap (default: from the file name)")] = None,
    degrees: Annotated[bool, typer.Option("--degrees", help="CSV angles in degrees (default radians)")] = False,
    *, bus: busmod.BusConfig,
) -> None:
    """Write a demo to a CSV (time + one column per joint) or an MCAP file."""
    from palro_svc import demo_io

    fmt = format or output.suffix.lstrip(".").lower()
    if fmt not in ("csv", "mcap"):
        raise BadRequest(f"unknown format {fmt!r}: use --format csv or mcap (or a .csv/.mcap file name)")
    with busmod.open_session(bus) as session:
        demo = _client(session, bus).get(name)
    if fmt == "csv":
        demo_io.write_csv(output, demo.times, demo.positions, demo.joint_names, degrees)
    else:
        demo_io.write_mcap(output, demo.to_message())
    console.print(f"wrote {output} ({len(demo.stamps_ns)} samples × {len(demo.joint_names)} joints)")


@demos_app.command("import")
@bus_command
def import_(
    path: Annotated[Path, typer.Argument(help="a CSV file: time column + one column per joint")],
    name: Annotated[Optional[str], typer.Option(help="the demo's name (default: the file's stem)")] = None,
    degrees: Annotated[bool, typer.Option("--degrees", help="the file's angles are in degrees")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="replace a demo of that name")] = False,
    notes: Annotated[str, typer.Option(help="free text stored with the demo")] = "",
    tag: Annotated[Optional[list[str]], typer.Option("--tag", help="a tag (repeatable)")] = None,
    *, bus: busmod.BusConfig,
) -> None:
    """Import a CSV file as a demo (all or nothing)."""
    from palro_svc import demo_io
    from palro_svc.demo_file import check_name

    name = check_name(name or path.stem)
    with busmod.open_session(bus) as session:
        client = _client(session, bus)
        # The file is checked whole before anything is sent.
        table = demo_io.read_csv(path, degrees=degrees)
        meta = client.put_arrays(name, table.times, table.positions, table.joint_names, overwrite=overwrite,
                                 notes=notes, tags=tag or [], source=path.name)
    console.print(f"imported [bold]{meta.name}[/]: {meta.samples} samples, {meta.duration_s:.2f} s"
                  + (f" [yellow]flags: {', '.join(meta.flags)}[/]" if meta.flags else ""))


@demos_app.command("rm")
@bus_command
def rm(names: Annotated[list[str], typer.Argument(help="demos to delete")], *, bus: busmod.BusConfig) -> None:
    """Delete demos."""
    with busmod.open_session(bus) as session:
        client = _client(session, bus)
        for name in names:
            client.delete(name)
            console.print(f"deleted {name}")


@demos_app.command("mv")
@bus_command
def mv(
    name: Annotated[str, typer.Argument(help="the demo")],
    new_name: Annotated[str, typer.Argument(help="its new name")],
    overwrite: Annotated[bool, typer.Option("--overwrite", help="replace a demo of the new name")] = False,
    *, bus: busmod.BusConfig,
) -> None:
    """Rename a demo."""
    with busmod.open_session(bus) as session:
        _client(session, bus).rename(name, new_name, overwrite)
    console.print(f"renamed {name} -> {new_name}")


@demos_app.command("plot")
@bus_command
def plot(
    name: Annotated[str, typer.Argument(help="the demo")],
    output: Annotated[Optional[Path], typer.Option("--output", "-o", help="PNG to write (default NAME.png)")] = None,
    joints: Annotated[Optional[list[str]], typer.Option("--joint", help="plot this joint (repeatable; "
                      "default: every joint that moves)")] = None,
    step: Annotated[float, typer.Option(help="s per network step, for the step axis (paper: 0.1)")] = 0.1,
    *, bus: busmod.BusConfig,
) -> None:
    """Plot the joint angles over time into a PNG, like the paper's Figure 4 (c)-(f)."""
    from palro_svc import demo_io

    with busmod.open_session(bus) as session:
        demo = _client(session, bus).get(name)
    out = output or Path(f"{name}.png")
    shown = demo_io.plot_png(demo, out, joints or None, step)
    console.print(f"wrote {out} ({len(shown)} joints)")
