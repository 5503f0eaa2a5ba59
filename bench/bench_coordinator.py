"""Q-learning coordinator benchmark (issue 10): trials to 100 % success.

    python bench/bench_coordinator.py [--repeats 200] [--no-robot] [--seconds 3]
    python bench/bench_coordinator.py --only position/continue   # measure one row again, keep the rest

Part 1, no robot (seconds): the dance 3-1-2-3-4 over 4 primitives with
Table 2 (λ 0.1, γ 0.9, R ±0.1, ε 0.1) and a judge that knows the target.
For each state design × on-bad choice, one experiment is the paper's: 10
runs of 60 trials; its number is the first trial from which the greedy
policy of every one of the 10 runs is the dance (and stays so). The
experiment is repeated with `--repeats` seeds to give the spread (median,
90th percentile, max), beside the paper's 12. An ideal learner that uses the
same per-step good/bad perfectly (it never tries an action twice and
deduces the last one left) gives the bound no learner can beat.

Part 2, on the robot: a private stack (emulator, recorder, trainer,
generator, coordinator, simulated instructor, each a process on the bus);
the four Experiment I choreographies shortened to their first `--seconds`
s are the takes; `palro train`; then the coordinator learns the dance with
the instructor judging what the robot did, until 3 trials in a row succeed
(at most 40). Reported: trials, the trial from which the greedy policy was
the dance, wall time, the instructor's mistakes, and whether the greedy
dance (`palro compose play`) is right.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import ROOT, Stack, write_results  # noqa: E402

TARGET = [2, 0, 1, 2, 3]  # 3-1-2-3-4
A = 4
RUNS, TRIALS = 10, 60
PAPER = 12
DESIGNS = [("step", "continue"), ("step", "restart"), ("position", "continue"), ("position", "restart"),
           ("last", "continue"), ("last", "restart")]


def ideal_trials(on_bad: str, rng: np.random.Generator, length: int = 5, n_actions: int = A) -> int:
    """Trials an ideal eliminating learner needs until its greedy policy is
    the target, for a random target of `length` over `n_actions` (its rank
    in the learner's try order is uniform): per position it never tries an
    action twice and deduces the last one left."""
    ranks = rng.integers(1, n_actions + 1, size=length)  # 1-based position of the right action in try order
    tried = np.zeros(length, int)                     # wrong actions eliminated so far per position
    known = np.zeros(length, bool)
    trials = 0
    while not known.all():
        trials += 1
        for k in range(length):
            if known[k]:
                continue
            if tried[k] + 1 == ranks[k]:
                known[k] = True                       # good
                continue
            tried[k] += 1                             # bad
            if tried[k] == n_actions - 1:
                known[k] = True                       # the last one left is right
            if on_bad == "restart":
                break
    return trials


def part1(repeats: int, designs=DESIGNS) -> dict:
    from palro_svc.coordinator.qlearning import QConfig, learning_curve

    out = {}
    for design, on_bad in designs:
        firsts, curves = [], []
        t0 = time.perf_counter()
        for rep in range(repeats):
            res = learning_curve(TARGET, A, runs=RUNS, trials=TRIALS, design=design, on_bad=on_bad,
                                 cfg=QConfig(seed=rep))
            firsts.append(res["first_all_greedy"])
            curves.append(res)
        solved = [f for f in firsts if f is not None]
        rng = np.random.default_rng(0)
        ideal = [max(ideal_trials(on_bad, rng) for _ in range(RUNS)) for _ in range(repeats)]
        out[f"{design}/{on_bad}"] = {
            "design": design, "on_bad": on_bad, "seed0": firsts[0],
            "solved": len(solved), "repeats": repeats,
            "median": float(np.median(solved)) if solved else None,
            "p90": float(np.percentile(solved, 90)) if solved else None,
            "max": int(max(solved)) if solved else None,
            "ideal_median": float(np.median(ideal)), "ideal_max": int(max(ideal)),
            "greedy_rate_seed0": curves[0]["greedy_success_rate"],
            "played_rate_seed0": curves[0]["success_rate"],
            "played_rate_mean_last10": float(np.mean([np.mean(c["success_rate"][-10:]) for c in curves])),
            "seconds": time.perf_counter() - t0, "when": time.strftime("%Y-%m-%d"),
        }
        print(f"{design}/{on_bad}: {out[f'{design}/{on_bad}']['median']} (seed 0: {firsts[0]})", flush=True)
    return out


def part2(seconds: float) -> dict:
    import tempfile

    from palro.v1 import coordinator_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys
    from palro_svc.coordinator.client import CoordinatorClient
    from palro_svc.coordinator.play import play_greedy
    from palro_svc.recorder import choreo
    from palro_svc.recorder.client import TakesClient
    from palro_sim.humanoid import load_model
    from palro_svc.robot.model import JOINT_NAMES

    names = sorted(p.stem for p in (ROOT / "choreo").glob("exp1_*.toml"))
    tmp = Path(tempfile.mkdtemp(prefix="bench-coord-"))
    t_start = time.monotonic()
    with Stack() as stack:
        stack.env["PALRO_DATA"] = str(tmp)
        for svc in ("sim", "recorder", "trainer", "generator", "coordinator"):
            stack.start(svc)
        with bus.open_session(stack.bus_config()) as s:
            deadline = time.monotonic() + 90
            while not all(any(k.endswith(f"/alive/{x}") for k in bus.alive_keys(s))
                          for x in ("sim", "recorder", "trainer", "generator", "coordinator")):
                if time.monotonic() > deadline:
                    raise SystemExit("services did not come up")
                time.sleep(0.3)
            model = load_model()
            takes = TakesClient(s, "r1")
            for name in names:
                ch = choreo.load(ROOT / "choreo" / f"{name}.toml", home=model.home)
                t = np.arange(0.0, min(ch.duration, seconds), 0.01)
                takes.put_arrays(name, t, ch.sample_times(t), JOINT_NAMES, overwrite=True)
        import subprocess

        t_train = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "palro_cli.main", "train", *names, "--iterations", "1500"],
                           env=stack.env, cwd=ROOT, capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            raise SystemExit(r.stderr)
        model_id = r.stdout.split("model ")[1].split(":")[0].split()[0]
        train_s = time.monotonic() - t_train
        stack.start("instructor", "--target", "3,1,2,3,4", "--model", model_id)
        with bus.open_session(stack.bus_config()) as s:
            deadline = time.monotonic() + 60
            while not any(k.endswith("/alive/instructor") for k in bus.alive_keys(s)):
                if time.monotonic() > deadline:
                    raise SystemExit("the instructor did not come up")
                time.sleep(0.3)
            c = CoordinatorClient(s, "r1")
            keys = RobotKeys("r1")
            greedy_by_trial: list[list[str]] = []
            results: list = []
            lock = threading.Lock()

            def on_trial(msg):
                with lock:
                    results.append(msg)

            from palro.v1 import robot_pb2

            posture = {"fell": 0, "max_tilt": 0.0}

            def on_status(m):
                posture["max_tilt"] = max(posture["max_tilt"], m.torso_tilt)
                posture["fell"] += 0 if m.upright else 1

            sub = bus.subscribe(s, keys.coordinator("trial"), coordinator_pb2.TrialResult, on_trial)
            robot_sub = bus.subscribe(s, keys.status, robot_pb2.RobotStatus, on_status)
            t_learn = time.monotonic()
            c.learn(coordinator_pb2.LearnRequest(task="dance", length=5, model_id=model_id, trials=40,
                                                 stop_after_successes=3, seed=0, reward_timeout_s=30))
            seen = 0
            while True:
                st = c.state()
                with lock:
                    n = len(results)
                while seen < n:
                    greedy_by_trial.append(list(c.show("dance").greedy))
                    seen += 1
                if st.phase in ("done", "idle") and time.monotonic() - t_learn > 2:
                    break
                time.sleep(0.5)
            learn_s = time.monotonic() - t_learn
            sub.undeclare()
            robot_sub.undeclare()
            info = c.show("dance")
            order = list(info.actions)
            dance = [order[i] for i in TARGET]
            first_greedy = next((k + 1 for k in range(len(greedy_by_trial))
                                 if all(g == dance for g in greedy_by_trial[k:])), None)
            play = play_greedy(s, "r1", "dance", out=ROOT / "bench" / "results")
            if play.get("figure"):
                Path(play["figure"]).replace(ROOT / "bench" / "results" / "coordinator_fig5b.png")
            instructor_wrong = 0
            for res in results:
                for k, (p, rwd) in enumerate(zip(res.played, res.rewards)):
                    truth = p == dance[k]
                    if (rwd > 0) != truth:
                        instructor_wrong += 1
            steps = sum(len(res.played) for res in results)
            png = ROOT / "bench" / "results" / "coordinator_robot_curve.png"
            from palro_svc import figures

            ok = np.array(info.trial_success, float)
            figures.learning_curve_png(png, [("trial right (instructor's judgement)", ok),
                                             ("greedy policy is the dance",
                                              [float(g == dance) for g in greedy_by_trial])],
                                       "Figure 5 (a) on the robot: 1 run, simulated instructor", PAPER)
            return {
                "model_id": model_id, "take_seconds": seconds, "train_s": train_s, "learn_s": learn_s,
                "total_s": time.monotonic() - t_start, "trials": int(info.trials),
                "trial_success": list(info.trial_success), "greedy": list(info.greedy), "dance": dance,
                "greedy_right": list(info.greedy) == dance, "first_greedy_right": first_greedy,
                "steps": steps, "instructor_wrong": instructor_wrong,
                "played_dance": play["sequence"], "played_upright": play["upright"],
                "played_max_tilt": play["max_tilt"], "learning_max_tilt": posture["max_tilt"],
                "learning_not_upright_statuses": posture["fell"],
                "play_s": play["duration_s"], "counters": {f: getattr(info.counters, f) for f in
                                                           ("applied", "stale", "duplicate", "no_active_step",
                                                            "refused", "timeouts")},
            }


def table(p1: dict, p2: dict | None, repeats: int) -> str:
    lines = [
        "# Q-learning coordinator: trials to 100 % success (issue 10)",
        "",
        f"Dance 3-1-2-3-4 over 4 primitives, Table 2 (λ 0.1, γ 0.9, R +0.1/−0.1, ε 0.1), a judge that knows the "
        f"target. One experiment = the paper's {RUNS} runs × {TRIALS} trials; **trials to 100 %** = the first "
        f"trial from which the greedy policy of all {RUNS} runs is the dance. Repeated with {repeats} seeds "
        f"(median / 90th percentile / max); `seed 0` is `palro compose curve --state S --on-bad B --seed 0`. "
        f"Ideal: a learner that uses the same per-step good/bad perfectly (never repeats a wrong action, "
        f"deduces the last one), max over {RUNS} runs, median over the repeats: no learner can be faster.",
        "",
        "| state design | on bad | states | trials to 100 % median | p90 | max | seed 0 | solved | ideal median (max) | played right, last 10 trials | paper |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    n_states = {"step": 1 + 4 * 4, "position": 5, "last": 5}
    for key, v in p1.items():
        fmt = (lambda x: "never" if x is None else (f"{x:g}" if isinstance(x, float) else str(x)))
        label = v["design"] + (f" ({v['label']})" if v.get("label") else "")
        lines.append(f"| {label} | {v['on_bad']} | {n_states[v['design']]} | {fmt(v['median'])} | "
                     f"{fmt(v['p90'])} | {fmt(v['max'])} | {fmt(v['seed0'])} | {v['solved']}/{v['repeats']} | "
                     f"{v['ideal_median']:g} ({v['ideal_max']}) | {100 * v['played_rate_mean_last10']:.0f} % | "
                     f"{PAPER} |")
    lines += ["", "Played right = the ε-greedy trial as played; with ε = 0.1 it cannot exceed "
              f"(1 − ε + ε/A)^5 = {(1 - 0.1 + 0.1 / 4) ** 5 * 100:.0f} % on average, so the paper's 100 % must be "
              "the policy's (ε off), which is what the table counts.", ""]
    if p2:
        lines += [
            "## On the robot (emulator), simulated instructor",
            "",
            f"Takes: the 4 Experiment I choreographies, first {p2['take_seconds']:g} s each (shortened plays); "
            f"model {p2['model_id']} trained in {p2['train_s']:.0f} s. Learning stops after 3 successful "
            "trials in a row (state step, on bad continue, seed 0).",
            "",
            "| trials | greedy = dance from trial | steps judged | instructor mistakes | rewards timed out | learn wall time | greedy dance played | upright |",
            "|---|---|---|---|---|---|---|---|",
            f"| {p2['trials']} | {p2['first_greedy_right']} | {p2['steps']} | {p2['instructor_wrong']} | "
            f"{p2['counters']['timeouts']} | {p2['learn_s']:.0f} s | "
            f"{'right' if p2['played_dance'] == p2['dance'] else 'WRONG'}: {'-'.join(s.split('_')[1] for s in p2['played_dance'])} "
            f"({p2['play_s']:.0f} s) | {'yes' if p2['played_upright'] else 'no'} (max tilt "
            f"{p2['played_max_tilt']:.2f} rad; while learning {p2['learning_max_tilt']:.2f} rad) |",
            "",
            "Figure 5 (a): coordinator_curve_step_continue.png (10 runs, no robot), coordinator_robot_curve.png "
            "(the robot run); Figure 5 (b): coordinator_fig5b.png.",
        ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--no-robot", action="store_true")
    ap.add_argument("--robot-only", action="store_true", help="keep part 1 from bench/results/coordinator.json")
    ap.add_argument("--only", action="append", default=[], metavar="DESIGN/ON_BAD",
                    help="measure only these rows of part 1 again; keep the others and the robot run from "
                         "bench/results/coordinator.json")
    args = ap.parse_args()
    if args.robot_only or args.only:
        import json

        before = json.loads((ROOT / "bench" / "results" / "coordinator.json").read_text())
        p1 = before["part1"]
        if args.only:
            new = part1(args.repeats, [tuple(o.split("/")) for o in args.only])
            for key in new:  # the row of before stays, labelled (issue 28: the default's numbers before and after)
                if key in p1 and "label" not in p1[key]:
                    p1[f"{key}/before"] = {**p1[key], "label": "before issue 28"}
            p1.update(new)
    else:
        p1 = part1(args.repeats)
    from palro_svc import figures

    results = ROOT / "bench" / "results"
    results.mkdir(parents=True, exist_ok=True)
    for design, on_bad in (("position", "continue"), ("step", "continue"), ("step", "restart"), ("last", "continue")):
        v = p1[f"{design}/{on_bad}"]
        figures.learning_curve_png(results / f"coordinator_curve_{design}_{on_bad}.png",
                                   [("greedy policy is the dance", v["greedy_rate_seed0"]),
                                    ("trial played right (ε-greedy)", v["played_rate_seed0"])],
                                   f"Figure 5 (a): 3-1-2-3-4, state {design}, on bad {on_bad}, {RUNS} runs, seed 0",
                                   PAPER)
    if args.only:
        p2 = before.get("robot")  # kept as it was measured
    else:
        p2 = None if args.no_robot else part2(args.seconds)
    write_results("coordinator", {"part1": p1, "robot": p2}, table(p1, p2, args.repeats))


if __name__ == "__main__":
    main()
