"""Does a generated motion move as it was shown? Fidelity measures a person would see.

Pure numpy, radians in, no model or bus: `palro figures`, the training summary, the
`palro demo` summary and bench/ all call `fidelity`. Measured on the *moving* joints
only (teacher std above `MOVING_FRAC` of the joint's range), because an RMSE over all
20 joints is small when the moving three stand still — the collapse it must catch.

Per moving joint j (generated g, teacher x, both (T, J) at `step_s`):
- variance kept  var(g_j) / var(x_j): 0 for a frozen joint, 1 for the demo's range of motion;
  target band [0.8, 1.25] (`VAR_BAND`).
- phase          the Pearson correlation of g_j and x_j after the best time shift within
  ±`max_shift_s` (0.5 s): "moves in phase with the demo, perhaps a little late".
  Target >= 0.9 (`PHASE_MIN`). A frozen joint gets 0.
- frequency ratio  dominant frequency of g_j / of x_j, for joints whose teacher is periodic
  (at least two cycles, and the spectral peak holds most of the power); None otherwise.
- RMSE           sqrt(mean (g_j - x_j)²) in radians, frames 1.. (frame 0 is the given start).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MOVING_FRAC = 0.01  # a joint moves when its teacher std exceeds 1 % of its range
VAR_BAND = (0.8, 1.25)
PHASE_MIN = 0.9
MAX_SHIFT_S = 0.5
_FLAT = 1e-9  # a signal with less variance than this (rad²) has no phase


@dataclass(frozen=True)
class JointFidelity:
    joint: str
    var_kept: float
    phase: float  # correlation after the best shift
    shift_s: float  # the best shift: > 0 means the generated motion lags the teacher
    freq_ratio: float | None  # None: the teacher is not periodic on this joint
    rmse_rad: float


@dataclass(frozen=True)
class Fidelity:
    primitive: str
    r: float
    joints: tuple[JointFidelity, ...]  # moving joints only, in joint order
    rmse_rad_all: float = float("nan")  # over every joint (the old headline, kept for comparison)
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def moving(self) -> tuple[str, ...]:
        return tuple(j.joint for j in self.joints)

    def _agg(self, attr: str, fn, default: float = float("nan")) -> float:
        vals = [getattr(j, attr) for j in self.joints if getattr(j, attr) is not None]
        return float(fn(vals)) if vals else default

    @property
    def var_kept_min(self) -> float:
        return self._agg("var_kept", np.min, 1.0)

    @property
    def var_kept_median(self) -> float:
        return self._agg("var_kept", np.median, 1.0)

    @property
    def var_kept_max(self) -> float:
        return self._agg("var_kept", np.max, 1.0)

    @property
    def phase_min(self) -> float:
        return self._agg("phase", np.min, 1.0)

    @property
    def phase_median(self) -> float:
        return self._agg("phase", np.median, 1.0)

    @property
    def freq_ratio_worst(self) -> float | None:
        """The periodic joint's ratio farthest from 1 (None: no periodic joint)."""
        vals = [j.freq_ratio for j in self.joints if j.freq_ratio is not None]
        return max(vals, key=lambda v: abs(np.log(v)) if v > 0 else np.inf) if vals else None

    @property
    def rmse_rad_max(self) -> float:
        return self._agg("rmse_rad", np.max, 0.0)

    @property
    def ok(self) -> bool:
        """Every moving joint within the variance band and in phase."""
        return (all(VAR_BAND[0] <= j.var_kept <= VAR_BAND[1] for j in self.joints)
                and all(j.phase >= PHASE_MIN for j in self.joints))

    def summary(self) -> dict:
        return {"primitive": self.primitive, "r": self.r, "moving": list(self.moving),
                "var_kept_min": self.var_kept_min, "var_kept_median": self.var_kept_median,
                "var_kept_max": self.var_kept_max, "phase_min": self.phase_min, "phase_median": self.phase_median,
                "freq_ratio_worst": self.freq_ratio_worst, "rmse_rad_max": self.rmse_rad_max,
                "rmse_rad_all": self.rmse_rad_all, "ok": self.ok,
                "joints": [j.__dict__ for j in self.joints]}

    def line(self) -> str:
        """One terminal line: what a person sees."""
        fr = self.freq_ratio_worst
        return (f"var kept {self.var_kept_min:.2f}/{self.var_kept_median:.2f} (min/median), phase {self.phase_min:.2f}"
                + (f", freq ×{fr:.2f}" if fr is not None else "")
                + f", RMSE ≤ {self.rmse_rad_max:.3f} rad over {len(self.joints)} moving joint(s)"
                + ("" if self.ok else "  [off target]"))


def moving_joints(teacher, lower, upper, frac: float = MOVING_FRAC) -> np.ndarray:
    """(J,) bool: teacher std above `frac` of the joint's range."""
    x = np.asarray(teacher, float)
    rng = np.asarray(upper, float) - np.asarray(lower, float)
    return x.std(0) > frac * rng


