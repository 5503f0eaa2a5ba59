"""`palro coordinator`, `palro instructor` and `palro compose ...`: composing
primitives into a complex behaviour by Q-learning (section 2.2, Figure 5)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.console import Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from palro_cli.common import bus_command, cli_errors, console
from palro_svc import bus as busmod
from palro_svc.errors import BadRequest

compose_app = typer.Typer(help="Learn, play and inspect complex behaviours composed of primitives (Q-learning).",
                          no_args_is_help=True)

StateOpt = Annotated[str, typer.Option("--state", help="state design: position (the default: the position "
                                       "alone), step (position + last primitive) or last (the paper's literal "
                                       "reading)")]
OnBadOpt = Annotated[str, typer.Option("--on-bad", help="after a bad step: continue the trial or restart")]


@bus_command
def coordinator(
    *,
    data_dir: Annotated[Optional[Path], typer.Option("--data-dir", help="where the Q tables live "
                                                     "(default $PALRO_DATA or the user's data dir)")] = None,
    bus: busmod.BusConfig,
) -> None:
    """Run the coordinator: Q-learning over a model's primitives from good/bad rewards."""
    from palro_svc.coordinator import service
    from palro_svc.lifecycle import install_stop_signals, setup_logging

    setup_logging("coordinator")
    service.run(bus, service.CoordinatorConfig(data_dir=data_dir), install_stop_signals())


@bus_command
def instructor(
    *,
    target: Annotated[str, typer.Option(help="the behaviour to teach, 1-based primitives, e.g. 3,1,2,3,4")],
    model: Annotated[str, typer.Option(help="model id or latest: whose primitives' takes to compare with")] = "latest",
    task: Annotated[str, typer.Option(help="judge only this task (default: any)")] = "",
    bus: busmod.BusConfig,
) -> None:
    """A simulated instructor: watches the robot, compares with the teacher takes, sends good/bad."""
    from palro_svc.coordinator import instructor as ins
    from palro_svc.lifecycle import install_stop_signals, setup_logging

    setup_logging("instructor")
    ins.run(bus, ins.InstructorConfig(target=target, model_id=model, task=task), install_stop_signals())


def _q_row(st) -> Text:
    out = Text()
    for name, v in zip(st.actions, st.q):
        style = "bold green" if name == st.primitive else ""
        out.append(f"{name}: {v:+.4f}  ", style=style)
    return out


def step_view(st, title: str = "") -> Group:
    """The live view of a running task: trial, step, primitive, reward, Q."""
    head = Text()
    head.append(f"{title or st.task}  ", style="bold")
    head.append(f"{st.phase}", style="bold green" if st.phase == "waiting" else "bold")
    if st.trial:
        head.append(f"   trial {st.trial}  step {st.step + 1}/{st.length}  state {st.state!r}")
        head.append(f"\nplays {st.primitive}" + (" (explored)" if st.explored else ""))
        if st.played:
            head.append(f"   after {'-'.join(st.played)}", style="dim")
    if st.deadline_ns and st.phase == "waiting":
        head.append(f"\nwaiting for good/bad ({max(0.0, st.deadline_ns / 1e9 - time.time()):.0f}s left)",
                    style="yellow")
    done = st.trials_done
    rate = f"{st.successes}/{done} ({100.0 * st.successes / done:.0f} %)" if done else "-"
    head.append(f"\nlast reward {st.last_reward:+g}   successes {rate}   streak {st.success_streak}")
    c = st.counters
    head.append(f"\nrewards applied {c.applied}, ignored: stale {c.stale}, duplicate {c.duplicate}, "
                f"no step {c.no_active_step}, refused {c.refused}; timeouts {c.timeouts}", style="dim")
    parts = [head, Text("Q(state, ·): ", style="dim") + _q_row(st)]
    if st.message:
        parts.append(Text(st.message, style="yellow"))
    return Group(*parts)


