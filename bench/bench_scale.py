"""Scaling bench (issue 19): many primitives, longer behaviours.

    python bench/bench_scale.py rnnpb 4 8 16 [32]   # one process per K; results merged into scale.json
    python bench/bench_scale.py compose [REPEATS [P/L ...]] [--design D] [--first-seed N] [--cap N]
                                                    # Q-learning trials for longer behaviours
    python bench/bench_scale.py robot [--design step|position] [--seconds 1.5]
                                                    # 10 steps over 8 primitives on the emulated robot
    python bench/bench_scale.py recognition K [--model FILE]  # today's recognizer and the baseline, side by side
    python bench/bench_scale.py teach [K] [--base-model FILE]  # palro teach record NEW --learn on a stack
    python bench/bench_scale.py speed [K ...]       # hand BPTT vs batched autograd, float64 and float32
    python bench/bench_scale.py render              # scale.md and the plots from scale.json

RNNPB part, per K: the first K generated gestures of the motion suite's TEST draw
(bench/motion_suite.py `generated`; the sizing rule was tuned on the DEV draw), trained with the
defaults a user gets (`config_from_preset("exp1", primitives=K)`, the sizing rule of
docs/rnnpb.md) in a process of its own (so its peak memory is its own), 1 torch thread:
primitive × r (0 and 0.3) on target (variance kept 0.8-1.25, phase ≥ 0.9 on moving joints),
iterations, training wall and CPU time, model size, recognition of the takes' variants (noise,
±10 % warp and amplitude), the suite's unrelated motions refused, recognition latency p95. With
`--add` (default at K = 8): the model is taught the next TEST gesture by `train.extend`, and
the old primitives' fidelity, the new one's and the time are measured.

Composition part: `learning_curve` (palro_svc/coordinator/qlearning.py, the code `palro compose
curve` runs) for random behaviours of length 5, 10 and 20 over 4, 8 and 16 primitives: the first
trial from which the greedy policy of every one of 10 runs is the behaviour (Table 2's settings,
on bad "continue"; state design "position", the default, and "step", the default of before), over
several seeds, beside an ideal learner that uses the same per-step good/bad perfectly. Behaviours
drawn with seeds 100-109 (`--first-seed 100`) are the DEV draw the default was chosen on; seeds
0-9 are the reported, held-out draw.

Robot part (`run_robot`): the same question through the real bus between real processes, with the
simulated instructor watching the emulated robot instead of a judge that knows the target.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench.bench_coordinator import ideal_trials  # noqa: E402  (the eliminating learner, any length and K)

RESULTS = ROOT / "bench" / "results"
OUT = RESULTS / "scale.json"
RS = (0.0, 0.3)


def _merge(key: str, value) -> dict:
    """Write one part into scale.json, re-read just before (parts run as separate processes)."""
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    if isinstance(value, dict) and isinstance(data.get(key), dict) and key == "rnnpb":
        data[key].update(value)
    else:
        data[key] = value
    data[f"{key}_when"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    OUT.write_text(json.dumps(data, indent=1, default=float) + "\n")
    return data


# ---------------------------------------------------------------- RNNPB, one K per process
def _fidelity(tm, names, takes, sc):
    from palro_svc.rnnpb.fidelity import fidelity
    from palro_svc.rnnpb.generate import generate

    rows = []
    for k, (n, d) in enumerate(zip(names, takes)):
        for r in RS:
            g = generate(tm.model, tm.pb[k].numpy(), d[0], len(d), r=r, teacher=d)
            rows.append(fidelity(sc.to_raw(g), sc.to_raw(d), sc.names, sc.lower, sc.upper, primitive=n, r=r))
    return rows


def _misses(rows) -> list[str]:
    return [f"{f.primitive} r={f.r:g}: var {f.var_kept_min:.2f}, phase {f.phase_min:.2f}" for f in rows if not f.ok]


# recognize.py as it was before issue 28 (three float64 passes over 81 + K PB points and refinements):
# the side-by-side baseline of `bench_scale.py recognition`, read from the repository's history.
BASELINE_RECOGNIZER = "656db5d4d6859cac12f5959b203d0ff0fefcee60"
WARP = 0.15  # issue 28's variants: ±15 % time warp (±10 % amplitude, noise)


def _baseline_recognizer():
    import types

    src = subprocess.run(["git", "show", f"{BASELINE_RECOGNIZER}:palro_svc/rnnpb/recognize.py"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    mod = types.ModuleType("recognize_baseline")
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    exec(compile(src, "recognize_baseline", "exec"), mod.__dict__)
    return mod


def _recognition(tm, names, raw, mod=None, warp: float = 0.1):
    recognize = (mod.recognize if mod is not None else __import__("palro_svc.rnnpb.recognize", fromlist=["x"]).recognize)
    r = _side_by_side(tm, names, raw, {"r": recognize}, warp)["r"]
    r.pop("answers")
    return r


def _side_by_side(tm, names, raw, recognizers: dict, warp: float) -> dict:
    """{label: results} of each recognizer (tm, window) -> Recognition on the variants of every take and
    on the strangers, interleaved window by window (the order alternating), so that they share the
    machine's load; latency of the variants, 1 thread."""
    import motion_suite as ms

    windows = [(n, vn, tm.scaling.to_net(v)) for n, x in zip(names, raw)
               for vn, v in ms.variants(x, seed=sum(map(ord, n)), warp=warp).items()]
    labels = list(recognizers)
    got = {lb: [] for lb in labels}
    wall, cpu = {lb: [] for lb in labels}, {lb: [] for lb in labels}
    for i, (n, vn, x) in enumerate(windows):
        for lb in (labels if i % 2 == 0 else labels[::-1]):
            t0, c0 = time.perf_counter(), time.process_time()
            got[lb].append(recognizers[lb](tm, x))
            wall[lb].append(time.perf_counter() - t0)
            cpu[lb].append(time.process_time() - c0)
    strangers = {lb: {s: recognizers[lb](tm, tm.scaling.to_net(ms.at_steps(s))) for s in ms.UNKNOWN} for lb in labels}
    out = {}
    for lb in labels:
        hits = [g.name == n for g, (n, _, _) in zip(got[lb], windows)]
        refused = {s: g.name == "unknown" for s, g in strangers[lb].items()}
        out[lb] = {"variants": len(hits), "accuracy": float(np.mean(hits)), "strangers": len(refused),
                   "strangers_refused": float(np.mean(list(refused.values()))),
                   "not_refused": [s for s, ok in refused.items() if not ok],
                   "wrong": [f"{n} {vn} -> {g.name}" for g, (n, vn, _) in zip(got[lb], windows) if g.name != n],
                   "warp": warp, "answers": [(g.name, g.speed, g.confidence) for g in got[lb] + list(strangers[lb].values())],
                   **{f"latency_ms_p{q}": 1e3 * float(np.percentile(wall[lb], q)) for q in (50, 95)},
                   **{f"cpu_ms_p{q}": 1e3 * float(np.percentile(cpu[lb], q)) for q in (50, 95)}}
    return out


def _same_answers(a: dict, b: dict) -> dict:
    """Whether two recognizers named every window alike (name, speed) and how far their confidences are."""
    pa, pb = a["answers"], b["answers"]
    return {"same_names_and_speeds": all(x[:2] == y[:2] for x, y in zip(pa, pb)) and len(pa) == len(pb),
            "max_confidence_diff": max(abs(x[2] - y[2]) for x, y in zip(pa, pb))}


def _steps_fraction(tm, names, raw, warp: float) -> dict:
    """The pruned scoring's candidate-steps over the full pass's, on the same windows (untimed)."""
    import motion_suite as ms
    from palro_svc.rnnpb import recognize as rec

    margin = rec.PRUNE_MARGIN_T * rec._temperature(tm.calibration)
    fr = {"variants": [], "strangers": []}
    for n, x in zip(names, raw):
        for v in ms.variants(x, seed=sum(map(ord, n)), warp=warp).values():
            fr["variants"].append(tm.scaling.to_net(v))
    fr["strangers"] = [tm.scaling.to_net(ms.at_steps(s)) for s in ms.UNKNOWN]
    out = {}
    for what, xs in fr.items():
        sc = [rec._score_pruned(tm, x, rec._window(tm, x)[1], margin) for x in xs]
        out[what] = sum(p.steps for p in sc) / sum(p.full_steps for p in sc)
    return out


