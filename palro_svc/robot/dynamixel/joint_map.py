"""A robot's joint map: which servo drives which palro joint, and how.

One TOML file per robot (read with tomllib): for each joint of the robot's
model, the servo id, its model, the direction, the zero offset (ticks) and,
optionally, limits (rad) narrower than the URDF's — never wider: a map that
widens a limit is refused, naming the joint. `op3.toml` beside this file is
a 20-servo humanoid chain in the ROBOTIS OP3's id order.

Ticks become radians here and nowhere else (`ServoJoint.to_rad`, `to_ticks`):

    rad = direction · (ticks − 2048 − zero_offset) · 2π / 4096

so a servo at its centre tick plus the zero offset is the joint's 0 rad.
`palro robot calibrate` measures the zero offsets and writes them back
(`with_offsets`, `save`: a temporary file in the same folder, fsynced,
renamed — a crash leaves the old map or the new one, never a torn one).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Mapping

import numpy as np

from palro_svc.robot.dynamixel.control_table import CENTRE_TICK, MAX_TICK, MODELS, TICKS_PER_REV, Model
from palro_svc.robot.model import JointSpec, RobotModel
from palro_svc.store_io import atomic_write_text

SHIPPED = Path(__file__).with_name("op3.toml")
RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV
_JOINT_KEYS = {"id", "model", "direction", "zero_offset", "lower", "upper"}
_TOP_KEYS = {"name", "model", "baudrate", "joints"}


class JointMapError(ValueError):
    """A joint map that cannot be used, in one line naming the file and the joint."""


@dataclass(frozen=True)
class ServoJoint:
    """One palro joint on one servo."""

    joint: str
    id: int
    model: Model
    direction: int      # +1 or -1: the servo's positive ticks are the joint's positive angle, or not
    zero_offset: int    # ticks added to the centre tick (2048) at the joint's 0 rad
    lower: float        # rad, never wider than the URDF's
    upper: float

    def to_rad(self, ticks):
        """Present ticks -> joint angle (rad); works on scalars and arrays."""
        return self.direction * (np.asarray(ticks, dtype=float) - CENTRE_TICK - self.zero_offset) * RAD_PER_TICK

    def to_ticks(self, rad: float) -> int:
        """Joint angle (rad) -> goal ticks, inside this joint's limits and the
        servo's 0..4095: the last line of defence below the node's SafetyFilter."""
        rad = min(max(float(rad), self.lower), self.upper)
        ticks = round(CENTRE_TICK + self.zero_offset + self.direction * rad / RAD_PER_TICK)
        lo, hi = self.tick_limits
        return min(max(ticks, lo), hi)

    @property
    def tick_limits(self) -> tuple[int, int]:
        """The joint's limits in ticks, (low, high), rounded inward."""
        a = CENTRE_TICK + self.zero_offset + self.direction * self.lower / RAD_PER_TICK
        b = CENTRE_TICK + self.zero_offset + self.direction * self.upper / RAD_PER_TICK
        lo, hi = min(a, b), max(a, b)
        return math.ceil(lo - 1e-9), math.floor(hi + 1e-9)

    def velocity_to_rad_s(self, raw: int, unit: float) -> float:
        return self.direction * raw * unit


@dataclass(frozen=True)
class JointMap:
    path: Path
    name: str
    baudrate: int
    joints: tuple[ServoJoint, ...]   # in the robot model's joint order

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(j.id for j in self.joints)

    def by_id(self, servo_id: int) -> ServoJoint:
        for j in self.joints:
            if j.id == servo_id:
                return j
        raise KeyError(servo_id)

    def model_with_limits(self, model: RobotModel) -> RobotModel:
        """The robot model with this map's limits (equal to or inside the
        URDF's), in the URDF text too: the description's limits and its
        URDF's must agree (proto/README.md)."""
        joints = tuple(replace(spec, lower=j.lower, upper=j.upper) for spec, j in zip(model.joints, self.joints))
        return replace(model, joints=joints, urdf=_urdf_with_limits(model.urdf, joints))

    def with_offsets(self, offsets: Mapping[str, int]) -> "JointMap":
        joints = tuple(replace(j, zero_offset=int(offsets.get(j.joint, j.zero_offset))) for j in self.joints)
        out = replace(self, joints=joints)
        for j in out.joints:
            _check_ticks(out.path, j)
        return out

    def dump(self) -> str:
        lines = [
            f"# palro joint map: {self.name}. One line per joint: its servo id, model,",
            "# direction (+1/-1), zero offset (ticks from the centre 2048 at the joint's 0 rad)",
            "# and limits (rad, never wider than the robot's URDF). Written by `palro robot calibrate`.",
            f"name = {_toml_str(self.name)}",
            f"baudrate = {self.baudrate}",
            "",
            "[joints]",
        ]
        for j in self.joints:
            lines.append(f"{j.joint} = {{ id = {j.id}, model = {_toml_str(j.model.name)}, direction = {j.direction}, "
                         f"zero_offset = {j.zero_offset}, lower = {j.lower!r}, upper = {j.upper!r} }}")
        return "\n".join(lines) + "\n"

    def save(self, path: Path | None = None) -> Path:
        target = Path(path or self.path)
        atomic_write_text(target, self.dump())
        return target


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _urdf_with_limits(urdf: str, joints: tuple[JointSpec, ...]) -> str:
    """`urdf` with each joint's <limit lower upper> set to `joints`' values."""
    if not urdf:
        return urdf
    import xml.etree.ElementTree as ET

    root = ET.fromstring(urdf)
    by_name = {j.name: j for j in joints}
    for el in root.iter("joint"):
        spec = by_name.get(el.get("name"))
        lim = el.find("limit")
        if spec is not None and lim is not None:
            lim.set("lower", repr(spec.lower))
            lim.set("upper", repr(spec.upper))
    return ET.tostring(root, encoding="unicode")


