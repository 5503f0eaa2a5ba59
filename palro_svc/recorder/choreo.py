"""Keyframe choreographies: a small TOML file an instructor writes by hand.

Played into the robot in follow mode while the recorder records, one is a way
to teach the paper's primitive behaviours (the format: docs/choreo.md). Every
joint is its own track: it moves between the keyframes that name it, starts
at the robot's home pose at t=0 and holds its last value to the end; joints no
keyframe names stay home. Between keys a track is a monotone cubic
(Fritsch–Carlson): velocity is continuous, zero at the ends and wherever the
joint holds or turns back, and the path never overshoots a key, so keys within
the joint limits keep the whole path within them.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib.resources
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from palro_svc.errors import BadRequest, NotFound
from palro_svc.robot.model import JOINT_NAMES, RobotModel

# `both.<x> = v` sets l_<x> and r_<x> to v. The robot's right roll and yaw axes
# are negated (sim/humanoid.py's sign table), so equal values give the mirror
# image on both sides: both.shoulder_roll = 1.0 lifts both arms out sideways.
PAIRS = tuple(n[2:] for n in JOINT_NAMES if n.startswith("l_"))
# A keyframe's pose: joint -> rad, None meaning the robot's home value. The
# keys "*home" / "*hold" send every other joint the file moves home / hold it.
Pose = dict[str, "float | None"]
Home = Sequence[float] | Mapping[str, float] | None
_TOP_KEYS = ("name", "description", "units", "duration", "groups", "keyframe", "repeat")
_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
_RESERVED = ("both", "home", "hold", "t", "at")
# A choreography is one primitive behaviour, seconds long; the bound keeps a
# typo (duration = 60000) or a runaway [[repeat]] from recording for hours.
MAX_DURATION_S = 600.0


class _Bad(Exception):
    """A problem in the file; parse() adds the file's name."""


@dataclass(frozen=True)
class Track:
    times: np.ndarray                 # (K,) s, strictly increasing
    values: tuple[float | None, ...]  # (K,) rad; None = the robot's home value
    labels: tuple[str, ...]           # (K,) where each key came from, for errors