@compose_app.command("learn")
@bus_command
def learn(
    task: Annotated[str, typer.Argument(help="the task's name, e.g. dance")],
    length: Annotated[int, typer.Option(help="steps of the behaviour (the dance: 5); needed for a new task")] = 0,
    model: Annotated[str, typer.Option(help="model id or latest (default: the task's model, else the newest)")] = "",
    state: StateOpt = "",
    on_bad: OnBadOpt = "",
    trials: Annotated[int, typer.Option(help="trials to run now (0: until stopped)")] = 0,
    stop_after: Annotated[int, typer.Option("--stop-after", help="stop after this many successful trials "
                                            "in a row (0: never)")] = 0,
    alpha: Annotated[Optional[float], typer.Option(help="λ, learning rate of Q (Table 2: 0.1)")] = None,
    gamma: Annotated[Optional[float], typer.Option(help="γ, discount rate (Table 2: 0.9)")] = None,
    epsilon: Annotated[Optional[float], typer.Option(help="ε, rate of random action (Table 2: 0.1)")] = None,
    reward_good: Annotated[Optional[float], typer.Option(help="R for good (Table 2: 0.1)")] = None,
    reward_bad: Annotated[Optional[float], typer.Option(help="R for bad (Table 2: -0.1)")] = None,
    seed: Annotated[Optional[int], typer.Option(help="seed of the action selection")] = None,
    reward_timeout: Annotated[float, typer.Option(help="s to wait for a step's reward (0: the task's, 30 s "
                                                  "for a new one)")] = 0.0,
    on_timeout: Annotated[str, typer.Option(help="a step without reward: skip (no update) or bad")] = "",
    r: Annotated[float, typer.Option("--r", help="teacher ratio of eq. (7) for the plays")] = 0.0,
    new_model: Annotated[bool, typer.Option("--new-model", help="start the task on another model "
                                            "(the old model's table is kept)")] = False,
    reset: Annotated[bool, typer.Option("--reset", help="forget the task's table on this model")] = False,
    no_wait: Annotated[bool, typer.Option("--no-wait", help="start and return")] = False,
    *,
    bus: busmod.BusConfig,
) -> None:
    """Learn (or go on learning) a task from good/bad rewards, with a live view."""
    from palro.v1 import coordinator_pb2
    from palro_svc.coordinator.client import CoordinatorClient

    req = coordinator_pb2.LearnRequest(task=task, length=length, model_id=model, state_design=state, on_bad=on_bad,
                                       trials=trials, reward_timeout_s=reward_timeout, on_timeout=on_timeout,
                                       teacher_ratio=r, new_model=new_model, reset=reset,
                                       stop_after_successes=stop_after)
    for name, v in (("alpha", alpha), ("gamma", gamma), ("epsilon", epsilon), ("reward_good", reward_good),
                    ("reward_bad", reward_bad), ("seed", seed)):
        if v is not None:
            setattr(req, name, v)
    with busmod.open_session(bus) as session:
        client = CoordinatorClient(session, bus.robot)
        latest, sub = client.watch()
        info = client.learn(req)
        console.print(f"learning [bold]{info.task}[/] on model {info.model_id}: length {info.length}, "
                      f"{len(info.states)} states × {len(info.actions)} actions ({info.state_design}, "
                      f"on bad: {info.on_bad}), from trial {info.trials + 1}")
        if no_wait:
            return
        try:
            with Live(console=console, refresh_per_second=4) as live:
                started = time.monotonic()
                while True:
                    st = latest.wait(1.0) or client.state()
                    live.update(step_view(st))
                    if st.phase in ("done", "idle") and time.monotonic() - started > 1.0:
                        break
        except KeyboardInterrupt:
            console.print("stopping the task after its step …")
            st = client.stop()
        finally:
            sub.undeclare()
        info = client.show(task)
        _print_summary(info)


