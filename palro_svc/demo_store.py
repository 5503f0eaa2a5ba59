"""The demonstration store: one MCAP file per demo, crash-safe.

Layout under the store's root (`<data dir>/<robot>/demos/`):

    NAME.mcap                  a committed demo
    .recording/NAME.mcap.part  the recording in progress (at most one)
    .broken/                   in-progress files nothing could be read from
    .lock                      held (flock) by the one process owning the store

A demo file is a standard MCAP: `palro.v1.JointState` messages, protobuf
encoded, with the schema (a FileDescriptorSet) embedded, so `mcap` with the
protobuf decoder, or Foxglove, opens it and plots the joints. Two metadata
records carry what the messages do not:

- `palro.recording`, written when the recording starts: name, robot, joint
  names, how it was taught, notes, tags, source, created time;
- `palro.demo`, written at commit: the whole `DemoMeta` (samples, rate,
  duration, complete, flags).

Crash safety. A recording is written as it goes into the `.part` file, one
LZ4 chunk per flush (`flush_period_s`, 0.25 s) followed by an fsync, so a
kill -9 loses at most the last flush period. Commit writes `palro.demo` and
the summary, fsyncs and renames the file into place (then fsyncs the
directory): a demo is either wholly there or not at all. On the next start
`recover()` reads each leftover `.part` with the streaming reader up to its
last complete chunk and commits what it holds, marked `complete=false` and
flagged `recovered`. Imports, renames and rewrites go through
`store_io.atomic_write_bytes`, so no other file is ever touched in place.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import re
import shutil
import time
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO, Sequence

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from palro.v1 import recorder_pb2, robot_pb2
from palro_svc.errors import BadRequest, Busy, Conflict, NotFound
from palro_svc.store_io import atomic_write_bytes, fsync_dir

log = logging.getLogger("palro.demos")

SUFFIX = ".mcap"
PART_SUFFIX = ".mcap.part"
META_RECORDING = "palro.recording"
META_DEMO = "palro.demo"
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


def check_name(name: str) -> str:
    if not _NAME.match(name or ""):
        raise BadRequest(
            f"invalid demo name {name!r}: use 1-64 letters, digits, '_' or '-', "
            "starting with a letter or digit"
        )
    return name


@dataclass(frozen=True)
class Quality:
    """When a demo is flagged: too few samples, or a hole in its stream."""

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


def meta_to_record(meta: recorder_pb2.DemoMeta) -> dict[str, str]:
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


def meta_from_record(rec: dict[str, str]) -> recorder_pb2.DemoMeta:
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

    return recorder_pb2.DemoMeta(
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
        self._w.start(profile="", library="palro demo_store")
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
class RawDemo:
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


def encode_demo(meta: recorder_pb2.DemoMeta, raw: RawDemo) -> bytes:
    """A whole committed demo file, in memory."""
    buf = BytesIO()
    w = McapStreamWriter(buf, raw.topic)
    if META_RECORDING in raw.records:
        w.metadata(META_RECORDING, raw.records[META_RECORDING])
    for log_time, msg in zip(raw.log_times, raw.messages):
        w.message(msg, log_time)
    w.metadata(META_DEMO, meta_to_record(meta))
    w.finish()
    return buf.getvalue()


def read_raw(path: Path, tolerant: bool = False) -> RawDemo:
    """Read a demo file. `tolerant` reads a torn file up to its last complete
    record (an in-progress file has no summary, and may end mid-chunk)."""
    raw = RawDemo(complete_file=False)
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


def read_meta(path: Path) -> recorder_pb2.DemoMeta:
    """The `palro.demo` record of a committed file, through its summary."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        found = None
        for m in reader.iter_metadata():
            if m.name == META_DEMO:
                found = m.metadata
    if found is None:
        raise BadRequest(f"{path.name}: no {META_DEMO} metadata: not a palro demo")
    return meta_from_record(found)


# ---------------------------------------------------------------------------
# The store
# ---------------------------------------------------------------------------


