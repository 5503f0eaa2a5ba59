"""`palro trainer`, `palro train`, `palro models`, `palro figures`, `palro recognize`."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, Progress, TextColumn
from rich.table import Table

from palro_cli.common import bus_command, console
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
    from palro_svc.trainer import service as trainer_svc
    from palro_svc.lifecycle import install_stop_signals, setup_logging
    from palro_svc.paths import data_dir as resolve

    setup_logging("trainer")
    cfg = trainer_svc.TrainerConfig(data_dir=resolve(data_dir), robot=bus.robot, checkpoint_s=checkpoint_s)
    trainer_svc.run(bus, cfg, install_stop_signals())


@bus_command
def train(
    takes: Annotated[Optional[list[str]], typer.Argument(
        help="take names, one primitive each (default: the recorder's takes named <preset>_*)")] = None,
    preset: Annotated[str, typer.Option(help="exp1 (Table 1, 20 joints) or exp2 (Table 3, 8 joints)")] = "exp1",
    optimizer: Annotated[str, typer.Option(help="paper (gradient descent, β) or adam")] = "adam",
    iterations: Annotated[int, typer.Option(
        help="training iterations (0: chosen from the number of primitives, docs/rnnpb.md)")] = 0,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
    device: Annotated[str, typer.Option(help="cpu, or cuda[:N] where there is a GPU")] = "cpu",
    name: Annotated[str, typer.Option(help="a name for the model")] = "",
    primitive: Annotated[Optional[list[str]], typer.Option("--primitive", help="primitive names, one per take")] = None,
    target_rmse: Annotated[float, typer.Option(help="stop early at this RMSE (0: never)")] = 0.0,
    set_: Annotated[Optional[list[str]], typer.Option("--set", help="RNNPB config override KEY=JSON, e.g. closed_loop=\"none\"")] = None,
    from_model: Annotated[str, typer.Option("--from", help="add the takes as new primitives to this model "
                                            "(an id or latest) instead of training from scratch")] = "",
    *,
    bus: busmod.BusConfig,
) -> None:
    """Train an RNNPB on takes from the recorder (through the trainer service), or with --from MODEL
    teach a trained model the takes as new primitives (its own stay; a fraction of a full training)."""
    from palro.v1 import trainer_pb2
    from palro_svc.trainer.client import start_training

    overrides = {}
    for item in set_ or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise BadRequest(f"expected KEY=VALUE, got {item!r}")
        try:
            overrides[key] = json.loads(value)
        except json.JSONDecodeError:
            overrides[key] = value  # a bare word is a string
    # Checked here, in one line, before anything is sent (the trainer checks again).
    from palro_svc.rnnpb.config import MAX_ITERS, config_from_preset

    if not 0 <= iterations <= MAX_ITERS:
        raise BadRequest(f"--iterations must be within 0..{MAX_ITERS} (0: chosen from the number of primitives), "
                         f"not {iterations}")
    if preset in ("exp1", "exp2"):
        config_from_preset(preset, **overrides)  # unknown keys, wrong types, sizes out of bounds
    if from_model and not takes:
        raise BadRequest("--from MODEL needs the new takes to add, e.g. palro train --from latest my_wave")
    req = trainer_pb2.TrainRequest(
        takes=takes or [], robot=bus.robot, preset=preset, optimizer=optimizer, iterations=iterations, seed=seed,
        device=device, name=name, primitive_names=primitive or [], target_rmse=target_rmse,
        overrides_json=json.dumps(overrides) if overrides else "", from_model=from_model,
    )
    with busmod.open_session(bus) as session:
        if not req.takes:
            from palro_svc.recorder.client import TakesClient

            found = sorted(m.name for m in TakesClient(session, bus.robot).list() if m.name.startswith(f"{preset}_"))
            if not found:
                raise BadRequest(f"no takes named {preset}_* on the recorder of {bus.robot}: name the takes to train on")
            req.takes[:] = found
            console.print(f"training on {', '.join(found)}")
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TextColumn("rmse {task.fields[rmse]}"), TextColumn("{task.fields[time]}"),
                      console=console) as progress:
            task = progress.add_task("training", total=iterations or None, rmse="-", time="")
            said: dict = {}

            def show(st):
                if st.warnings and "warnings" not in said:
                    said["warnings"] = True
                    for w in st.warnings:
                        progress.console.print(f"[yellow]warning:[/] {w}")
                if st.expected_s and "expected" not in said:
                    said["expected"] = st.expected_s
                    progress.console.print(f"{st.job_id}: {st.iterations} iterations"
                                           f"{f', adding to {st.from_model}' if st.from_model else ''}; expected "
                                           f"{_duration(st.expected_s)} (the pace of the first iterations)")
                progress.update(task, completed=st.iteration, total=st.iterations or None,
                                description=f"{st.job_id} {st.state}",
                                rmse=f"{st.rmse:.4f}" if st.rmse else "-",
                                time=f"{_duration(st.elapsed_s)} of {_duration(st.expected_s)} expected"
                                if st.expected_s else _duration(st.elapsed_s))

            st = start_training(session, req, show)
    if st.state != "done":
        raise PalroError(f"job {st.job_id} {st.state}: {st.error or 'no model'}")
    console.print(f"model [bold]{st.model_id}[/]{f' ({name})' if name else ''}: rmse {st.rmse:.4f} after "
                  f"{st.iteration} iterations in {st.elapsed_s:.1f}s"
                  f"{f' (expected {st.expected_s:.1f}s)' if st.expected_s else ''}; use it with --model {st.model_id}")
    with busmod.open_session(bus) as session:
        render_fidelity(session, st.model_id)


def render_fidelity(session, model_id: str) -> None:
    """The training summary a person needs: does each primitive move as shown (moving joints only)?"""
    from palro_svc.jobs.evaluation import evaluate
    from palro_svc.trainer.models import fetch_model

    loaded = fetch_model(session, model_id)
    table = Table(title="fidelity on the moving joints (target: variance kept 0.8-1.25, phase ≥ 0.9)")
    for col in ("primitive", "joints", "r=0 var kept min/med", "r=0 phase", "r=0.3 var kept min/med", "r=0.3 phase",
                "r=0 RMSE max (rad)"):
        table.add_column(col, no_wrap=True)
    for name, by_r in evaluate(session, loaded, rs=(0.0, 0.3)).items():
        f0, f3 = by_r[0.0].fidelity, by_r[0.3].fidelity
        table.add_row(name, str(len(f0.joints)), f"{f0.var_kept_min:.2f}/{f0.var_kept_median:.2f}{_miss(f0)}",
                      f"{f0.phase_min:.2f}", f"{f3.var_kept_min:.2f}/{f3.var_kept_median:.2f}{_miss(f3)}",
                      f"{f3.phase_min:.2f}", f"{f0.rmse_rad_max:.3f}")
    console.print(table)
    from palro_svc.rnnpb.recognize import CLOSE_PB, close_pbs

    for a, b, d in close_pbs(loaded.net):
        console.print(f"[yellow]warning:[/] {a} and {b} have close PB vectors ({d:.3f} < {CLOSE_PB}): "
                      "recognition may confuse them; teach one of them differently or drop one")
    cal = loaded.net.calibration
    if cal.get("cal_confusions", 0) > 0:
        console.print(f"[yellow]warning:[/] {int(cal['cal_confusions'])} of the calibration variants (noisy, "
                      "faster, slower, bigger, smaller copies of the takes) were named as another primitive")


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def _miss(f) -> str:
    return "" if f.ok else " [red]off[/]"


@models_app.command("list")
@bus_command
def models_list(*, bus: busmod.BusConfig) -> None:
    """The models in the trainer's store."""
    from palro_svc.trainer.models import list_models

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
    from palro_svc.trainer.models import model_info

    with busmod.open_session(bus) as session:
        m = model_info(session, model)
    console.print(f"[bold]{m.model_id}[/] {m.name}: preset {m.preset}, optimizer {m.optimizer}, "
                  f"{m.iterations} iterations, final rmse {m.final_rmse:.4f}, seed {m.seed}")
    console.print(f"joints: {', '.join(m.joint_names)}")
    console.print(f"takes fingerprint {m.take_fingerprint[:16]}…, robot {m.robot}")
    table = Table()
    table.add_column("#")
    table.add_column("primitive", no_wrap=True)
    for col in ("PB", "steps", "train rmse"):
        table.add_column(col, no_wrap=True)
    table.add_column("take", overflow="fold")
    for i, p in enumerate(m.primitives, 1):
        table.add_row(str(i), p.name, "(" + ", ".join(f"{v:.3f}" for v in p.pb) + ")", str(p.steps),
                      f"{p.train_rmse:.4f}", p.take)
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
    from palro_svc.jobs.evaluation import evaluate
    from palro_svc.jobs.figures import model_figures
    from palro_svc.trainer.models import fetch_model, model_line

    if not 0.0 <= r <= 1.0:
        raise BadRequest(f"--r must be within 0..1, not {r:g}")
    rs = tuple(dict.fromkeys((r, 0.0)))
    with busmod.open_session(bus) as session:
        loaded = fetch_model(session, model)
        console.print(model_line(loaded.info), highlight=False)
        results = evaluate(session, loaded, rs=rs)
        paths = model_figures(session, loaded, out, r=r, results=results)
    # The numbers of the figure titles, printed once (they were only in the PNGs).
    console.print("generation vs the teacher take (RMSE in scaled units, variance kept at that r):")
    for i, prim in enumerate(loaded.info.primitives, 1):
        cells = [f"r={rr:g} RMSE {results[prim.name][rr].rmse:.4f} var kept {results[prim.name][rr].variance_kept:.2f}"
                 for rr in rs]
        console.print(f"  {i} {prim.name}: " + "; ".join(cells), highlight=False, soft_wrap=True)
        for rr in rs:  # the headline: does it move as shown (moving joints only)?
            fid = results[prim.name][rr].fidelity
            console.print(f"      r={rr:g} fidelity: {fid.line()}", highlight=False, soft_wrap=True)
    console.print(f"wrote {len(paths)} PNGs to {out}/: " + ", ".join(p.name for p in paths), highlight=False)


