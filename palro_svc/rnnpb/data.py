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
from palro_svc.robot import JOINT_NAMES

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


# --------------------------------------------------------------------------
# Synthetic stand-in for the recorded choreographies (used until choreo/ and
# palro_svc.choreo exist). Angles in radians, shapes like the paper's
# Experiment I (a)-(d) and Experiment II (a)-(c). Limits are plausible
# stand-ins, NOT PALRO's real ones.
STANDIN_LIMITS = {
    "head_pan": (-1.6, 1.6), "head_tilt": (-0.6, 0.6),
    "l_shoulder_pitch": (-3.1, 1.0), "l_shoulder_roll": (-0.3, 1.6), "l_elbow": (-2.0, 0.2),
    "r_shoulder_pitch": (-3.1, 1.0), "r_shoulder_roll": (-1.6, 0.3), "r_elbow": (-2.0, 0.2),
    "l_hip_yaw": (-1.0, 1.0), "l_hip_roll": (-0.5, 0.5), "l_hip_pitch": (-1.5, 0.6),
    "l_knee": (0.0, 2.2), "l_ankle_pitch": (-1.2, 1.0), "l_ankle_roll": (-0.5, 0.5),
    "r_hip_yaw": (-1.0, 1.0), "r_hip_roll": (-0.5, 0.5), "r_hip_pitch": (-1.5, 0.6),
    "r_knee": (0.0, 2.2), "r_ankle_pitch": (-1.2, 1.0), "r_ankle_roll": (-0.5, 0.5),
}


def standin_scaling(names=PALRO_JOINTS) -> JointScaling:
    return JointScaling(names, [STANDIN_LIMITS[n][0] for n in names], [STANDIN_LIMITS[n][1] for n in names])


