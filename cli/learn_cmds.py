"""`palro trainer`, `palro train`, `palro models`, `palro figures`, `palro recognize`."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from cli.common import bus_command, console
from palro_svc import bus as busmod
from palro_svc.errors import BadRequest, PalroError

models_app = typer.Typer(help="The trained models on the bus.", no_args_is_help=True)


@bus_command
def trainer(
    *,
    data_dir: Annotated[Optional[Path], typer.Option("--data-dir", help="where models and jobs live (env PALRO_DATA)")] = None,
    checkpoint_s: Annotated[float, typer.Option(help="seconds between checkpoints")] = 2.0,
    bus: busmod.BusConfig,
) -> None:
    """Run the RNNPB trainer service and model store."""
    from palro_svc import trainer as trainer_svc
    from palro_svc.lifecycle import install_stop_signals, setup_logging
    from palro_svc.paths import data_dir as resolve

    setup_logging("trainer")
    cfg = trainer_svc.TrainerConfig(data_dir=resolve(data_dir), robot=bus.robot, checkpoint_s=checkpoint_s)
    trainer_svc.run(bus, cfg, install_stop_signals())


@bus_command
def train(
    demos: Annotated[Optional[list[str]], typer.Argument(
        help="demo names, one primitive each (default: the recorder's demos named <preset>_*)")] = None,
    preset: Annotated[str, typer.Option(help="exp1 (Table 1, 20 joints) or exp2 (Table 3, 8 joints)")] = "exp1",
    optimizer: Annotated[str, typer.Option(help="paper (gradient descent, β) or adam")] = "adam",
    iterations: Annotated[int, typer.Option(help="training iterations (0: the preset's default)")] = 0,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    device: Annotated[str, typer.Option(help="cpu, or cuda[:N] where there is a GPU")] = "cpu",
    name: Annotated[str, typer.Option(help="a name for the model")] = "",
    primitive: Annotated[Optional[list[str]], typer.Option("--primitive", help="primitive names, one per demo")] = None,
    target_rmse: Annotated[float, typer.Option(help="stop early at this RMSE (0: never)")] = 0.0,
    set_: Annotated[Optional[list[str]], typer.Option("--set", help="RNNPB config override KEY=JSON, e.g. closed_loop=\"none\"")] = None,
    *,
    bus: busmod.BusConfig,
) -> None:
    """Train an RNNPB on demos from the recorder (through the trainer service)."""
    from palro.v1 import trainer_pb2
    from palro_svc.trainer_client import start_training

    overrides = {}
    for item in set_ or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise BadRequest(f"expected KEY=VALUE, got {item!r}")
        try:
            overrides[key] = json.loads(value)
        except json.JSONDecodeError:
            overrides[key] = value  # a bare word is a string
    req = trainer_pb2.TrainRequest(
        demos=demos or [], robot=bus.robot, preset=preset, optimizer=optimizer, iterations=iterations, seed=seed,
        device=device, name=name, primitive_names=primitive or [], target_rmse=target_rmse,
        overrides_json=json.dumps(overrides) if overrides else "",
    )
    with busmod.open_session(bus) as session:
        if not req.demos:
            from palro_svc.demos_client import DemosClient

            found = sorted(m.name for m in DemosClient(session, bus.robot).list() if m.name.startswith(f"{preset}_"))
            if not found:
                raise BadRequest(f"no demos named {preset}_* on the recorder of {bus.robot}: name the demos to train on")
            req.demos[:] = found
            console.print(f"training on {', '.join(found)}")
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TextColumn("rmse {task.fields[rmse]}"), TimeRemainingColumn(), console=console) as progress:
            task = progress.add_task("training", total=iterations or None, rmse="-")

            def show(st):
                progress.update(task, completed=st.iteration, total=st.iterations or None,
                                description=f"{st.job_id} {st.state}",
                                rmse=f"{st.rmse:.4f}" if st.rmse else "-")

            st = start_training(session, req, show)
    if st.state != "done":
        raise PalroError(f"job {st.job_id} {st.state}: {st.error or 'no model'}")
    console.print(f"model [bold]{st.model_id}[/]: rmse {st.rmse:.4f} after {st.iteration} iterations "
                  f"in {st.elapsed_s:.1f}s")


@models_app.command("list")
@bus_command
def models_list(*, bus: busmod.BusConfig) -> None:
    """The models in the trainer's store."""
    from palro_svc.models_client import list_models

    with busmod.open_session(bus) as session:
        models = list_models(session)
    table = Table()
    table.add_column("model", no_wrap=True)
    for col in ("preset", "optimizer"):
        table.add_column(col)
    table.add_column("primitives", overflow="fold")
    for col in ("joints", "iterations", "rmse", "created"):
        table.add_column(col)
    for m in models:
        table.add_row(m.model_id, m.preset, m.optimizer, ", ".join(p.name for p in m.primitives),
                      str(len(m.joint_names)), str(m.iterations), f"{m.final_rmse:.4f}",
                      time.strftime("%Y-%m-%d %H:%M", time.localtime(m.created_ns / 1e9)))
    console.print(table)