@dataclass(frozen=True)
class Choreography:
    name: str
    description: str
    source: str
    duration: float                   # s
    tracks: Mapping[str, Track]       # only the joints some keyframe names
    home: np.ndarray = field(default_factory=lambda: np.zeros(len(JOINT_NAMES)))  # (20,) rad

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joints this choreography moves, in canonical order."""
        return tuple(n for n in JOINT_NAMES if n in self.tracks)

    def sample(self, t: float) -> np.ndarray:
        """The pose at time t (clamped into [0, duration]), (20,) rad."""
        return self.sample_times([t])[0]

    def sample_times(self, times: Sequence[float]) -> np.ndarray:
        """Poses at many times, (T, 20) rad."""
        ts = np.clip(np.asarray(times, dtype=float), 0.0, self.duration)
        out = np.tile(self.home, (len(ts), 1))
        for name, track in self.tracks.items():
            j = JOINT_NAMES.index(name)
            out[:, j] = _hermite(track.times, self._values(track, j), ts)
        return out

    def validate(self, model: RobotModel) -> None:
        """As played on `model` from its home pose: BadRequest naming the file,
        the keyframe and the joint for a key outside the joint's limits or a
        stretch faster than its max velocity."""
        played = dataclasses.replace(self, home=model.home)
        for name in self.joint_names:
            spec, track = model.joints[model.index(name)], self.tracks[name]
            y = played._values(track, JOINT_NAMES.index(name))
            for label, v in zip(track.labels, y):
                if not spec.lower <= v <= spec.upper:
                    raise BadRequest(f"{self.source}: {label}: {name}={v:.3f} rad is outside "
                                     f"its limits [{spec.lower:.3f}, {spec.upper:.3f}]")
            for k, speed in enumerate(_max_speeds(track.times, y)):
                if speed > spec.max_velocity:
                    raise BadRequest(f"{self.source}: {track.labels[k]} -> {track.labels[k + 1]}: "
                                     f"{name} moves at {speed:.2f} rad/s, over its max velocity "
                                     f"{spec.max_velocity:.2f} rad/s")

    def _values(self, track: Track, j: int) -> np.ndarray:
        return np.array([self.home[j] if v is None else v for v in track.values])


# -- the shipped choreographies ------------------------------------------------
# choreo/ is installed as the data package `palro_choreo` (pyproject.toml), so
# they are found from site-packages too, not only beside a source checkout.
SHIPPED_PACKAGE = "palro_choreo"


def shipped_dir() -> Path:
    """The folder of the shipped choreographies."""
    try:
        root = importlib.resources.files(SHIPPED_PACKAGE)
    except ModuleNotFoundError:
        raise NotFound(f"the shipped choreographies are not installed (no package {SHIPPED_PACKAGE}): "
                       "reinstall palro (pip install .)") from None
    # Installed from a wheel or a source tree, the package is a plain folder.
    return Path(str(root))


def shipped(pattern: str = "*.toml") -> list[Path]:
    """The shipped choreography files matching `pattern`; NotFound, naming what
    is missing, when there are none (a broken install)."""
    folder = shipped_dir()
    files = sorted(folder.glob(pattern))
    if not files:
        raise NotFound(f"no shipped choreography {pattern} in {folder}: the package data of "
                       f"{SHIPPED_PACKAGE} is missing; reinstall palro (pip install .)")
    return files


def shipped_path(name: str) -> Path:
    """The shipped choreography `name` (a file stem, e.g. exp1_a_turn_left_shake_hands)."""
    path = shipped_dir() / f"{name}.toml"
    if not path.is_file():
        known = [p.stem for p in sorted(shipped_dir().glob("*.toml"))]
        close = difflib.get_close_matches(name, known, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else (f"; shipped: {', '.join(known)}" if known else
                                                             f"; none shipped in {shipped_dir()}")
        raise NotFound(f"no shipped choreography {name!r}{hint}")
    return path


# -- loading -------------------------------------------------------------------
def load(path: str | Path, home: Home = None) -> Choreography:
    """The choreography in a TOML file; `home` is the robot's home pose (20,)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise BadRequest(f"{path}: not a UTF-8 text file (byte {e.start} is 0x{e.object[e.start]:02x}): "
                         "a choreography is a TOML text file") from None
    except OSError as e:
        raise BadRequest(f"{path}: cannot read choreography: {e.strerror}") from None
    return parse(text, source=str(path), home=home)


def parse(text: str, source: str = "<string>", home: Home = None) -> Choreography:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:  # its message ends "(at line L, column C)"
        raise BadRequest(f"{source}: not valid TOML: {e}") from None
    try:
        return _build(doc, source, _home_array(home))
    except _Bad as e:
        raise BadRequest(f"{source}: {e}") from None


def _build(doc: dict, source: str, home: np.ndarray) -> Choreography:
    _no_extra(doc, _TOP_KEYS, "the file")
    units = doc.get("units", "rad")
    if units not in _UNITS:
        raise _Bad(f"units must be 'rad' or 'deg', not {units!r}")
    scale, groups = _UNITS[units], _groups(doc.get("groups", {}))

    keys: list[tuple[float, str, Pose]] = []  # (t, label, pose)
    last_t = -math.inf
    for i, kf in enumerate(_tables(doc, "keyframe"), start=1):
        t = _seconds(kf, "t", f"keyframe {i}")
        label = f"keyframe {i} (t={t:g} s)"
        if t <= last_t:
            raise _Bad(f"{label}: time goes backwards (the keyframe before is at t={last_t:g} s)")
        last_t = t
        keys.append((t, label, _pose(kf, "t", groups, scale, label)))
    for i, rep in enumerate(_tables(doc, "repeat"), start=1):
        keys += _repeat(rep, i, groups, scale)
    keys.sort(key=lambda k: k[0])
    for (t0, l0, _), (t1, l1, _) in zip(keys, keys[1:]):
        if t1 == t0:
            raise _Bad(f"{l0} and {l1} are at the same time; merge them")

    if not keys:
        raise _Bad("no keyframes: a choreography needs at least one [[keyframe]] or [[repeat]]")
    end = keys[-1][0]
    duration = _seconds(doc, "duration", "duration") if "duration" in doc else end
    if duration < end or duration <= 0:
        raise _Bad(f"duration {duration:g} s must be > 0 and cover the last keyframe (t={end:g} s)")
    if duration > MAX_DURATION_S:
        raise _Bad(f"duration {duration:g} s: a choreography lasts at most {MAX_DURATION_S:g} s")

    tracks: dict[str, Track] = {}
    for name in JOINT_NAMES:
        if not any(name in pose for _, _, pose in keys):
            continue
        mine = [(0.0, "start (home pose)", None)]  # a primitive starts from standing
        for t, label, pose in keys:
            if name in pose or "*home" in pose:
                value = pose.get(name)
            elif "*hold" in pose:
                value = mine[-1][2]
            else:
                continue
            if t == 0.0:
                mine.pop(0)
            mine.append((t, label, value))
        times, labels, values = zip(*mine)
        tracks[name] = Track(np.array(times), values, labels)
    name, description = str(doc.get("name", Path(source).stem)), str(doc.get("description", "")).strip()
    return Choreography(name, description, source, float(duration), tracks, home)


