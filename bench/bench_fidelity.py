"""Fidelity off the suite (issue 28, "any taught gesture keeps moving").

    python bench/bench_fidelity.py train SPLIT K [--set key=value ...] [--out FILE]
                                                   # one training, per-primitive fidelity (diagnosis)
    python bench/bench_fidelity.py report [K]      # OOS-TEST, before and after, into results/fidelity.*
    python bench/bench_fidelity.py render          # fidelity.md and the PNG from fidelity.json

The gestures are the motion suite's held-out family (bench/motion_suite.py `held_out`: fast
motions at 2-2.5 Hz, small ones, one-joint flicks, whole-arm circles, mixed frequencies, fast
punches), which `generated` never draws: OOS-DEV ("oosdev") chose the change, OOS-TEST ("oostest")
is what the report shows. Each training is the defaults a user gets (`config_from_preset("exp1",
primitives=K)`, the sizing rule), in a process of its own, 1 torch thread; "before" is the same
with the sizes from K alone and the trainer's finishing check off (`gru_hidden` = `sized_for(K)`'s,
`gru_finish_iters=0`: the code path of before bit for bit).
Per primitive and r (0 and 0.3): the fidelity report of palro_svc/rnnpb/fidelity.py on the
generated motion in radians (on target: variance kept 0.8-1.25, phase >= 0.9 on every moving joint).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench.common import RESULTS, machine_load  # noqa: E402

OUT = RESULTS / "fidelity.json"
RS = (0.0, 0.3)
def before(K: int) -> dict:
    """Today's defaults of before: the sizes from K alone, no finishing check."""
    from palro_svc.rnnpb.config import sized_for

    return {"gru_finish_iters": 0.0, "gru_hidden": sized_for(K)["gru_hidden"]}


def _parse_sets(argv: list[str]) -> dict:
    out = {}
    for i, a in enumerate(argv):
        if a == "--set":
            k, v = argv[i + 1].split("=", 1)
            out[k] = json.loads(v) if v[:1] in "0123456789-[{tf" else v
    return out


def train_one(split: str, K: int, overrides: dict, save_state: str = "", resume: str = "") -> dict:
    """Train the first K held-out gestures of `split` with the defaults (+ overrides); per-primitive
    fidelity at r = 0 / 0.3, the closed-loop score's trajectory, the PBs, the CPU time."""
    import torch

    import motion_suite as ms
    from palro_svc.rnnpb.config import config_from_preset
    from palro_svc.rnnpb.data import JointScaling
    from palro_svc.rnnpb.fidelity import fidelity
    from palro_svc.rnnpb.generate import generate
    from palro_svc.rnnpb.recognize import close_pbs
    from palro_svc.rnnpb.train import Trainer

    torch.set_num_threads(1)
    sc = JointScaling(ms.NAMES, ms.LOWER, ms.UPPER)
    desc = ms.describe_held_out(split, K)
    names = list(desc)
    raw = [ms.held_out_steps(n) for n in names]
    takes = [ms.to_scaled(x) for x in raw]
    cfg = config_from_preset("exp1", primitives=K, takes=takes, **overrides)
    load0 = os.getloadavg()[0]
    c0, t0 = time.process_time(), time.perf_counter()
    tr = Trainer(cfg, takes, names)
    if resume:  # diagnosis: go on from a saved trainer state (its config may differ in the finishing fields only)
        sd = torch.load(resume, weights_only=False)
        sd["config"] = dataclasses.asdict(cfg)
        tr.load_state_dict(sd)
        tr.use_best()
        tr.best["off"] = tr._closed_loop_eval()[2]
        if tr.iteration == tr.end_iteration and not tr.finish_log and cfg.gru_finish_iters > 0:
            tr._finish_check()
    tr.run()
    if save_state:
        torch.save(tr.state_dict(), save_state)
    train_cpu, train_wall = time.process_time() - c0, time.perf_counter() - t0
    tm = tr.export(scaling=sc, calibrate=False)
    rows, gens = [], {}
    for k, (n, d) in enumerate(zip(names, takes)):
        for r in RS:
            g = generate(tm.model, tm.pb[k].numpy(), d[0], len(d), r=r, teacher=d)
            gens[(n, r)] = sc.to_raw(g)
            f = fidelity(sc.to_raw(g), sc.to_raw(d), sc.names, sc.lower, sc.upper, primitive=n, r=r)
            rows.append({**f.summary(), "described": desc[n]})
    pb = tm.pb.numpy()
    d = np.linalg.norm(pb[:, None] - pb[None], axis=-1) + np.eye(len(pb)) * 9
    return {
        "split": split, "K": K, "overrides": overrides, "names": names, "described": desc,
        "sizes": {"gru_hidden": cfg.gru_hidden, "n_pb": cfg.n_pb, "max_iters": cfg.max_iters},
        "iterations": tr.iteration, "selected_iteration": tr.best and tr.best["iteration"],
        "finish": getattr(tr, "finish_log", None),
        "score_log": getattr(tr, "score_log", None),
        "train_cpu_s": train_cpu, "train_wall_s": train_wall,
        "load_avg_start": load0, "load_avg_end": os.getloadavg()[0],
        "on_target": sum(r["ok"] for r in rows), "rows_n": len(rows), "rows": rows,
        "pb": pb.tolist(), "nearest_pb": {n: [names[int(np.argmin(d[i]))], float(d[i].min())] for i, n in enumerate(names)},
        "close_pbs": close_pbs(tm),
        "traces": {f"{n}|{r:g}": g.tolist() for (n, r), g in gens.items()},
        "takes": {n: x.tolist() for n, x in zip(names, raw)},
    }


