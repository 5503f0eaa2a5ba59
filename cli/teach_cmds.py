"""`palro recorder` and `palro teach record`: giving the robot its teacher signals.

`palro teach record NAME --choreo FILE` plays a keyframe choreography in
follow mode while the recorder records. Without --choreo the robot goes
compliant (teach mode) and keys drive the take:

    r / space   start; while recording: discard and start again (re-record)
    s / Enter   stop and save, then exit
    d           discard the take, stay ready
    q / Ctrl-C  quit (a take in progress is saved first)

Keys work in a plain terminal and over SSH (termios cbreak, no desktop) and
from a pipe, so a script can drive a take.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from palro_cli.common import bus_command, console, err_console
from palro_cli.keys import TerminalKeys
from palro_svc import bus as busmod
from palro_svc.errors import PalroError
from palro_svc.lifecycle import install_stop_signals, setup_logging

teach_app = typer.Typer(help="Demonstrate motions to the robot and record them.", no_args_is_help=True)

DataDir = Annotated[Optional[Path], typer.Option(
    "--data-dir", envvar="PALRO_DATA", help="where takes are stored (default: the user's data dir)")]


@bus_command
def recorder(
    *,
    data_dir: DataDir = None,
    min_samples: Annotated[int, typer.Option(help="flag takes with fewer samples as too_short")] = 20,
    flush_period: Annotated[float, typer.Option(help="s between fsyncs of a recording in progress")] = 0.25,
    max_take: Annotated[float, typer.Option(help="every take ends after this many s at the latest")] = 600.0,
    bus: busmod.BusConfig,
) -> None:
    """Run the recorder: records joint states into takes and serves the take store."""
    from palro_svc.recorder import service as rec
    from palro_svc.errors import BadRequest

    if not max_take > 0:
        raise BadRequest("--max-take must be > 0 s")
    if min_samples < 1 or flush_period <= 0:
        raise BadRequest("--min-samples must be >= 1 and --flush-period > 0")
    setup_logging("recorder")
    stop = install_stop_signals()
    cfg = rec.RecorderConfig(min_samples=min_samples, flush_period_s=flush_period, max_take_s=max_take)
    if data_dir is not None:
        cfg.data_dir = data_dir
    rec.run(bus, cfg, stop)


# ---------------------------------------------------------------------------
# The live view
# ---------------------------------------------------------------------------


def _bar(value: float, lo: float, hi: float, width: int = 14) -> Text:
    frac = 0.5 if hi <= lo else min(max((value - lo) / (hi - lo), 0.0), 1.0)
    k = round(frac * (width - 1))
    zero = None if not lo < 0 < hi else round((0 - lo) / (hi - lo) * (width - 1))
    cells = ["·"] * width
    if zero is not None:
        cells[zero] = "|"
    cells[k] = "█"
    return Text("".join(cells), style="cyan")


def view(model, status, position, headline: str, help_line: str = "") -> Group:
    """Elapsed time, sample count and one bar per joint (its limits as the ends)."""
    recording = status is not None and status.recording
    head = Text()
    head.append("● REC " if recording else "○ ready ", style="bold red" if recording else "bold")
    head.append(headline)
    if status is not None and (recording or status.samples):
        rate = status.samples / status.elapsed_s if status.elapsed_s > 0 else 0.0
        head.append(f"   {status.elapsed_s:6.2f} s   {status.samples:6d} samples   {rate:5.1f} Hz")
    table = Table(show_header=False, box=None, pad_edge=False)
    for _ in range(2):
        table.add_column(justify="right")
        table.add_column()
        table.add_column(justify="right")
    rows = []
    if position is not None and len(position) == model.n:
        for j, spec in enumerate(model.joints):
            rows.append((spec.name, _bar(position[j], spec.lower, spec.upper), f"{position[j]:+.2f}"))
    half = (len(rows) + 1) // 2
    for a, b in zip(rows[:half], rows[half:] + [("", "", "")] * (2 * half - len(rows))):
        table.add_row(*a, *b)
    parts = [head, table]
    if help_line:
        parts.append(Text(help_line, style="dim"))
    return Group(*parts)


# ---------------------------------------------------------------------------
# palro teach record
# ---------------------------------------------------------------------------


@teach_app.command("record")
@bus_command
def record(
    name: Annotated[str, typer.Argument(help="the take's name: letters, digits, '_' or '-'")],
    choreo: Annotated[Optional[Path], typer.Option("--choreo", help="play this keyframe choreography "
                      "(a .toml file, or the name of a shipped one, e.g. exp1_a_turn_left_shake_hands) "
                      "in follow mode instead of teaching by hand")] = None,
    notes: Annotated[str, typer.Option(help="free text stored with the take")] = "",
    tag: Annotated[Optional[list[str]], typer.Option("--tag", help="a tag (repeatable)")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="replace a take of that name")] = False,
    rate: Annotated[float, typer.Option(help="targets per second when playing a choreography")] = 50.0,
    max_duration: Annotated[float, typer.Option(help="stop a hand-taught take after this many s (0: by key)")] = 0.0,
    teach_mode: Annotated[bool, typer.Option("--teach-mode/--no-teach-mode",
                          help="put the robot in teach mode for a hand-taught take")] = True,
    learn: Annotated[bool, typer.Option("--learn", help="then teach the take to the model (--model) as one more "
                     "primitive and have the robot play it on its own (r = 0)")] = False,
    into: Annotated[str, typer.Option("--model", help="with --learn: the model to add the take to (id or latest)")]
    = "latest",
    iterations: Annotated[int, typer.Option(help="with --learn: training iterations (0: the teach default, "
                          "docs/rnnpb.md)")] = 0,
    *, bus: busmod.BusConfig,
) -> None:
    """Record a demonstration: a choreography played by the robot, or taught by hand; with --learn,
    add it to the current model and play it back."""
    from palro_svc.recorder.take_file import check_name
    from palro_svc.recorder.client import TakesClient, RecorderClient
    from palro_svc.robot.client import RobotClient

    import time

    check_name(name)
    with busmod.open_session(bus) as session, RobotClient(session, bus.robot, source="choreo") as robot:
        rc = RecorderClient(session, bus.robot)
        st = rc.status()
        if st.recording:
            from palro_svc.errors import Busy

            raise Busy(f"the recorder is already recording {st.name!r}")
        if not overwrite and name in {m.name for m in TakesClient(session, bus.robot).list()}:
            from palro_svc.errors import Conflict

            raise Conflict(f"a take named {name!r} exists; pass --overwrite to replace it")
        model = robot.model()
        if choreo is not None:
            meta = _record_choreo(rc, robot, model, name, choreo, notes, tag or [], overwrite, rate)
        else:
            meta = _record_by_hand(rc, robot, model, name, notes, tag or [], overwrite, max_duration, teach_mode)
        t_end = time.monotonic()  # the take is saved: from here a person waits to see it played
    if not console.is_terminal:
        console.line()  # the live view's last frame ends without a newline there
    if meta is None:
        console.print("nothing saved")
        raise typer.Exit(1)
    flags = f" [yellow]flags: {', '.join(meta.flags)}[/]" if meta.flags else ""
    console.print(f"saved [bold]{meta.name}[/]: {meta.samples} samples, {meta.duration_s:.2f} s, "
                  f"{meta.rate_hz:.1f} Hz, {len(meta.joint_names)} joints{flags}")
    if learn:
        _learn_and_play(bus, meta.name, into, iterations, t_end)


@teach_app.command("learn")
@bus_command
def learn_take(
    name: Annotated[str, typer.Argument(help="a recorded take")],
    model: Annotated[str, typer.Option("--model", help="the model to add the take to (id or latest)")] = "latest",
    iterations: Annotated[int, typer.Option(help="training iterations (0: the teach default, docs/rnnpb.md)")] = 0,
    *, bus: busmod.BusConfig,
) -> None:
    """Teach a recorded take to the model as one more primitive and have the robot play it (r = 0)."""
    import time

    _learn_and_play(bus, name, model, iterations, time.monotonic())


def _learn_and_play(bus, take: str, model: str, iterations: int, t_end: float) -> None:
    """`teach_to_play` with a progress line per wait: the training job, then the play."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from palro_svc.trainer.client import teach_to_play

    with busmod.open_session(bus) as session, Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[what]}"),
            TimeElapsedColumn(), console=console) as progress:
        task = progress.add_task(f"learning {take}", total=None, what="asking the trainer")

        def on_training(st) -> None:
            done = st.iterations and st.iteration >= st.iterations
            what = (f"{st.job_id}: {'calibrating recognition, storing the model' if done else st.state}, "
                    f"iteration {st.iteration}/{st.iterations}, rmse {st.rmse:.4f}"
                    + (f", adding to {st.from_model}" if st.from_model else ""))
            progress.update(task, completed=st.iteration, total=st.iterations or None, what=what)

        def on_play(g) -> None:
            if g.model_id and g.state != "idle":
                progress.update(task, description=f"playing {take}", completed=g.progress, total=1.0,
                                what=f"{g.state} {g.primitive} (model {g.model_id}, r = 0)")

        res = teach_to_play(session, bus.robot, take, model, iterations=iterations, t_take_end=t_end,
                            on_training=on_training, on_play=on_play)
    console.print(f"model [bold]{res.model_id}[/] learned {take} ({res.job.iteration} iterations, from "
                  f"{res.job.from_model}); end of the take -> model stored {res.model_s:.1f} s, -> first target of "
                  f"{take} {res.first_target_s:.1f} s, played to its end at {res.played_s:.1f} s")
    console.print(f"  ({res.breakdown()})", highlight=False)