@bus_command
def generate(
    model: Annotated[str, typer.Argument(help="model id or latest")],
    primitive: Annotated[str, typer.Argument(help="primitive name, or its 1-based number")],
    out: Annotated[Path, typer.Option("-o", "--out", help="the CSV to write (time + joint columns, radians)")],
    r: Annotated[float, typer.Option("--r", help="teacher ratio of eq. (7): 0 = the network alone")] = 0.0,
    steps: Annotated[int, typer.Option("--steps", help="frames to generate (0: the primitive's length)")] = 0,
    from_take: Annotated[str, typer.Option("--from-take", help="start from this take's first frame "
                                           "(and mix it in when r > 0); default: the primitive's own take")] = "",
    *,
    bus: busmod.BusConfig,
) -> None:
    """The network's own rollout of a primitive as a take CSV: plot it, replay it, compare it."""
    from palro_svc.jobs.evaluation import generate_take
    from palro_svc.recorder.csv_io import write_csv
    from palro_svc.trainer.models import fetch_model

    with busmod.open_session(bus) as session:
        loaded = fetch_model(session, model)
        times, positions, names = generate_take(session, loaded, primitive, r=r, steps=steps, from_take=from_take)
    write_csv(out, times, positions, names)
    console.print(f"wrote {out}: {len(times)} frames of {loaded.primitive(primitive).name} "
                  f"from model {loaded.model_id} at r = {r:g}")


