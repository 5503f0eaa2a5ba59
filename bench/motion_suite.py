"""A motion suite for tests and bench: gestures a user might teach, their variants, and
unrelated motions that recognition must call "unknown".

Every gesture is a function of time around the robot's home pose (sim/humanoid.py HOME),
sampled at 100 Hz like a recording, and stays within the central 80 % of each joint's
range (checked by `check_limits`). Kinds, as issue 9 lists them: single-joint
oscillations from 0.5 to 1.5 Hz, multi-joint waves, a mirrored left/right pair, a
one-shot reach that holds a pose, a slow hip sway, a head sweep, and two gestures that
start from the same pose and differ only later.

Honesty (never report on what was tuned on): `DEV` is the part the recipe was tuned on;
`TEST6` and `TEST10` are disjoint from it and are what bench/ reports.

`held_out` (issue 28) is a family the generated draws never produce (fast, small, flicks, arm
circles, mixed frequencies, fast punches), in two draws of its own: OOS-DEV to tune, OOS-TEST to report.

Run `python bench/motion_suite.py OUTDIR` to write every gesture, variant and unknown as a
take CSV (time + joint columns, radians) that `palro takes import` reads.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

import numpy as np

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from palro_sim.humanoid import HOME, load_model  # noqa: E402
# The same variants recognition calibrates on: one definition of a warp and a gain.
from palro_svc.rnnpb.recognize import amplitude, time_warp  # noqa: E402,F401

RATE_HZ = 100.0  # a recording's sample rate
STEP_S = 0.1  # the network's step (rnnpb.data.STEP_S)
RANGE_USE = 0.8  # gestures stay within this central fraction of each joint's range

_MODEL = load_model()
NAMES: tuple[str, ...] = _MODEL.names
LOWER, UPPER = np.asarray(_MODEL.lower, float), np.asarray(_MODEL.upper, float)
J = {n: i for i, n in enumerate(NAMES)}
HOME_POSE = np.array([HOME[n] for n in NAMES])


def _ease(t, t0, t1):
    """Smoothstep 0 -> 1 between t0 and t1 (a keyframe-like ease in / out)."""
    s = np.clip((np.asarray(t, float) - t0) / (t1 - t0), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def _window(t, t_in, t_out, ramp=0.8):
    """1 between t_in + ramp and t_out - ramp, easing in and out at the ends."""
    return _ease(t, t_in, t_in + ramp) * (1 - _ease(t, t_out - ramp, t_out))


def _sin(t, f, phase=0.0):
    return np.sin(2 * np.pi * f * t + phase)


# -- gestures: name -> (duration s, f(t) -> {joint: offset from home in rad}) ------------
def _nod_yes(t):  # single joint, 1.0 Hz
    return {"head_tilt": 0.32 * _window(t, 0.3, 5.7) * _sin(t, 1.0)}


def _shake_no(t):  # single joint, 0.8 Hz
    return {"head_pan": 0.7 * _window(t, 0.3, 5.7) * _sin(t, 0.8)}


def _wave(side):  # arm up, forearm waving at 1.5 Hz; "l" and "r" are a mirrored pair
    def f(t):
        up = _window(t, 0.0, 6.0, 1.2)
        return {f"{side}_shoulder_pitch": -2.3 * up, f"{side}_shoulder_roll": 0.5 * up,
                f"{side}_elbow": 0.5 * up + 0.45 * _window(t, 1.2, 4.8) * _sin(t - 1.2, 1.5)}
    return f


def _arm_swings(t):  # multi-joint: both arms swing fore and aft in anti-phase, 0.6 Hz
    w = _window(t, 0.0, 6.0, 1.0)
    return {"l_shoulder_pitch": w * (-0.3 + 0.8 * _sin(t, 0.6)), "r_shoulder_pitch": w * (-0.3 - 0.8 * _sin(t, 0.6)),
            "l_elbow": 0.3 * w * (1 + _sin(t, 0.6, -np.pi / 2)) / 2, "r_elbow": 0.3 * w * (1 + _sin(t, 0.6, np.pi / 2)) / 2}


def _bow(t):  # one-shot: bend forward at the hips with the head down, hold, come back
    b = _ease(t, 0.5, 2.0) * (1 - _ease(t, 3.5, 5.0))
    return {"l_hip_pitch": -0.45 * b, "r_hip_pitch": -0.45 * b, "l_ankle_pitch": 0.1 * b, "r_ankle_pitch": 0.1 * b,
            "head_tilt": 0.35 * b, "l_shoulder_pitch": -0.3 * b, "r_shoulder_pitch": -0.3 * b}


def _punches(t):  # alternating punches, 1.0 Hz: shoulder forward with the elbow straightening
    w = _window(t, 0.0, 6.0, 0.8)
    pl, pr = (1 + _sin(t, 1.0)) / 2, (1 - _sin(t, 1.0)) / 2
    guard = _ease(t, 0.0, 0.8) * (1 - _ease(t, 5.2, 6.0))
    return {"l_shoulder_pitch": -1.4 * guard * (0.5 + 0.5 * pl * w), "r_shoulder_pitch": -1.4 * guard * (0.5 + 0.5 * pr * w),
            "l_elbow": 1.2 * guard * (1 - 0.8 * pl * w), "r_elbow": 1.2 * guard * (1 - 0.8 * pr * w)}


def _head_sweep(t):  # slow sweep across the field of view, 0.25 Hz, with a small tilt
    w = _window(t, 0.0, 8.0, 1.0)
    return {"head_pan": 0.95 * w * _sin(t, 0.25), "head_tilt": -0.15 * w * (1 - np.cos(2 * np.pi * 0.25 * t)) / 2}


def _reach_hold(t):  # one-shot reach forward with the right hand, then hold the pose to the end
    r = _ease(t, 0.3, 2.2)
    return {"r_shoulder_pitch": -1.5 * r, "r_elbow": -0.1 * r, "r_shoulder_roll": 0.2 * _ease(t, 1.0, 2.5),
            "head_tilt": 0.2 * _ease(t, 1.2, 2.6)}


def _hip_sway(t):  # slow sway of the hips over each foot (feet flat), 0.5 Hz
    s = 0.14 * _window(t, 0.0, 6.0, 1.0) * _sin(t, 0.5)
    return {"l_hip_roll": -s, "r_hip_roll": s, "l_ankle_roll": s, "r_ankle_roll": -s,
            "l_shoulder_roll": 0.7 * s, "r_shoulder_roll": -0.7 * s}  # the arms follow the sway


def _point(kind):  # same start (right arm forward to -1.4 by 2 s), then up or out to the side
    def f(t):
        fwd = _ease(t, 0.2, 2.0)
        later = _ease(t, 2.4, 4.0) * (1 - _ease(t, 5.2, 6.4))
        d = {"r_shoulder_pitch": -1.4 * fwd * (1 - _ease(t, 5.2, 6.4)), "r_elbow": -0.1 * fwd}
        if kind == "up":
            d["r_shoulder_pitch"] = d["r_shoulder_pitch"] - 1.1 * later
            d["head_tilt"] = -0.3 * later
        else:
            d["r_shoulder_roll"] = 1.2 * later
            d["head_pan"] = -0.6 * later
        return d
    return f


def _arm_wave_chain(t):  # multi-joint travelling wave: shoulder roll leads the elbow by a quarter period, 0.7 Hz
    w = _window(t, 0.0, 7.0, 1.0)
    return {"l_shoulder_roll": 0.9 * w * (1 + _sin(t, 0.7)) / 2, "l_elbow": 0.8 * w * (1 + _sin(t, 0.7, -np.pi / 2)) / 2,
            "r_shoulder_roll": 0.9 * w * (1 + _sin(t, 0.7, -np.pi)) / 2,
            "r_elbow": 0.8 * w * (1 + _sin(t, 0.7, -1.5 * np.pi)) / 2}


def _knee_bounce(t):  # squat bounce at 1.2 Hz (hip -s, knee 2s, ankle -s keeps the torso upright)
    s = 0.12 * _window(t, 0.0, 6.0, 1.0) * (1 - np.cos(2 * np.pi * 1.2 * t)) / 2
    return {"l_hip_pitch": -s, "r_hip_pitch": -s, "l_knee": 2 * s, "r_knee": 2 * s, "l_ankle_pitch": -s, "r_ankle_pitch": -s}


def _shrug(t):  # both shoulders out and elbows in together, 0.5 Hz, three times
    s = _window(t, 0.0, 6.0, 0.6) * (1 - np.cos(2 * np.pi * 0.5 * t)) / 2
    return {"l_shoulder_roll": 0.6 * s, "r_shoulder_roll": 0.6 * s, "l_elbow": 0.9 * s, "r_elbow": 0.9 * s,
            "head_tilt": -0.15 * s}


GESTURES: dict[str, tuple[float, Callable]] = {
    "nod_yes": (6.0, _nod_yes),
    "shake_no": (6.0, _shake_no),
    "wave_right": (6.0, _wave("r")),
    "wave_left": (6.0, _wave("l")),
    "arm_swings": (6.0, _arm_swings),
    "bow": (5.5, _bow),
    "punches": (6.0, _punches),
    "head_sweep": (8.0, _head_sweep),
    "reach_hold": (5.0, _reach_hold),
    "hip_sway": (6.0, _hip_sway),
    "point_up": (6.5, _point("up")),
    "point_side": (6.5, _point("side")),
    "arm_wave_chain": (7.0, _arm_wave_chain),
    "knee_bounce": (6.0, _knee_bounce),
    "shrug": (6.0, _shrug),
}

# The recipe was tuned on DEV only; TEST6 ⊂ TEST10 are disjoint from DEV (bench reports these).
DEV = ("nod_yes", "wave_right", "bow", "head_sweep", "shrug")
TEST10 = ("shake_no", "wave_left", "arm_swings", "punches", "reach_hold", "hip_sway", "point_up", "point_side",
          "arm_wave_chain", "knee_bounce")
TEST6 = ("shake_no", "wave_left", "punches", "hip_sway", "point_up", "point_side")


# -- unrelated motions: recognition must call these "unknown" ----------------------------
def _twitch(t):  # a short jerk of the left elbow, then rest
    return {"l_elbow": 0.5 * np.exp(-((t - 1.5) / 0.15) ** 2)}


def _squat(t):  # a deep slow squat with the arms forward
    s = 0.35 * (1 - np.cos(2 * np.pi * 0.3 * t)) / 2
    return {"l_hip_pitch": -s, "r_hip_pitch": -s, "l_knee": 2 * s, "r_knee": 2 * s, "l_ankle_pitch": -s,
            "r_ankle_pitch": -s, "l_shoulder_pitch": -3 * s, "r_shoulder_pitch": -3 * s}


def _random_smooth(seed):  # a few joints following random slow sines: a motion nobody taught
    rng = np.random.default_rng(seed)
    joints = rng.choice([n for n in NAMES if "hip" not in n and "knee" not in n and "ankle" not in n], 3, replace=False)
    room = np.minimum(HOME_POSE - (LOWER + 0.1 * (UPPER - LOWER)), (UPPER - 0.1 * (UPPER - LOWER)) - HOME_POSE)
    spec = [(str(j), rng.uniform(0.4, 0.9) * room[J[j]], rng.uniform(0.3, 1.3), rng.uniform(0, 2 * np.pi))
            for j in joints]

    def f(t):
        w = _window(t, 0.0, 6.0, 0.8)
        return {j: a * w * np.sin(2 * np.pi * fr * t + ph) for j, a, fr, ph in spec}
    return f


def _salute(t):  # right hand to the forehead and hold
    s = _ease(t, 0.3, 1.8) * (1 - _ease(t, 4.0, 5.5))
    return {"r_shoulder_pitch": -2.0 * s, "r_shoulder_roll": 0.9 * s, "r_elbow": 1.5 * s}


def _left_leg_lift(t):  # lift the left knee a little, shifting the weight (slowly) to the right foot
    s = _ease(t, 0.5, 2.0) * (1 - _ease(t, 4.0, 5.5))
    return {"l_hip_roll": 0.08 * s, "r_hip_roll": -0.08 * s, "l_ankle_roll": -0.08 * s, "r_ankle_roll": 0.08 * s,
            "l_hip_pitch": -0.25 * s, "l_knee": 0.5 * s, "l_ankle_pitch": -0.25 * s}


UNKNOWN: dict[str, tuple[float, Callable]] = {
    "twitch": (4.0, _twitch),
    "squat": (6.0, _squat),
    "salute": (5.5, _salute),
    "leg_lift": (5.5, _left_leg_lift),
    **{f"random_{s}": (6.0, _random_smooth(s)) for s in range(6)},
}


# -- generated gestures: as many as a scaling bench needs, with disjoint DEV and TEST draws --
UPPER_BODY = ("head_pan", "head_tilt", "l_shoulder_pitch", "l_shoulder_roll", "l_elbow", "r_shoulder_pitch",
              "r_shoulder_roll", "r_elbow")
_ARMS = {"l": ("l_shoulder_pitch", "l_shoulder_roll", "l_elbow"), "r": ("r_shoulder_pitch", "r_shoulder_roll", "r_elbow")}
_SPLIT_SEED = {"dev": 1000, "test": 2000}  # DEV and TEST are different draws: nothing tuned on DEV is reported
FAMILIES = ("osc", "wave", "pair", "reach", "legs")


def _room(use: float = 0.7) -> np.ndarray:
    """Per joint, how far the pose may go from home either way and stay inside `use` of the range."""
    lo = LOWER + (1 - use) / 2 * (UPPER - LOWER)
    hi = UPPER - (1 - use) / 2 * (UPPER - LOWER)
    return np.minimum(HOME_POSE - lo, hi - HOME_POSE)


def _random_gesture(rng: np.random.Generator, family: str) -> tuple[str, tuple[float, Callable]]:
    """(description, (duration s, f(t) -> {joint: offset})) of one gesture of a family, drawn from rng.
    The kinds of the hand-made suite: one joint oscillating, an arm raised with a joint waving,
    two joints in or out of phase, a reach that holds, a leg sway or bounce."""
    room = _room()
    dur = float(rng.choice([5.0, 6.0, 7.0]))
    if family == "osc":
        j = str(rng.choice(UPPER_BODY))
        a, f, ph = rng.uniform(0.4, 0.8) * room[J[j]], rng.uniform(0.5, 1.3), rng.uniform(0, 2 * np.pi)
        return f"{j} {f:.2f} Hz", (dur, lambda t: {j: a * _window(t, 0.3, dur - 0.3) * _sin(t, f, ph)})
    if family == "wave":
        side = str(rng.choice(["l", "r"]))
        sp, sr, el = _ARMS[side]
        lift = -rng.uniform(0.6, 2.2)
        wj = str(rng.choice([sr, el]))
        a, f = rng.uniform(0.3, 0.45), rng.uniform(0.6, 1.2)

        def wave(t):
            up = _window(t, 0.0, dur, 1.2)
            d = {sp: lift * up, sr: 0.3 * up, el: 0.4 * up}
            d[wj] = d[wj] + a * _window(t, 1.2, dur - 1.2) * _sin(t - 1.2, f)
            return d
        return f"{side} arm up, {wj} {f:.2f} Hz", (dur, wave)
    if family == "pair":
        j1, j2 = (str(x) for x in rng.choice(UPPER_BODY, 2, replace=False))
        a1, a2 = (rng.uniform(0.4, 0.8) * room[J[j]] for j in (j1, j2))
        f, lag = rng.uniform(0.4, 0.9), float(rng.choice([0.0, np.pi / 2, np.pi]))
        return f"{j1}+{j2} {f:.2f} Hz lag {lag:.2f}", (dur, lambda t: {
            j1: a1 * _window(t, 0.0, dur, 1.0) * _sin(t, f), j2: a2 * _window(t, 0.0, dur, 1.0) * _sin(t, f, -lag)})
    if family == "reach":
        js = [str(x) for x in rng.choice(UPPER_BODY, int(rng.integers(2, 4)), replace=False)]
        off = {j: float(rng.choice([-1, 1])) * rng.uniform(0.5, 0.9) * room[J[j]] for j in js}
        t1, back = rng.uniform(1.2, 2.2), bool(rng.integers(0, 2))

        def reach(t):
            e = _ease(t, 0.3, t1) * ((1 - _ease(t, dur - 1.8, dur - 0.3)) if back else 1.0)
            return {j: o * e for j, o in off.items()}
        return f"reach {'+'.join(js)}{' and back' if back else ' and hold'}", (dur, reach)
    if family == "legs":
        f, kind = rng.uniform(0.4, 1.0), str(rng.choice(["sway", "bounce"]))
        arm = rng.uniform(0.3, 0.8)
        if kind == "sway":
            a = rng.uniform(0.08, 0.14)

            def legs(t):
                s_ = a * _window(t, 0.0, dur, 1.0) * _sin(t, f)
                return {"l_hip_roll": -s_, "r_hip_roll": s_, "l_ankle_roll": s_, "r_ankle_roll": -s_,
                        "l_shoulder_roll": arm * s_ * 3, "r_shoulder_roll": -arm * s_ * 3}
        else:
            a = rng.uniform(0.06, 0.12)

            def legs(t):
                s_ = a * _window(t, 0.0, dur, 1.0) * (1 - np.cos(2 * np.pi * f * t)) / 2
                return {"l_hip_pitch": -s_, "r_hip_pitch": -s_, "l_knee": 2 * s_, "r_knee": 2 * s_,
                        "l_ankle_pitch": -s_, "r_ankle_pitch": -s_, "l_shoulder_pitch": -arm * 4 * s_,
                        "r_shoulder_pitch": -arm * 4 * s_}
        return f"leg {kind} {f:.2f} Hz", (dur, legs)
    raise KeyError(f"no gesture family {family!r}; known: {', '.join(FAMILIES)}")


def _distinct(x: np.ndarray, others: list[np.ndarray], min_dist: float) -> bool:
    """Is x (T,20 rad) at least min_dist away from every other gesture, as the RMS difference of the
    scaled trajectories over their common length relative to the larger one's RMS motion from home?"""
    xs = to_scaled(x) - to_scaled(HOME_POSE)
    for o in others:
        os_ = to_scaled(o) - to_scaled(HOME_POSE)
        n = min(len(xs), len(os_))
        d = np.sqrt(np.mean((xs[:n] - os_[:n]) ** 2))
        if d < min_dist * max(np.sqrt(np.mean(xs[:n] ** 2)), np.sqrt(np.mean(os_[:n] ** 2))):
            return False
    return True