def _no_extra(table: dict, allowed: Sequence[str], where: str) -> None:
    extra = sorted(set(table) - set(allowed))
    if extra:
        raise _Bad(f"{where}: unknown key(s) {', '.join(extra)}; allowed: {', '.join(allowed)}")


def _tables(doc: dict, key: str) -> list[dict]:
    value = doc.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise _Bad(f"{key} must be an array of tables ([[{key}]] or [{{...}}, ...])")
    return value


def _seconds(table: dict, key: str, where: str) -> float:
    if key not in table:
        raise _Bad(f"{where}: missing {key!r} (seconds)")
    v = table[key]
    if not _is_number(v) or v < 0:
        raise _Bad(f"{where}: {key} must be a number of seconds >= 0, not {v!r}")
    return float(v)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_joint(name: str, where: str) -> None:
    if name not in JOINT_NAMES:
        near = difflib.get_close_matches(str(name), JOINT_NAMES, n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else f"; joints are: {', '.join(JOINT_NAMES)}"
        raise _Bad(f"{where}: unknown joint {name!r}{hint}")


def _groups(raw) -> dict[str, dict[str, float]]:
    """[groups]: name = [joints] (weight 1 each) or name = { joint = weight }."""
    if not isinstance(raw, dict):
        raise _Bad("[groups] must be a table of name = [joints] or name = { joint = weight }")
    for name, members in raw.items():
        if isinstance(members, list) and all(isinstance(m, str) for m in members):
            members = dict.fromkeys(members, 1.0)
        if name in JOINT_NAMES or name in _RESERVED or not isinstance(members, dict) or not members:
            raise _Bad(f"group {name!r}: needs a name no joint or keyword uses, and [joints] or {{ joint = weight }}")
        for joint, w in members.items():
            _check_joint(joint, f"group {name!r}")
            if not _is_number(w):
                raise _Bad(f"group {name!r}: the weight of {joint} must be a number")
        raw[name] = {j: float(w) for j, w in members.items()}
    return raw


def _pose(table: dict, time_key: str, groups, scale: float, label: str) -> Pose:
    """One keyframe's joint values in radians, groups and `both` expanded."""
    pose: Pose = {}

    def put(joint: str, value, how: str, weight: float = 1.0) -> None:
        if joint in pose:
            raise _Bad(f"{label}: {joint} is set twice (again by {how})")
        if value == "home":
            pose[joint] = None
        elif not _is_number(value):
            raise _Bad(f"{label}: {how} must be a number or \"home\", not {value!r}")
        else:
            pose[joint] = float(value) * weight * scale

    for key, value in ((k, v) for k, v in table.items() if k != time_key):
        if key in ("home", "hold"):
            if value is not True:
                raise _Bad(f"{label}: {key} takes only the value true")
            pose["*" + key] = None
        elif key == "both" and isinstance(value, dict):
            for pair, v in value.items():
                if pair not in PAIRS:
                    raise _Bad(f"{label}: both.{pair}: no l_{pair}/r_{pair} pair; pairs are: {', '.join(PAIRS)}")
                put(f"l_{pair}", v, f"both.{pair}")
                put(f"r_{pair}", v, f"both.{pair}")
        elif key in groups:
            for joint, w in groups[key].items():
                put(joint, value, f"group {key}", w)
        else:
            _check_joint(key, label)
            put(key, value, key)
    return pose


def _repeat(rep: dict, i: int, groups, scale: float) -> list[tuple[float, str, Pose]]:
    """[[repeat]]: `count` cycles of `period` s from `start`, each playing
    `keyframes` at offsets `at` in (0, period]."""
    what = f"repeat {i}"
    _no_extra(rep, ("start", "period", "count", "keyframes"), what)
    start, period, count = _seconds(rep, "start", what), _seconds(rep, "period", what), rep.get("count")
    if not (_is_number(count) and count == int(count) >= 1 and period > 0):
        raise _Bad(f"{what}: count must be an integer >= 1 and period > 0 s")
    if start + count * period > MAX_DURATION_S:  # checked before expanding count cycles
        raise _Bad(f"{what}: ends at t={start + count * period:g} s; a choreography lasts at most "
                   f"{MAX_DURATION_S:g} s")
    out, last_at = [], 0.0
    for k, kf in enumerate(_tables(rep, "keyframes"), start=1):
        at = _seconds(kf, "at", f"{what} key {k}")
        if not last_at < at <= period:
            raise _Bad(f"{what} key {k}: at={at:g} s must increase and lie in (0, period={period:g}]")
        last_at = at
        for c in range(int(count)):
            t = start + c * period + at
            label = f"{what} cycle {c + 1} key {k} (t={t:g} s)"
            out.append((t, label, _pose(kf, "at", groups, scale, label)))
    return out  # _build sorts all keys by time


def _home_array(home: Home) -> np.ndarray:
    if isinstance(home, Mapping):
        return np.array([float(home.get(n, 0.0)) for n in JOINT_NAMES])
    arr = np.zeros(len(JOINT_NAMES)) if home is None else np.asarray(home, dtype=float)
    if arr.shape != (len(JOINT_NAMES),):
        raise BadRequest(f"home pose has shape {arr.shape}, expected ({len(JOINT_NAMES)},)")
    return arr


# -- interpolation ---------------------------------------------------------------
def _slopes(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fritsch–Carlson monotone slopes: zero at both ends (rest) and wherever
    the track holds or turns back, a weighted harmonic mean elsewhere."""
    m = np.zeros_like(y)
    if len(y) < 3:
        return m
    h, d = np.diff(t), np.diff(y) / np.diff(t)
    w1, w2 = 2 * h[1:] + h[:-1], h[1:] + 2 * h[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        m[1:-1] = np.where(d[:-1] * d[1:] > 0, (w1 + w2) / (w1 / d[:-1] + w2 / d[1:]), 0.0)
    return m


def _hermite(t: np.ndarray, y: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """The cubic Hermite spline through (t, y) with `_slopes`, at times ts."""
    if len(t) == 1:
        return np.full_like(ts, y[0])
    m = _slopes(t, y)
    k = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, len(t) - 2)
    h = t[k + 1] - t[k]
    s = np.clip((ts - t[k]) / h, 0.0, 1.0)
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, 3 * s**2 - 2 * s**3, s**3 - s**2
    return h00 * y[k] + h10 * h * m[k] + h01 * y[k + 1] + h11 * h * m[k + 1]


def _max_speeds(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The exact max |dy/dt| on each piece: dy/dt = a s² + b s + c, s in [0, 1]."""
    m, h, dy = _slopes(t, y), np.diff(t), np.diff(y)
    a = (-6 * dy + 3 * h * (m[:-1] + m[1:])) / h
    b = (6 * dy - h * (4 * m[:-1] + 2 * m[1:])) / h
    c = m[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.where(a != 0, -b / (2 * a), 0.0), 0.0, 1.0)
    return np.abs(np.stack([c, a + b + c, a * s**2 + b * s + c])).max(axis=0)