class DemoStore:
    """All demos of one robot. One process owns a store at a time."""

    def __init__(self, root: Path, quality: Quality = Quality()):
        self.root = Path(root)
        self.quality = quality
        self.parts = self.root / ".recording"
        self.parts.mkdir(parents=True, exist_ok=True)
        self._lock_fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._lock_fd)
            raise Conflict(f"another recorder owns the demo store {self.root}") from None
        self._cache: dict[str, tuple[tuple[int, int], recorder_pb2.DemoMeta]] = {}
        self.recording: "Recording | None" = None

    def close(self) -> None:
        if self.recording is not None:
            self.recording.close()  # stays as a .part: the next start recovers it
        os.close(self._lock_fd)

    def path(self, name: str) -> Path:
        return self.root / f"{check_name(name)}{SUFFIX}"

    # -- catalogue ------------------------------------------------------------
    def names(self) -> list[str]:
        return sorted(p.name[: -len(SUFFIX)] for p in self.root.glob(f"*{SUFFIX}")
                      if _NAME.match(p.name[: -len(SUFFIX)]))

    def exists(self, name: str) -> bool:
        return self.path(name).is_file()

    def meta(self, name: str) -> recorder_pb2.DemoMeta:
        path = self.path(name)
        try:
            st = path.stat()
        except FileNotFoundError:
            raise NotFound(f"no demo named {name!r}") from None
        key = (st.st_mtime_ns, st.st_size)
        hit = self._cache.get(name)
        if hit is None or hit[0] != key:
            meta = read_meta(path)
            meta.name = name  # the file name is authoritative (see rename)
            hit = (key, meta)
            self._cache[name] = hit
        out = recorder_pb2.DemoMeta()
        out.CopyFrom(hit[1])
        return out

    def list(self) -> list[recorder_pb2.DemoMeta]:
        out = []
        for name in self.names():
            try:
                out.append(self.meta(name))
            except (BadRequest, NotFound, OSError) as exc:
                log.warning("skipping %s: %s", name, exc)
        return out

    def load(self, name: str) -> recorder_pb2.Demonstration:
        meta = self.meta(name)
        stamps, _, pos = read_raw(self.path(name)).arrays()
        return recorder_pb2.Demonstration(meta=meta, stamp_ns=stamps.tolist(), position=pos.ravel().tolist())

    def delete(self, name: str) -> recorder_pb2.DemoMeta:
        meta = self.meta(name)
        self.path(name).unlink()
        fsync_dir(self.root)
        self._cache.pop(name, None)
        return meta

    def rename(self, name: str, new_name: str, overwrite: bool = False) -> recorder_pb2.DemoMeta:
        src, dst = self.path(name), self.path(new_name)
        self._check_free(new_name, overwrite)
        if not src.is_file():
            raise NotFound(f"no demo named {name!r}")
        if name == new_name:
            return self.meta(name)
        # Rename first (atomic), then rewrite the name inside: a crash between
        # the two leaves a good demo whose file name wins over its metadata.
        os.replace(src, dst)
        fsync_dir(self.root)
        self._cache.pop(name, None)
        meta = self.meta(new_name)
        atomic_write_bytes(dst, encode_demo(meta, read_raw(dst)))
        return self.meta(new_name)

    def put(self, demo: recorder_pb2.Demonstration, overwrite: bool = False) -> recorder_pb2.DemoMeta:
        """Store a whole demonstration (an import): validated, then one atomic write."""
        meta = recorder_pb2.DemoMeta()
        meta.CopyFrom(demo.meta)
        name = check_name(meta.name)
        self._check_free(name, overwrite)
        n, t = len(meta.joint_names), len(demo.stamp_ns)
        if n == 0 or len(set(meta.joint_names)) != n:
            raise BadRequest("a demo needs distinct joint names")
        if t == 0 or len(demo.position) != t * n:
            raise BadRequest(f"{len(demo.position)} positions for {t} stamps × {n} joints")
        stamps = np.array(demo.stamp_ns, dtype=np.uint64)
        pos = np.array(demo.position, dtype=float).reshape(t, n)
        if not np.all(np.isfinite(pos)):
            raise BadRequest("positions must be finite (no NaN or Inf)")
        if t > 1 and np.any(np.diff(stamps.astype(np.int64)) <= 0):
            raise BadRequest("stamps must increase strictly")
        raw = RawDemo(
            records={META_RECORDING: meta_to_record(meta)},
            log_times=stamps.tolist(),
            messages=[robot_pb2.JointState(stamp_ns=int(s), seq=i + 1, position=p.tolist())
                      for i, (s, p) in enumerate(zip(stamps, pos))],
        )
        meta.rate_hz, meta.duration_s, flags = assess(stamps, None, self.quality)
        meta.samples, meta.complete = t, True
        meta.created_ns = meta.created_ns or time.time_ns()
        meta.flags[:] = sorted(set(meta.flags) | set(flags))
        atomic_write_bytes(self.path(name), encode_demo(meta, raw))
        return self.meta(name)

    def _check_free(self, name: str, overwrite: bool) -> None:
        check_name(name)
        if self.recording is not None and self.recording.name == name:
            raise Busy(f"{name!r} is being recorded right now")
        if self.exists(name) and not overwrite:
            raise Conflict(f"a demo named {name!r} exists; ask for overwrite to replace it")

    # -- recording --------------------------------------------------------------
    def begin(self, meta: recorder_pb2.DemoMeta, topic: str = DEFAULT_TOPIC,
              overwrite: bool = False, flush_period_s: float = 0.25) -> "Recording":
        if self.recording is not None:
            raise Busy(f"already recording {self.recording.name!r}")
        self._check_free(meta.name, overwrite)
        self.recording = Recording(self, meta, topic, flush_period_s)
        return self.recording

    def _ended(self, rec: "Recording") -> None:
        if self.recording is rec:
            self.recording = None

    def recover(self) -> list[recorder_pb2.DemoMeta]:
        """Commit what every leftover in-progress file holds (see the module doc)."""
        for tmp in self.root.glob(f".*{SUFFIX}.*.tmp"):  # torn atomic writes
            tmp.unlink(missing_ok=True)
        out = []
        for part in sorted(self.parts.glob(f"*{PART_SUFFIX}")):
            out.extend(self._recover_one(part))
        return out

    def _recover_one(self, part: Path) -> list[recorder_pb2.DemoMeta]:
        raw = read_raw(part, tolerant=True)
        start = raw.records.get(META_RECORDING)
        if not raw.messages or start is None:
            broken = self.root / ".broken"
            broken.mkdir(exist_ok=True)
            shutil.move(part, broken / f"{part.name}.{time.time_ns()}")
            log.warning("%s: nothing recoverable; moved to %s", part.name, broken)
            return []
        meta = meta_from_record(start)
        stamps, seqs, _ = raw.arrays()
        meta.rate_hz, meta.duration_s, flags = assess(stamps, seqs, self.quality)
        meta.samples = len(raw.messages)
        finished = META_DEMO in raw.records and raw.complete_file
        if finished:  # crashed between commit's fsync and its rename
            meta = meta_from_record(raw.records[META_DEMO])
        else:
            meta.complete = False
            meta.flags[:] = sorted(set(flags) | {FLAG_RECOVERED})
        name = meta.name if _NAME.match(meta.name) else part.name[: -len(PART_SUFFIX)]
        if self.exists(name) and not finished:
            # An overwrite that crashed: the old demo stays, the partial one
            # comes back beside it.
            base, k = f"{name[:50]}-recovered", 1
            name = base
            while self.exists(name):
                k += 1
                name = f"{base}-{k}"
        meta.name = name
        atomic_write_bytes(self.path(name), encode_demo(meta, raw))
        part.unlink()
        fsync_dir(self.parts)
        log.warning("recovered %s: %d samples, %.2f s (%s)", name, meta.samples, meta.duration_s,
                    "complete" if meta.complete else "incomplete")
        return [self.meta(name)]


