"""The demonstration store: one MCAP file per take, crash-safe.

Layout under the store's root (`<data dir>/<robot>/takes/`):

    NAME.mcap                  a committed take
    .recording/NAME.mcap.part  the recording in progress (at most one)
    .broken/                   in-progress files nothing could be read from
    .lock                      held (flock) by the one process owning the store

A take file is a standard MCAP (`palro_svc.recorder.take_file` says what is in it).

Crash safety. A recording is written as it goes into the `.part` file, one
LZ4 chunk per flush (`flush_period_s`, 0.25 s) followed by an fsync, so a
kill -9 loses at most the last flush period. Commit writes `palro.take` and
the summary, fsyncs and renames the file into place (then fsyncs the
directory): a take is either wholly there or not at all. On the next start
`recover()` reads each leftover `.part` with the streaming reader up to its
last complete chunk and commits what it holds, marked `complete=false` and
flagged `recovered`. Imports, renames and rewrites go through
`store_io.atomic_write_bytes`, so no other file is ever touched in place.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from palro.v1 import recorder_pb2, robot_pb2
from palro_svc.errors import BadRequest, Busy, Conflict, NotFound
from palro_svc.store_io import atomic_write_bytes, fsync_dir

from palro_svc.recorder.take_file import (
    DEFAULT_TOPIC, FLAG_RECOVERED, META_TAKE, META_RECORDING, PART_SUFFIX, SUFFIX, McapStreamWriter, Quality,
    RawTake, assess, check_name, encode_take, is_safe_name, meta_from_record, meta_to_record, read_meta, read_raw,
)

log = logging.getLogger("palro.takes")


class TakeStore:
    """All takes of one robot. One process owns a store at a time."""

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
            raise Conflict(f"another recorder owns the take store {self.root}") from None
        self._cache: dict[str, tuple[tuple[int, int], recorder_pb2.TakeMeta]] = {}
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
                      if is_safe_name(p.name[: -len(SUFFIX)]))

    def exists(self, name: str) -> bool:
        return self.path(name).is_file()

    def meta(self, name: str) -> recorder_pb2.TakeMeta:
        path = self.path(name)
        try:
            st = path.stat()
        except FileNotFoundError:
            raise NotFound(f"no take named {name!r}") from None
        key = (st.st_mtime_ns, st.st_size)
        hit = self._cache.get(name)
        if hit is None or hit[0] != key:
            meta = read_meta(path)
            meta.name = name  # the file name is authoritative (see rename)
            hit = (key, meta)
            self._cache[name] = hit
        out = recorder_pb2.TakeMeta()
        out.CopyFrom(hit[1])
        return out

    def list(self) -> list[recorder_pb2.TakeMeta]:
        out = []
        for name in self.names():
            try:
                out.append(self.meta(name))
            except NotFound:  # deleted meanwhile
                continue
            except Exception as exc:  # a damaged file (mcap's EndOfFile, a bad record, ...) hides no other
                log.warning("skipping damaged take %s: %s: %s", name, type(exc).__name__, exc)
        return out

    def load(self, name: str) -> recorder_pb2.Take:
        meta = self.meta(name)
        stamps, _, pos = read_raw(self.path(name)).arrays()
        return recorder_pb2.Take(meta=meta, stamp_ns=stamps.tolist(), position=pos.ravel().tolist())

    def delete(self, name: str) -> recorder_pb2.TakeMeta:
        meta = self.meta(name)
        self.path(name).unlink()
        fsync_dir(self.root)
        self._cache.pop(name, None)
        return meta

    def rename(self, name: str, new_name: str, overwrite: bool = False) -> recorder_pb2.TakeMeta:
        src, dst = self.path(name), self.path(new_name)
        self._check_free(new_name, overwrite)
        if not src.is_file():
            raise NotFound(f"no take named {name!r}")
        if name == new_name:
            return self.meta(name)
        # Rename first (atomic), then rewrite the name inside: a crash between
        # the two leaves a good take whose file name wins over its metadata.
        os.replace(src, dst)
        fsync_dir(self.root)
        self._cache.pop(name, None)
        meta = self.meta(new_name)
        atomic_write_bytes(dst, encode_take(meta, read_raw(dst)))
        return self.meta(new_name)

    def put(self, take: recorder_pb2.Take, overwrite: bool = False) -> recorder_pb2.TakeMeta:
        """Store a whole demonstration (an import): validated, then one atomic write."""
        meta = recorder_pb2.TakeMeta()
        meta.CopyFrom(take.meta)
        name = check_name(meta.name)
        self._check_free(name, overwrite)
        n, t = len(meta.joint_names), len(take.stamp_ns)
        if n == 0 or len(set(meta.joint_names)) != n:
            raise BadRequest("a take needs distinct joint names")
        if t == 0 or len(take.position) != t * n:
            raise BadRequest(f"{len(take.position)} positions for {t} stamps × {n} joints")
        stamps = np.array(take.stamp_ns, dtype=np.uint64)
        pos = np.array(take.position, dtype=float).reshape(t, n)
        if not np.all(np.isfinite(pos)):
            raise BadRequest("positions must be finite (no NaN or Inf)")
        if t > 1 and np.any(np.diff(stamps.astype(np.int64)) <= 0):
            raise BadRequest("stamps must increase strictly")
        raw = RawTake(
            records={META_RECORDING: meta_to_record(meta)},
            log_times=stamps.tolist(),
            messages=[robot_pb2.JointState(stamp_ns=int(s), seq=i + 1, position=p.tolist())
                      for i, (s, p) in enumerate(zip(stamps, pos))],
        )
        meta.rate_hz, meta.duration_s, flags = assess(stamps, None, self.quality)
        meta.samples, meta.complete = t, True
        meta.created_ns = meta.created_ns or time.time_ns()
        meta.flags[:] = sorted(set(meta.flags) | set(flags))
        atomic_write_bytes(self.path(name), encode_take(meta, raw))
        return self.meta(name)

    def _check_free(self, name: str, overwrite: bool) -> None:
        check_name(name)
        if self.recording is not None and self.recording.name == name:
            raise Busy(f"{name!r} is being recorded right now")
        if self.exists(name) and not overwrite:
            raise Conflict(f"a take named {name!r} exists; ask for overwrite to replace it")

    # -- recording --------------------------------------------------------------
    def begin(self, meta: recorder_pb2.TakeMeta, topic: str = DEFAULT_TOPIC,
              overwrite: bool = False, flush_period_s: float = 0.25) -> "Recording":
        if self.recording is not None:
            raise Busy(f"already recording {self.recording.name!r}")
        self._check_free(meta.name, overwrite)
        self.recording = Recording(self, meta, topic, flush_period_s)
        return self.recording

    def _ended(self, rec: "Recording") -> None:
        if self.recording is rec:
            self.recording = None

    def recover(self) -> list[recorder_pb2.TakeMeta]:
        """Commit what every leftover in-progress file holds (see the module doc)."""
        for tmp in self.root.glob(f".*{SUFFIX}.*.tmp"):  # torn atomic writes
            tmp.unlink(missing_ok=True)
        out = []
        for part in sorted(self.parts.glob(f"*{PART_SUFFIX}")):
            out.extend(self._recover_one(part))
        return out

    def _recover_one(self, part: Path) -> list[recorder_pb2.TakeMeta]:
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
        finished = META_TAKE in raw.records and raw.complete_file
        if finished:  # crashed between commit's fsync and its rename
            meta = meta_from_record(raw.records[META_TAKE])
        else:
            meta.complete = False
            meta.flags[:] = sorted(set(flags) | {FLAG_RECOVERED})
        name = meta.name if is_safe_name(meta.name) else part.name[: -len(PART_SUFFIX)]
        if self.exists(name) and not finished:
            # An overwrite that crashed: the old take stays, the partial one
            # comes back beside it.
            base, k = f"{name[:50]}-recovered", 1
            name = base
            while self.exists(name):
                k += 1
                name = f"{base}-{k}"
        meta.name = name
        atomic_write_bytes(self.path(name), encode_take(meta, raw))
        part.unlink()
        fsync_dir(self.parts)
        log.warning("recovered %s: %d samples, %.2f s (%s)", name, meta.samples, meta.duration_s,
                    "complete" if meta.complete else "incomplete")
        return [self.meta(name)]


class Recording:
    """A take being written as it arrives (see the module doc)."""

    def __init__(self, store: TakeStore, meta: recorder_pb2.TakeMeta, topic: str, flush_period_s: float):
        self.store = store
        self.meta = recorder_pb2.TakeMeta()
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

    def commit(self) -> recorder_pb2.TakeMeta:
        """Finish the file and rename it into the store, atomically."""
        if self.samples == 0:
            self.discard()
            raise BadRequest(f"nothing recorded for {self.name!r}: no joint state arrived")
        stamps = np.array(self._stamps, dtype=np.uint64)
        rate, duration, flags = assess(stamps, np.array(self._seqs, dtype=np.uint64), self.store.quality)
        meta = self.meta
        meta.rate_hz, meta.duration_s, meta.samples, meta.complete = rate, duration, self.samples, True
        meta.flags[:] = sorted(set(meta.flags) | set(flags))
        self._w.metadata(META_TAKE, meta_to_record(meta))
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
