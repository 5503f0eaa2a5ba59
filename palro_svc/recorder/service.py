"""`palro recorder`: records joint states into demonstrations, serves the store.

Step (i) of the paper's system: an instructor gives, for each primitive
behaviour, a time series of joint angles; the recorder keeps it as a teacher
signal. It records whatever arrives on `palro/<robot>/joints/state`, raw, at
the rate it arrives (the emulator's 100 Hz, or a hardware adapter's rate);
resampling to the network's step belongs to training.

Keys (proto/README.md, "Recorder and demonstrations"):
    palro/<robot>/recorder/start     StartRecording -> RecorderStatus
    palro/<robot>/recorder/stop      StopRecording  -> RecorderStatus
    palro/<robot>/recorder/status    Empty          -> RecorderStatus
    palro/<robot>/recorder/progress  RecorderStatus, published while recording
    palro/<robot>/takes/list         Empty          -> TakeList
    palro/<robot>/takes/get          TakeRef        -> Take
    palro/<robot>/takes/delete       TakeRef        -> TakeMeta
    palro/<robot>/takes/rename       RenameTake     -> TakeMeta
    palro/<robot>/takes/put          PutTake        -> TakeMeta

Threads. Zenoh callbacks only queue work: a state sample, or a query's job
with a Future the callback waits on. One worker thread owns the store and
the recording, so file writes never run on a zenoh thread and samples and
commands are handled in the order they came.

A write that fails (a full disk) ends the take in progress at once: what was
flushed before is committed (flag `recovered`) if there is room for that,
else at the next start once there is; the recorder goes on serving.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from palro.v1 import common_pb2, recorder_pb2, robot_pb2
from palro_svc import bus
from palro_svc.recorder.take_file import Quality, check_name
from palro_svc.recorder.store import TakeStore
from palro_svc.errors import BadRequest, Busy, BusError, Conflict, NotFound, PalroError
from palro_svc.paths import data_dir as default_data_dir
from palro_svc.robot.client import RobotClient

log = logging.getLogger("palro.recorder")

FLAG_INTERRUPTED = "interrupted"  # the recorder was stopped (signal) mid-recording
FLAG_REQUESTER_GONE = "requester_gone"  # whoever started the take died mid-take
# A requester's token that goes is acted on after this grace (s): a client
# re-recording a take releases its token and declares a new one at once.
REQUESTER_GRACE_S = 0.5


@dataclass
class RecorderConfig:
    data_dir: Path = field(default_factory=default_data_dir)
    """where the stores live: <data_dir>/<robot>/takes/"""
    min_samples: int = 20
    """a take with fewer samples is flagged too_short"""
    gap_factor: float = 3.0
    """a step between stamps over this many median steps (or a seq jump) is a gap"""
    flush_period_s: float = 0.25
    """the in-progress file is chunked and fsynced this often: a crash loses at most this"""
    progress_hz: float = 5.0
    """rate of RecorderStatus on recorder/progress while recording"""
    state_timeout_s: float = 1.0
    """start is refused when no joint state arrived for this long"""
    query_timeout_s: float = 10.0
    """how long a query waits for the worker"""
    max_take_s: float = 600.0
    """every take ends (committed) after this long; StartRecording.max_duration_s may only shorten it"""

    def store_root(self, robot: str) -> Path:
        return Path(self.data_dir) / robot / "takes"


def _damage(exc: BaseException) -> str:
    """One line on why a take file cannot be read."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


