"""The main job's Q-learning stage (`palro demo`): the paper's step (iii),
a stage like jobs/voice_stage.py (`run_stage(run)`, jobs/demo_run.py).

1. Figure 5 (a) without a robot: `learning_curve` (10 runs, a judge that
   knows the target), as `compose curve` computes it.
2. Shortened plays: a robot learning run plays about 50 steps, too long at
   the takes' full 6-7 s. So the stage cuts the first `seconds` of each
   recorded take (through the recorder), trains a small model on those cuts
   with the same primitive names, and learns on that model: every play is
   the first `seconds` s of its primitive.
3. The coordinator learns the dance on the emulated robot, the simulated
   instructor (started here, on the short model) judging what the robot
   did, until a trial succeeds (at most `max_trials`).
4. The Q table, the robot's learning curve and compose.md go into the report;
   the learned sequence is returned so that the job dances it with the full
   primitives (Figure 5 (b)).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from palro.v1 import coordinator_pb2, trainer_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.errors import Conflict, PalroError
from palro_svc.jobs.demo_run import DEMO_NOTES, DemoRun

TARGET = [2, 0, 1, 2, 3]  # 3-1-2-3-4, 0-based
TASK = "demo-dance"


@dataclass
class ComposeStageConfig:
    seconds: float = 0.7          # the first s of each take that a play shows
    iterations: int = 300         # training of the short model
    max_trials: int = 25
    stop_after: int = 1           # successful trials in a row
    seed: int = 0
    # The fastest design these rewards allow (docs/coordinator.md): about 4
    # trials instead of the step design's 10, so that `make demo` stays
    # within 5 minutes; the step design's robot run is in bench/results.
    state_design: str = "position"


def _short_takes(session, robot: str, takes: list[str], seconds: float, notes: str) -> list[str]:
    from palro_svc.recorder.client import Take, TakesClient

    client = TakesClient(session, robot, timeout=15.0)
    names = [f"{t}-first{seconds:g}s".replace(".", "_") for t in takes]
    theirs = [m.name for m in client.list() if m.name in names and m.notes != notes]
    if theirs:
        raise Conflict(f"takes {', '.join(theirs)} exist and were not made by palro demo: rename them")
    for take_name, short in zip(takes, names):
        take = client.get(take_name)
        keep = take.times <= seconds + 1e-9
        meta = type(take.meta)()
        meta.CopyFrom(take.meta)
        meta.name, meta.notes = short, notes
        client.put(Take(meta, take.stamps_ns[keep], take.positions[keep]), overwrite=True)
    return names


def run_stage(run: DemoRun, cfg: ComposeStageConfig | None = None) -> dict:
    """Returns the facts for the report (also `run.report.facts["compose"]`),
    with `sequence` the learned dance as 1-based primitive numbers (text)."""
    from palro_svc import figures
    from palro_svc.coordinator.client import CoordinatorClient
    from palro_svc.coordinator.qlearning import QConfig, learning_curve
    from palro_svc.trainer.client import start_training

    cfg = cfg or ComposeStageConfig()
    session, robot, out, say = run.session, run.config.robot, run.out, run.report.say
    prims = list(run.model.info.primitives)
    takes, primitive_names = [p.take for p in prims], [p.name for p in prims]
    t0 = time.monotonic()
    facts: dict = {}
    curve = learning_curve(TARGET, 4, runs=10, trials=40, design=cfg.state_design, on_bad="continue", cfg=QConfig(seed=0))
    figures.learning_curve_png(out / "fig5a_curve.png",
                               [("greedy policy is the dance", curve["greedy_success_rate"]),
                                ("trial played right (ε-greedy)", curve["success_rate"])],
                               "Figure 5 (a): 3-1-2-3-4, 10 runs, judge that knows the target (compose curve)")
    facts["curve_first_all_greedy"] = curve["first_all_greedy"]
    say(f"compose curve: the greedy policy of all 10 runs is the dance from trial {curve['first_all_greedy']} "
        "(paper: 12)")

    short = _short_takes(session, robot, takes, cfg.seconds, DEMO_NOTES)
    req = trainer_pb2.TrainRequest(takes=short, robot=robot, preset="exp1", optimizer="adam",
                                   iterations=cfg.iterations, seed=cfg.seed, name="demo-compose",
                                   primitive_names=primitive_names)
    job = start_training(session, req)
    if job.state != "done":
        raise PalroError(f"training the short model {job.job_id} {job.state}: {job.error}")
    say(f"trained {job.model_id} on the first {cfg.seconds:g} s of each take (RMSE {job.rmse:.4f}, "
        f"{job.elapsed_s:.0f} s) for the shortened plays")
    run.stack.start("instructor", "--robot", robot, "--target", ",".join(str(i + 1) for i in TARGET),
                    "--model", job.model_id, "--task", TASK)
    run.stack.wait_alive(session, ["instructor"])

    c = CoordinatorClient(session, robot)
    keys = RobotKeys(robot)
    results: list = []
    lock = threading.Lock()

    def on_trial(msg: coordinator_pb2.TrialResult) -> None:
        if msg.task == TASK:
            with lock:
                results.append(msg)

    sub = bus.subscribe(session, keys.coordinator("trial"), coordinator_pb2.TrialResult, on_trial)
    greedy_by_trial: list[list[str]] = []
    t_learn = time.monotonic()
    try:
        # A demo stopped mid-learning leaves its run to be resumed: this one starts afresh.
        c.stop()
        c.learn(coordinator_pb2.LearnRequest(task=TASK, length=5, model_id=job.model_id, trials=cfg.max_trials,
                                             state_design=cfg.state_design, on_bad="continue",
                                             stop_after_successes=cfg.stop_after, seed=cfg.seed, new_model=True,
                                             reset=True, reward_timeout_s=20))
        seen = 0
        while True:
            st = c.state()
            with lock:
                fresh = results[seen:]
            for res in fresh:
                greedy_by_trial.append(list(c.show(TASK).greedy))
                say(f"trial {res.trial}: {'-'.join(str(primitive_names.index(p) + 1) for p in res.played)} "
                    f"{'success' if res.success else 'failed'}")
            seen += len(fresh)
            if st.task == TASK and st.phase in ("done", "idle") and time.monotonic() - t_learn > 2:
                break
            time.sleep(0.3)
    finally:
        sub.undeclare()
    learn_s = time.monotonic() - t_learn
    info = c.show(TASK)
    dance = [primitive_names[i] for i in TARGET]
    q = np.array(info.q).reshape(len(info.states), len(info.actions))
    from palro_svc.coordinator.qlearning import StateDesign, greedy_path

    cells = greedy_path(q, StateDesign(info.state_design, info.length, list(info.actions)))
    figures.q_heatmap_png(out / "fig_q_table.png", q, info.states,
                          [f"{i + 1} {a}" for i, a in enumerate(info.actions)],
                          f"Q of the dance on {info.model_id} after {info.trials} trials (greedy path outlined)",
                          cells)
    first_greedy = next((k + 1 for k in range(len(greedy_by_trial))
                         if all(g == dance for g in greedy_by_trial[k:])), None)
    ok = [float(x) for x in info.trial_success]
    figures.learning_curve_png(out / "fig5a_robot.png",
                               [("trial right (the instructor's judgement)", ok),
                                ("greedy policy is the dance", [float(g == dance) for g in greedy_by_trial])],
                               "Figure 5 (a) on the robot: 1 run, simulated instructor")
    wrong = sum((r > 0) != (p == dance[k]) for res in results for k, (p, r) in enumerate(zip(res.played, res.rewards)))
    steps = sum(len(res.played) for res in results)
    greedy = list(info.greedy)
    facts.update({
        "model_id": info.model_id, "seconds": cfg.seconds, "state_design": cfg.state_design,
        "trials": int(info.trials), "steps": steps,
        "learn_s": learn_s, "stage_s": time.monotonic() - t0, "greedy": greedy, "greedy_right": greedy == dance,
        "first_greedy_right": first_greedy, "instructor_wrong": wrong, "timeouts": int(info.counters.timeouts),
        "sequence": [str(primitive_names.index(p) + 1) for p in greedy],
    })
    seq = "-".join(facts["sequence"])
    say(f"the coordinator learned {seq} in {info.trials} trials ({steps} steps, {learn_s:.0f} s on the robot): "
        + ("the dance" if facts["greedy_right"] else "NOT the dance 3-1-2-3-4"))
    lines = [
        "# Q-learning: the dance composed on the robot",
        "",
        f"Figure 5 (a) without a robot (`palro compose curve`, 10 runs, Table 2, state step, on bad continue): "
        f"the greedy policy of every run is the dance from trial {curve['first_all_greedy']} (paper: 12); "
        "`fig5a_curve.png`.",
        "",
        f"On the robot: plays shortened to the first {cfg.seconds:g} s of each take (model {info.model_id}, "
        "trained on those cuts); the simulated instructor judged each step from the joint states; "
        f"state design `{cfg.state_design}`, on bad continue, Table 2, stopped after {cfg.stop_after} right "
        "trial(s) in a row. (The `step` design's robot run, 3 s plays: bench/results/coordinator.md.)",
        "",
        "| trials | steps | greedy = dance from trial | instructor mistakes | timeouts | learning wall time | learned |",
        "|---|---|---|---|---|---|---|",
        f"| {info.trials} | {steps} | {first_greedy or '—'} | {wrong} | {facts['timeouts']} | {learn_s:.0f} s | "
        f"{seq} ({'right' if facts['greedy_right'] else 'WRONG'}) |",
        "",
        "Files: `fig5a_robot.png` (the run's learning curve), `fig_q_table.png` (Q, greedy path outlined); the "
        "learned sequence is danced with the full primitives in `fig5b_dance_angles.png`.",
    ]
    from palro_svc.store_io import atomic_write_text

    atomic_write_text(out / "compose.md", "\n".join(lines) + "\n")
    run.report.facts["compose"] = facts
    return facts