@models_app.command("show")
@bus_command
def models_show(model: Annotated[str, typer.Argument(help="model id or latest")] = "latest",
                *, bus: busmod.BusConfig) -> None:
    """One model: its primitives, PB vectors and training."""
    from palro_svc.models_client import model_info

    with busmod.open_session(bus) as session:
        m = model_info(session, model)
    console.print(f"[bold]{m.model_id}[/] {m.name}: preset {m.preset}, optimizer {m.optimizer}, "
                  f"{m.iterations} iterations, final rmse {m.final_rmse:.4f}, seed {m.seed}")
    console.print(f"joints: {', '.join(m.joint_names)}")
    console.print(f"demos fingerprint {m.demo_fingerprint[:16]}…, robot {m.robot}")
    table = Table()
    table.add_column("#")
    table.add_column("primitive", no_wrap=True)
    for col in ("PB", "steps", "train rmse"):
        table.add_column(col, no_wrap=True)
    table.add_column("demo", overflow="fold")
    for i, p in enumerate(m.primitives, 1):
        table.add_row(str(i), p.name, "(" + ", ".join(f"{v:.3f}" for v in p.pb) + ")", str(p.steps),
                      f"{p.train_rmse:.4f}", p.demo)
    console.print(table)


@bus_command
def figures(
    model: Annotated[str, typer.Argument(help="model id or latest")] = "latest",
    out: Annotated[Path, typer.Option("--out", help="folder for the PNGs")] = Path("figures"),
    r: Annotated[float, typer.Option("--r", help="teacher ratio of the generation figures")] = 0.3,
    *,
    bus: busmod.BusConfig,
) -> None:
    """PNGs like the paper's Figure 4: learning curve, PB values, generated angles."""
    from palro_svc.figures import model_figures
    from palro_svc.models_client import fetch_model

    with busmod.open_session(bus) as session:
        loaded = fetch_model(session, model)
        paths = model_figures(session, loaded, out, r=r)
    for p in paths:
        console.print(f"wrote {p}")


@bus_command
def recognize(
    demo: Annotated[Optional[str], typer.Argument(help="a demo name on the recorder")] = None,
    live: Annotated[bool, typer.Option("--live", help="recognise what the robot is doing now")] = False,
    model: Annotated[str, typer.Option(help="model id or latest")] = "latest",
    window: Annotated[float, typer.Option(help="seconds of live motion to look at")] = 5.0,
    count: Annotated[int, typer.Option(help="with --live: stop after this many recognitions (0: never)")] = 0,
    *,
    bus: busmod.BusConfig,
) -> None:
    """Name the learned primitive a motion is (PB inferred with the weights frozen)."""
    from palro_svc import recognition

    if bool(demo) == live:
        raise BadRequest("give a demo name, or --live")
    with busmod.open_session(bus) as session:
        loaded = recognition.load(session, model)
        if live:
            from rich.live import Live

            with Live(console=console, refresh_per_second=4) as view:
                for n, result in enumerate(recognition.live(session, loaded, bus.robot, window), 1):
                    view.update(recognition.render(result, loaded))
                    if count and n >= count:
                        break
        else:
            console.print(recognition.render(recognition.of_demo(session, loaded, bus.robot, demo), loaded))
