"""The take file: a standard MCAP of `palro.v1.JointState` messages.

Messages are protobuf encoded with the schema (a FileDescriptorSet)
embedded, so `mcap` with the protobuf decoder, or Foxglove, opens a take and
plots the joints. Two metadata records carry what the messages do not:

- `palro.recording`, written when the recording starts: name, robot, joint
  names, how it was taught, notes, tags, source, created time;
- `palro.take`, written at commit: the whole `TakeMeta` (samples, rate,
  duration, complete, flags).

Also here: the rules a take is checked by (safe names, too few samples, gaps).
`palro_svc.recorder.store` keeps these files crash-safe.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from palro.v1 import recorder_pb2, robot_pb2
from palro_svc.errors import BadRequest

log = logging.getLogger("palro.takes")

SUFFIX = ".mcap"
PART_SUFFIX = ".mcap.part"
META_RECORDING = "palro.recording"
META_TAKE = "palro.take"
DEFAULT_TOPIC = "joints/state"

# A name becomes a file name and a key argument: letters, digits, '_' and '-',
# starting with a letter or digit. No '.', '/', spaces: no path tricks.
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")

METHOD_NAMES = {
    recorder_pb2.TEACH_METHOD_UNSPECIFIED: "unspecified",
    recorder_pb2.TEACH_METHOD_KINESTHETIC: "kinesthetic",
    recorder_pb2.TEACH_METHOD_KEYFRAMES: "keyframes",
    recorder_pb2.TEACH_METHOD_IMPORT: "import",
}
METHOD_BY_NAME = {v: k for k, v in METHOD_NAMES.items()}

FLAG_TOO_SHORT = "too_short"
FLAG_GAP = "gap"
FLAG_RECOVERED = "recovered"


def is_safe_name(name: str) -> bool:
    return bool(_NAME.match(name))


def check_name(name: str) -> str:
    if not _NAME.match(name or ""):
        raise BadRequest(
            f"invalid take name {name!r}: use 1-64 letters, digits, '_' or '-', "
            "starting with a letter or digit"
        )
    return name


@dataclass(frozen=True)
class Quality:
    """When a take is flagged: too few samples, or a hole in its stream."""

    min_samples: int = 20
    # A step between stamps longer than this many median steps, and longer
    # than gap_min_s, is a gap (so is any jump in seq: a lost sample). The
    # floor keeps a publisher's scheduling jitter on a busy machine from
    # counting as a hole in the demonstration.
    gap_factor: float = 3.0
    gap_min_s: float = 0.1


def assess(stamps_ns: np.ndarray, seqs: np.ndarray | None, quality: Quality) -> tuple[float, float, list[str]]:
    """(rate_hz, duration_s, flags) of a stream of T stamps (and seq numbers)."""
    flags = []
    t = len(stamps_ns)
    duration = float(stamps_ns[-1] - stamps_ns[0]) / 1e9 if t >= 2 else 0.0
    rate = (t - 1) / duration if duration > 0 else 0.0
    if t < quality.min_samples:
        flags.append(FLAG_TOO_SHORT)
    gap = False
    if seqs is not None and t >= 2 and np.any(np.diff(seqs.astype(np.int64)) != 1):
        gap = True
    if t >= 3:
        dt = np.diff(stamps_ns.astype(np.int64))
        if np.max(dt) > max(quality.gap_factor * np.median(dt), quality.gap_min_s * 1e9):
            gap = True
    if gap:
        flags.append(FLAG_GAP)
    return rate, duration, flags


# ---------------------------------------------------------------------------
# Metadata <-> MCAP metadata records (string -> string maps)
# ---------------------------------------------------------------------------


def meta_to_record(meta: recorder_pb2.TakeMeta) -> dict[str, str]:
    return {
        "name": meta.name,
        "robot_id": meta.robot_id,
        "joint_names": json.dumps(list(meta.joint_names)),
        "rate_hz": repr(meta.rate_hz),
        "duration_s": repr(meta.duration_s),
        "created_ns": str(meta.created_ns),
        "notes": meta.notes,
        "tags": json.dumps(list(meta.tags)),
        "method": METHOD_NAMES.get(meta.method, "unspecified"),
        "samples": str(meta.samples),
        "complete": "true" if meta.complete else "false",
        "flags": json.dumps(list(meta.flags)),
        "source": meta.source,
    }


def meta_from_record(rec: dict[str, str]) -> recorder_pb2.TakeMeta:
    def lst(key):
        try:
            v = json.loads(rec.get(key, "[]"))
        except json.JSONDecodeError:
            return []
        return [str(x) for x in v] if isinstance(v, list) else []

    def num(key, kind=float):
        try:
            return kind(rec.get(key, "0") or 0)
        except ValueError:
            return kind(0)

    return recorder_pb2.TakeMeta(
        name=rec.get("name", ""),
        robot_id=rec.get("robot_id", ""),
        joint_names=lst("joint_names"),
        rate_hz=num("rate_hz"),
        duration_s=num("duration_s"),
        created_ns=num("created_ns", int),
        notes=rec.get("notes", ""),
        tags=lst("tags"),
        method=METHOD_BY_NAME.get(rec.get("method", ""), recorder_pb2.TEACH_METHOD_UNSPECIFIED),
        samples=num("samples", int),
        complete=rec.get("complete") == "true",
        flags=lst("flags"),
        source=rec.get("source", ""),
    )


# ---------------------------------------------------------------------------
# Writing and reading one MCAP file
# ---------------------------------------------------------------------------


class McapStreamWriter:
    """Writes JointState messages into an MCAP stream, chunk by chunk."""

    def __init__(self, stream: BinaryIO, topic: str, chunk_size: int = 256 * 1024):
        self._w = Writer(stream, chunk_size=chunk_size, compression=CompressionType.LZ4)
        self._w.start(profile="", library="palro take_store")
        schema_id = register_schema(self._w, robot_pb2.JointState)
        self._channel = self._w.register_channel(topic, MessageEncoding.Protobuf, schema_id)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, data)

    def message(self, msg: robot_pb2.JointState, log_time_ns: int) -> None:
        self._w.add_message(self._channel, log_time=log_time_ns, data=msg.SerializeToString(),
                            publish_time=msg.stamp_ns, sequence=msg.seq & 0xFFFFFFFF)

    def flush(self) -> None:
        """End the chunk in progress and hand everything to the OS."""
        self._w.flush()

    def finish(self) -> None:
        self._w.finish()


@dataclass
class RawTake:
    """What one file holds: metadata records and the messages in order."""

    records: dict[str, dict[str, str]] = field(default_factory=dict)
    topic: str = DEFAULT_TOPIC
    log_times: list[int] = field(default_factory=list)
    messages: list[robot_pb2.JointState] = field(default_factory=list)
    complete_file: bool = True  # the footer was reached

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(stamps (T,) uint64 ns, seqs (T,) uint64, positions (T, N) rad)."""
        stamps = np.array([m.stamp_ns for m in self.messages], dtype=np.uint64)
        seqs = np.array([m.seq for m in self.messages], dtype=np.uint64)
        n = len(self.messages[0].position) if self.messages else 0
        pos = np.array([m.position for m in self.messages], dtype=float).reshape(len(self.messages), n)
        return stamps, seqs, pos


