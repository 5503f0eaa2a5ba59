"""Every figure palro draws, as PNG files (matplotlib, Agg, headless).

One place for how a figure is saved (atomically: a crash never leaves half
a PNG), for which joints a plot draws, and for the paper's Figure 5 (a)
learning curve, the Q table and Figure 5 (b) joint angles. Pure: arrays in,
files out; the jobs, the CLI and the bench call it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from palro_svc.store_io import atomic_replace


# A plot draws a joint whose angle spans more than this (rad): twenty flat
# lines hide the three that move. (Fidelity has its own, relative rule:
# it measures, this only chooses lines.)
DRAWN_RANGE_RAD = 0.02


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path, tight: bool = True) -> Path:
    """Write `fig` as a PNG at `path`, atomically, and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_replace(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight" if tight else None)
    pyplot().close(fig)
    return path


def drawn_joints(positions: np.ndarray, min_range: float = DRAWN_RANGE_RAD) -> np.ndarray:
    """Columns of `positions` (T, J) worth a line: those that move."""
    positions = np.asarray(positions, float)
    if positions.size == 0:
        return np.zeros(positions.shape[1] if positions.ndim == 2 else 0, dtype=bool)
    return np.ptp(positions, axis=0) > min_range


def learning_curve_png(path: Path, curves: Sequence[tuple[str, Sequence[float]]], title: str,
                       paper_trial: int | None = 12) -> Path:
    """Figure 5 (a): success rate against trial. `curves`: (label, rate per trial)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for label, rate in curves:
        x = np.arange(1, len(rate) + 1)
        ax.plot(x, 100.0 * np.asarray(rate, float), marker=".", label=label)
    if paper_trial:
        ax.axvline(paper_trial, color="grey", ls=":", label=f"paper: 100 % after {paper_trial} trials")
    ax.set_xlabel("trial")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-3, 103)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return save(fig, path)


def q_heatmap_png(path: Path, q: np.ndarray, states: Sequence[str], actions: Sequence[str], title: str,
                  greedy_cells: Sequence[tuple[int, int]] = ()) -> Path:
    """Q(s, a) as a heat map; the greedy path's cells are outlined."""
    plt = pyplot()
    q = np.asarray(q, float)
    h = max(2.5, 0.28 * len(states) + 1.2)
    fig, ax = plt.subplots(figsize=(2.0 + 1.1 * len(actions), h))
    lim = max(float(np.abs(q).max()), 1e-6)
    im = ax.imshow(q, cmap="RdYlGn", vmin=-lim, vmax=lim, aspect="auto")
    ax.set_xticks(range(len(actions)), actions, rotation=30, ha="right", fontsize=7)
    ax.set_yticks(range(len(states)), states, fontsize=7)
    for s in range(q.shape[0]):
        for a in range(q.shape[1]):
            ax.text(a, s, f"{q[s, a]:.3f}", ha="center", va="center", fontsize=6)
    for s, a in greedy_cells:
        ax.add_patch(plt.Rectangle((a - 0.5, s - 0.5), 1, 1, fill=False, lw=2, ec="black"))
    ax.set_xlabel("action (primitive)")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.05)
    fig.tight_layout()
    return save(fig, path)


def joint_angles_png(path: Path, times_s: np.ndarray, positions: np.ndarray, names: Sequence[str], title: str,
                     boundaries: Sequence[tuple[float, str]] = (), moving_only: bool = False) -> Path:
    """Figure 5 (b): the joint angles of a dance as performed (all 20, or
    with `moving_only` those that move), primitive boundaries dotted."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.0, 4.2))
    cmap = plt.get_cmap("tab20")
    shown = drawn_joints(positions) if moving_only else np.ones(len(names), dtype=bool)
    for j, name in enumerate(names):
        if not shown[j]:
            continue
        ax.plot(times_s, positions[:, j], lw=0.9, color=cmap(j % 20), label=name)
    for t, label in boundaries:
        ax.axvline(t, color="grey", ls=":", lw=0.8)
        ax.text(t, ax.get_ylim()[1], f" {label}", fontsize=7, va="top")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle (rad)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=5, ncol=4, loc="lower left")
    fig.tight_layout()
    return save(fig, path)