def shifted_corr(g: np.ndarray, x: np.ndarray, max_shift: int) -> tuple[float, int]:
    """Best Pearson correlation of g[t + s] with x[t] over |s| <= max_shift, and that s.

    The overlap shrinks with the shift; at least half of the signal must overlap.
    A flat signal (no variance) correlates with nothing: 0.
    """
    T = len(x)
    best, best_s = 0.0, 0
    for s in range(-max_shift, max_shift + 1):
        a, b = (g[s:], x[: T - s]) if s >= 0 else (g[: T + s], x[-s:])
        if len(a) < max(3, T // 2):
            continue
        a, b = a - a.mean(), b - b.mean()
        va, vb = float(a @ a), float(b @ b)
        if va <= _FLAT * len(a) or vb <= _FLAT * len(b):
            continue
        c = float(a @ b) / np.sqrt(va * vb)
        if c > best:
            best, best_s = c, s
    return best, best_s


def dominant_frequency(x: np.ndarray, step_s: float) -> tuple[float, float]:
    """(frequency Hz, share of the non-DC power within ±25 % of it) of a 1-D signal.

    Zero-padded FFT of the mean-removed signal with a Hann window, so the peak is located
    finer than 1/duration; frequencies below 1.5 cycles per signal are ignored (a ramp in,
    a hold and a ramp out are not an oscillation).
    """
    x = np.asarray(x, float) - np.mean(x)
    n = len(x)
    nfft = max(1024, 1 << int(np.ceil(np.log2(8 * n))))
    p = np.abs(np.fft.rfft(x * np.hanning(n), nfft)) ** 2
    f = np.fft.rfftfreq(nfft, step_s)
    band = f >= 1.5 / (n * step_s)
    if not band.any() or p[band].sum() <= 0:
        return 0.0, 0.0
    k = int(np.argmax(np.where(band, p, -1.0)))
    near = band & (np.abs(f - f[k]) <= 0.25 * f[k])
    return float(f[k]), float(p[near].sum() / p[f > 0].sum())


def is_periodic(x: np.ndarray, step_s: float, min_share: float = 0.5) -> bool:
    """At least two cycles of one dominant frequency carrying `min_share` of the power."""
    fr, share = dominant_frequency(x, step_s)
    return fr * len(x) * step_s >= 2.0 and share >= min_share


def fidelity(generated, teacher, joint_names, lower, upper, step_s: float = 0.1, primitive: str = "",
             r: float = 0.0, max_shift_s: float = MAX_SHIFT_S) -> Fidelity:
    """Fidelity of `generated` against `teacher`, both (T, J) radians, frame 0 = the start."""
    g, x = np.asarray(generated, float), np.asarray(teacher, float)
    if g.ndim != 2 or g.shape != x.shape:
        raise ValueError(f"fidelity: generated {g.shape} and teacher {x.shape} must be the same (T, J)")
    if g.shape[1] != len(joint_names):
        raise ValueError(f"fidelity: {g.shape[1]} columns for {len(joint_names)} joint names")
    if len(g) < 3:
        raise ValueError("fidelity: need at least 3 frames")
    moving = moving_joints(x, lower, upper)
    max_shift = int(round(max_shift_s / step_s))
    out = []
    for j in np.flatnonzero(moving):
        gj, xj = g[:, j], x[:, j]
        corr, s = shifted_corr(gj, xj, max_shift)
        fr = None
        if is_periodic(xj, step_s):
            fx, _ = dominant_frequency(xj, step_s)
            fg, _ = dominant_frequency(gj, step_s) if gj.var() > _FLAT else (0.0, 0.0)
            fr = fg / fx
        out.append(JointFidelity(joint=str(joint_names[j]), var_kept=float(gj.var() / xj.var()), phase=corr,
                                 shift_s=s * step_s, freq_ratio=fr,
                                 rmse_rad=float(np.sqrt(np.mean((gj[1:] - xj[1:]) ** 2)))))
    return Fidelity(primitive=primitive, r=float(r), joints=tuple(out),
                    rmse_rad_all=float(np.sqrt(np.mean((g[1:] - x[1:]) ** 2))))


def table(rows: list[Fidelity]) -> list[str]:
    """Markdown rows: primitive, r, var kept min/median, phase min, worst freq ratio, max RMSE, ok."""
    out = ["| primitive | r | moving joints | var kept min | var kept median | phase min | freq ratio | RMSE max (rad) | ok |",
           "|---|---|---|---|---|---|---|---|---|"]
    for f in rows:
        fr = f.freq_ratio_worst
        out.append(f"| {f.primitive} | {f.r:g} | {len(f.joints)} | {f.var_kept_min:.2f} | {f.var_kept_median:.2f} | "
                   f"{f.phase_min:.2f} | {'—' if fr is None else f'{fr:.2f}'} | {f.rmse_rad_max:.3f} | "
                   f"{'yes' if f.ok else 'no'} |")
    return out