@bus_command
def recognize(
    take: Annotated[Optional[str], typer.Argument(help="a take name on the recorder")] = None,
    live: Annotated[bool, typer.Option("--live", help="recognise what the robot is doing now")] = False,
    model: Annotated[str, typer.Option(help="model id or latest")] = "latest",
    window: Annotated[float, typer.Option(help="seconds of live motion to look at")] = 5.0,
    count: Annotated[int, typer.Option(help="with --live: stop after this many recognitions (0: never)")] = 0,
    *,
    bus: busmod.BusConfig,
) -> None:
    """Name the learned primitive a motion is (PB inferred with the weights frozen)."""
    from palro_svc.jobs import recognition
    from palro_svc.trainer.models import model_line

    if bool(take) == live:
        raise BadRequest("give a take name, or --live")
    with busmod.open_session(bus) as session:
        loaded = recognition.load(session, model)
        console.print(model_line(loaded.info), highlight=False)
        if live:
            from rich.live import Live

            with Live(console=console, refresh_per_second=4) as view:
                for n, result in enumerate(recognition.live(session, loaded, bus.robot, window), 1):
                    view.update(render_recognition(result, loaded))
                    if count and n >= count:
                        break
        else:
            console.print(render_recognition(recognition.of_take(session, loaded, bus.robot, take), loaded))


def render_recognition(result, model) -> Table:
    """The recognition result as a table: the name, the PB distance to every primitive."""
    table = Table(title=f"recognised: [bold]{result.name}[/]"
                  + (f"  (confidence {result.confidence:.2f})" if result.name != "unknown" else
                     f"  (nearest {result.nearest})"))
    table.add_column("primitive")
    table.add_column("PB distance", justify="right")
    for name, d in sorted(result.distances.items(), key=lambda kv: kv[1]):
        table.add_row(name, f"{d:.3f}")
    table.caption = (f"inferred PB ({', '.join(f'{v:.3f}' for v in result.pb)}), "
                     f"prediction error {result.error:.4f}")
    return table
