"""Turning the network's 0.1 s steps into a smooth, safe target stream.

Plain numpy, no bus: the generator service uses it, and so could anything
else that streams joint targets.

- `interpolate` resamples key poses at the network's step to the stream rate
  with a cubic (Catmull-Rom) curve: continuous velocity, passes every key.
- `transition` joins two poses with a minimum-jerk blend whose duration is
  chosen from the joints' velocity limits, so a boundary never jumps and
  never asks a joint for more than a fraction of its maximum speed.
- Everything still goes through `SafetyFilter` before it is published.
"""

from __future__ import annotations

import numpy as np

# A transition asks for at most this fraction of a joint's velocity limit.
TRANSITION_SPEED_FRACTION = 0.4
MIN_TRANSITION_S = 0.3


def interpolate(keys: np.ndarray, step_s: float, rate_hz: float) -> np.ndarray:
    """(T, N) poses every `step_s` → (M, N) poses every 1/rate_hz.

    Catmull-Rom between keys; the first and last keys are held by mirroring,
    so the curve starts and ends exactly on them.
    """
    keys = np.asarray(keys, dtype=float)
    T = keys.shape[0]
    if T == 1:
        return keys.copy()
    duration = (T - 1) * step_s
    M = int(round(duration * rate_hz)) + 1
    t = np.linspace(0.0, T - 1, M)  # in units of steps
    i = np.clip(np.floor(t).astype(int), 0, T - 2)
    s = (t - i)[:, None]
    p0 = keys[np.clip(i - 1, 0, T - 1)]
    p1 = keys[i]
    p2 = keys[i + 1]
    p3 = keys[np.clip(i + 2, 0, T - 1)]
    # Catmull-Rom in Hermite form, tangents (p2 - p0)/2 and (p3 - p1)/2.
    m1 = 0.5 * (p2 - p0)
    m2 = 0.5 * (p3 - p1)
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * p1 + (s3 - 2 * s2 + s) * m1 + (-2 * s3 + 3 * s2) * p2 + (s3 - s2) * m2


def transition_duration(a: np.ndarray, b: np.ndarray, max_velocity: np.ndarray,
                        fraction: float = TRANSITION_SPEED_FRACTION, minimum: float = MIN_TRANSITION_S) -> float:
    """Long enough that the minimum-jerk peak speed (1.875·Δ/T) stays under
    `fraction` of every joint's limit."""
    delta = np.abs(np.asarray(b, dtype=float) - np.asarray(a, dtype=float))
    need = 1.875 * delta / (fraction * np.asarray(max_velocity, dtype=float))
    return float(max(minimum, need.max(initial=0.0)))


def transition(a: np.ndarray, b: np.ndarray, rate_hz: float, duration: float) -> np.ndarray:
    """Minimum-jerk blend from a to b: (M, N), starting after a, ending on b."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    M = max(1, int(round(duration * rate_hz)))
    s = (np.arange(1, M + 1) / M)[:, None]
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    return a + (b - a) * blend