def encode_take(meta: recorder_pb2.TakeMeta, raw: RawTake) -> bytes:
    """A whole committed take file, in memory."""
    buf = BytesIO()
    w = McapStreamWriter(buf, raw.topic)
    if META_RECORDING in raw.records:
        w.metadata(META_RECORDING, raw.records[META_RECORDING])
    for log_time, msg in zip(raw.log_times, raw.messages):
        w.message(msg, log_time)
    w.metadata(META_TAKE, meta_to_record(meta))
    w.finish()
    return buf.getvalue()


def read_raw(path: Path, tolerant: bool = False) -> RawTake:
    """Read a take file. `tolerant` reads a torn file up to its last complete
    record (an in-progress file has no summary, and may end mid-chunk)."""
    raw = RawTake(complete_file=False)
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                    raw.topic = rec.topic
                elif isinstance(rec, Metadata):
                    raw.records[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Message):
                    if rec.channel_id not in channels:
                        continue
                    raw.log_times.append(rec.log_time)
                    raw.messages.append(robot_pb2.JointState.FromString(rec.data))
            raw.complete_file = True
        except Exception as exc:  # torn tail: EndOfFile, struct error, CRC, decode
            if not tolerant:
                raise BadRequest(f"{path.name}: unreadable MCAP: {type(exc).__name__}: {exc}") from exc
            log.info("%s: read up to a torn tail (%s)", path.name, type(exc).__name__)
    return raw


def read_meta(path: Path) -> recorder_pb2.TakeMeta:
    """The `palro.take` record of a committed file, through its summary."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        found = None
        for m in reader.iter_metadata():
            if m.name == META_TAKE:
                found = m.metadata
    if found is None:
        raise BadRequest(f"{path.name}: no {META_TAKE} metadata: not a palro take")
    return meta_from_record(found)


# ---------------------------------------------------------------------------
# The store
# ---------------------------------------------------------------------------


def to_arrays(take: recorder_pb2.Take) -> tuple[np.ndarray, np.ndarray]:
    """(stamps (T,) uint64 ns, positions (T, N) rad) of a Demonstration."""
    n = len(take.meta.joint_names)
    stamps = np.array(take.stamp_ns, dtype=np.uint64)
    return stamps, np.array(take.position, dtype=float).reshape(len(stamps), n)
