"""`palro reward good|bad` and `palro reward --keys`: a person's good/bad on the bus."""

from __future__ import annotations

import time
from typing import Annotated, Optional

import typer
from rich.console import Group
from rich.live import Live
from rich.text import Text

from palro_cli.common import bus_command, console
from palro_svc import bus as busmod
from palro_svc.errors import BadRequest

VERDICTS = {"good": True, "bad": False}
KEY_HELP = "g / ↑ good    b / ↓ bad    q quit"


def _answer_line(what: str, trial: int, step: int, r: float) -> str:
    if what == "applied":
        return f"applied to trial {trial} step {step + 1} (R {r:+g})"
    return f"ignored: {what.replace('_', ' ')}"


@bus_command
def reward(
    verdict: Annotated[Optional[str], typer.Argument(help="good or bad")] = None,
    keys: Annotated[bool, typer.Option("--keys", help="interactive: g / ↑ good, b / ↓ bad, q quit "
                                       "(a plain terminal, works over SSH)")] = False,
    task: Annotated[str, typer.Option(help="the task it judges (default: the active one)")] = "",
    trial: Annotated[Optional[int], typer.Option(help="the trial it answers (default: the step waiting now)")] = None,
    step: Annotated[Optional[int], typer.Option(help="the step it answers, 1-based")] = None,
    *,
    bus: busmod.BusConfig,
) -> None:
    """Say good or bad to the coordinator about the step the robot just played."""
    from palro_svc.coordinator.client import CoordinatorClient, make_reward

    if keys == (verdict is not None):
        raise BadRequest("give good or bad, or --keys")
    if verdict is not None and verdict not in VERDICTS:
        raise BadRequest(f"say good or bad, not {verdict!r}")
    if step is not None and step < 1:
        raise BadRequest("--step is 1-based")
    with busmod.open_session(bus) as session:
        client = CoordinatorClient(session, bus.robot)
        if not keys:
            msg = make_reward(VERDICTS[verdict], "cli", utterance=verdict, task=task, trial=trial,
                              step=None if step is None else step - 1)
            console.print(_answer_line(*client.reward_and_wait(msg)))
            return
        _keys_loop(client)


def _view(st, last: str) -> Group:
    from palro_cli.compose_cmds import step_view

    parts = [step_view(st, "reward keys")]
    if last:
        parts.append(Text(last, style="cyan"))
    parts.append(Text(KEY_HELP, style="dim"))
    return Group(*parts)


def _keys_loop(client) -> None:
    from palro_cli.keys import TerminalKeys
    from palro_svc.coordinator.client import make_reward

    latest, sub = client.watch()
    last = ""
    try:
        st = client.state()
        with TerminalKeys() as term, Live(_view(st, last), console=console, refresh_per_second=4) as live:
            while True:
                st = latest.take() or st
                live.update(_view(st, last))
                key = term.read(0.25)
                if key is None:
                    continue
                if key in ("q", "eof", "esc"):
                    break
                good = {"g": True, "up": True, "b": False, "down": False}.get(key)
                if good is None:
                    continue
                # Answer the step on screen: a key pressed for a step that has
                # just moved on is then stale, not applied to the next one.
                trial, step = (st.trial, st.step) if st.phase in ("playing", "waiting") and st.trial else (None, None)
                msg = make_reward(good, "keys", utterance=key, task=st.task, trial=trial, step=step)
                answer = _answer_line(*client.reward_and_wait(msg))
                last = f"{'good' if good else 'bad'} → {answer}  ({time.strftime('%H:%M:%S')})"
    finally:
        sub.undeclare()
