"""Demonstrations to and from files: CSV both ways, MCAP out.

CSV: a header `time,<joint>,<joint>,...` (the robot's joint names, any
order, all of them), then one row per sample: time in seconds (strictly
increasing), angles in radians, or in degrees when asked. Values are written
with Python's shortest round-trip repr, so a CSV export holds exactly the
numbers the store holds. Lines starting with '#' are comments.

Reading is all or nothing: the first problem raises BadRequest naming the
file, line and column, and nothing has been sent anywhere yet. Given the
robot's model, a value outside its joint's limits is such a problem (naming
the joint, the value and the limit), unless `clip` clamps it instead.

Writing never creates directories: a missing folder is refused (a typo in a
path must not scatter files into new folders).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from palro.v1 import recorder_pb2, robot_pb2
from palro_svc.recorder import take_file
from palro_svc.bus.keys import DEFAULT_ROBOT, RobotKeys
from palro_svc.errors import BadRequest
from palro_svc.robot.model import JOINT_NAMES
from palro_svc.store_io import atomic_write_bytes

TIME = "time"


@dataclass(frozen=True)
class Table:
    times: np.ndarray      # (T,) s
    positions: np.ndarray  # (T, N) rad
    joint_names: tuple[str, ...]
    clipped: int = 0       # values clamped into the joint limits (clip=True)


def to_csv(times_s: np.ndarray, positions: np.ndarray, joint_names: Sequence[str], degrees: bool = False) -> str:
    pos = np.degrees(positions) if degrees else np.asarray(positions, dtype=float)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([TIME, *joint_names])
    for t, row in zip(times_s, pos):
        w.writerow([repr(float(t)), *(repr(float(v)) for v in row)])
    return buf.getvalue()


def _check_folder(path: Path) -> Path:
    path = Path(path)
    if not path.parent.is_dir():
        raise BadRequest(f"{path.parent}: no such directory (create it first)")
    return path


def write_csv(path: Path, times_s, positions, joint_names, degrees: bool = False) -> None:
    path = _check_folder(path)
    atomic_write_bytes(path, to_csv(times_s, positions, joint_names, degrees).encode())


def read_csv(path: Path, degrees: bool = False, joint_names: Sequence[str] = JOINT_NAMES,
             limits=None, clip: bool = False) -> Table:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise BadRequest(f"{path}: not a UTF-8 text file (byte {exc.start})") from None
    except OSError as exc:
        raise BadRequest(f"{path}: cannot read: {exc.strerror}") from None
    return parse_csv(text, str(path), degrees, joint_names, limits, clip)


def parse_csv(text: str, source: str = "<csv>", degrees: bool = False,
              joint_names: Sequence[str] = JOINT_NAMES, limits=None, clip: bool = False) -> Table:
    """`limits`: the robot's RobotModel, whose joint limits every value must
    respect (None: finiteness only); `clip` clamps instead of refusing."""
    def bad(line: int, col: int | None, msg: str) -> BadRequest:
        where = f"line {line}" + (f", column {col}" if col is not None else "")
        return BadRequest(f"{source}: {where}: {msg}")

    rows = [(i, r) for i, r in enumerate(csv.reader(io.StringIO(text)), start=1)
            if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise BadRequest(f"{source}: empty file: expected a header '{TIME},{','.join(joint_names[:2])},...'")
    hline, header = rows[0]
    header = [h.strip() for h in header]
    if header[0] != TIME:
        raise bad(hline, 1, f"the first column must be {TIME!r}, not {header[0]!r}")
    seen: dict[str, int] = {}
    for col, name in enumerate(header[1:], start=2):
        if name not in joint_names:
            raise bad(hline, col, f"unknown joint {name!r}; joints are: {', '.join(joint_names)}")
        if name in seen:
            raise bad(hline, col, f"joint {name!r} appears twice (also column {seen[name]})")
        seen[name] = col
    missing = [n for n in joint_names if n not in seen]
    if missing:
        raise bad(hline, None, f"header lacks joint(s): {', '.join(missing)}")
    data = rows[1:]
    if len(data) < 2:
        raise bad(hline, None, f"need at least 2 samples, found {len(data)}")
    width = len(header)
    values = np.empty((len(data), width))
    for r, (line, row) in enumerate(data):
        if len(row) != width:
            raise bad(line, None, f"{len(row)} fields, the header has {width}")
        for c, cell in enumerate(row):
            try:
                v = float(cell)
            except ValueError:
                raise bad(line, c + 1, f"{cell.strip()!r} is not a number ({header[c]})") from None
            if not math.isfinite(v):
                raise bad(line, c + 1, f"{cell.strip()} is not a finite number ({header[c]})")
            values[r, c] = v
        if r and values[r, 0] <= values[r - 1, 0]:
            raise bad(line, 1, f"time {values[r, 0]:g} s does not increase (previous row: {values[r - 1, 0]:g} s)")
    order = [seen[n] - 1 for n in joint_names]
    pos = np.radians(values[:, order]) if degrees else values[:, order]
    clipped = 0
    if limits is not None:
        idx = limits.indices(joint_names)
        lo, hi = limits.lower[idx], limits.upper[idx]
        outside = (pos < lo) | (pos > hi)
        if outside.any() and not clip:
            r, k = (int(v) for v in np.argwhere(outside)[0])
            name, col = joint_names[k], seen[joint_names[k]]
            conv = np.degrees if degrees else (lambda x: x)
            unit = "°" if degrees else " rad"
            raise bad(data[r][0], col, f"{name} = {values[r, col - 1]:g}{unit} is outside its limits "
                      f"[{conv(lo[k]):g}, {conv(hi[k]):g}]{unit} (--clip clamps such values instead)")
        clipped = int(outside.sum())
        pos = np.clip(pos, lo, hi)
    return Table(times=values[:, 0] - values[0, 0], positions=pos, joint_names=tuple(joint_names),
                 clipped=clipped)


def write_mcap(path: Path, take: recorder_pb2.Take, topic: str | None = None) -> None:
    """A standalone MCAP of a take, as the store holds it (protobuf JointState
    with the schema embedded, `palro.take` metadata)."""
    stamps, pos = take_file.to_arrays(take)
    raw = take_file.RawTake(
        records={take_file.META_RECORDING: take_file.meta_to_record(take.meta)},
        topic=topic or RobotKeys(take.meta.robot_id or DEFAULT_ROBOT).state,
        log_times=stamps.tolist(),
        messages=[robot_pb2.JointState(stamp_ns=int(s), seq=i + 1, position=p.tolist())
                  for i, (s, p) in enumerate(zip(stamps, pos))],
    )
    atomic_write_bytes(_check_folder(path), take_file.encode_take(take.meta, raw))


def plot_png(take, path: Path, joints: Sequence[str] | None = None, step_s: float = 0.1) -> list[str]:
    """Joint angles over time, one line per joint, like Figure 4 (c)-(f) of the
    paper. By default only the joints that move (figures.drawn_joints).
    `take` is a recorder.client.Take. Returns the joints drawn."""
    from palro_svc import figures

    plt = figures.pyplot()

    names = list(take.joint_names)
    if joints:
        unknown = [j for j in joints if j not in names]
        if unknown:
            raise BadRequest(f"unknown joint(s) {', '.join(unknown)}; joints are: {', '.join(names)}")
        shown = list(joints)
    else:
        moving = figures.drawn_joints(take.positions)
        shown = [n for j, n in enumerate(names) if moving[j]] or names
    t = take.times
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    for name in shown:
        # Right-side joints dashed: mirrored arms would hide their left twins.
        ax.plot(t, take.positions[:, names.index(name)], label=name, linewidth=1.4,
                linestyle="--" if name.startswith("r_") else "-")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("joint angle [rad]")
    ax.set_title(f"{take.name}  ({len(t)} samples, {take.meta.rate_hz:.0f} Hz)")
    ax.grid(alpha=0.3)
    if step_s > 0:
        sec = ax.secondary_xaxis("top", functions=(lambda x: x / step_s, lambda s: s * step_s))
        sec.set_xlabel(f"step ({step_s:g} s/step)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    figures.save(fig, path, tight=False)
    return shown
