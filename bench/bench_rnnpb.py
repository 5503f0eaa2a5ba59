"""RNNPB bench: fidelity first. For the default cell (GRU) and the paper-faithful Elman
network: training time and fidelity per primitive at r = 0 and r = 0.3 (rnnpb/fidelity.py) on
Experiment I and on motion-suite subsets the recipe was not tuned on (bench/motion_suite.py
TEST6, TEST10); speed per iteration against batched-autograd references; recognition on the
suite's variants and unknowns with latency. Writes bench/results/rnnpb.json and .md.
Run: PYTHONPATH=. .venv/bin/python bench/bench_rnnpb.py [--quick]

Data: the shipped choreographies (choreo/exp1_*.toml through palro_svc.recorder.choreo,
sampled at 100 Hz like a recording, then resampled to 0.1 s) with the robot's
joint limits; if those are missing, the synthetic stand-in of tests/synthetic_motions.py.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the synthetic stand-in motions live with the tests
sys.path.insert(0, str(ROOT / "bench"))  # motion_suite

from palro_svc.rnnpb.config import config_from_preset, paper_faithful  # noqa: E402
from palro_svc.rnnpb.data import JointScaling, resample  # noqa: E402
from synthetic_motions import SYNTHETIC_EXP1, SYNTHETIC_UNKNOWN, standin_scaling, synthetic_take  # noqa: E402
from palro_svc.rnnpb.generate import generate  # noqa: E402
from palro_svc.rnnpb.model import PARAM_NAMES  # noqa: E402
from palro_svc.rnnpb.recognize import recognize  # noqa: E402
from palro_svc.rnnpb.train import Trainer, pb_delta_update  # noqa: E402

torch.set_num_threads(1)


def load_data():
    """(names, takes scaled, scaling, unknown motions scaled, source description)."""
    try:
        from palro_svc.recorder import choreo
        from palro_sim.humanoid import load_model

        model = load_model()
        files = sorted((ROOT / "choreo").glob("exp1_*.toml"))
        unk_files = sorted((ROOT / "choreo").glob("exp2_*.toml"))
        if len(files) != 4:
            raise FileNotFoundError(f"expected 4 choreo/exp1_*.toml, found {len(files)}")
        sc = JointScaling(model.names, model.lower, model.upper)

        def rec(path):
            c = choreo.load(path, home=model.home)
            stamps = np.arange(int(c.duration * 100) + 1, dtype=np.int64) * 10_000_000  # 100 Hz "recording"
            return sc.to_net(resample(stamps, c.sample_times(stamps * 1e-9)))

        names = [f.stem for f in files]
        unknown = {f.stem: rec(f) for f in unk_files}
        unknown["synthetic_squat"] = sc.to_net(resample(*synthetic_take("squat", SYNTHETIC_UNKNOWN["squat"])))
        return names, [rec(f) for f in files], sc, unknown, "choreo/exp1_*.toml via palro_svc.recorder.choreo + sim.humanoid limits"
    except (ImportError, FileNotFoundError) as e:
        sc = standin_scaling()
        names = list(SYNTHETIC_EXP1)
        takes = [sc.to_net(resample(*synthetic_take(n, d, jitter_ns=2_000_000))) for n, d in SYNTHETIC_EXP1.items()]
        unknown = {n: sc.to_net(resample(*synthetic_take(n, d))) for n, d in SYNTHETIC_UNKNOWN.items()}
        return names, takes, sc, unknown, f"synthetic stand-in (choreo unavailable: {e})"


# ---------------------------------------------------------------- (1) speed
def reference_iteration(params, u, takes, cfg, opt, du):
    """The plain way: per primitive, per time step, autograd, torch.optim.SGD; PB by eq.(5)."""
    a = cfg.alpha
    opt.zero_grad()
    u.grad = None
    loss, n_valid = 0.0, sum(len(d) - 1 for d in takes)
    for k, d in enumerate(takes):
        c = torch.sigmoid(a * params["c0"])
        for t in range(len(d) - 1):
            pb = torch.sigmoid(cfg.alpha_pb * u[k, t])
            h = torch.sigmoid(a * (d[t] @ params["v_i"] + pb @ params["v_pb"] + c @ params["v_c"] + params["b_h"]))
            y = h @ params["w_o"] + params["b_o"]
            c = torch.sigmoid(a * (h @ params["w_c"] + params["b_c"]))
            loss = loss + 0.5 * ((y - d[t + 1]) ** 2).sum()
    loss = loss / n_valid
    loss.backward()
    opt.step()
    S_k = torch.tensor([len(d) - 1 for d in takes], dtype=u.dtype)
    mask = (torch.arange(u.shape[1])[None] < S_k[:, None]).to(u.dtype)
    with torch.no_grad():
        new_u, du = pb_delta_update(u.detach(), -u.grad * (n_valid / S_k)[:, None, None], du, mask, cfg)
        u.copy_(new_u)
    rmse = float((2 * loss.detach() / cfg.n_in) ** 0.5)
    return rmse, du


def bench_speed(names, takes, iters=25):
    cfg = paper_faithful(config_from_preset("exp1"))
    tr = Trainer(cfg, takes, names)
    params = {n: getattr(tr.model, n).detach().clone().requires_grad_() for n in PARAM_NAMES}
    u = tr.u.clone().requires_grad_()
    du = torch.zeros_like(u)
    opt = torch.optim.SGD(list(params.values()), lr=cfg.beta)
    dts = [torch.tensor(d, dtype=torch.float64) for d in takes]
    t0 = time.process_time()
    for _ in range(iters):
        ref_rmse, du = reference_iteration(params, u, dts, cfg, opt, du)
    t_ref = (time.process_time() - t0) / iters
    t0 = time.process_time()
    for _ in range(iters):
        _, ours = tr.step()
    t_ours = (time.process_time() - t0) / iters
    max_w = max(float((params[n].detach() - getattr(tr.model, n).detach()).abs().max()) for n in PARAM_NAMES)
    return {"iterations": iters, "reference_ms_per_iter": 1e3 * t_ref, "ours_ms_per_iter": 1e3 * t_ours,
            "speedup": t_ref / t_ours, "reference_last_rmse": ref_rmse, "ours_last_rmse": ours,
            "max_weight_diff_after": max_w}


# ---------------------------------------------------------------- (2) GRU speed
def bench_gru_speed(names, takes, iters=20, rounds=5, overrides=None):
    """Hand-written GRU BPTT (rnnpb/gru.py, with the workspace a Trainer keeps) against the
    batched autograd loop of the same network (GRUPB.forward + backward), same data, same
    weights, in interleaved rounds (the machine is shared: a load change hits both alike);
    the median round of each is reported."""
    from palro_svc.rnnpb import gru

    cfg = config_from_preset("exp1", **(overrides or {}))
    tr = Trainer(cfg, takes, names)
    m, X, wmask, u = tr.model, tr.X, tr.wmask, tr.u
    nz = torch.randn(X[:, :-1].shape, dtype=X.dtype) * cfg.gru_noise
    ws = gru.Workspace()
    out = {"autograd": [], "hand": []}
    per = max(1, iters // rounds)
    for _ in range(rounds):
        for label in out:
            t0 = time.process_time()
            for _ in range(per):
                m.zero_grad()
                u.grad = None
                if label == "hand":
                    gru.bptt(m, X, wmask, u, 0.0, nz, ws=ws)
                else:
                    e = m(X, m.pb_output(u), 0.0, nz) - X[:, 1:]
                    (0.5 * (e * e * wmask.transpose(0, 1)).sum()).backward()
            out[label].append(1e3 * (time.process_time() - t0) / per)
    a, h = float(np.median(out["autograd"])), float(np.median(out["hand"]))
    S = X.shape[1] - 1
    return {"iterations": per * rounds, "rounds": rounds, "steps": S, "K": X.shape[0], "autograd_ms_per_iter": a,
            "hand_ms_per_iter": h, "speedup": a / h, "rounds_ms": out,
            "ops_per_step": {"forward": 5, "backward": 2},
            "note": "CPU time of this process (the machine is shared); both closed loop (r = 0)"}


# ---------------------------------------------------------------- (3) fidelity
def fidelity_rows(tm_model, pb, names, takes, sc):
    from palro_svc.rnnpb.fidelity import fidelity

    rows = []
    for k, (n, d) in enumerate(zip(names, takes)):
        for r in (0.0, 0.3):
            g = generate(tm_model, pb[k], d[0], len(d), r=r, teacher=d)
            rows.append(fidelity(sc.to_raw(g), sc.to_raw(d), sc.names, sc.lower, sc.upper, primitive=n, r=r))
    return rows


def train_and_measure(label, cfg, names, takes, sc):
    t0, c0 = time.perf_counter(), time.process_time()
    tr = Trainer(cfg, takes, names)
    tr.run()
    if hasattr(tr, "use_best"):
        tr.use_best()  # the weights the closed-loop selection kept (what export() stores)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rows = fidelity_rows(tr.model, tr.pb_vectors().detach().numpy(), names, takes, sc)
    ok = sum(f.ok for f in rows)
    print(f"{label}: {len(names)} primitives, {tr.iteration} it, wall {wall:.1f} s, cpu {cpu:.1f} s, ok {ok}/{len(rows)}",
          flush=True)
    for f in rows:
        print(f"  {f.primitive:32s} r={f.r:g} {f.line()}", flush=True)
    sel = tr.best["iteration"] if getattr(tr, "best", None) else None
    return tr, {"label": label, "cell": cfg.cell, "iterations": tr.iteration, "selected_iteration": sel,
                "train_wall_s": wall, "train_cpu_s": cpu,
                "load_avg_1min_after": os.getloadavg()[0], "ok": ok, "rows": [f.summary() for f in rows]}


# ---------------------------------------------------------------- (4) recognition
def bench_recognition(tm, names, raw, unknown_raw, seed=123):
    import motion_suite as ms

    sc = tm.scaling
    hits, conf_right, conf_wrong, lat = [], [], [], []
    for n, x in zip(names, raw):
        for vname, v in ms.variants(x, seed=seed).items():
            t0 = time.perf_counter()
            got = recognize(tm, sc.to_net(v))
            lat.append(time.perf_counter() - t0)
            hits.append(got.name == n)
            (conf_right if got.name == n else conf_wrong).append(got.confidence)
    rej = {}
    for n, x in unknown_raw.items():
        got = recognize(tm, sc.to_net(x))
        cal = tm.calibration
        rej[n] = {"rejected": got.name == "unknown", "nearest": got.nearest, "error": got.error,
                  "pb_distance": got.pb_distance, "motion_mismatch": got.motion_mismatch,
                  # would the PB-distance / one-step-error thresholds alone have refused it?
                  "rejected_without_motion_check": bool(got.pb_distance > cal.get("pb_threshold", np.inf)
                                                        or got.error > cal.get("err_threshold", np.inf))}
    w100 = sc.to_net(np.concatenate([raw[0], raw[0]])[:100])
    recognize(tm, w100)
    t100, c100 = [], []
    for _ in range(20):
        t0, c0 = time.perf_counter(), time.process_time()
        recognize(tm, w100)
        t100.append(time.perf_counter() - t0)
        c100.append(time.process_time() - c0)  # this process's CPU: what the wall time is on an idle core
    return {"variants": len(hits), "accuracy": float(np.mean(hits)),
            "unknown_rejected": float(np.mean([v["rejected"] for v in rej.values()])), "unknown": rej,
            "confidence_right_mean": float(np.mean(conf_right)) if conf_right else None,
            "confidence_wrong": conf_wrong,
            "ms_per_100_step_window_p50": 1e3 * float(np.percentile(t100, 50)),
            "ms_per_100_step_window_p95": 1e3 * float(np.percentile(t100, 95)),
            "cpu_ms_per_100_step_window_p50": 1e3 * float(np.percentile(c100, 50)),
            "cpu_ms_per_100_step_window_p95": 1e3 * float(np.percentile(c100, 95)),
            "calibration": tm.calibration}


def main():
    import motion_suite as ms

    quick = "--quick" in sys.argv
    names, takes, sc, unknown, source = load_data()
    out = {"data": source, "torch": torch.__version__, "machine": f"{platform.machine()} {torch.get_num_threads()} thread(s)",
           "load_avg_1min_at_start": os.getloadavg()[0], "quick": quick}
    print("data:", source, flush=True)
    out["speed_elman"] = bench_speed(names, takes)
    print("speed elman", out["speed_elman"], flush=True)
    out["speed_gru"] = bench_gru_speed(names, takes)
    print("speed gru", out["speed_gru"], flush=True)
    it = 1000 if quick else 4000
    msc = JointScaling(ms.NAMES, ms.LOWER, ms.UPPER)
    sets = {"exp1": (names, takes, sc)}
    for label, subset in (("suite6", ms.TEST6), ("suite10", ms.TEST10)):
        sets[label] = (list(subset), [ms.to_scaled(ms.at_steps(n)) for n in subset], msc)
    out["fidelity"] = []
    models = {}
    for label, (nm, tk, s) in sets.items():
        tr, res = train_and_measure(f"{label} default (gru)", config_from_preset("exp1", max_iters=it), nm, tk, s)
        out["fidelity"].append(res)
        models[label] = tr
        if label != "suite10":
            pf = paper_faithful(config_from_preset("exp1"), max_iters=it)
            out["fidelity"].append(train_and_measure(f"{label} paper-faithful (elman)", pf, nm, tk, s)[1])
    tm = models["suite6"].export(scaling=msc)
    out["recognition_suite6"] = bench_recognition(tm, list(ms.TEST6), [ms.at_steps(n) for n in ms.TEST6],
                                                  {n: ms.at_steps(n) for n in ms.UNKNOWN})
    out["recognition_suite6"]["model_blob_bytes"] = len(tm.to_bytes())
    print(json.dumps({k: v for k, v in out["recognition_suite6"].items() if k != "unknown"}, indent=1), flush=True)
    res = ROOT / "bench" / "results"
    res.mkdir(parents=True, exist_ok=True)
    (res / "rnnpb.json").write_text(json.dumps(out, indent=1, default=float))
    (res / "rnnpb.md").write_text(render_md(out))


def render_md(o) -> str:
    s, g = o["speed_elman"], o["speed_gru"]
    L = ["# RNNPB bench", "", f"Data: {o['data']}; motion suite bench/motion_suite.py (TEST6, TEST10: not tuned on). "
         f"torch {o['torch']}, {o['machine']}, load average {o['load_avg_1min_at_start']:.1f} at start "
         "(2 shared cores: wall times grow with the load; CPU times are this process's own).", "",
         "## Fidelity (moving joints only; target var kept 0.8-1.25 and phase ≥ 0.9 at r = 0 and r = 0.3)", ""]
    for res in o["fidelity"]:
        sel = res.get("selected_iteration")
        L += [f"### {res['label']} — {res['iterations']} it" + (f" (weights of it {sel}, closed-loop selection)" if sel else "")
              + f", training {res['train_wall_s']:.1f} s wall / "
              f"{res['train_cpu_s']:.1f} s CPU; on target {res['ok']}/{len(res['rows'])}", "",
              "| primitive | r | joints | var kept min | var kept median | phase min | freq ratio | RMSE max (rad) | ok |",
              "|---|---|---|---|---|---|---|---|---|"]
        for f in res["rows"]:
            fr = f["freq_ratio_worst"]
            L.append(f"| {f['primitive']} | {f['r']:g} | {len(f['moving'])} | {f['var_kept_min']:.2f} | "
                     f"{f['var_kept_median']:.2f} | {f['phase_min']:.2f} | {'—' if fr is None else f'{fr:.2f}'} | "
                     f"{f['rmse_rad_max']:.3f} | {'yes' if f['ok'] else 'no'} |")
        L.append("")
    r = o["recognition_suite6"]
    L += ["## Recognition (default model trained on TEST6)", "",
          f"- variants (noise, warp 0.9/1.1, amplitude 0.9/1.1): **{r['accuracy']:.2f}** correct of {r['variants']}",
          f"- unrelated motions called unknown: **{r['unknown_rejected']:.2f}** ("
          + ", ".join(f"{k} {'yes' if v['rejected'] else 'no → ' + v['nearest']} (motion {v.get('motion_mismatch', float('nan')):.2f})"
                      for k, v in r["unknown"].items()) + f"); motion threshold {r['calibration'].get('motion_threshold', float('nan')):.2f}; "
          f"without the motion check {sum(v.get('rejected_without_motion_check', False) for v in r['unknown'].values())}"
          f"/{len(r['unknown'])} would be refused",
          f"- confidence: mean {r['confidence_right_mean']:.2f} when right; when wrong: "
          + (", ".join(f"{c:.2f}" for c in r["confidence_wrong"]) or "never wrong"),
          f"- latency per 100-step window: p50 {r['ms_per_100_step_window_p50']:.1f} ms, "
          f"p95 {r['ms_per_100_step_window_p95']:.1f} ms wall"
          + (f"; CPU p50 {r['cpu_ms_per_100_step_window_p50']:.1f} ms, p95 {r['cpu_ms_per_100_step_window_p95']:.1f} ms"
             if "cpu_ms_per_100_step_window_p50" in r else ""), f"- model blob {r['model_blob_bytes']} bytes", "",
          "## Speed per training iteration", "",
          f"- GRU (default), closed loop, K={g['K']}, S={g['steps']}: batched autograd {g['autograd_ms_per_iter']:.1f} ms, "
          f"hand-written BPTT {g['hand_ms_per_iter']:.1f} ms: **{g['speedup']:.1f}×** (CPU time)",
          f"- Elman (paper mode): per-step autograd loop {s['reference_ms_per_iter']:.1f} ms, hand BPTT "
          f"{s['ours_ms_per_iter']:.2f} ms: {s['speedup']:.1f}× (CPU time)", ""]
    return "\n".join(L)


if __name__ == "__main__":
    main()
