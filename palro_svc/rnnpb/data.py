"""Data preparation for the RNNPB: resampling, joint scaling, padding, and a
synthetic stand-in for the recorded choreographies.

Scaling choice (docs/rnnpb.md): each joint's limits [lower, upper] map
linearly to [0, 1]. An RMSE in these "scaled units" reads as a fraction of the
joint's range (0.01 = 1 % of the range), the same unit for every joint.
"""

from __future__ import annotations

import math

import numpy as np

from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.robot.model import JOINT_NAMES

# Canonical PALRO joint order (20 joints): the robot model's own.
PALRO_JOINTS: tuple[str, ...] = JOINT_NAMES
# Experiment II models only the head and the arms (Table 3: N = 8).
EXP2_JOINTS: tuple[str, ...] = PALRO_JOINTS[:8]

STEP_S = 0.1  # the paper's 0.1 s per network step


def resample(stamps_ns, positions, step_s: float = STEP_S) -> np.ndarray:
    """Raw samples (L,) int ns + (L,J) -> (T,J) at step_s by linear interpolation.

    The grid starts at the first stamp and ends at the last grid point not
    after the last stamp, so no value is extrapolated. Stamps must increase
    strictly (a recorder that repeats a stamp is a bug to fix there).
    """
    t = np.asarray(stamps_ns, dtype=np.int64)
    x = np.asarray(positions, dtype=np.float64)
    if x.ndim != 2 or t.ndim != 1 or len(t) != len(x):
        raise RNNPBError(f"resample: need stamps (L,) and positions (L,J), got {t.shape} and {x.shape}")
    if len(t) < 2:
        raise RNNPBError("resample: need at least two samples")
    if np.any(np.diff(t) <= 0):
        raise RNNPBError("resample: stamps must increase strictly")
    if step_s <= 0:
        raise RNNPBError("resample: step_s must be > 0")
    rel = (t - t[0]).astype(np.float64) * 1e-9  # seconds from start; int64 first keeps ns precision
    n = int(math.floor(rel[-1] / step_s + 1e-9)) + 1
    grid = np.arange(n) * step_s
    return np.stack([np.interp(grid, rel, x[:, j]) for j in range(x.shape[1])], axis=1)


class JointScaling:
    """Per-joint linear map [lower, upper] (radians) <-> [0, 1] (network units).

    Knows its joint names, so a model over a subset (Experiment II's 8 joints)
    can pick its columns out of a full 20-joint array and put them back.
    """

    def __init__(self, names, lower, upper):
        self.names = tuple(str(n) for n in names)
        self.lower = np.asarray(lower, dtype=np.float64).reshape(-1)
        self.upper = np.asarray(upper, dtype=np.float64).reshape(-1)
        if not (len(self.names) == len(self.lower) == len(self.upper)):
            raise RNNPBError("JointScaling: names, lower and upper must have the same length")
        if len(set(self.names)) != len(self.names):
            raise RNNPBError("JointScaling: duplicate joint names")
        if np.any(self.upper <= self.lower):
            bad = [n for n, lo, hi in zip(self.names, self.lower, self.upper) if hi <= lo]
            raise RNNPBError(f"JointScaling: upper <= lower for {bad}")

    def __len__(self) -> int:
        return len(self.names)

    def to_net(self, raw) -> np.ndarray:
        """(..., J) radians -> (..., J) scaled. Not clipped: out-of-limit stays visible."""
        return (np.asarray(raw, dtype=np.float64) - self.lower) / (self.upper - self.lower)

    def to_raw(self, scaled) -> np.ndarray:
        return np.asarray(scaled, dtype=np.float64) * (self.upper - self.lower) + self.lower

    def _cols(self, full_names) -> list[int]:
        full = list(full_names)
        missing = [n for n in self.names if n not in full]
        if missing:
            raise RNNPBError(f"JointScaling: joints {missing} not in the given joint list")
        return [full.index(n) for n in self.names]

    def pick(self, full, full_names=PALRO_JOINTS) -> np.ndarray:
        """(..., len(full_names)) -> (..., J) columns of this scaling's joints, by name."""
        full = np.asarray(full, dtype=np.float64)
        if full.shape[-1] != len(full_names):
            raise RNNPBError(f"JointScaling.pick: last axis {full.shape[-1]} != {len(full_names)} joint names")
        return full[..., self._cols(full_names)]

    def put(self, full, part, full_names=PALRO_JOINTS) -> np.ndarray:
        """Copy of `full` (..., len(full_names)) with this scaling's columns set from part (..., J)."""
        out = np.array(full, dtype=np.float64, copy=True)
        out[..., self._cols(full_names)] = np.asarray(part, dtype=np.float64)
        return out

    def subset(self, names) -> "JointScaling":
        cols = [self.names.index(n) if n in self.names else -1 for n in names]
        if -1 in cols:
            raise RNNPBError(f"JointScaling.subset: unknown joints {[n for n, c in zip(names, cols) if c < 0]}")
        return JointScaling(names, self.lower[cols], self.upper[cols])

    def to_dict(self) -> dict:
        return {"names": list(self.names), "lower": self.lower.tolist(), "upper": self.upper.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "JointScaling":
        return cls(d["names"], d["lower"], d["upper"])


def pad_sequences(seqs) -> tuple[np.ndarray, np.ndarray]:
    """List of (T_k, N) -> zero-padded (K, T_max, N) and lengths (K,).

    Padding goes at the end: the network is causal, so padded steps never
    change a valid step; training masks their error out.
    """
    seqs = [np.asarray(s, dtype=np.float64) for s in seqs]
    if not seqs or any(s.ndim != 2 for s in seqs) or len({s.shape[1] for s in seqs}) != 1:
        raise RNNPBError("pad_sequences: need a non-empty list of (T_k, N) arrays with the same N")
    if min(len(s) for s in seqs) < 3:
        raise RNNPBError("pad_sequences: every sequence needs at least 3 steps")
    T = max(len(s) for s in seqs)
    out = np.zeros((len(seqs), T, seqs[0].shape[1]))
    for k, s in enumerate(seqs):
        out[k, : len(s)] = s
    return out, np.array([len(s) for s in seqs], dtype=np.int64)