def _ramp(t, t0, t1):
    """Smoothstep 0 -> 1 between t0 and t1 (a keyframe-like ease in/out)."""
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def _synthetic_pose(name: str, t: np.ndarray) -> np.ndarray:
    J = {n: i for i, n in enumerate(PALRO_JOINTS)}
    x = np.zeros((len(t), len(PALRO_JOINTS)))
    x[:, J["l_knee"]] = x[:, J["r_knee"]] = 0.3  # slightly bent knees: the standing pose
    x[:, J["l_hip_pitch"]] = x[:, J["r_hip_pitch"]] = -0.15
    x[:, J["l_ankle_pitch"]] = x[:, J["r_ankle_pitch"]] = -0.15
    env = _ramp(t, 1.0, 2.0) * (1 - _ramp(t, 6.0, 7.0))  # the shaking happens mid-motion
    if name in ("turn_left_shake", "turn_right_shake"):  # Exp I (a), (b)
        s = 1.0 if name == "turn_left_shake" else -1.0
        turn = _ramp(t, 0.0, 3.0) * (1 - _ramp(t, 5.5, 8.0))
        x[:, J["l_hip_yaw"]] = x[:, J["r_hip_yaw"]] = s * 0.6 * turn
        x[:, J["head_pan"]] = s * 0.5 * turn
        for side in ("l", "r"):
            x[:, J[f"{side}_shoulder_pitch"]] = -0.9 * _ramp(t, 0.5, 2.0) * (1 - _ramp(t, 6.5, 8.0))
            x[:, J[f"{side}_elbow"]] = -0.6 * _ramp(t, 0.5, 2.0) + 0.45 * env * np.sin(2 * np.pi * 1.0 * t)
    elif name == "nod_wave_right":  # Exp I (c): nod, bob the knees, wave the right hand
        x[:, J["head_tilt"]] = 0.35 * env * np.sin(2 * np.pi * 0.5 * t)
        x[:, J["r_shoulder_pitch"]] = -2.4 * _ramp(t, 0.0, 1.5) * (1 - _ramp(t, 5.5, 7.0))
        x[:, J["r_shoulder_roll"]] = -0.5 * _ramp(t, 0.0, 1.5) * (1 - _ramp(t, 5.5, 7.0))
        x[:, J["r_elbow"]] = -0.7 * _ramp(t, 0.5, 1.5) + 0.5 * env * np.sin(2 * np.pi * 1.5 * t)
        bob = 0.25 * env * (1 - np.cos(2 * np.pi * 0.5 * t))
        x[:, J["l_knee"]] += 2 * bob
        x[:, J["r_knee"]] += 2 * bob
        x[:, J["l_hip_pitch"]] -= bob
        x[:, J["r_hip_pitch"]] -= bob
    elif name == "raise_left_pose":  # Exp I (d): raise the left hand, stop in a pose
        up = _ramp(t, 0.0, 3.0)
        x[:, J["l_shoulder_pitch"]] = -2.6 * up
        x[:, J["l_shoulder_roll"]] = 0.6 * _ramp(t, 1.0, 3.5)
        x[:, J["l_elbow"]] = -1.0 * _ramp(t, 2.0, 4.0)
        x[:, J["head_pan"]] = 0.6 * _ramp(t, 1.5, 4.0)
        x[:, J["head_tilt"]] = -0.3 * _ramp(t, 2.0, 4.0)
        x[:, J["r_shoulder_roll"]] = -0.7 * _ramp(t, 2.5, 4.5)
    elif name == "shake_hand":  # Exp II (a)
        x[:, J["r_shoulder_pitch"]] = -1.2 * _ramp(t, 0.0, 1.5) * (1 - _ramp(t, 4.5, 6.0))
        x[:, J["r_elbow"]] = -0.5 * _ramp(t, 0.0, 1.5) + 0.4 * env * np.sin(2 * np.pi * 1.2 * t)
    elif name == "raise_two_hands":  # Exp II (b)
        for side in ("l", "r"):
            x[:, J[f"{side}_shoulder_pitch"]] = -2.8 * _ramp(t, 0.0, 2.5) * (1 - _ramp(t, 4.0, 6.0))
        x[:, J["head_tilt"]] = -0.3 * _ramp(t, 1.0, 2.5) * (1 - _ramp(t, 4.0, 6.0))
    elif name == "handclap":  # Exp II (c)
        for side, s in (("l", 1.0), ("r", -1.0)):
            x[:, J[f"{side}_shoulder_pitch"]] = -1.3 * _ramp(t, 0.0, 1.0) * (1 - _ramp(t, 5.0, 6.0))
            x[:, J[f"{side}_shoulder_roll"]] = s * (0.5 * _ramp(t, 0.0, 1.0) - 0.35 * env * (1 + np.sin(2 * np.pi * 1.5 * t)) / 2)
    elif name == "squat":  # an unrelated motion (legs + both arms sideways): recognition must reject it
        dip = 0.5 * (1 - np.cos(2 * np.pi * 0.4 * t))
        for side, s in (("l", 1.0), ("r", -1.0)):
            x[:, J[f"{side}_knee"]] += 1.2 * dip
            x[:, J[f"{side}_hip_pitch"]] -= 0.6 * dip
            x[:, J[f"{side}_ankle_pitch"]] -= 0.6 * dip
            x[:, J[f"{side}_shoulder_roll"]] = s * 1.2 * dip
    else:
        raise RNNPBError(f"unknown synthetic motion {name!r}")
    return x


SYNTHETIC_EXP1 = {"turn_left_shake": 8.0, "turn_right_shake": 8.0, "nod_wave_right": 7.0, "raise_left_pose": 6.0}
SYNTHETIC_EXP2 = {"shake_hand": 6.0, "raise_two_hands": 6.0, "handclap": 6.0}
SYNTHETIC_UNKNOWN = {"squat": 7.0}


def synthetic_demo(name: str, duration_s: float, rate_hz: float = 100.0, jitter_ns: int = 0, seed: int = 0):
    """Raw "recording" of a synthetic motion: (stamps_ns (L,), positions (L,20) radians).

    jitter_ns shakes the sample stamps like a real recorder (still increasing).
    """
    rng = np.random.default_rng(seed)
    period = int(round(1e9 / rate_hz))
    stamps = np.arange(int(duration_s * rate_hz) + 1, dtype=np.int64) * period
    if jitter_ns:
        stamps[1:-1] += rng.integers(-jitter_ns, jitter_ns + 1, len(stamps) - 2)
    return stamps, _synthetic_pose(name, stamps * 1e-9)