def _check_ticks(path: Path, j: ServoJoint) -> None:
    lo = CENTRE_TICK + j.zero_offset + j.direction * j.lower / RAD_PER_TICK
    hi = CENTRE_TICK + j.zero_offset + j.direction * j.upper / RAD_PER_TICK
    if min(lo, hi) < 0 or max(lo, hi) > MAX_TICK:
        raise JointMapError(f"{path}: joint {j.joint}: its limits [{j.lower:g}, {j.upper:g}] rad with zero_offset "
                            f"{j.zero_offset} reach ticks {min(lo, hi):.0f}..{max(lo, hi):.0f}, outside the servo's "
                            f"0..{MAX_TICK} (one turn): check the zero offset")


def load(path: Path | str, model: RobotModel) -> JointMap:
    """The map at `path` for `model`'s joints, checked; JointMapError in one line otherwise."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise JointMapError(f"{path}: no such joint map") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise JointMapError(f"{path}: cannot read the joint map: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise JointMapError(f"{path}: not TOML: {exc}") from None
    return parse(data, model, path)


def parse(data: dict, model: RobotModel, path: Path | str = "<joint map>") -> JointMap:
    path = Path(path)

    def bad(msg: str) -> JointMapError:
        return JointMapError(f"{path}: {msg}")

    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise bad(f"unknown key(s) {', '.join(sorted(unknown))} (use {', '.join(sorted(_TOP_KEYS))})")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or len(name) > 200:
        raise bad("name must be a string of at most 200 characters")
    baudrate = data.get("baudrate", 1_000_000)
    if not isinstance(baudrate, int) or isinstance(baudrate, bool) or not 9600 <= baudrate <= 10_500_000:
        raise bad(f"baudrate {baudrate!r} is not a baud rate (9600..10500000)")
    default_model = data.get("model", "XM430-W350")
    table = data.get("joints")
    if not isinstance(table, dict):
        raise bad("no [joints] table")
    extra = [k for k in table if k not in model.names]
    if extra:
        raise bad(f"joint {extra[0]!r} is not a joint of this robot ({', '.join(model.names)})")
    missing = [n for n in model.names if n not in table]
    if missing:
        raise bad(f"joint {missing[0]} has no servo (every joint of the robot needs one)")
    joints, seen = [], {}
    for spec in model.joints:
        entry = table[spec.name]
        where = f"joint {spec.name}"
        if not isinstance(entry, dict):
            raise bad(f"{where}: expected a table {{ id = ..., direction = ..., zero_offset = ... }}")
        keys = set(entry) - _JOINT_KEYS
        if keys:
            raise bad(f"{where}: unknown key(s) {', '.join(sorted(keys))} (use {', '.join(sorted(_JOINT_KEYS))})")
        sid = entry.get("id")
        if not isinstance(sid, int) or isinstance(sid, bool) or not 0 <= sid <= 252:
            raise bad(f"{where}: id {sid!r} is not a servo id (0..252)")
        if sid in seen:
            raise bad(f"{where}: id {sid} is already the servo of {seen[sid]}")
        seen[sid] = spec.name
        model_name = entry.get("model", default_model)
        if model_name not in MODELS:
            raise bad(f"{where}: unknown servo model {model_name!r} (palro knows {', '.join(MODELS)})")
        direction = entry.get("direction", 1)
        if direction not in (1, -1) or isinstance(direction, bool):
            raise bad(f"{where}: direction must be 1 or -1, not {direction!r}")
        offset = entry.get("zero_offset", 0)
        if not isinstance(offset, int) or isinstance(offset, bool) or abs(offset) > MAX_TICK:
            raise bad(f"{where}: zero_offset {offset!r} must be a whole number of ticks within ±{MAX_TICK}")
        lower, upper = entry.get("lower", spec.lower), entry.get("upper", spec.upper)
        for label, v in (("lower", lower), ("upper", upper)):
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise bad(f"{where}: {label} {v!r} is not a number of radians")
        lower, upper = float(lower), float(upper)
        if lower < spec.lower or upper > spec.upper:
            raise bad(f"{where}: limits [{lower:g}, {upper:g}] rad are wider than the URDF's "
                      f"[{spec.lower:g}, {spec.upper:g}]")
        if lower > upper:
            raise bad(f"{where}: lower {lower:g} is above upper {upper:g}")
        joint = ServoJoint(spec.name, sid, MODELS[model_name], int(direction), offset, lower, upper)
        _check_ticks(path, joint)
        joints.append(joint)
    return JointMap(path=path, name=name, baudrate=baudrate, joints=tuple(joints))


_SAFE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def default_path(robot_id: str) -> Path:
    """Where `palro robot calibrate` keeps robot `robot_id`'s map (the data
    folder, `dynamixel/<robot>.toml`); the backend reads it from there when
    no map is named, else the shipped one."""
    from palro_svc.paths import data_dir

    if not _SAFE.match(robot_id):
        raise JointMapError(f"invalid robot id {robot_id!r}")
    return data_dir() / "dynamixel" / f"{robot_id}.toml"


def resolve(path: Path | str | None, robot_id: str) -> Path:
    """The map to use: the one named, else this robot's calibrated one, else the shipped one."""
    if path:
        return Path(path)
    mine = default_path(robot_id)
    return mine if mine.is_file() else SHIPPED