def run_recognition(K: int, model: Path | None, baseline: bool = True) -> dict:
    """Recognition of a stored model of the first K TEST gestures (trained with the defaults, as
    `rnnpb K` trains them: `rnnpb K --save DIR` writes it), by today's recognizer (its scoring pruned
    exactly), side by side with today's full pass (the same recognizer scoring every candidate to the
    end, interleaved window by window) and, afterwards in this process on the same model and variants,
    by the baseline (BASELINE_RECOGNIZER); each calibrates the model itself first (its thresholds are
    its own). model None: a network of the rule's sizes for K that was never trained (latency only:
    what a window costs does not depend on the weights; pruning does)."""
    import functools

    import torch

    import motion_suite as ms
    from palro_svc.rnnpb import recognize as today
    from palro_svc.rnnpb.store_format import TrainedRNNPB

    torch.set_num_threads(1)
    if model is None:
        from palro_svc.rnnpb.config import config_from_preset
        from palro_svc.rnnpb.data import JointScaling
        from palro_svc.rnnpb.train import Trainer

        ns = list(ms.generated("test", K))
        tm = Trainer(config_from_preset("exp1", primitives=K), [ms.to_scaled(ms.at_steps(n)) for n in ns], ns).export(
            scaling=JointScaling(ms.NAMES, ms.LOWER, ms.UPPER), calibrate=False)
    else:
        tm = TrainedRNNPB.from_bytes(Path(model).read_bytes())
    names = list(tm.names)
    if names != list(ms.generated("test", K)):
        raise SystemExit(f"{model} is not a model of the first {K} TEST gestures")
    raw = [ms.at_steps(n) for n in names]
    out = {"K": K, "hidden": tm.cfg.gru_hidden, "n_pb": tm.cfg.n_pb, "iterations": len(tm.curve),
           "latency_only": model is None}

    def show(label):
        r = out[label]
        print(f"K={K} {label}: {r['accuracy']:.1%} named, {r['strangers_refused']:.0%} refused, p50/p95 "
              f"{r['latency_ms_p50']:.0f}/{r['latency_ms_p95']:.0f} ms wall ({r['cpu_ms_p50']:.0f}/{r['cpu_ms_p95']:.0f} "
              f"CPU), load {r['load_avg']}", flush=True)

    load0, t0 = os.getloadavg()[0], time.perf_counter()
    tm.calibration = today.calibrate(tm, [tm.scaling.to_net(x) for x in raw])
    cal_s = time.perf_counter() - t0
    both = _side_by_side(tm, names, raw, {"today": today.recognize,
                                          "full pass": functools.partial(today.recognize, full_pass=True)}, WARP)
    load = [load0, os.getloadavg()[0]]
    for label, r in both.items():
        out[label] = {**r, "calibration_s": cal_s, "load_avg": load, "when": time.strftime("%Y-%m-%d")}
        show(label)
    out["today"]["scorer"] = "pruned"
    out["today"]["steps_fraction"] = _steps_fraction(tm, names, raw, WARP)
    out["today"]["vs_full_pass"] = _same_answers(both["today"], both["full pass"])
    for label in both:
        out[label].pop("answers")
    print(f"K={K}: candidate-steps run {out['today']['steps_fraction']}, {out['today']['vs_full_pass']}", flush=True)
    if baseline:
        mod = _baseline_recognizer()
        load0, t0 = os.getloadavg()[0], time.perf_counter()
        tm.calibration = mod.calibrate(tm, [tm.scaling.to_net(x) for x in raw])
        cal_s = time.perf_counter() - t0
        out["baseline"] = {**_recognition(tm, names, raw, mod, warp=WARP), "calibration_s": cal_s,
                           "load_avg": [load0, os.getloadavg()[0]], "when": time.strftime("%Y-%m-%d")}
        show("baseline")
    return out


def _keep_history(prev: dict | None, res: dict) -> dict:
    """A recognition run of K merged over the one before: rows it did not measure again are kept
    (the baseline with --no-baseline), and the last today's when it was another scorer (as `before`)."""
    if not prev:
        return res
    for label in ("baseline", "before"):
        if label in prev and label not in res:
            res[label] = prev[label]
    if "today" in prev and prev["today"].get("scorer") != res["today"].get("scorer"):
        res["before"] = {**prev["today"], "scorer": prev["today"].get("scorer", "one pass"),
                         "when": prev["today"].get("when", "")}
    return res


