"""`palro generator` and `palro act`: learned primitives on the robot."""

from __future__ import annotations

import math
import time
from typing import Annotated, Optional

import typer
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.console import Group
from rich.text import Text

from palro_cli.common import bus_command, console
from palro_svc import bus as busmod
from palro_svc.errors import BadRequest


@bus_command
def generator(
    *,
    rate: Annotated[float, typer.Option(help="target stream rate, Hz (1..1000)")] = 50.0,
    bus: busmod.BusConfig,
) -> None:
    """Run the generator: plays learned primitives as joint targets."""
    from palro_svc.generator import service as gen_svc
    from palro_svc.lifecycle import install_stop_signals, setup_logging

    setup_logging("generator")
    gen_svc.run(bus, gen_svc.GeneratorConfig(rate_hz=rate), install_stop_signals())


def _status_view(st) -> Group:
    head = Text()
    head.append(f"{st.state}", style="bold green" if st.state == "playing" else "bold")
    if st.play_id:
        head.append(f"  play {st.play_id}  model {st.model_id}  r={st.teacher_ratio:g}")
        head.append(f"\n{st.index + 1}/{st.count} {st.primitive}  step {st.step}/{st.steps}")
    head.append(f"\nstream {st.stream_rate_hz:.0f} Hz, {st.targets_sent} targets sent, {st.queued} queued")
    return Group(head, ProgressBar(total=1.0, completed=st.progress, width=50))


@bus_command
def act(
    primitives: Annotated[Optional[list[str]], typer.Argument(help="primitive names or 1-based numbers")] = None,
    sequence: Annotated[str, typer.Option(help="a sequence such as 3,1,2,3,4 (the dance)")] = "",
    r: Annotated[float, typer.Option("--r", help="teacher ratio of eq. (7), 0..1")] = 0.0,
    model: Annotated[str, typer.Option(help="model id or latest")] = "latest",
    pb: Annotated[str, typer.Option(help="a raw PB vector instead, e.g. 0.2,0.8")] = "",
    queue: Annotated[bool, typer.Option("--queue", help="queue behind the motion playing now")] = False,
    stop: Annotated[bool, typer.Option("--stop", help="stop all motion now")] = False,
    compare: Annotated[bool, typer.Option("--compare", help="record what the robot did and compare with the teacher")] = False,
    no_wait: Annotated[bool, typer.Option("--no-wait", help="start and return")] = False,
    *,
    bus: busmod.BusConfig,
) -> None:
    """Play learned primitives (or a sequence of them) on the robot."""
    from palro.v1 import generator_pb2
    from palro_svc.generator import client as act_svc
    from palro_svc.bus.keys import RobotKeys
    from palro_svc.robot.posture import upright_word
    from palro_svc.trainer.models import model_info, model_line

    # Checked before the bus is touched.
    raw_pb = []
    if pb:
        try:
            raw_pb = [float(v) for v in pb.split(",")]
        except ValueError:
            raise BadRequest(f"--pb takes numbers separated by commas, got {pb!r}") from None
        if not all(math.isfinite(v) for v in raw_pb):
            raise BadRequest(f"--pb takes finite numbers (no nan or inf), got {pb!r}")
    keys = RobotKeys(bus.robot)
    with busmod.open_session(bus) as session:
        if stop:
            st = busmod.call(session, keys.generator("stop"), generator_pb2.StopRequest(),
                             generator_pb2.GeneratorStatus, service="generator")
            console.print(f"stopped; robot holding. last play {st.last_stopped_id or '-'}")
            return
        names = list(primitives or []) + [s.strip() for s in sequence.split(",") if s.strip()]
        if not names and not raw_pb:
            raise BadRequest("name a primitive, a --sequence or a --pb")
        # Resolve `latest` once and say which model plays: the one shown is the one used.
        info = model_info(session, model)
        console.print(model_line(info), highlight=False)
        req = generator_pb2.PlayRequest(model_id=info.model_id, primitives=names, pb=raw_pb, teacher_ratio=r,
                                        queue=queue, tag="cli")
        if no_wait:
            rep = busmod.call(session, keys.generator("play"), req, generator_pb2.PlayReply, timeout=60,
                              service="generator")
            console.print(f"play {rep.play_id}: {', '.join(rep.primitives)} ({rep.duration_s:.1f}s)")
            return
        with Live(console=console, refresh_per_second=8) as live:
            if compare:
                results, timeline = act_svc.play_and_compare(
                    session, bus.robot, req, f"act-{time.strftime('%Y%m%d-%H%M%S')}",
                    lambda st: live.update(_status_view(st)))
            else:
                reply, timeline = act_svc.play(session, bus.robot, req, lambda st: live.update(_status_view(st)))
        if not console.is_terminal:
            console.line()  # the live view's last frame ends without a newline there
        up = timeline.upright_always
        console.print("done; " + upright_word(up, "the robot stayed upright", "[red]the robot did NOT stay upright[/]",
                                              "upright unknown (the robot reports no torso tilt)")
                      + (f" (max tilt {timeline.max_tilt:.3f} rad)" if up is not None else ""))
        if compare:
            table = Table(title="tracking on the robot vs the teacher take")
            for col in ("primitive", "RMSE rad", "RMSE scaled", "steps", "upright"):
                table.add_column(col)
            for t in results:
                table.add_row(t.primitive, f"{t.rmse_rad:.4f}", f"{t.rmse_scaled:.4f}", str(t.steps),
                              upright_word(t.upright, "yes", "no", "unknown"))
            console.print(table)