_GEN_CACHE: dict[str, list[tuple[str, str, tuple[float, Callable]]]] = {}


def generated(split: str, k: int, min_dist: float = 0.4) -> dict[str, tuple[float, Callable]]:
    """The first k generated gestures of a split ("dev" or "test"): families in turn, each drawn
    from the split's own random stream, kept only if within 80 % of every joint's range and
    `min_dist` away from those before it (_distinct). The first k of a split are the same whatever
    k is, so DEV16 holds DEV8 (and a model trained on 8 can be taught the next ones)."""
    if split not in _SPLIT_SEED:
        raise KeyError(f"no split {split!r}; known: {', '.join(_SPLIT_SEED)}")
    # TEST gestures are also kept apart from the first 32 of DEV (a near-copy would leak tuning)
    others = [_sample(s, 1.0 / STEP_S)[1] for s in generated("dev", 32).values()] if split == "test" else []
    got = _GEN_CACHE.setdefault(split, [])
    rng_state = _GEN_CACHE.setdefault(split + "_rng", [np.random.default_rng(_SPLIT_SEED[split])])
    rng = rng_state[0]
    tries = 0
    while len(got) < k:
        fam = FAMILIES[len(got) % len(FAMILIES)]
        desc, spec = _random_gesture(rng, fam)
        x = _sample(spec, 1.0 / STEP_S)[1]
        tries += 1
        if tries > 100 * (k + 1):
            raise RuntimeError(f"could not draw {k} distinct {split} gestures")
        if check_limits(_sample(spec, RATE_HZ)[1]) or not _distinct(x, others + [_sample(s, 1.0 / STEP_S)[1] for _, _, s in got],
                                                                   min_dist):
            continue
        got.append((f"{split}{len(got):02d}_{fam}", desc, spec))
    return {name: spec for name, _, spec in got[:k]}


