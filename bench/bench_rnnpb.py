"""RNNPB bench: speed against a plain autograd loop, Experiment I training time,
closed-loop generation quality, recognition. Writes bench/results/rnnpb.json
and bench/results/rnnpb.md. Run: PYTHONPATH=. .venv/bin/python bench/bench_rnnpb.py

Data: the shipped choreographies (choreo/exp1_*.toml through palro_svc.choreo,
sampled at 100 Hz like a recording, then resampled to 0.1 s) with the robot's
joint limits; if those are missing, the synthetic stand-in of rnnpb.data.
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

from palro_svc.rnnpb.config import config_from_preset, paper_faithful  # noqa: E402
from palro_svc.rnnpb.data import (SYNTHETIC_EXP1, SYNTHETIC_UNKNOWN, JointScaling, resample,  # noqa: E402
                                  standin_scaling, synthetic_demo)
from palro_svc.rnnpb.generate import generate, rollout_rmse, variance_kept  # noqa: E402
from palro_svc.rnnpb.model import PARAM_NAMES  # noqa: E402
from palro_svc.rnnpb.recognize import amplitude, recognize, time_warp  # noqa: E402
from palro_svc.rnnpb.train import Trainer, pb_delta_update  # noqa: E402

torch.set_num_threads(1)


def load_data():
    """(names, demos scaled, scaling, unknown motions scaled, source description)."""
    try:
        from palro_svc import choreo
        from sim.humanoid import load_model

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
        unknown["synthetic_squat"] = sc.to_net(resample(*synthetic_demo("squat", SYNTHETIC_UNKNOWN["squat"])))
        return names, [rec(f) for f in files], sc, unknown, "choreo/exp1_*.toml via palro_svc.choreo + sim.humanoid limits"
    except (ImportError, FileNotFoundError) as e:
        sc = standin_scaling()
        names = list(SYNTHETIC_EXP1)
        demos = [sc.to_net(resample(*synthetic_demo(n, d, jitter_ns=2_000_000))) for n, d in SYNTHETIC_EXP1.items()]
        unknown = {n: sc.to_net(resample(*synthetic_demo(n, d))) for n, d in SYNTHETIC_UNKNOWN.items()}
        return names, demos, sc, unknown, f"synthetic stand-in (choreo unavailable: {e})"


# ---------------------------------------------------------------- (1) speed
def reference_iteration(params, u, demos, cfg, opt, du):
    """The plain way: per primitive, per time step, autograd, torch.optim.SGD; PB by eq.(5)."""
    a = cfg.alpha
    opt.zero_grad()
    u.grad = None
    loss, n_valid = 0.0, sum(len(d) - 1 for d in demos)
    for k, d in enumerate(demos):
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
    S_k = torch.tensor([len(d) - 1 for d in demos], dtype=u.dtype)
    mask = (torch.arange(u.shape[1])[None] < S_k[:, None]).to(u.dtype)
    with torch.no_grad():
        new_u, du = pb_delta_update(u.detach(), -u.grad * (n_valid / S_k)[:, None, None], du, mask, cfg)
        u.copy_(new_u)
    rmse = float((2 * loss.detach() / cfg.n_in) ** 0.5)
    return rmse, du


def bench_speed(names, demos, iters=25):
    cfg = paper_faithful(config_from_preset("exp1"))
    tr = Trainer(cfg, demos, names)
    params = {n: getattr(tr.model, n).detach().clone().requires_grad_() for n in PARAM_NAMES}
    u = tr.u.clone().requires_grad_()
    du = torch.zeros_like(u)
    opt = torch.optim.SGD(list(params.values()), lr=cfg.beta)
    dts = [torch.tensor(d, dtype=torch.float64) for d in demos]
    t0 = time.perf_counter()
    for _ in range(iters):
        ref_rmse, du = reference_iteration(params, u, dts, cfg, opt, du)
    t_ref = (time.perf_counter() - t0) / iters
    t0 = time.perf_counter()
    for _ in range(iters):
        _, ours = tr.step()
    t_ours = (time.perf_counter() - t0) / iters
    max_w = max(float((params[n].detach() - getattr(tr.model, n).detach()).abs().max()) for n in PARAM_NAMES)
    return {"iterations": iters, "reference_ms_per_iter": 1e3 * t_ref, "ours_ms_per_iter": 1e3 * t_ours,
            "speedup": t_ref / t_ours, "reference_last_rmse": ref_rmse, "ours_last_rmse": ours,
            "max_weight_diff_after": max_w}


# ---------------------------------------------------------------- (2) time to RMSE 0.01
def bench_exp1_time(names, demos, target=0.01):
    cfg = config_from_preset("exp1", closed_loop="none", input_noise=0.0, adam_lr=0.02, init_scale=2.0,
                             pb_time_varying=True, max_iters=2500)
    tr = Trainer(cfg, demos, names)
    t0 = time.perf_counter()
    it, rmse = tr.run(target_rmse=target)
    el = time.perf_counter() - t0
    return {"config": "exp1 preset, optimizer=adam, teacher forcing, float64, 1 thread", "target_rmse": target,
            "reached": rmse <= target, "iterations": it, "seconds": el, "final_rmse": rmse,
            "ms_per_iter": 1e3 * el / it}, tr


# ---------------------------------------------------------------- (3) generation
def gen_table(tm_model, pb, names, demos):
    rows = {}
    for k, (n, d) in enumerate(zip(names, demos)):
        r03, r0 = rollout_rmse(tm_model, pb[k], d, 0.3), rollout_rmse(tm_model, pb[k], d, 0.0)
        vmin, vtot = variance_kept(generate(tm_model, pb[k], d[0], len(d)), d)
        rows[n] = {"rmse_r0.3": r03, "rmse_r0": r0, "ratio_r0_over_r0.3": r0 / r03,
                   "var_kept_min_joint": vmin, "var_kept_total": vtot}
    return rows


# ---------------------------------------------------------------- (4) recognition
def bench_recognition(tm, names, demos, unknown, seed=123):
    rng = np.random.default_rng(seed)  # not the calibration seed
    w100 = np.concatenate([demos[0], demos[0]])[:100]
    recognize(tm, w100)  # warm-up
    t0 = time.perf_counter()
    reps = 10
    for _ in range(reps):
        recognize(tm, w100)
    t_100 = (time.perf_counter() - t0) / reps
    fams = {"noise_0.01": lambda x: x + rng.normal(0, 0.01, x.shape),
            "noise_0.02": lambda x: x + rng.normal(0, 0.02, x.shape),
            "warp_0.9": lambda x: time_warp(x, 0.9), "warp_1.1": lambda x: time_warp(x, 1.1),
            "amp_0.9": lambda x: amplitude(x, 0.9), "amp_1.1": lambda x: amplitude(x, 1.1)}
    acc = {}
    for fam, f in fams.items():
        hits = [recognize(tm, f(d)).name == n for n, d in zip(names, demos) for _ in range(2)]
        acc[fam] = float(np.mean(hits))
    rej = {n: recognize(tm, x).name == "unknown" for n, x in unknown.items()}
    clean = float(np.mean([recognize(tm, d).name == n for n, d in zip(names, demos)]))
    return {"ms_per_100_step_window": 1e3 * t_100, "accuracy_clean": clean, "accuracy": acc,
            "unknown_rejected": rej, "calibration": tm.calibration}


def main():
    names, demos, sc, unknown, source = load_data()
    out = {"data": source, "primitives": {n: len(d) for n, d in zip(names, demos)}, "torch": torch.__version__,
           "machine": f"{platform.machine()} {torch.get_num_threads()} thread(s)",
           "load_avg_1min_at_start": os.getloadavg()[0]}  # timings scale with other load on the 2 cores
    print("data:", source)
    out["speed"] = bench_speed(names, demos)
    print("speed", out["speed"])
    out["exp1_time_to_0.01"], tf = bench_exp1_time(names, demos)
    print("exp1", out["exp1_time_to_0.01"])

    cl_cfg = config_from_preset("exp1")  # defaults = the closed-loop method
    t0 = time.perf_counter()
    cl = Trainer(cl_cfg, demos, names)
    cl.run()
    cl_s = time.perf_counter() - t0
    pf_cfg = paper_faithful(config_from_preset("exp1"), max_iters=cl_cfg.max_iters)
    t0 = time.perf_counter()
    pf = Trainer(pf_cfg, demos, names)
    pf.run()
    pf_s = time.perf_counter() - t0
    out["generation"] = {
        "closed_loop_model": {"train_seconds": cl_s, "iterations": cl.iteration, "final_train_rmse": cl.curve[-1][1],
                              "per_primitive": gen_table(cl.model, cl.pb_vectors(), names, demos)},
        "paper_faithful_model": {"train_seconds": pf_s, "iterations": pf.iteration, "final_train_rmse": pf.curve[-1][1],
                                 "per_primitive": gen_table(pf.model, pf.pb_vectors(), names, demos)},
        "teacher_forced_adam_model": {"per_primitive": gen_table(tf.model, tf.pb_vectors(), names, demos)},
    }
    print(json.dumps(out["generation"], indent=1))
    tm = cl.export(scaling=sc)
    out["recognition"] = bench_recognition(tm, names, demos, unknown)
    out["recognition"]["model_blob_bytes"] = len(tm.to_bytes())
    print(json.dumps(out["recognition"], indent=1))
    res = ROOT / "bench" / "results"
    res.mkdir(parents=True, exist_ok=True)
    (res / "rnnpb.json").write_text(json.dumps(out, indent=1))
    (res / "rnnpb.md").write_text(render_md(out))


def render_md(o) -> str:
    s, e = o["speed"], o["exp1_time_to_0.01"]
    L = ["# RNNPB bench", "", f"Data: {o['data']}. Lengths: {o['primitives']}. torch {o['torch']}, {o['machine']}, "
         f"load average {o.get('load_avg_1min_at_start', float('nan')):.1f} at start (timings grow with it).", "",
         "## (1) Training iteration vs a per-step autograd loop (paper mode, same init, same run)", "",
         f"- reference: {s['reference_ms_per_iter']:.1f} ms/iter; ours: {s['ours_ms_per_iter']:.2f} ms/iter; "
         f"**speed-up {s['speedup']:.1f}×**",
         f"- after {s['iterations']} iterations: RMSE {s['reference_last_rmse']:.6f} vs {s['ours_last_rmse']:.6f}, "
         f"max weight difference {s['max_weight_diff_after']:.1e}", "",
         "## (2) Experiment I preset to RMSE ≤ 0.01 (teacher-forced one-step RMSE, scaled units)", "",
         f"- reached: {e['reached']}, {e['iterations']} iterations, **{e['seconds']:.1f} s**, final RMSE "
         f"{e['final_rmse']:.4f}, {e['ms_per_iter']:.2f} ms/iter", "",
         "## (3) Generation per primitive (RMSE scaled units; variance kept at r=0)", ""]
    for label, g in o["generation"].items():
        extra = f" — trained {g['iterations']} it in {g['train_seconds']:.1f} s" if "iterations" in g else ""
        L += [f"### {label}{extra}", "", "| primitive | RMSE r=0.3 | RMSE r=0 | ratio | var kept (min joint) | var kept (total) |",
              "|---|---|---|---|---|---|"]
        for n, r in g["per_primitive"].items():
            L.append(f"| {n} | {r['rmse_r0.3']:.4f} | {r['rmse_r0']:.4f} | {r['ratio_r0_over_r0.3']:.2f} | "
                     f"{r['var_kept_min_joint']:.2f} | {r['var_kept_total']:.2f} |")
        L.append("")
    r = o["recognition"]
    L += ["## (4) Recognition (closed-loop model)", "", f"- {r['ms_per_100_step_window']:.1f} ms per 100-step window",
          f"- clean demos: {r['accuracy_clean']:.2f}",
          "- variants: " + ", ".join(f"{k} {v:.2f}" for k, v in r["accuracy"].items()),
          "- unknown rejected: " + ", ".join(f"{k} {v}" for k, v in r["unknown_rejected"].items()),
          f"- model blob: {r['model_blob_bytes']} bytes", ""]
    return "\n".join(L)


if __name__ == "__main__":
    main()
