"""Synthetic motions for tests: shapes like the paper's Experiment I (a)-(d)
and Experiment II (a)-(c), with stand-in joint limits (NOT PALRO's real ones).

Library code never uses these; they give the RNNPB tests data without a
robot or a recorder.
"""

from __future__ import annotations

import numpy as np

from palro_svc.rnnpb.data import PALRO_JOINTS, JointScaling

# --------------------------------------------------------------------------
# Synthetic stand-in for the recorded choreographies (used until choreo/ and
# palro_svc.recorder.choreo exist). Angles in radians, shapes like the paper's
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


def synthetic_take(name: str, duration_s: float, rate_hz: float = 100.0, jitter_ns: int = 0, seed: int = 0):
    """Raw "recording" of a synthetic motion: (stamps_ns (L,), positions (L,20) radians).

    jitter_ns shakes the sample stamps like a real recorder (still increasing).
    """
    rng = np.random.default_rng(seed)
    period = int(round(1e9 / rate_hz))
    stamps = np.arange(int(duration_s * rate_hz) + 1, dtype=np.int64) * period
    if jitter_ns:
        stamps[1:-1] += rng.integers(-jitter_ns, jitter_ns + 1, len(stamps) - 2)
    return stamps, _synthetic_pose(name, stamps * 1e-9)
