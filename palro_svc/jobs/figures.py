"""PNG figures in the manner of the paper's Figure 4 (matplotlib, headless).

(a) the learning curve, (b) the PB values of the primitives, and for each
primitive its joint angles generated with r = 0.3 against the teacher, and
the same in closed loop (r = 0).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from palro_svc.figures import pyplot, save as _save
from palro_svc.jobs.evaluation import evaluate
from palro_svc.trainer.models import LoadedModel

plt = pyplot()


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_\-]+", "_", name)


def learning_curve(model: LoadedModel, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(model.info.curve_iteration, model.info.curve_rmse, lw=1.2)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("RMSE (scaled units)")
    ax.set_title(f"(a) learning curve — {model.model_id} ({model.info.optimizer})")
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def pb_values(model: LoadedModel, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    for i, p in enumerate(model.info.primitives, 1):
        pb = list(p.pb) + [0.5] * (2 - len(p.pb))
        ax.scatter(pb[0], pb[1], s=60)
        ax.annotate(f"{i}: {p.name}", (pb[0], pb[1]), textcoords="offset points", xytext=(6, 4), fontsize=7)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("PB 1")
    ax.set_ylabel("PB 2")
    n_pb = max((len(p.pb) for p in model.info.primitives), default=2)
    ax.set_title("(b) PB values of the primitives" + (f" (PB 1, 2 of {n_pb})" if n_pb > 2 else ""))
    ax.grid(alpha=0.3)
    return _save(fig, path)


def angles(rep, joint_names, path: Path, title: str, step_s: float = 0.1) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4))
    t = np.arange(len(rep.generated))
    # only the joints that move in the teacher (fidelity's rule): twenty flat lines hide the three that matter
    fid = rep.fidelity
    moving = (np.isin(joint_names, fid.moving) if fid is not None else np.ptp(rep.teacher, axis=0) > 0.02)
    colors = plt.cm.tab20(np.linspace(0, 1, len(joint_names)))
    for j, name in enumerate(joint_names):
        if not moving[j]:
            continue
        ax.plot(t, rep.generated[:, j], color=colors[j], lw=1.4, label=name)
        ax.plot(t, rep.teacher[:, j], color=colors[j], lw=0.9, ls="--")
    ax.set_xlabel(f"step ({step_s:g} s/step)")
    ax.set_ylabel("angle (rad)")
    head = (f"variance kept {fid.var_kept_min:.2f}/{fid.var_kept_median:.2f} (min/median), phase {fid.phase_min:.2f}, "
            f"RMSE ≤ {fid.rmse_rad_max:.3f} rad" if fid is not None else
            f"RMSE {rep.rmse:.4f}, variance kept {rep.variance_kept:.2f}")
    ax.set_title(f"{title}\nsolid: generated, dashed: teacher — {head}", fontsize=9)
    ax.legend(fontsize=6, ncol=2, loc="upper right")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def model_figures(session, model: LoadedModel, out: Path, r: float = 0.3, results=None) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [learning_curve(model, out / "fig4a_learning_curve.png"), pb_values(model, out / "fig4b_pb_values.png")]
    results = results or evaluate(session, model, rs=tuple(dict.fromkeys((r, 0.0))))
    letters = "cdefghijklmnopqrstuvwxyz"
    rs = (r, 0.0) if r != 0.0 else (0.0,)  # r = 0 asked: each figure once
    for i, prim in enumerate(model.info.primitives):
        letter = letters[i] if i < len(letters) else str(i)
        for rr in rs:
            rep = results[prim.name][rr]
            paths.append(angles(rep, model.joint_names,
                                out / f"fig4{letter}_{_slug(prim.name)}_r{rr:g}.png",
                                f"({letter}) pattern {i + 1}: {prim.name}, r = {rr:g}", model.step_s))
    return paths