def _print_summary(info) -> None:
    ok = sum(info.trial_success)
    console.print(f"{info.task}: {info.trials} trials, {ok} successful; greedy now: {'-'.join(info.greedy)}")


@compose_app.command("stop")
@bus_command
def stop(*, bus: busmod.BusConfig) -> None:
    """Stop the task being learned (after its current step)."""
    from palro_svc.coordinator.client import CoordinatorClient

    with busmod.open_session(bus) as session:
        st = CoordinatorClient(session, bus.robot).stop()
    console.print(f"stopped; {st.task or '-'} at trial {st.trials_done}")


def _greedy_cells(info) -> list[tuple[int, int]]:
    from palro_svc.coordinator.qlearning import StateDesign, greedy_path

    q = np.array(info.q).reshape(len(info.states), len(info.actions))
    return greedy_path(q, StateDesign(info.state_design, info.length, list(info.actions)))


@compose_app.command("show")
@bus_command
def show(
    task: Annotated[str, typer.Argument(help="the task")],
    out: Annotated[Optional[Path], typer.Option("--out", help="write the Q heat map and learning curve PNGs "
                                                "here")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the task as JSON")] = False,
    *,
    bus: busmod.BusConfig,
) -> None:
    """The task's Q table (heat map), its learning curve and greedy sequence."""
    from google.protobuf.json_format import MessageToDict

    from palro_svc import figures
    from palro_svc.coordinator.client import CoordinatorClient

    with busmod.open_session(bus) as session:
        info = CoordinatorClient(session, bus.robot).show(task)
    q = np.array(info.q).reshape(len(info.states), len(info.actions))
    if as_json:
        print(json.dumps(MessageToDict(info, preserving_proto_field_name=True)))
    else:
        table = Table(title=f"Q of task {info.task} on model {info.model_id} ({info.state_design})")
        table.add_column("state")
        for a in info.actions:
            table.add_column(a, justify="right")
        cells = set(_greedy_cells(info))
        for s, name in enumerate(info.states):
            if not q[s].any() and (s, int(np.argmax(q[s]))) not in cells:
                continue  # never visited
            table.add_row(name, *[(f"[bold]{v:+.4f}[/]" if (s, a) in cells else f"{v:+.4f}")
                                  for a, v in enumerate(q[s])])
        console.print(table)
        _print_summary(info)
    if out:
        out.mkdir(parents=True, exist_ok=True)
        figures.q_heatmap_png(out / f"{task}_q.png", q, info.states, info.actions,
                              f"Q of {task} on {info.model_id} after {info.trials} trials", _greedy_cells(info))
        ok = np.array(info.trial_success, float)
        running = np.cumsum(ok) / np.arange(1, len(ok) + 1) if len(ok) else ok
        window = np.array([ok[max(0, i - 4):i + 1].mean() for i in range(len(ok))])
        figures.learning_curve_png(out / f"{task}_curve.png",
                                   [("success (last 5 trials)", window), ("success so far", running)],
                                   f"{task}: learning on the robot (1 run)", paper_trial=None)
        console.print(f"wrote {out / f'{task}_q.png'} and {out / f'{task}_curve.png'}")


@compose_app.command("play")
@bus_command
def play(
    task: Annotated[str, typer.Argument(help="the task")],
    r: Annotated[float, typer.Option("--r", help="teacher ratio of eq. (7)")] = 0.0,
    out: Annotated[Optional[Path], typer.Option("--out", help="write Figure 5 (b), the joint angles, here")] = None,
    *,
    bus: busmod.BusConfig,
) -> None:
    """Play the task's greedy policy (no exploration) on the robot."""
    from palro_svc.coordinator.client import CoordinatorClient
    from palro_svc.coordinator.play import play_greedy

    with busmod.open_session(bus) as session:
        client = CoordinatorClient(session, bus.robot)
        info = client.show(task)
        console.print(f"playing {task}: {'-'.join(info.greedy)} (model {info.model_id})")
        result = play_greedy(session, bus.robot, task, r, out)
    console.print(f"done in {result['duration_s']:.1f}s; the robot stayed "
                  f"{'upright' if result['upright'] else '[red]NOT upright[/]'}")
    if out:
        console.print(f"wrote {result['figure']}")


@compose_app.command("curve")
@cli_errors
def curve(
    target: Annotated[str, typer.Option(help="the behaviour, 1-based primitives")] = "3,1,2,3,4",
    primitives: Annotated[int, typer.Option(help="number of primitives (actions)")] = 4,
    runs: Annotated[int, typer.Option(help="independent runs averaged (the paper: 10)")] = 10,
    trials: Annotated[int, typer.Option(help="trials per run")] = 40,
    state: StateOpt = "position",
    on_bad: OnBadOpt = "continue",
    alpha: Annotated[float, typer.Option(help="λ (Table 2)")] = 0.1,
    gamma: Annotated[float, typer.Option(help="γ (Table 2)")] = 0.9,
    epsilon: Annotated[float, typer.Option(help="ε (Table 2)")] = 0.1,
    reward_good: Annotated[float, typer.Option(help="R good (Table 2)")] = 0.1,
    reward_bad: Annotated[float, typer.Option(help="R bad (Table 2)")] = -0.1,
    seed: Annotated[int, typer.Option(help="seed of the first run")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="print the per-trial success rates as JSON")] = False,
    out: Annotated[Optional[Path], typer.Option("--out", help="write Figure 5 (a) as a PNG here")] = None,
) -> None:
    """Figure 5 (a) without a robot: a judge that knows the target says good/bad."""
    from palro_svc import figures
    from palro_svc.coordinator.qlearning import QConfig, learning_curve, parse_target

    if not 1 <= runs <= 10000 or not 1 <= trials <= 100000:
        raise BadRequest("runs must be within 1..10000 and trials within 1..100000")
    tgt = parse_target(target, primitives)
    cfg = QConfig(alpha, gamma, epsilon, reward_good, reward_bad, seed)
    res = learning_curve(tgt, primitives, runs=runs, trials=trials, design=state, on_bad=on_bad, cfg=cfg)
    if as_json:
        print(json.dumps(res))
    else:
        console.print(f"target {'-'.join(map(str, res['target']))}, {runs} runs × {trials} trials, "
                      f"state {state}, on bad {on_bad}")
        console.print(f"every run's greedy policy right from trial {res['first_all_greedy'] or 'never'}; "
                      f"every played trial right from trial {res['first_all_played'] or 'never'}")
        console.print("success rate per trial (played, ε-greedy): "
                      + " ".join(f"{v:.1f}" for v in res["success_rate"]))
        console.print("greedy policy right per trial:            "
                      + " ".join(f"{v:.1f}" for v in res["greedy_success_rate"]))
    if out:
        out.mkdir(parents=True, exist_ok=True)
        path = figures.learning_curve_png(
            out / f"curve_{state}_{on_bad}.png",
            [("greedy policy right", res["greedy_success_rate"]), ("trial played right (ε-greedy)",
                                                                   res["success_rate"])],
            f"Figure 5 (a): {'-'.join(map(str, res['target']))}, state {state}, on bad {on_bad}, "
            f"{runs} runs")
        if not as_json:
            console.print(f"wrote {path}")


@compose_app.command("tasks")
@bus_command
def tasks(*, bus: busmod.BusConfig) -> None:
    """The coordinator's tasks."""
    from palro_svc.coordinator.client import CoordinatorClient

    with busmod.open_session(bus) as session:
        found = CoordinatorClient(session, bus.robot).tasks()
    table = Table(title="tasks")
    for col in ("task", "model", "length", "state", "trials", "greedy"):
        table.add_column(col)
    for t in found:
        table.add_row(t.task, t.model_id, str(t.length), t.state_design, str(t.trials), "-".join(t.greedy))
    console.print(table)