def one_k(K: int, add: bool, save: Path | None = None) -> dict:
    import torch

    import motion_suite as ms
    from palro_svc.rnnpb.config import config_from_preset
    from palro_svc.rnnpb.data import JointScaling
    from palro_svc.rnnpb.recognize import alike_takes, close_pbs
    from palro_svc.rnnpb.train import Trainer, extend

    torch.set_num_threads(1)
    sc = JointScaling(ms.NAMES, ms.LOWER, ms.UPPER)
    names = list(ms.generated("test", K + (1 if add else 0)))
    new = names[K:]
    names = names[:K]
    raw = [ms.at_steps(n) for n in names]
    takes = [ms.to_scaled(x) for x in raw]
    cfg = config_from_preset("exp1", primitives=K)
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    tr = Trainer(cfg, takes, names)
    while tr.iteration < cfg.max_iters:
        tr.step()
        if tr.iteration % 1000 == 0:
            print(f"K={K}: {tr.iteration}/{cfg.max_iters} it, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    train_wall, train_cpu = time.perf_counter() - t0, time.process_time() - c0
    tm = tr.export(scaling=sc)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if save is not None:  # for `recognition K --model FILE`
        Path(save).mkdir(parents=True, exist_ok=True)
        (Path(save) / f"k{K}.pt").write_bytes(tm.to_bytes())
    rows = _fidelity(tm, names, takes, sc)
    res = {
        "K": K, "names": names, "described": ms.describe("test", K), "sizes": {
            "gru_hidden": cfg.gru_hidden, "n_pb": cfg.n_pb, "max_iters": cfg.max_iters},
        "iterations": tr.iteration, "selected_iteration": tr.best and tr.best["iteration"],
        "train_wall_s": train_wall, "train_cpu_s": train_cpu, "export_wall_s": wall - train_wall,
        "total_wall_s": wall, "total_cpu_s": cpu, "load_avg_start": load0, "load_avg_end": os.getloadavg()[0],
        "on_target": sum(f.ok for f in rows), "rows": len(rows), "misses": _misses(rows),
        "by_r": {str(r): sum(f.ok for f in rows if f.r == r) for r in RS},
        "model_bytes": len(tm.to_bytes()), "parameters": sum(p.numel() for p in tm.model.parameters()),
        "recognition": _recognition(tm, names, raw),
        "close_pbs": close_pbs(tm), "alike_takes": alike_takes(takes, names),
        "cal_confusions": tm.calibration.get("cal_confusions", 0.0),
    }
    if add:
        c1, t1 = time.process_time(), time.perf_counter()
        te = extend(tm, [ms.to_scaled(ms.at_steps(n)) for n in new], new)
        te.run()
        ext_train_wall, ext_train_cpu = time.perf_counter() - t1, time.process_time() - c1
        te_tm = te.export(scaling=sc)
        all_names = names + new
        all_takes = takes + [ms.to_scaled(ms.at_steps(n)) for n in new]
        rows2 = _fidelity(te_tm, all_names, all_takes, sc)
        before = {(f.primitive, f.r) for f in rows if f.ok}
        res["add"] = {
            "new": new, "iterations": te.iteration, "selected_iteration": te.best and te.best["iteration"],
            "train_wall_s": ext_train_wall, "train_cpu_s": ext_train_cpu,
            "fraction_of_base_cpu": ext_train_cpu / train_cpu,
            "old_on_target_before": len(before),
            "old_still_on_target": sum(f.ok for f in rows2 if (f.primitive, f.r) in before),
            "old_on_target": sum(f.ok for f in rows2 if f.primitive in names),
            "new_on_target": sum(f.ok for f in rows2 if f.primitive in new), "new_rows": len(new) * len(RS),
            "misses": _misses(rows2),
        }
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return res


def run_rnnpb(ks: list[int], add_at: set[int], save: str = "") -> None:
    for K in ks:
        cmd = [sys.executable, __file__, "--one", str(K)] + (["--add"] if K in add_at else []) + (
            ["--save", save] if save else [])
        p = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        if p.returncode != 0:
            raise SystemExit(f"K={K} failed")
        res = json.loads(p.stdout)
        _merge("rnnpb", {str(K): res})
        print(f"K={K}: {res['on_target']}/{res['rows']} on target", flush=True)


# ---------------------------------------------------------------- teach to play (issue 28)
def run_teach(K: int = 8, base_model: Path | None = None) -> dict:
    """`palro teach record NEW --choreo FILE --learn` on a running stack whose latest model knows the
    first K TEST gestures: from the end of the take to the generator's first target of the new
    primitive, and where the time went; then every primitive of the new model judged at r = 0 and
    r = 0.3 against its take (the new one: the take the recorder recorded from the robot). Side by
    side on the same stack and base model: the path of before, `palro train --from BASE NEW` with
    its length (0.3 of a full training) followed by `palro generate`, two commands timed from start
    to end. The new gesture is the next TEST gesture (K + 1-th), played by the emulated robot from
    a keyframe choreography written from the motion suite. base_model: a stored model of the K
    (`rnnpb K --save DIR`, the same recipe as the trainer's) put into the trainer's model store
    before it starts, instead of training it on the stack (minutes of a shared machine)."""
    import tempfile

    import motion_suite as ms
    from palro.v1 import trainer_pb2
    from palro_svc import bus
    from palro_svc.jobs.stack import PALRO, LocalStack
    from palro_svc.recorder.client import TakesClient
    from palro_svc.rnnpb.config import sized_for
    from palro_svc.trainer.client import start_training
    from palro_svc.trainer.models import fetch_model

    names = list(ms.generated("test", K + 1))
    new, names = names[K], names[:K]
    tmp = Path(tempfile.mkdtemp(prefix="bench-scale-teach-"))
    (tmp / f"{new}.toml").write_text(ms.choreo_toml(new))
    res: dict = {"K": K, "names": names, "new": new, "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if base_model is not None:
        _import_model(Path(base_model), tmp / "data" / "models", names, K)
    with LocalStack(tmp / "logs") as stack:
        env = dict(stack.env, PALRO_DATA=str(tmp / "data"))
        for svc in ("sim", "recorder", "trainer", "generator"):
            stack.start(svc, extra_env={"PALRO_DATA": str(tmp / "data")})
        with bus.open_session(stack.bus_config) as s:
            stack.wait_alive(s, ["sim", "recorder", "trainer", "generator"], timeout=120)
            takes = TakesClient(s, "r1", timeout=15.0)
            for n in names:
                t, x = ms.gesture(n)
                takes.put_arrays(n, t, x, list(ms.NAMES), overwrite=True)
            t_base = time.monotonic()
            if base_model is None:
                job = start_training(s, trainer_pb2.TrainRequest(takes=names, robot="r1", preset="exp1", name=f"base{K}"))
                if job.state != "done":
                    raise SystemExit(f"training {job.job_id} {job.state}: {job.error}")
            else:
                from palro_svc.trainer.models import model_info

                info = model_info(s, "latest")
                job = trainer_pb2.JobStatus(model_id=info.model_id, iteration=info.iterations)
            res["base"] = {"model": job.model_id, "iterations": job.iteration, "wall_s": time.monotonic() - t_base,
                           "imported": str(base_model) if base_model else ""}
            print(f"base {job.model_id}: {job.iteration} it, {res['base']['wall_s']:.0f} s", file=sys.stderr, flush=True)

        def timed(*args, timeout=900):
            load0, t0 = os.getloadavg(), time.monotonic()
            p = subprocess.run(PALRO + list(args), env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
            if p.returncode != 0:
                raise SystemExit(f"palro {' '.join(args)} failed: {p.stdout}{p.stderr}")
            return p.stdout, time.monotonic() - t0, [load0[0], os.getloadavg()[0]]

        def cpu_s(name):  # user + system CPU seconds of a service process so far (/proc, Linux)
            pid = next(p.pid for n, p in stack.procs if n == name)
            f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")

        cpu0 = {n: cpu_s(n) for n in ("trainer", "generator")}
        out, wall, load = timed("teach", "record", new, "--choreo", str(tmp / f"{new}.toml"), "--learn", "--model",
                                job.model_id)
        cpu1 = {n: cpu_s(n) for n in ("trainer", "generator")}
        import re

        flat = " ".join(out.split())
        m = re.search(r"model (\S+) learned \S+ \((\d+) iterations.*?model stored ([\d.]+) s, -> first target of \S+ "
                      r"([\d.]+) s, played to its end at ([\d.]+) s \(job queued and started ([\d.]+) s, iterations "
                      r"([\d.]+) s, calibration and store ([\d.]+) s, generator to its first segment ([\d.]+) s, "
                      r"transition to the start pose ([\d.]+) s\)", flat)
        if not m:
            raise SystemExit(f"unexpected output: {out}")
        g = m.groups()
        res["teach"] = {"model": g[0], "iterations": int(g[1]), "model_s": float(g[2]), "first_target_s": float(g[3]),
                        "played_s": float(g[4]), "queued_started_s": float(g[5]), "iterations_s": float(g[6]),
                        "calibration_store_s": float(g[7]), "generator_s": float(g[8]), "transition_s": float(g[9]),
                        "command_wall_s": wall, "load_avg": load, "output": out[-1500:],
                        "cpu_s": {n: cpu1[n] - cpu0[n] for n in cpu0}}  # during the command: the take and the learning
        print(f"teach: first target {g[3]} s ({g[5]}/{g[6]}/{g[7]}/{g[8]}/{g[9]}), load {load}", file=sys.stderr, flush=True)
        # the path of before, side by side: two commands, the incremental length of before
        old_iters = round(0.3 * sized_for(K + 1)["max_iters"])
        out1, w1, l1 = timed("train", "--from", job.model_id, new, "--primitive", f"{new}_before", "--iterations",
                             str(old_iters))
        out2, w2, l2 = timed("generate", "latest", f"{new}_before", "-o", str(tmp / "before.csv"))
        res["before"] = {"iterations": old_iters, "train_wall_s": w1, "generate_wall_s": w2, "total_s": w1 + w2,
                         "load_avg": l1 + l2}
        print(f"before: {w1:.1f} + {w2:.1f} s, load {l1 + l2}", file=sys.stderr, flush=True)
        with bus.open_session(stack.bus_config) as s:
            base_m, new_m = fetch_model(s, job.model_id), fetch_model(s, res["teach"]["model"])
            before_m = fetch_model(s, "latest")
    for label, mdl in (("base", base_m), ("teach", new_m), ("before", before_m)):
        rows = _fidelity_of(mdl.net)
        res[label]["on_target"] = sum(f.ok for f in rows)
        res[label]["rows"] = len(rows)
        res[label]["misses"] = _misses(rows)
        res[label]["new_on_target"] = sum(f.ok for f in rows if f.primitive in (new, f"{new}_before"))
        res[label]["old_on_target"] = sum(f.ok for f in rows if f.primitive in names)
    return res


def _import_model(path: Path, root: Path, names: list[str], K: int) -> str:
    """Put a stored TrainedRNNPB of the first K TEST gestures into a model store folder, as the
    trainer stores its models (calibrated by today's recognizer, primitives named by their takes)."""
    import dataclasses

    from palro.v1 import trainer_pb2
    from palro_svc.rnnpb.recognize import calibrate
    from palro_svc.rnnpb.store_format import TrainedRNNPB
    from palro_svc.trainer.model_store import ModelStore

    tm = TrainedRNNPB.from_bytes(path.read_bytes())
    if list(tm.names) != names:
        raise SystemExit(f"{path} is not a model of the first {K} TEST gestures")
    takes = [t.double().numpy() for t in tm.takes]
    tm.calibration = calibrate(tm, takes)
    store = ModelStore(root)
    prims = [trainer_pb2.Primitive(name=n, pb=tm.pb[k].tolist(), take=n, steps=len(takes[k]),
                                   start=[float(v) for v in tm.scaling.to_raw(takes[k][0])]) for k, n in enumerate(names)]
    info = trainer_pb2.ModelInfo(model_id=store.next_id(f"base{K}"), name=f"base{K}", created_ns=time.time_ns(),
                                 preset="exp1", optimizer="adam", joint_names=list(tm.scaling.names), primitives=prims,
                                 iterations=len(tm.curve), take_fingerprint=f"imported {path.name}", takes=names,
                                 robot="r1", step_s=0.1, config_json=json.dumps(dataclasses.asdict(tm.cfg), sort_keys=True))
    return store.put(info, tm.to_bytes())


def _fidelity_of(tm):
    """Fidelity rows (r = 0, 0.3) of every primitive of a stored model against the take it carries."""
    takes = [t.double().numpy() for t in tm.takes]
    return _fidelity(tm, list(tm.names), takes, tm.scaling)


# ---------------------------------------------------------------- BPTT speed at several K
def run_speed(ks=(8, 16, 32)) -> None:
    """bench_rnnpb's side-by-side timing (hand BPTT with its workspace against the batched autograd
    loop of the same GRU-PB, interleaved rounds, same process) on Experiment I and on 8 and 16
    generated gestures with the sizes the rule gives them."""
    import torch

    import bench_rnnpb
    import motion_suite as ms
    from palro_svc.rnnpb.config import sized_for

    torch.set_num_threads(1)
    names, takes, *_ = bench_rnnpb.load_data()
    load0 = os.getloadavg()[0]
    out = {}
    for dtype in ("float64", "float32"):  # issue 28: float32 for both, side by side with float64 for both
        out[f"exp1 (K=4, H=64) {dtype}"] = bench_rnnpb.bench_gru_speed(names, takes, overrides={"dtype": dtype})
        for K in ks:
            ns = list(ms.generated("test", K))
            sz = sized_for(K)
            out[f"suite K={K} (H={sz['gru_hidden']}) {dtype}"] = bench_rnnpb.bench_gru_speed(
                ns, [ms.to_scaled(ms.at_steps(n)) for n in ns],
                overrides={"gru_hidden": sz["gru_hidden"], "n_pb": sz["n_pb"], "dtype": dtype})
    for k, v in out.items():
        v["dtype"] = k.split()[-1]
        print(k, f"{v['autograd_ms_per_iter']:.1f} vs {v['hand_ms_per_iter']:.1f} ms: {v['speedup']:.1f}x", flush=True)
    _merge("speed", {"results": out, "load_avg": [load0, os.getloadavg()[0]]})


# ---------------------------------------------------------------- composition


def run_compose(repeats: int, runs: int = 10, cells: list[tuple[int, int]] | None = None, cap: int = 0,
                design: str = "position", first_seed: int = 0) -> None:
    """cells: the (primitives, length) to run (default all nine); merged into what scale.json has.
    design: the state design (stored as P/L/design; "step", the default of before, as P/L).
    first_seed: the behaviours are drawn with seeds first_seed .. first_seed + repeats − 1 (0: the
    reported draw; 100: the DEV draw the default was chosen on, stored as P/L/design/dev)."""
    from palro_svc.coordinator.qlearning import QConfig, learning_curve

    out = dict(json.loads(OUT.read_text()).get("compose", {})) if OUT.exists() else {}
    for P in (4, 8, 16):
        for L in (5, 10, 20):
            if cells and (P, L) not in cells:
                continue
            t0 = time.perf_counter()
            trials = cap or 60 + 40 * P  # generous: the curve must reach every run's greedy success within it
            firsts, ideal = [], []
            for rep in range(first_seed, first_seed + repeats):
                rng = np.random.default_rng([P, L, rep])
                target = rng.integers(0, P, size=L).tolist()
                res = learning_curve(target, P, runs=runs, trials=trials, design=design, on_bad="continue",
                                     cfg=QConfig(seed=rep))
                firsts.append(res["first_all_greedy"])
                ideal.append(max(ideal_trials("continue", rng, L, P) for _ in range(runs)))
            solved = [f for f in firsts if f is not None]
            key = (f"{P}/{L}" if design == "step" else f"{P}/{L}/{design}") + ("/dev" if first_seed else "")
            out[key] = {
                "primitives": P, "length": L, "design": design, "repeats": repeats, "first_seed": first_seed,
                "runs": runs, "trials_cap": trials,
                "solved": len(solved), "median": float(np.median(solved)) if solved else None,
                "p90": float(np.percentile(solved, 90)) if solved else None, "max": max(solved) if solved else None,
                "ideal_median": float(np.median(ideal)), "ideal_max": int(max(ideal)),
                "seconds": time.perf_counter() - t0}
            print(f"P={P} L={L} {design}: {out[key]}", flush=True)
            _merge("compose", out)  # cell by cell: a long run keeps what it has


# ---------------------------------------------------------------- composition on the emulated robot
def run_robot(design: str = "step", seconds: float = 1.5, K: int = 8, length: int = 10, seed: int = 0,
              max_trials: int = 60, budget_s: float = 1500.0) -> dict:
    """A behaviour of `length` over `K` primitives learned on the emulated robot, through the bus
    between real processes (the stack `palro demo` starts: router, emulator, recorder, trainer,
    generator, coordinator; then the simulated instructor). The takes: the first K TEST gestures
    of the motion suite, cut to their first `seconds` s (the generator plays at real time and has no
    faster option, so plays are shortened as `palro demo`'s compose stage does); `palro train`'s
    model of them (trainer service, iterations by the sizing rule). The behaviour: the random one
    the offline cell K/length draws first (seed 0). Learning stops when the greedy policy has been
    the behaviour after two trials in a row (or at `max_trials`, or `budget_s` of learning)."""
    import tempfile

    import motion_suite as ms
    from palro.v1 import coordinator_pb2, robot_pb2, trainer_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys
    from palro_svc.coordinator.client import CoordinatorClient
    from palro_svc.coordinator.play import play_greedy
    from palro_svc.jobs.stack import LocalStack
    from palro_svc.recorder.client import TakesClient
    from palro_svc.trainer.client import start_training

    names = list(ms.generated("test", K))
    target = np.random.default_rng([K, length, seed]).integers(0, K, size=length).tolist()  # run_compose's draw
    task = f"scale-{K}x{length}"
    tmp = Path(tempfile.mkdtemp(prefix="bench-scale-robot-"))
    loads = [os.getloadavg()]
    t_start = time.monotonic()
    with LocalStack(tmp / "logs") as stack:
        for svc in bus.stack_services():
            stack.start(svc, extra_env={"PALRO_DATA": str(tmp / "data")})
        with bus.open_session(stack.bus_config) as s:
            stack.wait_alive(s, bus.stack_services(), timeout=120)
            takes = TakesClient(s, "r1", timeout=15.0)
            for n in names:
                t, x = ms.gesture(n)
                keep = t <= seconds + 1e-9
                takes.put_arrays(n, t[keep], x[keep], list(ms.NAMES), overwrite=True)
            t_train = time.monotonic()
            job = start_training(s, trainer_pb2.TrainRequest(takes=names, robot="r1", preset="exp1", optimizer="adam",
                                                             iterations=0, seed=seed, name=task))
            if job.state != "done":
                raise SystemExit(f"training {job.job_id} {job.state}: {job.error}")
            train_s = time.monotonic() - t_train
            print(f"trained {job.model_id}: {job.iteration} it, RMSE {job.rmse:.4f}, {train_s:.0f} s", file=sys.stderr,
                  flush=True)
            stack.start("instructor", "--target", ",".join(str(a + 1) for a in target), "--model", job.model_id,
                        "--task", task)
            stack.wait_alive(s, ["instructor"])
            lower, upper = np.asarray(ms.LOWER), np.asarray(ms.UPPER)
            lock = threading.Lock()
            results: list = []
            seen = {"fell": 0, "max_tilt": 0.0, "clamped": [], "past_limit_rad": 0.0, "states": 0}

            def on_trial(m):
                if m.task == task:
                    with lock:
                        results.append(m)

            def on_status(m):
                with lock:
                    seen["max_tilt"] = max(seen["max_tilt"], m.torso_tilt)
                    seen["fell"] += 0 if m.upright else 1
                    seen["clamped"].append(m.targets_clamped)

            def on_state(m):
                p = np.asarray(m.position)
                with lock:
                    seen["states"] += 1
                    seen["past_limit_rad"] = max(seen["past_limit_rad"], float(np.max(np.maximum(lower - p, p - upper))))

            keys = RobotKeys("r1")
            subs = [bus.subscribe(s, keys.coordinator("trial"), coordinator_pb2.TrialResult, on_trial),
                    bus.subscribe(s, keys.status, robot_pb2.RobotStatus, on_status),
                    bus.subscribe(s, keys.state, robot_pb2.JointState, on_state)]
            c = CoordinatorClient(s, "r1")
            greedy_by_trial: list[list[str]] = []
            t_learn, c_learn = time.monotonic(), time.process_time()
            info = c.learn(coordinator_pb2.LearnRequest(task=task, length=length, model_id=job.model_id, trials=max_trials,
                                                 state_design=design, on_bad="continue", seed=seed, new_model=True,
                                                 reset=True, reward_timeout_s=30))
            want = [list(info.actions)[a] for a in target]
            stopped = None
            while True:
                st = c.state()
                with lock:
                    fresh = results[len(greedy_by_trial):]
                for res in fresh:
                    greedy_by_trial.append(list(c.show(task).greedy))
                    print(f"{design} trial {res.trial}: {'ok' if res.success else '--'} greedy right: "
                          f"{greedy_by_trial[-1] == want} ({time.monotonic() - t_learn:.0f} s, load "
                          f"{os.getloadavg()[0]:.1f})", file=sys.stderr, flush=True)
                    loads.append(os.getloadavg())
                if stopped is None and (greedy_by_trial[-2:] == [want, want]
                                        or time.monotonic() - t_learn > budget_s):
                    stopped = len(greedy_by_trial)
                    c.stop()
                if st.task == task and st.phase in ("done", "idle") and time.monotonic() - t_learn > 2:
                    break
                time.sleep(0.3)
            learn_s = time.monotonic() - t_learn
            with lock:
                fresh = results[len(greedy_by_trial):]
            for _ in fresh:  # a trial that ended while stopping
                greedy_by_trial.append(list(c.show(task).greedy))
            info = c.show(task)
            play = play_greedy(s, "r1", task)
            for sub in subs:
                sub.undeclare()
    loads.append(os.getloadavg())
    first = next((k + 1 for k in range(len(greedy_by_trial)) if all(g == want for g in greedy_by_trial[k:])), None)
    wrong = sum((r > 0) != (p == want[k]) for res in results for k, (p, r) in enumerate(zip(res.played, res.rewards)))
    steps = sum(len(res.played) for res in results)
    clamped = seen["clamped"]
    return {
        "design": design, "K": K, "length": length, "seed": seed, "target": [a + 1 for a in target],
        "take_seconds": seconds, "model_id": job.model_id, "train_iterations": int(job.iteration),
        "train_rmse": float(job.rmse), "train_s": train_s, "trials": int(info.trials), "steps": steps,
        "first_greedy_right": first, "greedy_right": list(info.greedy) == want, "learn_s": learn_s,
        "learn_s_per_trial": learn_s / max(1, int(info.trials)), "bench_cpu_s": time.process_time() - c_learn,
        "total_s": time.monotonic() - t_start, "instructor_wrong": wrong,
        "timeouts": int(info.counters.timeouts), "stopped_at": stopped,
        "load_avg": {"start": list(loads[0]), "end": list(loads[-1]), "max_1min": max(v[0] for v in loads),
                     "mean_1min": float(np.mean([v[0] for v in loads]))},
        "learning_max_tilt": seen["max_tilt"], "learning_not_upright_statuses": seen["fell"],
        "targets_clamped": (clamped[-1] - clamped[0]) if clamped else None, "joint_states": seen["states"],
        "past_limit_rad": seen["past_limit_rad"],
        "played_right": list(play["sequence"]) == want, "played_upright": play["upright"],
        "played_max_tilt": play["max_tilt"], "play_s": play["duration_s"], "figure": f"scale_robot_{design}{'' if seconds == 1.5 else f'_{seconds:g}s'}.png",
        "trial_success": [bool(x) for x in info.trial_success], "greedy_right_by_trial": [g == want for g in greedy_by_trial],
    }



def _offline_runs(r: dict, runs: int = 10) -> dict:
    """The same behaviour, design and seed without a robot (a judge that knows the target): the trial
    from which each of `runs` runs' greedy policy is the behaviour, for comparison with the one robot run."""
    from palro_svc.coordinator.qlearning import QConfig, learning_curve

    cur = learning_curve([a - 1 for a in r["target"]], r["K"], runs=runs, trials=400, design=r["design"],
                         on_bad="continue", cfg=QConfig(seed=r["seed"]))
    firsts = [f for f in cur["per_run_first_greedy"] if f is not None]
    return {"runs": runs, "solved": len(firsts), "median": float(np.median(firsts)) if firsts else None,
            "min": min(firsts, default=None), "max": max(firsts, default=None)}

# ---------------------------------------------------------------- report
def plots(data: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    te, rc = data.get("teach"), data.get("recognition")
    if te and rc:  # issue 28: where the teach-to-play wait goes, and recognition against K
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
        t = te["teach"]
        parts = [("job start", t["queued_started_s"]), ("iterations", t["iterations_s"]),
                 ("calibration + store", t["calibration_store_s"]), ("generator", t["generator_s"]),
                 ("transition", t["transition_s"])]
        left = 0.0
        for (label, v), c in zip(parts, ("tab:gray", "tab:red", "tab:orange", "tab:blue", "tab:green")):
            a1.barh(1, v, left=left, color=c, label=label)
            left += v
        b = te["before"]
        a1.barh(0, b["train_wall_s"], color="tab:red", alpha=0.5, label="before: train --from")
        a1.barh(0, b["generate_wall_s"], left=b["train_wall_s"], color="tab:purple", alpha=0.5, label="before: generate")
        a1.axvline(15, color="k", ls="--", lw=1, label="goal 15 s")
        a1.set_yticks([0, 1], [f"before ({b['iterations']} it)", f"teach --learn ({t['iterations']} it)"])
        a1.set_xlabel(f"seconds after the end of the take (load {t['load_avg'][0]:.0f} on 2 cores)")
        a1.set_title(f"Teach to play, K = {te['K']} learned")
        a1.set_ylim(-0.5, 2.2)  # room above the bars for the legend
        a1.legend(fontsize=7, loc="upper right", ncol=2)
        ks = sorted(int(k) for k in rc if not rc[k].get("latency_only"))
        for label, m in (("today", "o-"), ("baseline", "s--")):
            k_ = [k for k in ks if label in rc[str(k)]]
            a2.plot(k_, [rc[str(k)][label]["accuracy"] for k in k_], m, label=f"{label}: variants named")
        a2.set_ylim(0.5, 1.02)
        a2.axhline(0.95, color="k", ls=":", lw=1)
        a2.set_xlabel("primitives K")
        a2.set_ylabel("share of variants named (±15 % warp)")
        a3 = a2.twinx()
        kl = sorted(int(k) for k in rc)
        for label, m, c in (("today", "^-", "tab:red"), ("full pass", "x:", "tab:olive"), ("baseline", "v--", "tab:purple")):
            k_ = [k for k in kl if label in rc[str(k)]]
            a3.plot(k_, [rc[str(k)][label]["cpu_ms_p95"] for k in k_], m, color=c, alpha=0.7,
                    label=f"{label}: CPU p95 ms per window")
        a3.set_yscale("log")
        a3.set_ylabel("CPU ms per window (p95)")
        a2.legend(fontsize=7, loc="lower left")
        a3.axhline(100, color="tab:red", ls=":", lw=1)  # the latency goal (wall) at K = 32
        a3.legend(fontsize=7, loc="upper center")
        a2.set_title("Recognition against K")
        fig.tight_layout()
        fig.savefig(RESULTS / "scale_issue28.png", dpi=110)
        plt.close(fig)
        made.append("scale_issue28.png")
    rn = data.get("rnnpb", {})
    if rn:
        ks = sorted(int(k) for k in rn)
        fig, ax = plt.subplots(figsize=(6, 4))
        share = [rn[str(k)]["on_target"] / rn[str(k)]["rows"] for k in ks]
        ax.plot(ks, share, "o-", label="on target (primitive × r)")
        ax.set_xlabel("primitives K")
        ax.set_ylabel("share on target")
        ax.set_ylim(0, 1.05)
        ax2 = ax.twinx()
        ax2.plot(ks, [rn[str(k)]["train_cpu_s"] for k in ks], "s--", color="tab:red", label="training CPU s")
        ax2.plot(ks, [rn[str(k)]["train_wall_s"] for k in ks], "^:", color="tab:orange", label="training wall s")
        ax2.set_ylabel("seconds")
        fig.legend(loc="center right", bbox_to_anchor=(0.85, 0.45), fontsize=8)
        ax.set_title("RNNPB: on-target share and training time against K")
        fig.tight_layout()
        fig.savefig(RESULTS / "scale_rnnpb.png", dpi=110)
        plt.close(fig)
        made.append("scale_rnnpb.png")
    co = data.get("compose", {})
    if co:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        Ls = (5, 10, 20)
        for P, color in zip((4, 8, 16), ("tab:blue", "tab:green", "tab:red")):
            for key, style, what in (("{P}/{L}", "o:", "step (before)"), ("{P}/{L}/position", "o-", "position (default)")):
                ys = [(co.get(key.format(P=P, L=L)) or {}).get("median") for L in Ls]
                if any(y is not None for y in ys):
                    ax.plot(Ls, [np.nan if y is None else y for y in ys], style, color=color, label=f"{what}, {P} primitives")
            ax.plot(Ls, [co[f"{P}/{L}"]["ideal_median"] if f"{P}/{L}" in co else np.nan for L in Ls], "x--",
                    color=color, alpha=0.6, label=f"ideal, {P}")
        ax.set_yscale("log")
        ax.set_xticks(Ls)
        ax.set_xlabel("behaviour length")
        ax.set_ylabel("trials (median over 10 seeds, log)")
        ax.set_title("trials until every run's greedy policy is right (held-out seeds)", fontsize=10)
        ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.15))
        fig.tight_layout()
        fig.savefig(RESULTS / "scale_compose.png", dpi=110)
        plt.close(fig)
        made.append("scale_compose.png")
    for r in data.get("robot", {}).values():
        from palro_svc import figures

        figures.learning_curve_png(RESULTS / r["figure"],
                                   [("trial right (the instructor's judgement)", [float(x) for x in r["trial_success"]]),
                                    ("greedy policy is the behaviour", [float(x) for x in r["greedy_right_by_trial"]])],
                                   f"{r['length']} steps over {r['K']} primitives on the emulated robot, state {r['design']}, "
                                   f"{r['take_seconds']:g} s plays",
                                   paper_trial=None)
        made.append(r["figure"])
    return made


def _render_compose(co: dict) -> list[str]:
    """The composition table: the default of before (step) and today's (position) side by side on the
    reported seeds 0-9, then the DEV draw the default was chosen on and the position design before its
    bad-step fix (the measured cause)."""
    f = (lambda v: "—" if v is None else f"{v:g}")

    def cols(c: dict | None) -> str:
        if not c:
            return "— | — | — | — | —"
        ratio = "—" if c["median"] is None else f"**{c['median'] / c['ideal_median']:.2f}×**"
        if c["median"] is not None and c["solved"] < c["repeats"]:
            ratio += " of the solved only"
        seeds = f"seeds {c.get('first_seed', 0)}-{c.get('first_seed', 0) + c['repeats'] - 1}"
        return (f"{f(c['median'])} | {f(c['p90'])} | {f(c['max'])} | {c['solved']}/{c['repeats']} ({seeds}, "
                f"cap {c['trials_cap']}) | {ratio}")

    L = ["", "## Composition: trials until every run's greedy policy is the behaviour", "",
         "`learning_curve` of palro_svc/coordinator/qlearning.py (what `palro compose curve` runs), Table 2 "
         "(λ 0.1, γ 0.9, R ±0.1, ε 0.1), on bad continue; 10 runs per experiment, one random behaviour per seed "
         "(`bench_scale.py compose`), the median / p90 / max over the seeds of the first trial from which every "
         "run's greedy policy is the behaviour up to the cap (solved: how many seeds got there); ideal: the "
         "eliminating learner (never tries an action twice at a position, deduces the last one left), max over "
         "the 10 runs, median (max) over the seeds; ratio: Q-learning median / ideal median (goal ≤ 1.5×). "
         "**Before**: state design step, the default until issue 28. **After**: position, today's default (a step "
         "judged bad has no successor in eq. (6): docs/coordinator.md). The default was chosen on the DEV draw "
         "(seeds 100-109, second table); the first table's seeds 0-9 were not used to choose.", "",
         "| primitives | length | ideal median (max) | before (step): median | p90 | max | solved | ratio | "
         "after (position): median | p90 | max | solved | ratio |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for P in (4, 8, 16):
        for n in (5, 10, 20):
            b, a = co.get(f"{P}/{n}"), co.get(f"{P}/{n}/position")
            if not (a or b):
                continue
            i = a or b
            L.append(f"| {P} | {n} | {i['ideal_median']:g} ({i['ideal_max']}) | {cols(b)} | {cols(a)} |")
    dev = [c for k, c in co.items() if k.endswith("/dev")]
    before = {k: c for k, c in co.items() if k.endswith("/position-before")}
    if dev or before:
        L += ["", "DEV draw and the cause: position with today's rule on the DEV seeds (chosen on these), and "
              "position as it was before (a bad step bootstrapped from the next position: its Q turns positive "
              "once the rest of the behaviour has value; on seeds 0-4, where the cause was measured, and on DEV).", "",
              "| primitives | length | state design | ideal median (max) | median | p90 | max | solved | ratio |",
              "|---|---|---|---|---|---|---|---|---|"]
        for c in sorted(dev + list(before.values()),
                        key=lambda c: (c["design"], c.get("first_seed", 0), c["primitives"], c["length"])):
            label = "position, before the fix" if c["design"] == "position-before" else c["design"]
            L.append(f"| {c['primitives']} | {c['length']} | {label} | {c['ideal_median']:g} ({c['ideal_max']}) | {cols(c)} |")
    return L


def _runs(o: dict | None) -> str:
    if not o or o["median"] is None:
        return "—"
    return f"{o['median']:g} ({o['min']}-{o['max']}; {o['solved']}/{o['runs']} runs)"


def _render_issue28(data: dict) -> list[str]:
    """The teach-to-play and recognition tables (issue 28)."""
    L: list[str] = []
    te = data.get("teach")
    if te:
        t, b = te["teach"], te["before"]
        L += ["", f"## Teach to play: `palro teach record {te['new']} --choreo FILE --learn` with K = {te['K']} learned",
              "", f"`bench_scale.py teach {te['K']}`: router, emulator, recorder, trainer and generator as processes on "
              f"the bus; the latest model knows the first {te['K']} TEST gestures ({te['base']['iterations']} iterations"
              f"{', trained by the same recipe in another process and put into the trainer store' if te['base'].get('imported') else ''}); "
              f"the new gesture {te['new']} is played by the emulated robot from a keyframe choreography and recorded. "
              "Times from the end of the take (the command's own clock; the first target is the generator's stamp of "
              "the new primitive's first segment). Side by side on the same stack and base: the path of before, "
              f"`palro train --from BASE {te['new']} --iterations {b['iterations']}` then `palro generate`, each "
              f"command timed start to end. Run {te['when']}.", "",
              "| path | iterations | end of take → model stored s | → first target s | job queued+started / iterations / "
              "calibration+store / generator / transition s | trainer CPU s | load avg |", "|---|---|---|---|---|---|---|",
              f"| `teach record --learn` | {t['iterations']} | {t['model_s']:.1f} | **{t['first_target_s']:.1f}** | "
              f"{t['queued_started_s']:.1f} / {t['iterations_s']:.1f} / {t['calibration_store_s']:.1f} / "
              f"{t['generator_s']:.1f} / {t['transition_s']:.1f} | {t.get('cpu_s', {}).get('trainer', float('nan')):.1f} | "
              f"{t['load_avg'][0]:.1f}-{t['load_avg'][1]:.1f} |",
              f"| before: `train --from` + `generate` | {b['iterations']} | {b['train_wall_s']:.1f} | "
              f"{b['total_s']:.1f} (two commands) | — | — | {min(b['load_avg']):.1f}-{max(b['load_avg']):.1f} |", "",
              "| model | primitive × r on target | old primitives | the new one | off target |", "|---|---|---|---|---|"]
        for label in ("base", "teach", "before"):
            r = te[label]
            L.append(f"| {label} | {r['on_target']}/{r['rows']} | {r['old_on_target']}/{2 * te['K']} | "
                     f"{r['new_on_target'] if label != 'base' else '—'}/2 | {'; '.join(r['misses']) or 'none'} |")
    rc = data.get("recognition")
    if rc:
        L += ["", "## Recognition (issue 28): the learned PBs × 5 replay speeds, one float32 pass, pruned exactly", "",
              "`bench_scale.py recognition K --model FILE`: the TEST model of K (the rnnpb runs' recipe), each recognizer "
              "calibrating it itself, then the variants of every take (noise, ±15 % time warp, ±10 % amplitude) and the "
              "10 strangers. `today` scores the candidates by branch and bound (palro_svc/rnnpb/prune.py), `full pass` is "
              "the same recognizer scoring every candidate to the end (`recognize(..., full_pass=True)`), the two "
              "interleaved window by window in one process; `before` is the last run of the one-pass recognizer (before "
              "pruning), kept as it was measured; the baseline is recognize.py of before issue 28 "
              "(`BASELINE_RECOGNIZER`), in the same process after them. Latency: one window (the whole 5-7 s take) in, "
              "the answer out, 1 thread. Candidate-steps: the pruned scoring's share of the full pass's, variants / "
              "strangers. The full pass of these runs also has forward-only buffers (`gru.Workspace` makes the backward "
              "pass's on its first use: 7-8 % of the full pass's p50 CPU at K = 32 on DEV); the rest of its difference "
              "from `before` is the machine's, run to run.", "",
              "| K | H / P | recognizer | variants named | strangers refused | p50 / p95 ms wall | p50 / p95 ms CPU | "
              "candidate-steps | calibration s | load | misnamed |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for k in sorted(rc, key=int):
            r = rc[k]
            for label in ("today", "full pass", "before", "baseline"):
                if label not in r:
                    continue
                x = r[label]
                named = "— (never trained: latency only)" if r.get("latency_only") else f"{x['accuracy']:.1%} of {x['variants']}"
                refused = "—" if r.get("latency_only") else f"{x['strangers_refused']:.0%} (kept: {', '.join(x['not_refused']) or 'none'})"
                cpu50 = f"{x['cpu_ms_p50']:.0f}" if "cpu_ms_p50" in x else "—"
                fr = x.get("steps_fraction")
                steps = f"{fr['variants']:.0%} / {fr['strangers']:.0%}" if fr else ("100 %" if label != "baseline" else "—")
                same = x.get("vs_full_pass")
                if same:
                    steps += (" (answers = full pass" if same["same_names_and_speeds"] else " (answers differ") + \
                        f", confidence ±{same['max_confidence_diff']:.0e})"
                tag = f"{label} ({x['when']})" if label == "before" and x.get("when") else label
                L.append(f"| {k} | {r['hidden']} / {r['n_pb']} | {tag} | {named} | {refused} | "
                         f"{x['latency_ms_p50']:.0f} / **{x['latency_ms_p95']:.0f}** | {cpu50} / {x['cpu_ms_p95']:.0f} | "
                         f"{steps} | {x['calibration_s']:.1f} | {x['load_avg'][0]:.1f}-{x['load_avg'][1]:.1f} | "
                         f"{'—' if r.get('latency_only') else ('; '.join(x['wrong']) or 'none')} |")
    return L


def render(data: dict) -> str:
    L = ["# Scale bench (issues 19, 28)", "",
         "Run: `nice -n 10 .venv/bin/python bench/bench_scale.py rnnpb 4 8 16 32 [--save DIR]` (one process per K), "
         "`... recognition K [--model DIR/kK.pt]`, `... teach 8 [--base-model DIR/k8.pt]`, `... speed 8 16 32`, "
         "`... compose`, `... render`. 1 torch thread; the machine's 2 cores were shared with other jobs "
         "(load averages below), so wall times were 2-8× the CPU times; the CPU times are this process's own.", ""]
    rn = data.get("rnnpb", {})
    if rn:
        L += ["## RNNPB: K primitives (TEST draw of the generated gestures), sizes by the sizing rule", "",
              "(Issue 19's run. Its recognition columns are the recognizer of before, at ±10 % warps; issue 28's "
              "recognizer, at ±15 %, is in \"Recognition (issue 28)\" below. Its \"adding a primitive\" row is the "
              "1380-iteration extension of before; the 600-iteration one is in \"Teach to play\".)", "",
              "| K | hidden / PB / iterations | on target r=0 | r=0.3 | all | training wall / CPU s | CPU s per primitive "
              "| export (calibration) s | model KB | parameters | variants named | strangers refused | "
              "recognition p95 ms (CPU) | peak RSS MB | load |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for k in sorted(rn, key=int):
            r = rn[k]
            s, rc = r["sizes"], r["recognition"]
            L.append(f"| {k} | {s['gru_hidden']} / {s['n_pb']} / {s['max_iters']} | {r['by_r']['0.0']}/{k} | "
                     f"{r['by_r']['0.3']}/{k} | **{r['on_target'] / r['rows']:.0%}** | {r['train_wall_s']:.0f} / "
                     f"{r['train_cpu_s']:.0f} | {r['train_cpu_s'] / int(k):.1f} | {r['export_wall_s']:.0f} | "
                     f"{r['model_bytes'] / 1024:.0f} | {r['parameters']} | {rc['accuracy']:.0%} of {rc['variants']} | "
                     f"{rc['strangers_refused']:.0%} of {rc['strangers']} | {rc['latency_ms_p95']:.0f} "
                     f"({rc['cpu_ms_p95']:.0f}) | {r['peak_rss_mb']:.0f} | {r['load_avg_start']:.1f}-"
                     f"{r['load_avg_end']:.1f} |")
        L += ["", "Off target, unrecognised and warnings:", ""]
        for k in sorted(rn, key=int):
            r = rn[k]
            L.append(f"- K={k}: off target: {'; '.join(r['misses']) or 'none'}; strangers not refused: "
                     f"{', '.join(r['recognition']['not_refused']) or 'none'}; close PBs: "
                     f"{', '.join(f'{a}/{b} {d:.3f}' for a, b, d in r['close_pbs']) or 'none'}; alike takes: "
                     f"{', '.join(f'{a}/{b} {d:.2f}' for a, b, d in r['alike_takes']) or 'none'}; selected iteration "
                     f"{r['selected_iteration']}")
        adds = [(k, rn[k]["add"]) for k in sorted(rn, key=int) if "add" in rn[k]]
        if adds:
            L += ["", "## Adding a primitive to a trained model (`palro train --from MODEL NEWTAKE`)", "",
                  "| base K | added | iterations | training wall / CPU s | CPU vs the base's training | old on target "
                  "before → after | new on target |", "|---|---|---|---|---|---|---|"]
            for k, a in adds:
                L.append(f"| {k} | {', '.join(a['new'])} | {a['iterations']} | {a['train_wall_s']:.0f} / "
                         f"{a['train_cpu_s']:.0f} | {a['fraction_of_base_cpu']:.2f} | {a['old_on_target_before']} → "
                         f"{a['old_still_on_target']} (of those; {a['old_on_target']} of {2 * int(k)} in all) | "
                         f"{a['new_on_target']}/{a['new_rows']} |")
            for k, a in adds:
                L.append(f"\n- base K={k}: off target after adding: {'; '.join(a['misses']) or 'none'}")
    co = data.get("compose", {})
    if co:
        L += _render_compose(co)
    rb = data.get("robot", {})
    if rb:
        r0 = next(iter(rb.values()))
        L += ["", f"### On the emulated robot: {r0['length']} steps over {r0['K']} primitives, simulated instructor", "",
              "`bench_scale.py robot [--design D]`: the stack `palro demo` starts (router, emulator `palro sim`, "
              "recorder, trainer, generator, coordinator, each a process on the bus) and `palro instructor`, who "
              "judges each step from the joint states against the teacher takes. Takes: the first "
              f"{r0['K']} TEST gestures (5-7 s), cut to their first `plays s` (7: whole; the generator plays at "
              "real time and has no faster option, so the shorter plays are cut as `palro demo` does); the model: `palro train`'s "
              "(trainer service, iterations by the sizing rule); the behaviour: the cell's first random draw "
              f"({'-'.join(map(str, r0['target']))}); Table 2, on bad continue, one run; stopped when the greedy "
              "policy had been the behaviour after two trials in a row, then the greedy policy played once "
              "(`palro compose play`).", "",
              "| state design | plays s | trials | greedy = behaviour from trial | steps | instructor mistakes | timeouts | "
              "learning wall s | s per trial | greedy played | upright (max tilt rad) | joint targets clamped / "
              "past limits | load avg (1 min) mean / max | offline, this behaviour: runs' median (range) | offline cell median |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for d in sorted(rb, key=lambda d: (rb[d]["take_seconds"], d != "step")):
            r = rb[d]
            d = r["design"]
            off = co.get(f"{r['K']}/{r['length']}" if d == "step" else f"{r['K']}/{r['length']}/{d}", {}).get("median")
            L.append(f"| {d} | {r['take_seconds']:g} | {r['trials']} | {r['first_greedy_right'] or '—'} | {r['steps']} | {r['instructor_wrong']} | "
                     f"{r['timeouts']} | {r['learn_s']:.0f} | {r['learn_s_per_trial']:.1f} | "
                     f"{'right' if r['played_right'] else 'WRONG'} ({r['play_s']:.0f} s) | "
                     f"{'yes' if r['learning_not_upright_statuses'] == 0 and r['played_upright'] else 'NO'} "
                     f"({max(r['learning_max_tilt'], r['played_max_tilt']):.3f}) | {r['targets_clamped']} / "
                     f"{max(0.0, r['past_limit_rad']):.3f} rad | {r['load_avg']['mean_1min']:.1f} / "
                     f"{r['load_avg']['max_1min']:.1f} | {_runs(r.get('offline'))} | {'—' if off is None else f'{off:g}'} |")
        L += ["", "Learning curves: " + ", ".join(f"`{rb[d]['figure']}`" for d in rb) + "."]
    L += _render_issue28(data)
    sp = data.get("speed")
    if sp:
        load = sp["load_avg"] if isinstance(sp["load_avg"], list) else [sp["load_avg"]]
        L += ["", "## Training speed: hand-written BPTT against the batched autograd loop of the same GRU-PB", "",
              f"Same data, weights and noise, closed loop (r = 0), interleaved rounds in one process, median round, "
              f"CPU time (load average {'-'.join(f'{v:.1f}' for v in load)} on the 2 shared cores); each dtype is "
              "both implementations in that dtype.", "",
              "| set | K | steps | dtype | autograd ms/it | hand ms/it | speed-up |", "|---|---|---|---|---|---|---|"]
        for k, v in sp["results"].items():
            L.append(f"| {k} | {v['K']} | {v['steps']} | {v.get('dtype', 'float64')} | {v['autograd_ms_per_iter']:.1f} | "
                     f"{v['hand_ms_per_iter']:.1f} | **{v['speedup']:.1f}×** |")
    for png in plots(data):
        L += ["", f"![{png}]({png})"]
    L += ["", GAPS]
    return "\n".join(L) + "\n"


# What the numbers above do not meet, each with what was measured about it (this round's runs).
GAPS = """## Issue 28: goals met and not, and why (measured; the 2 cores were shared, loads 12-90)

- **Teach to play** (`palro teach record NAME --learn`, one command; progress while it waits):
  **met: end of the take → first target 7.0 s on a quiet machine (the table: 600 iterations, the
  default, load 0.5-0.7), goal ≤ 15 s**; the new primitive played by the robot at r = 0 and on target
  (2/2), the old ones still on target (16/16), through the bus between real processes
  (tests/test_teach_to_play.py). The path of before, side by side on the same stack and base (two
  commands, 1380 iterations): 20.9 s. Where the 7.0 s go: the iterations 6.0 s (trainer CPU 6.3 s
  for the whole command), calibration and store 0.4 s, job start 0.2 s, the generator 0.1 s, the
  transition to the start pose 0.3 s. On a shared machine it is CPU that sets the time: three earlier
  runs at load 11-50 took 42.8-64.9 s (before: 96-323 s), the iterations' wall 36-50 s for 9-14 s of
  the trainer's CPU. Cut: the iterations (1380 → 600), calibration (54 recognitions of three float64
  passes over 81 + K PB points → one float32 pass each), the first Adam import (9.4 s, now warmed at the
  trainer's start), the two processes of before.
- **Recognition**: K = 8: met (100 % of 40 named at ±15 % warp, baseline 90 %; 9/10 strangers;
  CPU p95 14 ms, baseline 99 ms). K = 16: 92.5 % named (baseline 83.8 %; goal 95 %): all six misses
  are among test00, test12 and test15, whose learned PBs ended 0.007-0.010 apart (P = 4 for 16
  primitives: the network cannot tell them apart by PB, whatever the search); 8/10 strangers refused
  (baseline 9/10: random_4 passes the error and motion thresholds now that the PB-distance check is
  gone). K = 32 (the rnnpb runs' recipe, 9200 iterations, trained again on the quiet machine: the same
  62/64 on target, test25 frozen, its PB 0.019 from test15's): **96.9 % of 160 variants named (goal
  95 %: met; baseline side by side 72.5 %)**; four of the five misses are test25's own variants,
  refused as unknown (a primitive that does not move cannot be recognised by its motion), the fifth
  a noisy test15 named test25. **Strangers 8/10 refused (goal 90 %: not met**; baseline 7/10): the
  twitch (as at every K) and random_1. **Latency p95 131 ms wall, 131 ms CPU on the quiet machine
  (goal ≤ 100 ms: not met)**; the baseline 718 ms. The cost is the 32 × 5 candidates of one pass
  with 144 units; on the shared machine (load 13-17) the same pass took 840 ms wall. Calibration at
  export: 17 s quiet (274 s at load 13-17).
- **Training speed ≥ 5×**: float32 (both implementations in float32, side by side) 8.1× at K = 4,
  6.3× at K = 8 (met), 4.1× at K = 16 and 2.2× at K = 32 (not met); float64 6.1 / 4.9 / 2.7 / 1.6×.
  With more units the per-step gemms dominate both implementations alike. float32 training's
  fidelity was not measured (no full training fitted this round), so the default stays float64.
- **Fidelity outside the suite** (priority 4): not worked on this round.
- **Composition: met.** The default state design is now "position" (before: "step"); a step judged
  bad has no successor in eq. (6) there. Held-out seeds 0-9 (DEV seeds 100-109 chose it), median
  trials until every run's greedy policy is the behaviour against the ideal learner: 1.33× at 4
  primitives (4 against 3, every length), 1.14-1.29× at 8 (8-9 against 7), 1.13-1.17× at 16 (17-17.5
  against 15), 10/10 solved in every cell; "step" had 3.3-6.1×. Measured cause of the old
  "position" failures at 16 × 20 (2 of 5 seeds): with γ = 0.9 a bad step's target −0.1 + 0.9·max Q
  (next) turns positive once the next position is worth > 0.111; in each stuck run one position's
  wrong try at trial 15-18 (max Q(next) 0.117-0.120) got Q +0.0005…+0.0008, above the untried right
  primitive's 0, and was reinforced for the rest of the run (Q 0.27-0.57 at trial 300 against the
  right one's 0-0.12). The dance 3-1-2-3-4 (200 seeds × 10 runs × 60 trials): 4 trials (p90 4) with
  the new default, 10 (p90 12) with "step"; the paper: 12 (bench/results/coordinator.md). The robot
  rows above were run before the change (at 8 primitives the old and new rule gave the same
  medians at 8 × 20: 9 (old, seeds 0-4) and 9 (new, seeds 0-9); on DEV 8.5 and 8.5).

## Issue 19: goals not met, and why (measured then; the recognition and speed items are superseded above)

- **K = 32: 62/64 on target (97 %, goal ≥ 90 %: met), recognition not.** The one primitive off
  target, test25 (an elbow at 0.70 Hz), is frozen (0.00 kept) and its learned PB is 0.019 from
  test15's (a shoulder at 1.0 Hz): P = 5 gives 32 corners for 32 primitives and two ended on one —
  the collision the PB rule is meant to avoid (2^P ≥ 2K would give P = 6; not run). Training took
  606 s of CPU (19 s per primitive against 10 s at K = 16: the 144 units make an iteration ~65 ms),
  so the time grows faster than linearly beyond K = 16 (gap: the goal is at most linear). Recognition:
  77.5 % of 160 variants named, 7/10 strangers refused (twitch, leg_lift, random_1 kept), p95
  666 ms CPU / 1393 ms wall (goals 95 %, 90 %, 100 ms): the warp confusions of K = 16 (below) grow
  with K, and each recognition scores 81 + K candidate PBs three times over the window with
  144 units. Memory at K = 32: peak RSS 775 MB (torch ~450 MB of it), model blob 975 KB,
  76,628 parameters.
- **Recognition at K = 16: 88 % of the variants named** (goal ≥ 95 % at K = 32). Diagnosed on DEV16
  (same rule, 96 units, 6000 iterations, 32/32 on target, no two PBs closer than 0.26): 71/80 named;
  **all 9 misses are the ±10 % time-warped copies**, 7 of them named (or, twice, refused as nearest
  to) one catch-all primitive, dev00 (an elbow at 0.88 Hz), whose PB predicts the warped windows one
  step ahead best (one-step RMSE 0.004-0.009). The motion check does not veto them: their motion
  mismatch against dev00's take is 2.5-3.1, under the calibrated threshold 4.8 — calibration runs
  the same ×0.85/×1.15 warps of the takes, confuses 13 of them, and sets the threshold at 1.5× the
  worst it saw (3.2). With P = 5 the same DEV run names 73/80 (not adopted: within a run's spread).
  On TEST16 three learned PBs also ended within 0.007-0.010 of each other (P = 4: 16 corners for
  16 primitives; `palro train` names the pairs). Next: break one-step-SSE ties by the motion check
  (the named primitive's take must match), and calibrate the motion threshold on the variants
  that were named right only.
- **Strangers: 9 of 10 refused at every K** (goal ≥ 90 %: met); the one kept is the twitch (a
  0.3 s jerk of the left elbow, then rest), whose still stretch matches stretches of the takes.
- **Recognition latency p95: 63-111 ms CPU, 340-840 ms wall** (goal ≤ 100 ms). CPU p95 is over
  100 ms at K = 16 (111 ms): three batched passes over 81 + K candidate PBs plus the motion check,
  in float64; wall times were 5-8× CPU at loads 5-11 (other jobs on the 2 cores).
- **Training speed ≥ 5× the batched autograd loop**: met at Exp I's size (5.7× in the run above,
  5.2-5.8× in earlier ones at load 2-5; 4.9× in one at load 17), not with more primitives: K = 8
  4.1×, K = 16 with 96 units 2.4×. There the per-step float64 gemms dominate both implementations
  alike (what the hand loop saves is dispatch, which no longer dominates); float32 would about
  halve them and was not tried (it changes the training's numbers).
- **Training time per primitive** (CPU): 8.9 s (K = 4), 6.6 s (8), 10.0 s (16, 96 units), 18.9 s
  (32, 144 units): about linear in K up to 16; the sqrt(K) growth of the hidden units makes it
  grow faster beyond.
- **Composition**: with the coordinator's state design "step" (position + the primitive played
  last) Q-learning needs 3-6× the ideal learner's trials, growing with the number of primitives
  (median 10-12 at 4, 26-35 at 8, 59-92 at 16) and somewhat with the length. Measured cause: the
  state includes the last primitive, so each position has one state per possible predecessor and
  the right action is learned only in the state the right predecessor leads to; with the state
  "position" alone, 8 primitives × 20 steps take 9 trials (ideal 7) instead of 34.5. (With
  "position", 16 × 20 solved 2 of 5 seeds within 300 trials: in the other three some run's greedy
  policy did not stay right to the end; not investigated.)
- **A behaviour of length 10 over 8 primitives on the emulated robot with the simulated
  instructor** (issue 19, §2): learned, one run per row of the table above. With plays cut to the
  first 1.5 s of each gesture, state "step" (the coordinator's default): the greedy policy was the
  behaviour from trial 32 (33 trials, 330 steps judged, 667 s of learning, 20 s a trial); "position":
  from trial 7 (8 trials, 80 steps, 167 s). With the whole 5-7 s gestures, "position": from trial 7
  (8 trials, 495 s, 62 s a trial; training 99 s). Each is within the spread of 10 runs without a
  robot on the same behaviour (step 16-32, median 25; position 6-10, median 7): the bus, the
  emulator and a judge that watches the robot cost no trials beyond it (step at its upper end,
  position at its median). The instructor judged 1 of 490
  steps wrongly; no reward timed out; the robot stayed upright (torso tilt ≤ 0.031 rad), no target
  was clamped, no joint went past its limits; the greedy policy, played once, was the behaviour.
  Not run: "step" with the whole gestures (at the measured 62 s a trial, ~33 trials would take
  ~34 min; the generator streams at real time and has no faster option). The machine was shared
  (load averages 8-23, peaks 37-45, on the 2 cores; the same 4400-iteration training of the cut
  takes took 19 s at load 0.5 and 198 s at 25).
"""


def main(argv: list[str]) -> None:
    if argv[:1] == ["--one"]:
        print(json.dumps(one_k(int(argv[1]), "--add" in argv,
                               Path(argv[argv.index("--save") + 1]) if "--save" in argv else None), default=float))
        return
    RESULTS.mkdir(parents=True, exist_ok=True)
    what = argv[0] if argv else "render"
    if what == "rnnpb":
        ks = [int(a) for a in argv[1:] if a.isdigit()] or [4, 8, 16]
        run_rnnpb(ks, add_at={8}, save=argv[argv.index("--save") + 1] if "--save" in argv else "")
    elif what == "recognition":  # recognition K [--model FILE] [--no-baseline]
        K = int(argv[1])
        res = run_recognition(K, Path(argv[argv.index("--model") + 1]) if "--model" in argv else None,
                              baseline="--no-baseline" not in argv)
        done = json.loads(OUT.read_text()).get("recognition", {}) if OUT.exists() else {}
        _merge("recognition", {**done, str(K): _keep_history(done.get(str(K)), res)})
    elif what == "speed":  # speed [K ...]
        run_speed(tuple(int(a) for a in argv[1:]) or (8, 16, 32))
    elif what == "teach":  # teach [K]: palro teach record NEW --learn on a stack that knows K TEST gestures
        _merge("teach", run_teach(int(argv[1]) if len(argv) > 1 and argv[1].isdigit() else 8,
                                  Path(argv[argv.index("--base-model") + 1]) if "--base-model" in argv else None))
    elif what == "robot":  # robot [--design step|position] [--seconds S]: on the emulated robot, 8 x 10
        design = argv[argv.index("--design") + 1] if "--design" in argv else "step"
        seconds = float(argv[argv.index("--seconds") + 1]) if "--seconds" in argv else 1.5
        res = run_robot(design, seconds)
        out = dict(json.loads(OUT.read_text()).get("robot", {})) if OUT.exists() else {}
        out[design if seconds == 1.5 else f"{design}/{seconds:g}s"] = res
        for r in out.values():
            r.setdefault("offline", _offline_runs(r))
        _merge("robot", out)
    elif what == "compose":  # compose [REPEATS [P/L ... [--cap N]]]
        cap = int(argv[argv.index("--cap") + 1]) if "--cap" in argv else 0
        cells = [tuple(int(v) for v in a.split("/")) for a in argv[2:] if "/" in a]
        design = argv[argv.index("--design") + 1] if "--design" in argv else "position"
        first = int(argv[argv.index("--first-seed") + 1]) if "--first-seed" in argv else 0
        run_compose(repeats=int(argv[1]) if len(argv) > 1 and argv[1].isdigit() else 10, cells=cells or None,
                    cap=cap, design=design, first_seed=first)
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    (RESULTS / "scale.md").write_text(render(data))
    print((RESULTS / "scale.md").read_text())


if __name__ == "__main__":
    main(sys.argv[1:])