def _brief(res: dict) -> str:
    lines = [f"{res['split']} K={res['K']} {res['overrides']}: {res['on_target']}/{res['rows_n']} on target, "
             f"{res['iterations']} it (selected {res['selected_iteration']}), train CPU {res['train_cpu_s']:.0f} s"]
    for r in res["rows"]:
        nn = res["nearest_pb"][r["primitive"]]
        fr = r["freq_ratio_worst"]
        lines.append(f"  {r['primitive']:18s} r={r['r']:g} {'ok ' if r['ok'] else 'OFF'} var {r['var_kept_min']:.2f}/"
                     f"{r['var_kept_max']:.2f} phase {r['phase_min']:.2f} freq {'-' if fr is None else f'{fr:.2f}'} "
                     f"PB gap {nn[1]:.3f} ({nn[0]})  [{r['described']}]")
    if res.get("finish"):
        lines.append(f"  finish: {res['finish']}")
    return "\n".join(lines)


def _run_child(split: str, K: int, overrides: dict) -> dict:
    """One training in a process of its own (its own CPU clock and memory)."""
    args = [sys.executable, str(Path(__file__).resolve()), "train", split, str(K), "--json"]
    for k, v in overrides.items():
        args += ["--set", f"{k}={json.dumps(v)}"]
    out = subprocess.run(args, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def report(K: int = 12) -> dict:
    from palro_svc.rnnpb.config import RNNPBConfig

    data = {"K": K, "split": "oostest", "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "after_defaults": {f: getattr(RNNPBConfig, f) for f in ("gru_finish_iters", "gru_finish_chunk",
                          "gru_finish_weight", "gru_finish_lr", "gru_finish_r", "gru_finish_pb_gap")}}
    load0 = os.getloadavg()[0]
    data["before"] = _run_child("oostest", K, before(K))
    print(_brief(data["before"]), file=sys.stderr, flush=True)
    data["after"] = _run_child("oostest", K, {})
    print(_brief(data["after"]), file=sys.stderr, flush=True)
    data["machine"] = machine_load(load0, os.getloadavg()[0])
    OUT.write_text(json.dumps(_slim(data), default=float) + "\n")
    return data


def _worst(data: dict) -> dict:
    """The r = 0 row of the primitive that was worst before (variance kept × phase)."""
    return min((r for r in data["before"]["rows"] if r["r"] == 0.0),
               key=lambda r: r["var_kept_min"] * min(1, r["phase_min"]))


def _slim(data: dict) -> dict:
    """Keep the joint traces of the worst primitive only (the PNG's), not every rollout."""
    n = _worst(data)["primitive"]
    for part in ("before", "after"):
        res = data[part]
        res["traces"] = {k: v for k, v in res["traces"].items() if k.split("|")[0] == n}
        res["takes"] = {k: v for k, v in res["takes"].items() if k == n}
    return data


