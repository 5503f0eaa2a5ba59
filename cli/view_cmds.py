"""`palro view` (the live 3D view in a browser) and `palro takes view NAME`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from palro_cli.common import bus_command, console
from palro_svc import bus as busmod


def _rrd(path: Optional[Path]) -> Optional[Path]:
    from palro_svc.errors import BadRequest

    if path is not None and path.suffix != ".rrd":
        raise BadRequest(f"--save writes a rerun recording: name it *.rrd, not {path.name}")
    return path


@bus_command
def view(
    *,
    port: Annotated[int, typer.Option(help="the web viewer's HTTP port (the page)", envvar="PALRO_VIEW_PORT")] = 9090,
    grpc_port: Annotated[int, typer.Option(help="rerun's gRPC port (the data the page reads)",
                                           envvar="PALRO_VIEW_GRPC_PORT")] = 9876,
    host: Annotated[str, typer.Option(help="the name or address browsers use to reach this machine "
                                      "(default: its host name)", envvar="PALRO_VIEW_HOST")] = "",
    rate: Annotated[float, typer.Option(help="pose redraws per second (1..30)")] = 30.0,
    memory_limit: Annotated[str, typer.Option(help="data kept for late browsers (a rerun size: 256MiB, 2GiB, "
                                              "25%); the oldest goes first")] = "256MiB",
    save: Annotated[Optional[Path], typer.Option("--save", help="also write what is shown to this .rrd file "
                                                 "(open it later with `rerun FILE`)")] = None,
    bus: busmod.BusConfig,
) -> None:
    """Serve a live 3D view of the robot and of what it learns, for a browser (no GPU, no desktop needed)."""
    from palro_svc.lifecycle import install_stop_signals, setup_logging
    from palro_svc.viewer import service as view_svc

    setup_logging("viewer")
    cfg = view_svc.ViewerConfig(web_port=port, grpc_port=grpc_port, host=host, rate_hz=rate,
                                memory_limit=memory_limit, save=_rrd(save))

    def on_url(url: str, local: str) -> None:
        console.print(f"view of robot {bus.robot}: open {url}", highlight=False, soft_wrap=True)
        console.print(f"(on this machine: {local})", highlight=False, soft_wrap=True)

    view_svc.run(bus, cfg, install_stop_signals(), on_url=on_url)


@bus_command
def take_view(
    name: Annotated[str, typer.Argument(help="the take")],
    model: Annotated[str, typer.Option(help="also the network's closed-loop rollout of the primitive "
                                       "trained on this take: a model id or latest")] = "",
    r: Annotated[float, typer.Option("--r", help="teacher ratio of the rollout (eq. (7)), 0..1")] = 0.0,
    port: Annotated[int, typer.Option(help="the web viewer's HTTP port", envvar="PALRO_VIEW_PORT")] = 9090,
    grpc_port: Annotated[int, typer.Option(help="rerun's gRPC port", envvar="PALRO_VIEW_GRPC_PORT")] = 9876,
    host: Annotated[str, typer.Option(help="the name browsers use to reach this machine",
                                      envvar="PALRO_VIEW_HOST")] = "",
    save: Annotated[Optional[Path], typer.Option("--save", help="write the view to this .rrd file and exit "
                                                 "instead of serving it")] = None,
    *, bus: busmod.BusConfig,
) -> None:
    """A recorded take on a timeline to scrub in the browser; with --model, the network's rollout beside it."""
    from palro_svc.lifecycle import install_stop_signals
    from palro_svc.recorder.client import TakesClient
    from palro_svc.robot.client import RobotClient
    from palro_svc.errors import BadRequest, BusError
    from palro_svc.viewer import scene as sc
    from palro_svc.viewer import take_view as tv
    from palro_svc.viewer import default_host

    save = _rrd(save)
    stop = install_stop_signals()
    rec = sc.new_recording("palro_take_view")
    server = None
    if save is None:
        server = sc.Server(rec, grpc_port, port, "1GiB", sc.take_blueprint(name, rollout=bool(model)))
    else:
        if not save.parent.is_dir():
            raise BadRequest(f"{save.parent}: no such directory (create it first)")
        rec.save(str(save))
    with busmod.open_session(bus) as session:
        take = TakesClient(session, bus.robot).get(name)
        try:
            urdf = RobotClient(session, bus.robot, "viewer").model(timeout=3.0).urdf
        except BusError:  # the robot is not on the bus: the shipped humanoid
            from palro_svc.robot.palro import URDF_PATH

            urdf = URDF_PATH.read_text()
        shown, scene = tv.log_take(rec, urdf, take, ghost=bool(model))
        if model:
            from palro_svc.jobs.evaluation import reproduce
            from palro_svc.trainer.models import fetch_model, teacher_signal

            if not 0.0 <= r <= 1.0:
                raise BadRequest(f"--r must be within [0, 1], not {r}")
            loaded = fetch_model(session, model)
            prim = tv.primitive_of(loaded, take.name)
            rep = reproduce(loaded, teacher_signal(session, loaded, prim), prim, r)
            tv.log_rollout(rec, scene, take, shown, rep.generated, loaded.joint_names, loaded.step_s,
                           loaded.model_id, prim.name, r, rep.fidelity)
    console.print(f"take {shown.take}: {shown.samples} samples, {shown.duration_s:.1f} s"
                  + (f"; rollout of {shown.primitive} by model {shown.model_id} at r = {r:g}: {shown.fidelity_line}"
                     if shown.model_id else ""), highlight=False, soft_wrap=True)
    if server is None:
        rec.flush()
        rec.disconnect()
        console.print(f"wrote {save} (open it with `rerun {save}`)", highlight=False)
        return
    console.print(f"open {server.url(host or default_host())} (on this machine: {server.url('127.0.0.1')}); "
                  "Ctrl-C stops", highlight=False, soft_wrap=True)
    stop.wait()