class Recorder:
    def __init__(self, ctx: bus.ServiceContext, config: RecorderConfig):
        self.session = ctx.session
        self.keys = keys = ctx.keys
        self.config = config
        self.store = TakeStore(config.store_root(keys.robot), Quality(config.min_samples, config.gap_factor))
        self.refusals = ctx.refusals
        self._work: queue.SimpleQueue = queue.SimpleQueue()
        self._recording = False  # read by the state callback, set by the worker
        self._last_state = 0.0   # time.monotonic() of the newest state
        self._max_duration = 0.0
        self._n_joints = 0
        # Take names whose requester token is on the bus (zenoh's thread
        # writes, the worker reads), and tokens gone: name -> when.
        self._requesters: set[str] = set()
        self._gone: dict[str, float] = {}
        self._leased = False  # the take in progress has a requester token
        self._last_meta: recorder_pb2.TakeMeta | None = None
        # Why the last take ended on a write failure, told to the next stop.
        self._write_error = ""
        self._robot = RobotClient(ctx.session, keys.robot, source="recorder")
        self._progress = ctx.publisher(keys.recorder_progress, recorder_pb2.RecorderStatus, bus.STATUS)

    # -- zenoh callbacks: queue and return ------------------------------------
    def on_state(self, msg: robot_pb2.JointState) -> None:
        self._last_state = time.monotonic()
        if self._recording:
            self._work.put(("state", msg, time.time_ns()))

    def on_requester(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        if alive:
            self._requesters.add(name)
        else:
            self._requesters.discard(name)
            self._gone[name] = time.monotonic()

    def _submit(self, fn: Callable, req) -> object:
        fut: Future = Future()
        self._work.put(("job", lambda: fn(req), fut))
        try:
            return fut.result(timeout=self.config.query_timeout_s)
        except TimeoutError:
            raise BusError("the recorder is busy: try again") from None

    def handler(self, fn: Callable) -> Callable:
        """A query handler that runs `fn` on the worker thread."""
        return lambda req: self._submit(fn, req)

    # -- jobs: run on the worker thread ----------------------------------------
    def start(self, req: recorder_pb2.StartRecording) -> recorder_pb2.RecorderStatus:
        check_name(req.name)
        if self.store.recording is not None:
            raise Conflict(f"already recording {self.store.recording.name!r}; stop it first")
        if req.max_duration_s < 0 or req.max_duration_s != req.max_duration_s:
            raise BadRequest("max_duration_s must be >= 0")
        if req.max_duration_s > self.config.max_take_s:
            raise BadRequest(f"max_duration_s {req.max_duration_s:g} s: a take lasts at most "
                             f"{self.config.max_take_s:g} s (the recorder's --max-take)")
        if time.monotonic() - self._last_state > self.config.state_timeout_s:
            raise BusError(f"no joint state on {self.keys.state}: {bus.running_hint('sim')}")
        model = self._robot.model(timeout=3.0)
        self._recover_parts()  # a take a full disk ended, now that there may be room
        meta = recorder_pb2.TakeMeta(
            name=req.name, robot_id=model.robot_id or self.keys.robot, joint_names=model.names,
            created_ns=time.time_ns(), notes=req.notes, tags=req.tags, method=req.method,
            source=req.source, rate_hz=model.state_rate_hz,
        )
        try:
            self.store.begin(meta, topic=self.keys.state, overwrite=req.overwrite,
                             flush_period_s=self.config.flush_period_s)
        except OSError as exc:
            raise Busy(f"cannot start take {req.name!r}: {exc.strerror or exc} in {self.store.root}: "
                       "free some space and try again") from None
        self._write_error = ""
        self._n_joints = model.n
        self._max_duration = req.max_duration_s or self.config.max_take_s
        # A requester that holds a token is watched: when it goes, the take ends.
        key = self.keys.recorder_requester(req.name)
        self._leased = req.name in self._requesters or bool(bus.alive_keys(self.session, key, timeout=0.5))
        self._gone.pop(req.name, None)
        self._recording = True
        log.info("recording %s (%s)", req.name, recorder_pb2.TeachMethod.Name(req.method))
        return self.status()

    def stop(self, req: recorder_pb2.StopRecording) -> recorder_pb2.RecorderStatus:
        rec = self.store.recording
        if rec is None:
            why, self._write_error = self._write_error, ""
            raise Conflict(f"not recording: {why}" if why else "not recording")
        self._recording = False
        self._drain_states()
        if req.discard and self.store.recording is rec:
            rec.discard()
            log.info("discarded %s (%d samples)", rec.name, rec.samples)
            return recorder_pb2.RecorderStatus(recording=False, name=rec.name, samples=rec.samples)
        return self._commit(rec)

    def _commit(self, rec, flags: tuple[str, ...] = ()) -> recorder_pb2.RecorderStatus:
        if self.store.recording is not rec:  # a write failed while the last states were drained
            why, self._write_error = self._write_error, ""
            raise Busy(why or f"take {rec.name!r} already ended")
        rec.meta.flags.extend(flags)
        elapsed = rec.elapsed_s
        try:
            meta = rec.commit()
        except OSError as exc:
            self._write_error = ""
            raise self._write_failed(rec, exc) from None
        self._last_meta = meta
        log.info("committed %s: %d samples, %.2f s, %.1f Hz%s", meta.name, meta.samples, meta.duration_s,
                 meta.rate_hz, f", flags {','.join(meta.flags)}" if meta.flags else "")
        out = recorder_pb2.RecorderStatus(recording=False, name=meta.name, samples=meta.samples,
                                          elapsed_s=elapsed, last=meta)
        self._progress.put(out)
        return out

    def status(self, _req=None) -> recorder_pb2.RecorderStatus:
        rec = self.store.recording
        if rec is None:
            out = recorder_pb2.RecorderStatus(recording=False)
            if self._last_meta is not None:
                out.last.CopyFrom(self._last_meta)
            return out
        return recorder_pb2.RecorderStatus(recording=True, name=rec.name, samples=rec.samples,
                                           elapsed_s=rec.elapsed_s, position=rec.last_position)

    def list(self, _req) -> recorder_pb2.TakeList:
        """Every take, and every take file that cannot be read with why: a
        damaged file is listed, never served, and never hides the others."""
        out = recorder_pb2.TakeList()
        for name in self.store.names():
            try:
                out.takes.append(self.store.meta(name))
            except NotFound:  # deleted meanwhile
                continue
            except Exception as exc:
                out.damaged.add(name=name, reason=_damage(exc))
        return out

    def get(self, req: recorder_pb2.TakeRef) -> recorder_pb2.Take:
        name = check_name(req.name)
        try:
            return self.store.load(name)
        except PalroError:
            raise
        except Exception as exc:
            raise NotFound(f"take {name!r} is damaged and cannot be read ({_damage(exc)}): "
                           "delete it, or put a good copy with overwrite") from None

    def delete(self, req: recorder_pb2.TakeRef) -> recorder_pb2.TakeMeta:
        name = check_name(req.name)
        try:
            meta = self.store.delete(name)
        except PalroError:
            raise
        except Exception as exc:  # a damaged file: it goes all the same
            if self.store.recording is not None and self.store.recording.name == name:
                raise
            self.store.path(name).unlink(missing_ok=True)
            log.info("deleted damaged take %s (%s)", name, _damage(exc))
            return recorder_pb2.TakeMeta(name=name)
        log.info("deleted %s", name)
        return meta

    def rename(self, req: recorder_pb2.RenameTake) -> recorder_pb2.TakeMeta:
        meta = self.store.rename(check_name(req.name), check_name(req.new_name), req.overwrite)
        log.info("renamed %s -> %s", req.name, req.new_name)
        return meta

    def put(self, req: recorder_pb2.PutTake) -> recorder_pb2.TakeMeta:
        if not req.take.meta.method:
            req.take.meta.method = recorder_pb2.TEACH_METHOD_IMPORT
        if not req.take.meta.robot_id:
            req.take.meta.robot_id = self.keys.robot
        meta = self.store.put(req.take, req.overwrite)
        log.info("stored %s: %d samples (%s)", meta.name, meta.samples, meta.source or "put")
        return meta

    # -- the worker ---------------------------------------------------------------
    def _write_state(self, msg: robot_pb2.JointState, recv_ns: int) -> None:
        rec = self.store.recording
        if rec is None:
            return
        if len(msg.position) != self._n_joints:
            self.refusals.refuse("bad_state", f"{len(msg.position)} positions, expected {self._n_joints}")
            return
        try:
            rec.write(msg, recv_ns)
        except OSError as exc:
            self._write_failed(rec, exc)

    def _write_failed(self, rec, exc: OSError) -> Busy:
        """A write of the take in progress failed (a full disk, most often):
        end the take at once and keep what reached the disk. Its in-progress
        file holds every chunk flushed before the failure; that is committed
        now (`recovered`, `complete` false) if there is room, else at the
        next start. Returns the error for a waiting stop."""
        self._recording = False
        try:
            rec.close()
        except Exception:  # the same failure again: what was flushed stays
            pass
        self.store._ended(rec)
        kept = [m for m in self._recover_parts() if m.name == rec.name]
        where = (f"committed as far as it got: {kept[0].samples} samples, flagged recovered" if kept else
                 "what was flushed is kept and committed at the next start once there is room")
        msg = f"take {rec.name!r} ended: cannot write to {self.store.root}: {exc.strerror or exc} ({where})"
        log.error("%s", msg)
        self._write_error = msg
        if kept:
            self._last_meta = kept[0]
        self._progress.put(self.status())
        return Busy(msg)

    def _recover_parts(self) -> list[recorder_pb2.TakeMeta]:
        try:
            return self.store.recover()
        except OSError as exc:
            log.warning("a leftover take cannot be committed yet: %s", exc)
            return []

    def _drain_states(self) -> None:
        """Write the states already queued (they arrived before stop)."""
        pending = []
        while True:
            try:
                item = self._work.get_nowait()
            except queue.Empty:
                break
            if item[0] == "state":
                self._write_state(item[1], item[2])
            else:
                pending.append(item)
        for item in pending:  # jobs go back, in order
            self._work.put(item)

    def _tick(self, last_progress: list[float]) -> None:
        rec = self.store.recording
        if rec is None:
            return
        try:
            rec.maybe_flush()
        except OSError as exc:
            self._write_failed(rec, exc)
            return
        if self._max_duration and rec.elapsed_s >= self._max_duration:
            self._recording = False
            self._drain_states()
            self._commit(rec)
            return
        gone = self._gone.get(rec.name)
        if (self._leased and gone is not None and time.monotonic() - gone >= REQUESTER_GRACE_S
                and rec.name not in self._requesters):
            log.warning("the requester of %s is gone: ending the take", rec.name)
            self._recording = False
            self._drain_states()
            self._commit(rec, (FLAG_REQUESTER_GONE,))
            return
        now = time.monotonic()
        if now - last_progress[0] >= 1.0 / self.config.progress_hz:
            last_progress[0] = now
            self._progress.put(self.status())

    def work(self) -> None:
        """The worker thread's loop, until a "quit" item."""
        last_progress = [0.0]
        while True:
            try:
                item = self._work.get(timeout=0.05)
            except queue.Empty:
                item = None
            if item is not None:
                if item[0] == "state":
                    self._write_state(item[1], item[2])
                elif item[0] == "job":
                    _, job, fut = item
                    try:
                        fut.set_result(job())
                    except BaseException as exc:  # handed to the waiting query
                        fut.set_exception(exc)
                elif item[0] == "quit":
                    break
            try:
                self._tick(last_progress)
            except PalroError as exc:
                log.error("%s", exc)
            except Exception:
                log.exception("recorder tick failed")
        rec = self.store.recording
        if rec is not None:  # a signal mid-recording: keep what was recorded
            self._recording = False
            self._drain_states()
            self._commit(rec, (FLAG_INTERRUPTED,))

    def quit(self) -> None:
        """Ask the worker to end (it commits a take in progress first)."""
        self._work.put(("quit",))

    def close(self) -> None:
        self._robot.close()
        self.store.close()


def setup(ctx: bus.ServiceContext, config: RecorderConfig) -> None:
    k = ctx.keys
    # The progress publisher (declared by Recorder) closes after the store
    # and the worker: the worker's last commit on the way out is published.
    rec = Recorder(ctx, config)
    ctx.on_close(rec.close)
    rec.store.recover()  # logs each take it brings back
    # Queries wait on the worker: it starts before they are served and ends
    # after they are closed (the quit goes in before the join).
    ctx.thread(rec.work, name="recorder-worker", join_s=4.0)
    ctx.on_close(rec.quit)
    h = rec.handler
    ctx.subscribe(k.state, robot_pb2.JointState, rec.on_state)
    ctx.serve(k.recorder_start, recorder_pb2.StartRecording, h(rec.start))
    ctx.serve(k.recorder_stop, recorder_pb2.StopRecording, h(rec.stop))
    ctx.serve(k.recorder_status, common_pb2.Empty, h(rec.status))
    ctx.serve(k.takes("list"), common_pb2.Empty, h(rec.list))
    ctx.serve(k.takes("get"), recorder_pb2.TakeRef, h(rec.get))
    ctx.serve(k.takes("delete"), recorder_pb2.TakeRef, h(rec.delete))
    ctx.serve(k.takes("rename"), recorder_pb2.RenameTake, h(rec.rename))
    ctx.serve(k.takes("put"), recorder_pb2.PutTake, h(rec.put))
    ctx.watch_alive(k.recorder_requester("*"), rec.on_requester)
    log.info("%d takes in %s", len(rec.store.names()), rec.store.root)


def run(bus_config: bus.BusConfig, config: RecorderConfig, stop: threading.Event) -> None:
    """Serve the recorder of `bus_config.robot` until `stop` is set."""
    bus.run_service("recorder", bus_config, lambda ctx: setup(ctx, config), stop)