class Recording:
    """A demo being written as it arrives (see the module doc)."""

    def __init__(self, store: DemoStore, meta: recorder_pb2.DemoMeta, topic: str, flush_period_s: float):
        self.store = store
        self.meta = recorder_pb2.DemoMeta()
        self.meta.CopyFrom(meta)
        self.meta.created_ns = self.meta.created_ns or time.time_ns()
        self.name = check_name(meta.name)
        self.flush_period_s = flush_period_s
        self.path = store.parts / f"{self.name}{PART_SUFFIX}"
        self._f = open(self.path, "wb")
        self._w = McapStreamWriter(self._f, topic)
        self._w.metadata(META_RECORDING, meta_to_record(self.meta))
        self._sync()
        fsync_dir(store.parts)
        self.samples = 0
        self.started = time.monotonic()
        self.last_position: Sequence[float] = ()
        self._stamps: list[int] = []
        self._seqs: list[int] = []
        self._last_flush = time.monotonic()
        self._closed = False

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    def write(self, msg: robot_pb2.JointState, log_time_ns: int | None = None) -> None:
        self._w.message(msg, log_time_ns or time.time_ns())
        self.samples += 1
        self.last_position = msg.position
        self._stamps.append(msg.stamp_ns)
        self._seqs.append(msg.seq)

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_period_s:
            self._sync()

    def _sync(self) -> None:
        self._w.flush()
        os.fsync(self._f.fileno())
        self._last_flush = time.monotonic()

    def commit(self) -> recorder_pb2.DemoMeta:
        """Finish the file and rename it into the store, atomically."""
        if self.samples == 0:
            self.discard()
            raise BadRequest(f"nothing recorded for {self.name!r}: no joint state arrived")
        stamps = np.array(self._stamps, dtype=np.uint64)
        rate, duration, flags = assess(stamps, np.array(self._seqs, dtype=np.uint64), self.store.quality)
        meta = self.meta
        meta.rate_hz, meta.duration_s, meta.samples, meta.complete = rate, duration, self.samples, True
        meta.flags[:] = sorted(set(meta.flags) | set(flags))
        self._w.metadata(META_DEMO, meta_to_record(meta))
        self._w.finish()
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        self._closed = True
        os.replace(self.path, self.store.path(self.name))
        fsync_dir(self.store.root)
        fsync_dir(self.store.parts)
        self.store._ended(self)
        return self.store.meta(self.name)

    def discard(self) -> None:
        self.close()
        self.path.unlink(missing_ok=True)
        fsync_dir(self.store.parts)

    def close(self) -> None:
        """Stop writing; the .part file stays for recover()."""
        if not self._closed:
            try:
                self._sync()
            finally:
                self._f.close()
                self._closed = True
        self.store._ended(self)


def to_arrays(demo: recorder_pb2.Demonstration) -> tuple[np.ndarray, np.ndarray]:
    """(stamps (T,) uint64 ns, positions (T, N) rad) of a Demonstration."""
    n = len(demo.meta.joint_names)
    stamps = np.array(demo.stamp_ns, dtype=np.uint64)
    return stamps, np.array(demo.position, dtype=float).reshape(len(stamps), n)