def plot(data: dict) -> str:
    """Before/after joint traces of the primitive worst before (its moving joints, r = 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import motion_suite as ms

    b, a = data["before"], data["after"]
    worst = _worst(data)
    n = worst["primitive"]
    take = np.asarray(b["takes"][n])
    t = np.arange(len(take)) * ms.STEP_S
    moving = worst["moving"]
    fig, axes = plt.subplots(len(moving), 1, figsize=(9, 2.4 * len(moving)), squeeze=False)
    for ax, jn in zip(axes[:, 0], moving):
        j = ms.NAMES.index(jn)
        ax.plot(t, take[:, j], "k-", lw=2, label="take")
        for res, lab, st in ((b, "before", "r--"), (a, "after", "b-")):
            g = np.asarray(res["traces"][f"{n}|0"])
            row = next(r for r in res["rows"] if r["primitive"] == n and r["r"] == 0.0)
            ax.plot(t, g[:, j], st, label=f"{lab} r = 0 (var kept {row['var_kept_min']:.2f}, phase {row['phase_min']:.2f})")
        ax.set_ylabel(f"{jn} (rad)")
        ax.legend(fontsize=7, loc="lower right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"{n}: {worst['described']} — OOS-TEST K = {data['K']}")
    fig.tight_layout()
    path = RESULTS / "fidelity_worst.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path.name


def render(data: dict) -> str:
    b, a = data["before"], data["after"]
    L = [f"# Fidelity off the suite (issue 28): OOS-TEST, K = {data['K']}", "",
         "`python bench/bench_fidelity.py report` (bench/bench_fidelity.py). The first 12 gestures of the",
         "motion suite's held-out family, OOS-TEST draw (`motion_suite.held_out(\"oostest\", 12)`: fast",
         "2-2.5 Hz, small, flicks, whole-arm circles, mixed frequencies, fast punches — nothing",
         "`generated` draws; the change was chosen on the OOS-DEV draw), trained together with the",
         "defaults, one process each, 1 torch thread. After = the defaults now (`config_from_preset(\"exp1\",",
         f"primitives=12, takes=...)`: {a['sizes']['gru_hidden']} hidden units from K + 2 × the fast takes, P = "
         f"{a['sizes']['n_pb']}, {a['sizes']['max_iters']} iterations, then the finishing check); before = the sizes",
         f"from K alone ({b['sizes']['gru_hidden']} hidden units) and `gru_finish_iters=0` (no finishing check): the",
         "trainer of before. On target: variance kept 0.8-1.25 and phase ≥ 0.9 on every moving joint",
         "(palro_svc/rnnpb/fidelity.py).", "",
         f"| | before | after |", "|---|---|---|",
         f"| primitive × r on target | {b['on_target']}/{b['rows_n']} | **{a['on_target']}/{a['rows_n']}** |",
         f"| at r = 0 | {sum(r['ok'] for r in b['rows'] if r['r'] == 0)}/{data['K']} | "
         f"{sum(r['ok'] for r in a['rows'] if r['r'] == 0)}/{data['K']} |",
         f"| at r = 0.3 | {sum(r['ok'] for r in b['rows'] if r['r'] == 0.3)}/{data['K']} | "
         f"{sum(r['ok'] for r in a['rows'] if r['r'] == 0.3)}/{data['K']} |",
         f"| iterations (selected) | {b['iterations']} ({b['selected_iteration']}) | {a['iterations']} ({a['selected_iteration']}) |",
         f"| training CPU s | {b['train_cpu_s']:.0f} | {a['train_cpu_s']:.0f} |",
         f"| training wall s | {b['train_wall_s']:.0f} | {a['train_wall_s']:.0f} |", "",
         "Finishing check (after), what `Trainer.finish_log` says:", "",
         *[f"- at {e['iteration']}: {e['on_target']}/{e['of']} on target (selected {e['selected']})"
           + (f", off: {', '.join(e['off'])}" if e['off'] else "") + f" → {e['action']}"
           + (f"; PBs moved: {', '.join(e['moved_pbs'])}" if e.get('moved_pbs') else "")
           for e in (a.get("finish") or [])], "",
         "Per primitive: variance kept min / phase min over the moving joints (✓ on target).", "",
         "| primitive | what | r | before | after |", "|---|---|---|---|---|"]
    for rb, ra in zip(b["rows"], a["rows"]):
        def cell(r):
            return f"{'✓' if r['ok'] else '✗'} {r['var_kept_min']:.2f} / {r['phase_min']:.2f}"
        L.append(f"| {rb['primitive']} | {rb['described']} | {rb['r']:g} | {cell(rb)} | {cell(ra)} |")
    L += ["", f"Closest PBs before: {', '.join(f'{x}/{y} {d:.3f}' for x, y, d in b['close_pbs']) or 'none'}; "
          f"after: {', '.join(f'{x}/{y} {d:.3f}' for x, y, d in a['close_pbs']) or 'none'}.", "",
          f"![before/after of the worst primitive](fidelity_worst.png)", "",
          f"Machine: {data.get('machine', '')}; run {data['when']}."]
    return "\n".join(L) + "\n"


def main(argv: list[str]) -> None:
    what = argv[0] if argv else "render"
    if what == "train":
        opt = {k: argv[argv.index(f"--{k.replace('_', '-')}") + 1] for k in ("save_state", "resume")
               if f"--{k.replace('_', '-')}" in argv}
        res = train_one(argv[1], int(argv[2]), _parse_sets(argv), **opt)
        if "--json" in argv:
            print(json.dumps(res, default=float))
        else:
            print(_brief(res))
            if "--out" in argv:
                Path(argv[argv.index("--out") + 1]).write_text(json.dumps(res, default=float))
        return
    if what == "report":
        data = report(int(argv[1]) if len(argv) > 1 else 12)
    else:
        data = _slim(json.loads(OUT.read_text()))
        OUT.write_text(json.dumps(data, default=float) + "\n")
    plot(data)
    (RESULTS / "fidelity.md").write_text(render(data))
    print((RESULTS / "fidelity.md").read_text())


if __name__ == "__main__":
    main(sys.argv[1:])
