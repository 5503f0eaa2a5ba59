"""`palro demo`: teach → learn → act, end to end, on a local stack.

Starts a router, the emulator, the recorder, the trainer and the generator
as separate processes (or joins a running stack with --connect), and then,
only through the bus:

1. records the shipped Experiment I choreographies (keyframes in follow mode);
2. trains the Experiment I preset on them (Table 1);
3. generates each primitive at r = 0.3 and r = 0 (eq. (7)) and draws the
   Figure 4 PNGs;
4. plays the dance 3-1-2-3-4 (Figure 5 (b)) and every primitive at r = 0.3
   and at r = 0 on the robot, recording what the robot really did;
5. writes a report folder: figures, an animated GIF of the dance, and a
   summary table (markdown, also printed).

Every process it started is stopped at the end, also on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from palro.v1 import generator_pb2, trainer_pb2
from palro_svc import bus
from palro_svc.errors import PalroError
from palro_svc.launcher import LocalStack
from palro_svc.robot_client import RobotClient
from palro_svc.store_io import atomic_write_bytes, atomic_write_text

log = logging.getLogger("palro.demo")

ROOT = Path(__file__).resolve().parent.parent
CHOREO_DIR = ROOT / "choreo"
DANCE = ["3", "1", "2", "3", "4"]  # Figure 5 (b): Pattern 3-1-2-3-4


@dataclass
class DemoConfig:
    out: Path = Path("demo-report")
    # Join this running stack instead of starting one (its endpoints).
    connect: list[str] | None = None
    robot: str = "r1"
    iterations: int = 0          # 0: the trainer's default for the preset
    optimizer: str = "adam"
    seed: int = 0
    choreographies: list[str] = field(default_factory=lambda: sorted(p.stem for p in CHOREO_DIR.glob("exp1_*.toml")))
    gif: bool = True
    # Reduced budget for CI: record only the first `seconds_per_demo` s of each
    # choreography and skip nothing else.
    seconds_per_demo: float = 0.0
    data_dir: Path | None = None


class Report:
    """Progress lines for the person watching, and the numbers for the summary."""

    def __init__(self, say: Callable[[str], None]):
        self.say = say
        self.rows: dict[str, dict] = {}
        self.facts: dict[str, object] = {}


def _record(session, robot: RobotClient, names: list[str], seconds: float, report: Report) -> list[str]:
    from palro_svc import choreo as choreo_mod
    from palro_svc.choreo_player import record
    from palro_svc.demos_client import RecorderClient

    rec = RecorderClient(session, robot.keys.robot)
    model = robot.model()
    recorded = []
    for name in names:
        ch = choreo_mod.load(CHOREO_DIR / f"{name}.toml", home=model.home)
        ch.validate(model)
        if seconds:
            ch = dataclasses.replace(ch, duration=min(ch.duration, seconds))
        meta = record(robot, rec, name, ch, source=f"choreo/{name}.toml", overwrite=True,
                      notes="recorded by palro demo")
        report.say(f"recorded {name}: {meta.samples} samples, {meta.duration_s:.2f} s at {meta.rate_hz:.0f} Hz"
                   + (f" [{', '.join(meta.flags)}]" if meta.flags else ""))
        recorded.append(name)
    return recorded


def _train(session, demos: list[str], config: DemoConfig, report: Report, on_progress) -> trainer_pb2.JobStatus:
    from palro_svc.trainer_client import start_training

    req = trainer_pb2.TrainRequest(demos=demos, robot=config.robot, preset="exp1", optimizer=config.optimizer,
                                   iterations=config.iterations, seed=config.seed, name="demo")
    st = start_training(session, req, on_progress)
    if st.state != "done":
        raise PalroError(f"training {st.job_id} {st.state}: {st.error}")
    report.say(f"trained {st.model_id}: RMSE {st.rmse:.4f} after {st.iteration} iterations in {st.elapsed_s:.1f} s")
    return st


def _act(session, config: DemoConfig, model, report: Report) -> None:
    from palro_svc.act import play_and_compare

    order = [p.name for p in model.info.primitives]
    for r in (0.3, 0.0):
        req = generator_pb2.PlayRequest(model_id=model.model_id, primitives=order, teacher_ratio=r, tag="demo")
        results, timeline = play_and_compare(session, config.robot, req, f"demo-act-r{r:g}".replace(".", "_"))
        for t in results:
            row = report.rows.setdefault(t.primitive, {})
            row[f"track_r{r:g}"] = t.rmse_rad
            row["upright"] = row.get("upright", True) and t.upright
        report.say(f"played all primitives at r = {r:g} on the robot "
                   f"(max torso tilt {timeline.max_tilt:.3f} rad, {'upright' if timeline.upright_always else 'FELL'})")


def _dance(session, config: DemoConfig, model, out: Path, report: Report):
    """The dance at r = 0, recorded; returns the GIF renderer's process (or None)."""
    import subprocess
    import sys

    from palro_svc.act import play_and_compare
    from palro_svc.demos_client import DemosClient

    req = generator_pb2.PlayRequest(model_id=model.model_id, primitives=DANCE, teacher_ratio=0.0, tag="dance")
    results, timeline = play_and_compare(session, config.robot, req, "demo-dance")
    report.facts["dance_upright"] = timeline.upright_always
    report.facts["dance_max_tilt"] = timeline.max_tilt
    report.facts["dance_tracking_rmse"] = float(np.mean([t.rmse_rad for t in results])) if results else float("nan")
    report.say(f"danced {'-'.join(DANCE)} (r = 0): {'upright' if timeline.upright_always else 'FELL'}, "
               f"mean tracking RMSE {report.facts['dance_tracking_rmse']:.3f} rad")
    demo = DemosClient(session, config.robot).get("demo-dance")
    robot_model = RobotClient(session, config.robot).model()
    _plot_dance(demo, robot_model, out / "fig5b_dance_angles.png")
    if not config.gif:
        return None
    # Rendering takes seconds of CPU: a process of its own, so the robot's
    # next performances are timed (and measured) undisturbed.
    take = out / "logs" / "dance-take.npz"
    np.savez(take, positions=demo.positions, times=demo.times, urdf=robot_model.urdf,
             names=np.array(robot_model.names))
    log_file = open(out / "logs" / "replay.log", "wb")
    return subprocess.Popen([sys.executable, "-m", "sim.replay", str(take), str(out / "dance.gif")],
                            stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def _plot_dance(demo, robot_model, path: Path) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    t = demo.times
    for j, name in enumerate(demo.joint_names):
        if np.ptp(demo.positions[:, j]) > 0.02:
            ax.plot(t, demo.positions[:, j], lw=1, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle (rad)")
    ax.set_title("Figure 5 (b): the dance 3-1-2-3-4 as performed by the robot (measured)")
    ax.legend(fontsize=6, ncol=3)
    ax.grid(alpha=0.3)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def summary_markdown(report: Report, model) -> str:
    lines = [
        "# palro demo report",
        "",
        f"Model `{model.model_id}` (preset exp1 = Table 1, optimizer {model.info.optimizer}, "
        f"{model.info.iterations} iterations, final training RMSE {model.info.final_rmse:.4f}).",
        "RMSE of the network is in scaled units (fraction of each joint's range); tracking RMSE on the "
        "robot is in radians, measured joint angles against the teacher demo.",
        "",
        "| # | primitive | training RMSE | generation RMSE r=0.3 | generation RMSE r=0 "
        "| variance kept r=0 (total / min joint) "
        "| tracking RMSE r=0.3 (rad) | tracking RMSE r=0 (rad) | upright |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i, p in enumerate(model.info.primitives, 1):
        row = report.rows.get(p.name, {})

        def f(key, fmt="{:.4f}"):
            v = row.get(key)
            return fmt.format(v) if v is not None else "—"

        lines.append(f"| {i} | {p.name} | {p.train_rmse:.4f} | {f('gen_r0.3')} | {f('gen_r0')} | "
                     f"{f('var_r0', '{:.2f}')} / {f('var_min_r0', '{:.2f}')} | {f('track_r0.3', '{:.3f}')} | {f('track_r0', '{:.3f}')} | "
                     f"{'yes' if row.get('upright', False) else 'NO'} |")
    facts = report.facts
    lines += [
        "",
        f"Dance 3-1-2-3-4 at r = 0: {'upright' if facts.get('dance_upright') else 'FELL'} throughout "
        f"(max torso tilt {facts.get('dance_max_tilt', float('nan')):.3f} rad), "
        f"mean tracking RMSE {facts.get('dance_tracking_rmse', float('nan')):.3f} rad.",
        "",
        f"Wall time: {facts.get('wall_s', 0):.0f} s. Files: Figure 4 PNGs (`fig4*.png`), "
        "the dance as performed (`fig5b_dance_angles.png`, `dance.gif`), logs in `logs/`.",
    ]
    return "\n".join(lines) + "\n"


def run(config: DemoConfig, say: Callable[[str], None] = print, on_train_progress=None) -> Path:
    from palro_svc.evaluation import evaluate
    from palro_svc.figures import model_figures
    from palro_svc.models_client import fetch_model

    t_start = time.monotonic()
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    report = Report(say)
    join = bool(config.connect)
    bcfg = bus.BusConfig(mode="client", connect=list(config.connect or []), robot=config.robot)
    with LocalStack(out / "logs", bcfg, start_router=not join) as stack:
        if not join:
            data = Path(config.data_dir) if config.data_dir else out / "data"
            env = {"PALRO_DATA": str(data.resolve())}
            for service in ("sim", "recorder", "trainer", "generator"):
                stack.start(service, "--robot", config.robot, extra_env=env)
        with bus.open_session(stack.bus_config) as session, RobotClient(session, config.robot, "demo") as robot:
            if not join:
                stack.wait_alive(session, ["sim", "recorder", "trainer", "generator"])
                say(f"stack up on {stack.endpoint}: router, sim, recorder, trainer, generator")
            robot.model(timeout=15)
            robot.wait_state(10)
            demos = _record(session, robot, config.choreographies, config.seconds_per_demo, report)
            job = _train(session, demos, config, report, on_train_progress)
            model = fetch_model(session, job.model_id)
            results = evaluate(session, model, rs=(0.3, 0.0))
            for name, by_r in results.items():
                row = report.rows.setdefault(name, {})
                row["gen_r0.3"] = by_r[0.3].rmse
                row["gen_r0"] = by_r[0.0].rmse
                row["var_r0"] = by_r[0.0].variance_kept
                row["var_min_r0"] = by_r[0.0].variance_kept_min
            model_figures(session, model, out, r=0.3, results=results)
            say("wrote the Figure 4 PNGs")
            renderer = _dance(session, config, model, out, report)
            try:
                _act(session, config, model, report)
                atomic_write_bytes(out / "robot.png", robot.render(800, 600))
                if renderer is not None:
                    if renderer.wait(120) != 0:
                        raise PalroError(f"rendering the GIF failed (see {out}/logs/replay.log)")
                    say(f"wrote dance.gif ({(out / 'dance.gif').stat().st_size / 1e6:.1f} MB)")
            finally:
                if renderer is not None and renderer.poll() is None:
                    renderer.kill()
                    renderer.wait()
    report.facts["wall_s"] = time.monotonic() - t_start
    md = summary_markdown(report, model)
    atomic_write_text(out / "summary.md", md)
    rows = [dict(primitive=p.name, train_rmse=p.train_rmse, **report.rows.get(p.name, {}))
            for p in model.info.primitives]
    atomic_write_text(out / "summary.json", json.dumps({"model": model.model_id, "rows": rows,
                                                         "facts": report.facts}, indent=2, default=float))
    return out
