"""`palro demo`: teach → learn → act, end to end, on a local stack.

Starts a router, the emulator, the recorder, the trainer, the generator and
the coordinator as separate processes (or joins a running stack with --connect), and then,
only through the bus:

1. records the shipped Experiment I choreographies (keyframes in follow mode);
2. trains the Experiment I preset on them (Table 1);
3. generates each primitive at r = 0.3 and r = 0 (eq. (7)) and draws the
   Figure 4 PNGs;
4. lets the coordinator learn the dance 3-1-2-3-4 on the robot from the
   simulated instructor's good/bad (Q-learning, shortened plays), then plays
   the learned dance (Figure 5 (b)) and every primitive at r = 0.3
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
from pathlib import Path
from typing import Callable

import numpy as np

from palro.v1 import generator_pb2, trainer_pb2
from palro_svc import bus
from palro_svc.errors import PalroError, Unsupported
from palro_svc.jobs.demo_run import DEMO_NOTES, DemoConfig, DemoRun, Report
from palro_svc.jobs.stack import LocalStack
from palro_svc.robot.client import RobotClient
from palro_svc.robot.posture import all_upright, upright_word
from palro_svc.store_io import atomic_write_bytes, atomic_write_text

log = logging.getLogger("palro.demo")

DANCE = ["3", "1", "2", "3", "4"]  # Figure 5 (b): Pattern 3-1-2-3-4


def _record(session, robot: RobotClient, names: list[str], seconds: float, report: Report) -> list[str]:
    from palro_svc.recorder import choreo as choreo_mod
    from palro_svc.recorder.choreo_player import record
    from palro_svc.recorder.client import RecorderClient

    from palro_svc.errors import Conflict
    from palro_svc.recorder.client import TakesClient

    rec = RecorderClient(session, robot.keys.robot)
    model = robot.model()
    # Never overwrite a person's takes: only those an earlier demo recorded.
    theirs = [m.name for m in TakesClient(session, robot.keys.robot).list()
              if m.name in names and m.notes != DEMO_NOTES]
    if theirs:
        raise Conflict(f"the recorder of {robot.keys.robot} has takes of the demo's names that palro demo did not "
                       f"record: {', '.join(theirs)}; rename them (`palro takes mv`) or run the demo on its own stack")
    recorded = []
    for name in names:
        ch = choreo_mod.load(choreo_mod.shipped_path(name), home=model.home)
        ch.validate(model)
        if seconds:
            ch = dataclasses.replace(ch, duration=min(ch.duration, seconds))
        meta = record(robot, rec, name, ch, source=f"choreo/{name}.toml", overwrite=True,
                      notes=DEMO_NOTES)
        report.say(f"recorded {name}: {meta.samples} samples, {meta.duration_s:.2f} s at {meta.rate_hz:.0f} Hz"
                   + (f" [{', '.join(meta.flags)}]" if meta.flags else ""))
        recorded.append(name)
    return recorded


def _train(session, takes: list[str], config: DemoConfig, report: Report, on_progress, preset: str = "exp1",
           iterations: int | None = None) -> trainer_pb2.JobStatus:
    from palro_svc.trainer.client import start_training

    req = trainer_pb2.TrainRequest(takes=takes, robot=config.robot, preset=preset, optimizer=config.optimizer,
                                   iterations=config.iterations if iterations is None else iterations,
                                   seed=config.seed, name="demo" if preset == "exp1" else f"demo-{preset}")
    st = start_training(session, req, on_progress)
    if st.state != "done":
        raise PalroError(f"training {st.job_id} {st.state}: {st.error}")
    report.say(f"trained {st.model_id}: RMSE {st.rmse:.4f} after {st.iteration} iterations in {st.elapsed_s:.1f} s")
    return st


def _act(session, config: DemoConfig, model, report: Report) -> None:
    from palro_svc.generator.client import play_and_compare

    order = [p.name for p in model.info.primitives]
    for r in (0.3, 0.0):
        req = generator_pb2.PlayRequest(model_id=model.model_id, primitives=order, teacher_ratio=r, tag="demo")
        results, timeline = play_and_compare(session, config.robot, req, f"demo-act-r{r:g}".replace(".", "_"))
        for t in results:
            row = report.rows.setdefault(t.primitive, {})
            row[f"track_r{r:g}"] = t.rmse_rad
            # None (unknown) for a robot without an IMU: never read as upright or fallen.
            row["upright"] = all_upright([*([row["upright"]] if "upright" in row else []), t.upright])
        report.say(f"played all primitives at r = {r:g} on the robot ({_posture(timeline)})")


def _posture(timeline) -> str:
    up = timeline.upright_always
    return upright_word(up) + (f", max torso tilt {timeline.max_tilt:.3f} rad" if up is not None else "")


def _compose(run: DemoRun, join: bool) -> list[str]:
    """Step (iii): the coordinator learns the dance on the robot from the
    simulated instructor's good/bad (jobs/compose_stage.py); returns the
    learned order (1-based primitive numbers)."""
    from palro_svc.jobs.compose_stage import run_stage

    if join and not any(k.endswith(f"/{run.config.robot}/alive/coordinator") for k in bus.alive_keys(run.session)):
        run.report.say("no coordinator on the bus: the dance is not learned, the paper's order is danced")
        return DANCE
    return run_stage(run)["sequence"]


def _dance(session, config: DemoConfig, model, out: Path, report: Report, sequence: list[str] = DANCE):
    """The dance at r = 0 (`sequence`: the order learned by the coordinator),
    recorded; returns the GIF renderer's process (or None)."""
    import subprocess
    import sys

    from palro_svc.generator.client import play_and_compare
    from palro_svc.recorder.client import TakesClient

    req = generator_pb2.PlayRequest(model_id=model.model_id, primitives=list(sequence), teacher_ratio=0.0,
                                    tag="dance")
    results, timeline = play_and_compare(session, config.robot, req, "demo-dance")
    report.facts["dance_upright"] = timeline.upright_always
    report.facts["dance_max_tilt"] = timeline.max_tilt
    report.facts["dance_tracking_rmse"] = float(np.mean([t.rmse_rad for t in results])) if results else float("nan")
    report.say(f"danced {'-'.join(sequence)} (r = 0): {_posture(timeline)}, "
               f"mean tracking RMSE {report.facts['dance_tracking_rmse']:.3f} rad")
    danced = TakesClient(session, config.robot).get("demo-dance")
    robot_model = RobotClient(session, config.robot).model()
    _plot_dance(danced, robot_model, out / "fig5b_dance_angles.png")
    if not config.gif:
        return None
    # Rendering takes seconds of CPU: a process of its own, so the robot's
    # next performances are timed (and measured) undisturbed.
    take = out / "logs" / "dance-take.npz"
    np.savez(take, positions=danced.positions, times=danced.times, urdf=robot_model.urdf,
             names=np.array(robot_model.names))
    log_file = open(out / "logs" / "replay.log", "wb")
    return subprocess.Popen([sys.executable, "-m", "palro_sim.replay", str(take), str(out / "dance.gif")],
                            stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def _plot_dance(danced, robot_model, path: Path) -> None:
    from palro_svc import figures

    figures.joint_angles_png(path, danced.times, danced.positions, list(danced.joint_names),
                             "Figure 5 (b): the dance 3-1-2-3-4 as performed by the robot (measured)",
                             moving_only=True)


def summary_markdown(report: Report, model, results: dict | None = None, stages_md: str = "") -> str:
    """`results`: jobs.evaluation.evaluate's {primitive: {r: Reproduction}}; fidelity (rnnpb/fidelity.py)
    is the headline, what a person sees, on the moving joints only."""
    fid = results or {}
    lines = [
        "# palro demo report",
        "",
        f"Model `{model.model_id}` (preset exp1, optimizer {model.info.optimizer}, "
        f"{model.info.iterations} iterations, final training RMSE {model.info.final_rmse:.4f}).",
        "Fidelity of each generated primitive against its take, on the joints that move in the take "
        "(std > 1 % of the range): variance kept min / median over those joints (target 0.8-1.25), "
        "phase = correlation after the best shift within ±0.5 s (min over joints, target ≥ 0.9), "
        "the worst joint's RMSE in radians. Tracking RMSE on the robot is in radians, measured joint angles "
        "against the teacher take.",
        "",
        "| # | primitive | moving joints | r=0 var kept | r=0 phase | r=0.3 var kept | r=0.3 phase "
        "| r=0 RMSE (rad) | tracking RMSE r=0.3 (rad) | tracking RMSE r=0 (rad) | upright |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for i, p in enumerate(model.info.primitives, 1):
        row = report.rows.get(p.name, {})

        def f(key, fmt="{:.4f}"):
            v = row.get(key)
            return fmt.format(v) if v is not None else "—"

        def fd(r, what):
            rep = fid.get(p.name, {}).get(r)
            q = rep.fidelity if rep is not None else None
            if q is None:
                return "—"
            if what == "var":
                return f"{q.var_kept_min:.2f} / {q.var_kept_median:.2f}"
            if what == "phase":
                return f"{q.phase_min:.2f}"
            if what == "n":
                return str(len(q.joints))
            return f"{q.rmse_rad_max:.3f}"

        lines.append(f"| {i} | {p.name} | {fd(0.0, 'n')} | {fd(0.0, 'var')} | {fd(0.0, 'phase')} | {fd(0.3, 'var')} | "
                     f"{fd(0.3, 'phase')} | {fd(0.0, 'rmse')} | {f('track_r0.3', '{:.3f}')} | {f('track_r0', '{:.3f}')} | "
                     f"{upright_word(row.get('upright'), 'yes', 'NO', 'unknown')} |")
    facts = report.facts
    lines += [
        "",
        f"Dance 3-1-2-3-4 at r = 0: {upright_word(facts.get('dance_upright'), 'upright throughout', 'FELL')} "
        f"(max torso tilt {facts.get('dance_max_tilt', float('nan')):.3f} rad), "
        f"mean tracking RMSE {facts.get('dance_tracking_rmse', float('nan')):.3f} rad.",
        "",
        f"Wall time: {facts.get('wall_s', 0):.0f} s. Files: Figure 4 PNGs (`fig4*.png`), "
        "the dance as performed (`fig5b_dance_angles.png`, `dance.gif`), logs in `logs/`.",
    ]
    if stages_md:  # the Q-learning and voice stages' own sections, one heading level down
        lines += ["", *("#" + ln if ln.startswith("#") else ln for ln in stages_md.strip().splitlines())]
    return "\n".join(lines) + "\n"


def _watch_live(session, stack, config: DemoConfig, say: Callable[[str], None]) -> None:
    """With `view`, start `palro view` beside the stack and say where to look; else say how."""
    from palro_svc.viewer import default_host, view_url

    if not config.view:
        say("watch it live in a browser: `palro demo --view` (or `palro view` against this stack)")
        return
    stack.start("view", "--robot", config.robot, "--port", str(config.view_port),
                "--grpc-port", str(config.view_grpc_port))
    stack.wait_alive(session, ["view"])
    say(f"watch it live: open {view_url(default_host(), config.view_port, config.view_grpc_port)}")


def run(config: DemoConfig, say: Callable[[str], None] = print, on_train_progress=None) -> Path:
    from palro_svc.jobs.evaluation import evaluate
    from palro_svc.jobs.figures import model_figures
    from palro_svc.trainer.models import fetch_model

    t_start = time.monotonic()
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    report = Report(say)
    join = bool(config.connect or config.zenoh_config)
    bcfg = bus.BusConfig(mode="client", connect=list(config.connect or []), config_file=config.zenoh_config,
                         robot=config.robot)
    with LocalStack(out / "logs", bcfg, start_router=not join) as stack:
        if not join:
            data = Path(config.data_dir) if config.data_dir else out / "data"
            env = {"PALRO_DATA": str(data.resolve())}
            for service in bus.stack_services():
                stack.start(service, "--robot", config.robot, extra_env=env)
        with bus.open_session(stack.bus_config) as session, RobotClient(session, config.robot, "demo") as robot:
            if not join:
                stack.wait_alive(session, bus.stack_services())
                say(f"stack up on {stack.endpoint}: router, {', '.join(bus.stack_services())}")
            _watch_live(session, stack, config, say)
            robot.model(timeout=15)
            robot.wait_state(10)
            takes = _record(session, robot, config.choreographies, config.seconds_per_take, report)
            job = _train(session, takes, config, report, on_train_progress)
            model = fetch_model(session, job.model_id)
            results = evaluate(session, model, rs=(0.3, 0.0))
            for name, by_r in results.items():
                row = report.rows.setdefault(name, {})
                for r, rep in by_r.items():
                    row[f"gen_r{r:g}"] = rep.rmse
                    if rep.fidelity is not None:  # the headline: moving joints only (rnnpb/fidelity.py)
                        row[f"var_min_r{r:g}"] = rep.fidelity.var_kept_min
                        row[f"phase_min_r{r:g}"] = rep.fidelity.phase_min
            model_figures(session, model, out, r=0.3, results=results)
            say("wrote the Figure 4 PNGs")
            demo = DemoRun(session, stack, config, robot, report, out, model,
                           record=lambda names, seconds: _record(session, robot, names, seconds, report),
                           train=lambda takes, preset, its: _train(session, takes, config, report, on_train_progress,
                                                                   preset, its))
            dance = _compose(demo, join)
            renderer = _dance(session, config, model, out, report, dance)
            try:
                _act(session, config, model, report)
                try:
                    atomic_write_bytes(out / "robot.png", robot.render(800, 600))
                except Unsupported as exc:  # rendering is optional in the robot contract
                    say(f"no robot.png: {exc}")
                if config.voice:
                    from palro_svc.jobs import voice_stage

                    voice_stage.run_stage(demo)
                if renderer is not None:
                    if renderer.wait(120) != 0:
                        raise PalroError(f"rendering the GIF failed (see {out}/logs/replay.log)")
                    say(f"wrote dance.gif ({(out / 'dance.gif').stat().st_size / 1e6:.1f} MB)")
            finally:
                if renderer is not None and renderer.poll() is None:
                    renderer.kill()
                    renderer.wait()
    report.facts["wall_s"] = time.monotonic() - t_start
    stages = "\n".join(p.read_text() for p in (out / "compose.md", out / "voice.md") if p.is_file())
    md = summary_markdown(report, model, results, stages)
    atomic_write_text(out / "summary.md", md)
    rows = [dict(primitive=p.name, train_rmse=p.train_rmse, **report.rows.get(p.name, {}))
            for p in model.info.primitives]
    atomic_write_text(out / "summary.json", json.dumps({"model": model.model_id, "rows": rows,
                                                         "facts": report.facts}, indent=2, default=float))
    return out