def describe(split: str, k: int) -> dict[str, str]:
    """name -> what the generated gesture does (for the bench's tables)."""
    generated(split, k)
    return {name: desc for name, desc, _ in _GEN_CACHE[split][:k]}


# -- sampling ------------------------------------------------------------------------
def _sample(spec: tuple[float, Callable], rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    dur, f = spec
    t = np.arange(int(round(dur * rate_hz)) + 1) / rate_hz
    x = np.tile(HOME_POSE, (len(t), 1))
    for joint, v in f(t).items():
        x[:, J[joint]] += v
    return t, x


def gesture(name: str, rate_hz: float = RATE_HZ) -> tuple[np.ndarray, np.ndarray]:
    """(times s (T,), positions rad (T, 20)) of a suite gesture or unknown motion."""
    spec = GESTURES.get(name) or UNKNOWN.get(name)
    if spec is None and name[:3] in ("dev", "tes") and name.split("_")[0][-2:].isdigit():  # a generated gesture
        split = "dev" if name.startswith("dev") else "test"
        spec = generated(split, int(name.split("_")[0][len(split):]) + 1).get(name)
    if spec is None:
        raise KeyError(f"no suite motion {name!r}; known: {', '.join([*GESTURES, *UNKNOWN])}")
    return _sample(spec, rate_hz)


def at_steps(name: str) -> np.ndarray:
    """(T, 20) radians at the network's 0.1 s step (what training sees)."""
    return gesture(name, 1.0 / STEP_S)[1]


def to_scaled(x: np.ndarray) -> np.ndarray:
    """Radians -> [0, 1] of each joint's range (rnnpb.data.JointScaling with the robot's limits)."""
    return (np.asarray(x, float) - LOWER) / (UPPER - LOWER)


def check_limits(x: np.ndarray, use: float = RANGE_USE) -> list[str]:
    """Joints of x (T, 20) rad that leave the central `use` fraction of their range."""
    lo = LOWER + (1 - use) / 2 * (UPPER - LOWER)
    hi = UPPER - (1 - use) / 2 * (UPPER - LOWER)
    return [n for j, n in enumerate(NAMES) if x[:, j].min() < lo[j] - 1e-9 or x[:, j].max() > hi[j] + 1e-9]


# -- variants (a take the user repeats: a little noisy, faster or slower, bigger or smaller) --
def variants(x: np.ndarray, seed: int = 0, noise_rad: float = 0.01, warp: float = 0.1) -> dict[str, np.ndarray]:
    """The suite's variants of a (T, 20) radian motion: noise, ±`warp` time warp (10 %; the scale
    bench uses issue 28's 15 %), ±10 % amplitude."""
    rng = np.random.default_rng(seed)
    return {"noise": x + rng.normal(0.0, noise_rad, x.shape), f"warp_{1 - warp:g}": time_warp(x, 1 - warp),
            f"warp_{1 + warp:g}": time_warp(x, 1 + warp), "amp_0.9": amplitude(x, 0.9), "amp_1.1": amplitude(x, 1.1)}


def choreo_toml(name: str, every_s: float = 0.1) -> str:
    """A suite motion as a keyframe choreography (`palro teach record NAME --choreo FILE`): every
    joint at every `every_s` of the motion, so the robot plays it as the suite defines it and the
    recorder records what the robot really did (issue 28's teach-to-play bench)."""
    t, x = gesture(name, 1.0 / every_s)
    lines = [f'name = "{name}"', f"duration = {float(t[-1]):.3f}", ""]
    for ti, row in zip(t[1:], x[1:]):  # the robot starts from where it is; the first keyframe is at every_s
        lines += ["[[keyframe]]", f"t = {float(ti):.3f}"] + [f"{n} = {float(v):.5f}" for n, v in zip(NAMES, row)] + [""]
    return "\n".join(lines)


def write_csvs(out: Path) -> list[Path]:
    """Every gesture, its variants and every unknown as take CSVs in `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    def put(name, t, x):
        lines = ["time," + ",".join(NAMES)] + [",".join([repr(float(a)), *(repr(float(v)) for v in row)])
                                                for a, row in zip(t, x)]
        p = out / f"{name}.csv"
        p.write_text("\n".join(lines) + "\n")
        written.append(p)

    for name in [*GESTURES, *UNKNOWN]:
        t, x = gesture(name)
        put(name, t, x)
        if name in GESTURES:
            for vname, v in variants(x, seed=sum(map(ord, name))).items():
                put(f"{name}__{vname}", np.arange(len(v)) / RATE_HZ, v)
    return written


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    bad = {n: check_limits(gesture(n)[1]) for n in [*GESTURES, *UNKNOWN]}
    bad = {n: js for n, js in bad.items() if js}
    if bad:
        print(f"outside {RANGE_USE:.0%} of the range: {bad}", file=sys.stderr)
        return 1
    if not argv:
        print(f"{len(GESTURES)} gestures, {len(UNKNOWN)} unknown motions, all within {RANGE_USE:.0%} of each joint's "
              "range; give a directory to write them as CSVs")
        return 0
    print(f"wrote {len(write_csvs(Path(argv[0])))} CSVs to {argv[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


# -- a held-out family (issue 28): motions `generated` never draws, for tuning and reporting off the suite --
# `generated`'s families are one joint at 0.5-1.3 Hz, an arm raised with a joint waving at 0.6-1.2 Hz,
# two joints at one frequency 0.4-0.9 Hz, reaches, leg sways and bounces. These are what it leaves out:
# fast (2-2.5 Hz, 4-5 network steps a period), small (8-15 % of the room), one-joint flicks (out in
# 0.15-0.25 s and back, then a rest), whole-arm circles (shoulder pitch and roll in quadrature), mixed
# frequencies (a slow joint with a fast one), fast punches (1.5-2 Hz, two arms in anti-phase).
OOS_FAMILIES = ("fast", "small", "flick", "circle", "mixed", "punch")
_OOS_SEED = {"oosdev": 3000, "oostest": 4000}  # OOS-DEV chooses, OOS-TEST reports: two draws, kept apart
VEL_USE = 0.8  # held-out gestures stay within this fraction of each joint's velocity limit


def _oos_centre(j: str) -> float:
    """Offset from home of the pose a held-out joint moves around: halfway to the middle of its range
    (the elbows' home, 0.35 of 0-2.2 rad, leaves no room to move down; the head's home is the middle)."""
    return 0.5 * ((LOWER[J[j]] + UPPER[J[j]]) / 2 - HOME_POSE[J[j]])


def _oos_amp(j: str, lo: float, hi: float, rng: np.random.Generator, f_hz: float = 0.0) -> float:
    """An amplitude of lo..hi of joint j's range, within VEL_USE of its velocity limit at f_hz."""
    a = rng.uniform(lo, hi) * (UPPER[J[j]] - LOWER[J[j]])
    return min(a, VEL_USE * _MODEL.joints[J[j]].max_velocity / (2 * np.pi * f_hz)) if f_hz > 0 else a


def _oos_gesture(rng: np.random.Generator, family: str) -> tuple[str, tuple[float, Callable]]:
    """(description, (duration s, f(t) -> {joint: offset})) of one held-out gesture of a family.
    A joint first eases to its centre (_oos_centre) and moves around it."""
    dur = float(rng.choice([5.0, 6.0, 7.0]))

    def around(j, t, ramp=0.5):
        return _oos_centre(j) * _window(t, 0.0, dur, ramp)

    if family == "fast":  # a head shake, a nod, an elbow or a shoulder fluttering at 2-2.5 Hz
        j = str(rng.choice(("head_pan", "head_tilt", "l_elbow", "r_elbow", "l_shoulder_roll", "r_shoulder_roll")))
        f = rng.uniform(2.0, 2.5)
        a = _oos_amp(j, 0.08, 0.15, rng, f)
        return f"{j} {f:.2f} Hz (fast)", (dur, lambda t: {j: around(j, t) + a * _window(t, 0.5, dur - 0.5, 0.5) * _sin(t, f)})
    if family == "small":  # one or two joints, 2.5-4 % of the range (the suite's move 10-30 %)
        js = [str(x) for x in rng.choice(UPPER_BODY, int(rng.integers(1, 3)), replace=False)]
        spec = [(j, _oos_amp(j, 0.025, 0.04, rng), rng.uniform(0.5, 1.5), rng.uniform(0, 2 * np.pi)) for j in js]
        return "small " + "+".join(f"{j} {f:.2f} Hz" for j, _, f, _ in spec), (dur, lambda t: {
            j: a * _window(t, 0.3, dur - 0.3) * _sin(t, f, ph) for j, a, f, ph in spec})
    if family == "flick":  # one joint out in 0.15-0.25 s and straight back, then a rest, again and again
        j = str(rng.choice(UPPER_BODY))
        rise, every = rng.uniform(0.15, 0.25), rng.uniform(1.0, 1.5)
        a = float(rng.choice([-1, 1])) * min(rng.uniform(0.15, 0.25) * (UPPER[J[j]] - LOWER[J[j]]),
                                             VEL_USE * _MODEL.joints[J[j]].max_velocity * rise / 1.5)

        def flick(t):  # smoothstep's steepest slope is 1.5 / rise
            t = np.asarray(t, float)
            ph = np.mod(t - 0.8, every)
            return {j: around(j, t) + a * (t >= 0.8) * (t < dur - 0.8) * _ease(ph, 0.0, rise) * (1 - _ease(ph, rise, 2 * rise))}
        return f"{j} flick every {every:.2f} s", (dur, flick)
    if family == "circle":  # the whole arm: shoulder pitch and roll in quadrature, the elbow a little bent
        side = str(rng.choice(["l", "r"]))
        sp, sr, el = _ARMS[side]
        f, ap, ar = rng.uniform(0.5, 1.0), rng.uniform(0.6, 0.9), rng.uniform(0.3, 0.45)

        def circle(t):
            w = _window(t, 0.0, dur, 1.0)
            return {sp: w * (-1.2 + ap * _sin(t, f)), sr: w * (0.55 + ar * _sin(t, f, np.pi / 2)), el: 0.3 * w}
        return f"{side} arm circle {f:.2f} Hz", (dur, circle)
    if family == "mixed":  # a slow joint and a fast one together
        j1, j2 = (str(x) for x in rng.choice(UPPER_BODY, 2, replace=False))
        f1, f2 = rng.uniform(0.3, 0.6), rng.uniform(1.5, 2.0)
        a1, a2 = _oos_amp(j1, 0.1, 0.2, rng), _oos_amp(j2, 0.06, 0.12, rng, f2)
        return f"{j1} {f1:.2f} Hz + {j2} {f2:.2f} Hz", (dur, lambda t: {
            j1: around(j1, t, 1.0) + a1 * _window(t, 0.0, dur, 1.0) * _sin(t, f1),
            j2: around(j2, t) + a2 * _window(t, 0.5, dur - 0.5, 0.6) * _sin(t, f2)})
    if family == "punch":  # punches at 1.5-2 Hz (the suite's are 1 Hz): both arms in turn, or one arm
        f, arms = rng.uniform(1.5, 2.0), str(rng.choice(["lr", "l", "r"]))
        reach, guard_h = min(rng.uniform(0.45, 0.65), VEL_USE * 6.0 / (np.pi * f)), rng.uniform(0.5, 0.9)
        first = float(rng.choice([0.0, np.pi]))

        def punch(t):  # peak speed of a punching joint: π f reach
            w = _window(t, 0.0, dur, 0.8)
            guard = _ease(t, 0.0, 0.8) * (1 - _ease(t, dur - 0.8, dur))
            d = {}
            for side, sign in (("l", 1.0), ("r", -1.0)):
                p_ = (1 + sign * _sin(t, f, first)) / 2 * w if side in arms else 0.0
                d[f"{side}_shoulder_pitch"] = -guard * (guard_h + reach * p_)
                d[f"{side}_elbow"] = guard * (1.2 - reach * p_)
            return d
        return f"punches {'both arms' if arms == 'lr' else arms + ' arm'} {f:.2f} Hz", (dur, punch)
    raise KeyError(f"no held-out family {family!r}; known: {', '.join(OOS_FAMILIES)}")


def too_fast(x: np.ndarray, rate_hz: float = RATE_HZ, use: float = VEL_USE) -> list[str]:
    """Joints of x (T, 20) rad whose speed exceeds `use` of the joint's velocity limit."""
    v = np.abs(np.diff(x, axis=0)).max(0) * rate_hz
    return [n for j, n in enumerate(NAMES) if v[j] > use * _MODEL.joints[j].max_velocity + 1e-9]


_OOS_CACHE: dict[str, list[tuple[str, str, tuple[float, Callable]]]] = {}


def held_out(split: str, k: int, min_dist: float = 0.4) -> dict[str, tuple[float, Callable]]:
    """The first k held-out gestures of "oosdev" or "oostest" (OOS_FAMILIES in turn, the split's own
    random stream; within 80 % of each joint's range and VEL_USE of its velocity limit, `min_dist`
    from those before it; OOS-TEST is also kept from the first 12 of OOS-DEV)."""
    if split not in _OOS_SEED:
        raise KeyError(f"no held-out split {split!r}; known: {', '.join(_OOS_SEED)}")
    others = [_sample(s, 1.0 / STEP_S)[1] for s in held_out("oosdev", 12).values()] if split == "oostest" else []
    got = _OOS_CACHE.setdefault(split, [])
    rng = _OOS_CACHE.setdefault(split + "_rng", [np.random.default_rng(_OOS_SEED[split])])[0]
    tries = 0
    while len(got) < k:
        fam = OOS_FAMILIES[len(got) % len(OOS_FAMILIES)]
        desc, spec = _oos_gesture(rng, fam)
        tries += 1
        if tries > 100 * (k + 1):
            raise RuntimeError(f"could not draw {k} distinct {split} gestures")
        x100 = _sample(spec, RATE_HZ)[1]
        if check_limits(x100) or too_fast(x100) or not _distinct(
                _sample(spec, 1.0 / STEP_S)[1], others + [_sample(s, 1.0 / STEP_S)[1] for _, _, s in got], min_dist):
            continue
        got.append((f"{split}{len(got):02d}_{fam}", desc, spec))
    return {name: spec for name, _, spec in got[:k]}


def describe_held_out(split: str, k: int) -> dict[str, str]:
    held_out(split, k)
    return {name: desc for name, desc, _ in _OOS_CACHE[split][:k]}


def held_out_steps(name: str) -> np.ndarray:
    """(T, 20) radians at the network's step of a held-out gesture ("oosdev03_flick")."""
    split = "oosdev" if name.startswith("oosdev") else "oostest"
    k = int(name.split("_")[0][len(split):]) + 1
    return _sample(held_out(split, k)[name], 1.0 / STEP_S)[1]
