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
    palro/<robot>/takes/get          TakeRef        -> Demonstration
    palro/<robot>/takes/delete       TakeRef        -> TakeMeta
    palro/<robot>/takes/rename       RenameTake     -> TakeMeta
    palro/<robot>/takes/put          PutTake        -> TakeMeta

Threads. Zenoh callbacks only queue work: a state sample, or a query's job
with a Future the callback waits on. One worker thread owns the store and
the recording, so file writes never run on a zenoh thread and samples and
commands are handled in the order they came.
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
from palro_svc.errors import BadRequest, BusError, Conflict, PalroError
from palro_svc.bus.keys import RobotKeys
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


class Recorder:
    def __init__(self, session, keys: RobotKeys, config: RecorderConfig):
        self.session = session
        self.keys = keys
        self.config = config
        self.store = TakeStore(config.store_root(keys.robot), Quality(config.min_samples, config.gap_factor))
        self.refusals = bus.Refusals(log)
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
        self._robot = RobotClient(session, keys.robot, source="recorder")
        self._progress = bus.publisher(session, keys.recorder_progress, recorder_pb2.RecorderStatus, bus.STATUS)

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
            raise BusError(f"no joint state on {self.keys.state}: is the robot (palro sim) running?")
        model = self._robot.model(timeout=3.0)
        meta = recorder_pb2.TakeMeta(
            name=req.name, robot_id=model.robot_id or self.keys.robot, joint_names=model.names,
            created_ns=time.time_ns(), notes=req.notes, tags=req.tags, method=req.method,
            source=req.source, rate_hz=model.state_rate_hz,
        )
        self.store.begin(meta, topic=self.keys.state, overwrite=req.overwrite,
                         flush_period_s=self.config.flush_period_s)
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
            raise Conflict("not recording")
        self._recording = False
        self._drain_states()
        if req.discard:
            rec.discard()
            log.info("discarded %s (%d samples)", rec.name, rec.samples)
            return recorder_pb2.RecorderStatus(recording=False, name=rec.name, samples=rec.samples)
        return self._commit(rec)

    def _commit(self, rec, flags: tuple[str, ...] = ()) -> recorder_pb2.RecorderStatus:
        rec.meta.flags.extend(flags)
        elapsed = rec.elapsed_s
        meta = rec.commit()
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
        return recorder_pb2.TakeList(takes=self.store.list())

    def get(self, req: recorder_pb2.TakeRef) -> recorder_pb2.Take:
        return self.store.load(check_name(req.name))

    def delete(self, req: recorder_pb2.TakeRef) -> recorder_pb2.TakeMeta:
        meta = self.store.delete(check_name(req.name))
        log.info("deleted %s", req.name)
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
        rec.write(msg, recv_ns)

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
        rec.maybe_flush()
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

    def close(self) -> None:
        self._robot.close()
        self._progress.undeclare()
        self.store.close()


def run(bus_config: bus.BusConfig, config: RecorderConfig, stop: threading.Event) -> None:
    """Serve the recorder of `bus_config.robot` until `stop` is set."""
    keys = RobotKeys(bus_config.robot)
    with bus.open_session(bus_config) as session:
        rec = Recorder(session, keys, config)
        try:
            rec.store.recover()  # logs each take it brings back
            worker = threading.Thread(target=rec.work, name="recorder-worker", daemon=True)
            worker.start()
            h = rec.handler
            handles = [
                bus.subscribe(session, keys.state, robot_pb2.JointState, rec.on_state, rec.refusals),
                bus.serve(session, keys.recorder_start, recorder_pb2.StartRecording, h(rec.start), rec.refusals),
                bus.serve(session, keys.recorder_stop, recorder_pb2.StopRecording, h(rec.stop), rec.refusals),
                bus.serve(session, keys.recorder_status, common_pb2.Empty, h(rec.status), rec.refusals),
                bus.serve(session, keys.takes("list"), common_pb2.Empty, h(rec.list), rec.refusals),
                bus.serve(session, keys.takes("get"), recorder_pb2.TakeRef, h(rec.get), rec.refusals),
                bus.serve(session, keys.takes("delete"), recorder_pb2.TakeRef, h(rec.delete), rec.refusals),
                bus.serve(session, keys.takes("rename"), recorder_pb2.RenameTake, h(rec.rename), rec.refusals),
                bus.serve(session, keys.takes("put"), recorder_pb2.PutTake, h(rec.put), rec.refusals),
            ]
            handles.append(bus.watch_alive(session, keys.recorder_requester("*"), rec.on_requester))
            token = bus.declare_alive(session, keys.alive("recorder"))
            log.info("recorder for %s up: %d takes in %s", keys.robot, len(rec.store.names()), rec.store.root)
            stop.wait()
            token.undeclare()
            for handle in handles:
                handle.undeclare()
            rec._work.put(("quit",))
            worker.join(timeout=4.0)
        finally:
            rec.close()
        log.info("recorder stopping (%d refused messages)", rec.refusals.total)