def _record_choreo(rc, robot, model, name, path: Path, notes, tags, overwrite, rate):
    from palro_svc.recorder import choreo as choreo_mod
    from palro_svc.recorder.choreo_player import PlayerConfig, record
    from palro_svc.errors import BadRequest

    if rate <= 0:
        raise BadRequest("--rate must be > 0")
    if not path.exists() and path.parent == Path("."):
        # A bare name that is no file here: a shipped choreography (package data).
        path = choreo_mod.shipped_path(path.name.removesuffix(".toml"))
    ch = choreo_mod.load(path, home=model.home)
    ch.validate(model)
    cfg = PlayerConfig(rate_hz=rate)
    latest, sub = rc.watch()
    states = robot.watch_states()
    try:
        with Live(console=console, refresh_per_second=8, transient=False) as live:
            def tick(t: float) -> None:
                if int(t * cfg.rate_hz) % 5 == 0:
                    pos = states.peek()
                    live.update(view(model, latest.peek(), pos.position if pos else None,
                                     f"{name}  ←  {path.name}  {min(t, ch.duration):5.2f}/{ch.duration:.2f} s"))

            return record(robot, rc, name, ch, source=str(path), notes=notes, tags=tags, overwrite=overwrite,
                          config=cfg, on_tick=tick)
    finally:
        sub.undeclare()


def _record_by_hand(rc, robot, model, name, notes, tags, overwrite, max_duration, teach_mode):
    from palro_svc.recorder.hand_take import HELP, HandTake

    latest, sub = rc.watch()
    states = robot.watch_states()
    if teach_mode:
        robot.mode("teach")
    take = HandTake(rc, name, notes=notes, tags=tags, overwrite=overwrite, max_duration_s=max_duration,
                    teach_mode=teach_mode)
    try:
        with TerminalKeys() as keys, Live(console=console, refresh_per_second=8) as live:
            while not take.done:
                take.on_status(latest.peek())
                if take.done:
                    break
                take.on_key(keys.read(0.1))
                pos = states.peek()
                live.update(view(model, rc.status() if take.recording else None, pos.position if pos else None,
                                 f"{name}  {take.message}", HELP))
    except KeyboardInterrupt:
        pass
    finally:
        try:
            take.finish()
        except PalroError as exc:
            err_console.print(f"could not save the take: {exc}")
        if teach_mode:
            try:
                robot.mode("hold")
            except PalroError:
                pass
        sub.undeclare()
    return take.saved
