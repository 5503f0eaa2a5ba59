"""`palro generator`: learned primitives become a stream of joint targets.

Read top to bottom:

1. `palro/<robot>/generator/play` (worker thread) checks the request, gets
   the model over the bus (by id or `latest`), and rolls the network out for
   each primitive from the primitive's start pose with teacher ratio r
   (eq. (7); r > 0 fetches the teacher take from the recorder). That is the
   expensive part, done before the motion starts.
2. The streaming thread starts a motion from where the robot is (its last
   commanded target while a motion plays, else the measured pose): a
   minimum-jerk transition to each primitive's start, the primitive's 0.1 s
   steps interpolated to the stream rate (50 Hz default, up to 1 kHz), joints
   the model does not drive held where they were.
3. Every target goes through the same SafetyFilter as the robot's (limits,
   velocity) before it is published on `palro/<robot>/joints/target`.
4. `stop` ends the motion at once and puts the robot in `hold`; a new `play`
   replaces the current motion or queues behind it. Status is published on
   `palro/<robot>/generator/status`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from palro.v1 import generator_pb2
from palro_svc import bus, realtime
from palro_svc.robot import motion
from palro_svc.errors import BadRequest, BusError, PalroError
from palro_svc.trainer.models import LoadedModel, ModelCache, teacher_signal
from palro_svc.robot.client import RobotClient
from palro_svc.robot.safety import SafetyFilter

log = logging.getLogger("palro.generator")

MAX_RATE_HZ = 1000.0
MAX_RAW_STEPS = 600  # a minute at the network's 0.1 s step
# A play request's bounds: primitives in one play (the rollouts are done
# before the motion starts, on the request's thread), characters of one
# primitive reference, and of the tag (published in every status).
MAX_PRIMITIVES = 100
MAX_REF_CHARS = 128
MAX_TAG_CHARS = 256


@dataclass
class GeneratorConfig:
    rate_hz: float = 50.0
    status_hz: float = 10.0

    def __post_init__(self):
        if not 1.0 <= self.rate_hz <= MAX_RATE_HZ:
            raise BadRequest(f"stream rate must be within 1..{MAX_RATE_HZ:g} Hz")


@dataclass
class Piece:
    """One primitive of a play request, rolled out (radians, model joints)."""

    name: str
    keys: np.ndarray  # (T, J) at the network step


@dataclass
class Play:
    play_id: int
    model: LoadedModel
    pieces: list[Piece]
    r: float
    tag: str
    step_s: float
    duration_s: float = 0.0


@dataclass
class Segment:
    poses: np.ndarray  # (M, 20) at the stream rate
    label: str  # primitive name, or "transition"
    index: int  # position of its primitive in the play
    steps: int  # network steps of the primitive (0 for transitions)


@dataclass
class _Now:
    """What the streaming thread is doing, for the status."""

    play: Play | None = None
    segments: deque = field(default_factory=deque)
    segment: Segment | None = None
    i: int = 0
    total: int = 1
    done: int = 0
    segment_start_ns: int = 0


class GeneratorService:
    def __init__(self, ctx: bus.ServiceContext, config: GeneratorConfig):
        self.session = session = ctx.session
        self.config = config
        self.keys = ctx.keys
        self.robot = RobotClient(session, ctx.robot, source="generator")
        self.models = ModelCache(session)
        self.refusals = ctx.refusals
        self._lock = threading.Lock()
        self._queue: deque[Play] = deque()
        self._wake = threading.Event()
        self._stop_now = False
        self._next_id = 1
        self._now = _Now()
        self.sent = 0
        self.last_finished = 0
        self.last_stopped = 0
        self._rate_window: deque[float] = deque(maxlen=2000)
        self._status_pub = ctx.publisher(self.keys.generator("status"), generator_pb2.GeneratorStatus, bus.STATUS)
        self._filter: SafetyFilter | None = None
        self._segment_changed = False

    # -- requests ----------------------------------------------------------
    def handle_play(self, req: generator_pb2.PlayRequest) -> generator_pb2.PlayReply:
        r = req.teacher_ratio
        if not (math.isfinite(r) and 0.0 <= r <= 1.0):
            raise BadRequest(f"teacher ratio r={r:g} is outside [0, 1]")
        if bool(req.primitives) == bool(req.pb):
            raise BadRequest("give either primitives (names or 1-based numbers) or a raw PB vector")
        if len(req.primitives) > MAX_PRIMITIVES:
            raise BadRequest(f"{len(req.primitives)} primitives in one play: at most {MAX_PRIMITIVES}")
        for ref in req.primitives:
            if not 1 <= len(ref) <= MAX_REF_CHARS:
                raise BadRequest(f"a primitive is a name or a 1-based number of 1-{MAX_REF_CHARS} characters, "
                                 f"got {len(ref)}")
        if len(req.tag) > MAX_TAG_CHARS:
            raise BadRequest(f"a tag has at most {MAX_TAG_CHARS} characters, got {len(req.tag)}")
        model = self.models.get(req.model_id)
        step_s = model.step_s
        pieces: list[Piece] = []
        if req.pb:
            P = model.net.cfg.n_pb
            pb = np.asarray(req.pb, dtype=float)
            if pb.shape != (P,):
                raise BadRequest(f"a PB vector for model {model.model_id} has {P} values, got {len(req.pb)}")
            if not np.all(np.isfinite(pb)):
                raise BadRequest(f"a PB vector must be finite numbers, got {', '.join(f'{v:g}' for v in req.pb)}")
            if r > 0:
                raise BadRequest("a raw PB vector has no teacher signal: use r = 0")
            steps = req.steps or int(np.mean([p.steps for p in model.info.primitives]))
            if not 2 <= steps <= MAX_RAW_STEPS:
                raise BadRequest(f"steps must be within 2..{MAX_RAW_STEPS}")
            start = self._current_pose(model)
            pieces.append(Piece("pb(" + ",".join(f"{v:.3f}" for v in pb) + ")", model.generate(pb, start, steps)))
        else:
            for ref in req.primitives:
                if ref not in model.primitives and ref.isdigit() and not ref.isascii():
                    # "²" is a digit to str.isdigit but no number: not a 1-based index.
                    raise BadRequest(f"primitive {ref!r} is neither a name of model {model.model_id} "
                                     "nor a 1-based number (0-9)")
                prim = model.primitive(ref)
                steps = prim.steps
                teacher = None
                if r > 0:
                    teacher = teacher_signal(self.session, model, prim)
                    steps = min(steps, len(teacher))
                keys = model.generate(np.asarray(prim.pb), np.asarray(prim.start), steps, r=r, teacher_raw=teacher)
                pieces.append(Piece(prim.name, keys))
        if any(not np.all(np.isfinite(p.keys)) for p in pieces):
            raise PalroError("the network produced NaN/Inf: refusing to play it")
        with self._lock:
            play = Play(self._next_id, model, pieces, r, req.tag, step_s)
            self._next_id += 1
            play.duration_s = sum((len(p.keys) - 1) * step_s for p in pieces)
            if not req.queue:
                if self._now.play is not None:
                    self.last_stopped = self._now.play.play_id
                self._stop_now = True
                self._queue.clear()
            # Motions that will play before this one (a play being stopped is not one).
            playing = self._now.play is not None and not self._stop_now
            ahead = len(self._queue) + (1 if playing else 0)
            self._queue.append(play)
        self._wake.set()
        log.info("play %d: %s (r=%g, model %s)", play.play_id, ", ".join(p.name for p in pieces), r, model.model_id)
        return generator_pb2.PlayReply(play_id=play.play_id, model_id=model.model_id,
                                       primitives=[p.name for p in pieces], duration_s=play.duration_s,
                                       queued_behind=ahead)

    def handle_stop(self, _req) -> generator_pb2.GeneratorStatus:
        with self._lock:
            if self._now.play is not None:
                self.last_stopped = self._now.play.play_id
            for p in self._queue:
                self.last_stopped = max(self.last_stopped, p.play_id)
            self._queue.clear()
            self._stop_now = True
        self._wake.set()
        # The robot holds its commanded pose at once, not after the watchdog.
        try:
            self.robot.mode("hold")
        except PalroError as exc:
            log.warning("could not put the robot in hold: %s", exc)
        return self.status()

    def handle_state(self, _req) -> generator_pb2.GeneratorStatus:
        return self.status()

    def _current_pose(self, model: LoadedModel | None = None) -> np.ndarray:
        """Full pose to start from: the last target while streaming, else measured."""
        if self._filter is not None and self._now.play is not None:
            full = self._filter.command.copy()
        else:
            full = np.array(self.robot.wait_state().position)
        if model is None:
            return full
        return full[self.robot.model().indices(model.joint_names)]

    # -- status ------------------------------------------------------------
    def status(self) -> generator_pb2.GeneratorStatus:
        with self._lock:
            now = self._now
            play, seg = now.play, now.segment
            st = generator_pb2.GeneratorStatus(
                state="idle" if play is None else ("playing" if seg and seg.label != "transition" else "transition"),
                queued=len(self._queue), targets_sent=self.sent, last_finished_id=self.last_finished,
                last_stopped_id=self.last_stopped, stream_rate_hz=self._measured_rate(),
                stamp_ns=time.time_ns(), segment_start_ns=now.segment_start_ns,
            )
            if play is not None:
                st.play_id, st.model_id, st.tag, st.teacher_ratio = play.play_id, play.model.model_id, play.tag, play.r
                st.count = len(play.pieces)
                st.progress = min(1.0, now.done / max(now.total, 1))
                if seg is not None:
                    st.index = seg.index
                    st.primitive = play.pieces[seg.index].name
                    st.steps = seg.steps
                    st.step = int(now.i * (seg.steps - 1) / max(len(seg.poses) - 1, 1)) if seg.steps else 0
        return st

    def _measured_rate(self) -> float:
        w = self._rate_window
        if len(w) < 2 or time.monotonic() - w[-1] > 0.5:
            return 0.0
        recent = [t for t in w if t > w[-1] - 1.0]
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-6) if len(recent) > 1 else 0.0

    # -- planning (streaming thread) ------------------------------------------
    def _plan(self, play: Play, base: np.ndarray) -> deque:
        """Segments at the stream rate from the full pose `base`."""
        robot = self.robot.model()
        cols = robot.indices(play.model.joint_names)
        rate = self.config.rate_hz
        segments: deque = deque()
        prev = base
        for k, piece in enumerate(play.pieces):
            full = np.repeat(base[None], len(piece.keys), 0)
            full[:, cols] = piece.keys
            full = np.clip(full, robot.lower, robot.upper)
            dur = motion.transition_duration(prev, full[0], robot.max_velocity)
            segments.append(Segment(motion.transition(prev, full[0], rate, dur), "transition", k, 0))
            segments.append(Segment(motion.interpolate(full, play.step_s, rate)[1:], piece.name, k, len(piece.keys)))
            prev = full[-1]
        return segments

    # -- the stream ----------------------------------------------------------
    def run_stream(self, stop: threading.Event) -> None:
        model = self.robot.model(timeout=30)
        self._filter = SafetyFilter(model.lower, model.upper, model.max_velocity)
        period = 1.0 / self.config.rate_hz
        status_every = max(1, round(self.config.rate_hz / self.config.status_hz))
        last_status = 0.0
        tick = 0
        t0 = time.monotonic()
        while not stop.is_set():
            with self._lock:
                stop_now, self._stop_now = self._stop_now, False
                if stop_now and self._now.play is not None:
                    log.info("play %d stopped", self._now.play.play_id)
                    self._now = _Now()
                starting = self._now.play is None and bool(self._queue)
                if starting:
                    play = self._queue.popleft()
                    self._now = _Now(play=play)  # current from now on, for queue counts
            if starting:
                self._start(play, streaming=False)
                tick, t0 = 0, time.monotonic()  # a fresh schedule: no burst of catch-up
            if self._now.play is None:
                now = time.monotonic()
                if now - last_status >= 1.0 / self.config.status_hz:
                    self._status_pub.put(self.status())
                    last_status = now
                self._wake.wait(0.05)
                self._wake.clear()
                continue
            pose = self._advance()
            if self._segment_changed:
                # Followers (act --compare) time the primitives by these.
                self._segment_changed = False
                self._status_pub.put(self.status())
            if pose is not None:
                self._filter.set_goal(pose)
                self.robot.send_target(self._filter.step(period))
                self.sent += 1
                self._rate_window.append(time.monotonic())
            tick += 1
            if tick % status_every == 0:
                self._status_pub.put(self.status())
            delay = t0 + tick * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:  # badly late (machine stalled): re-anchor instead of bursting
                tick, t0 = 0, time.monotonic()

    def _start(self, play: Play, streaming: bool) -> None:
        """Plan `play` from the last target (`streaming`) or the measured pose."""
        try:
            self.robot.mode("follow")
            base = self._filter.command.copy() if streaming else np.array(self.robot.wait_state().position)
        except PalroError as exc:
            log.error("play %d cannot start: %s", play.play_id, exc)
            with self._lock:
                self.last_stopped = play.play_id
                self._now = _Now()
            return
        if not streaming:
            self._filter.reset(base)
        segments = self._plan(play, base)
        with self._lock:
            self._now = _Now(play=play, segments=segments, total=sum(len(s.poses) for s in segments))
        self._status_pub.put(self.status())

    def _advance(self) -> np.ndarray | None:
        """The next pose of the current play, moving on to the next segment
        or the next queued play when one ends."""
        with self._lock:
            now = self._now
            while now.segment is None or now.i >= len(now.segment.poses):
                if not now.segments:
                    finished = now.play
                    self.last_finished = finished.play_id
                    self._now = _Now()
                    follow_on = self._queue.popleft() if self._queue else None
                    if follow_on is not None:
                        self._now = _Now(play=follow_on)
                    break
                now.segment, now.i = now.segments.popleft(), 0
                now.segment_start_ns = time.time_ns()
                self._segment_changed = True
            else:
                pose = now.segment.poses[now.i]
                now.i += 1
                now.done += 1
                return pose
        log.info("play %d finished", finished.play_id)
        if follow_on is not None:
            # Carry on from where this play ended: the filter still holds it.
            self._start(follow_on, streaming=True)
            return self._advance() if self._now.play is not None else None
        try:
            self.robot.mode("hold")
        except PalroError as exc:
            log.warning("could not put the robot in hold: %s", exc)
        self._status_pub.put(self.status())
        return None


def setup(ctx: bus.ServiceContext, config: GeneratorConfig) -> bus.service.Body:
    svc = GeneratorService(ctx, config)
    ctx.on_close(svc.robot.close)
    k = ctx.keys
    ctx.serve(k.generator("play"), generator_pb2.PlayRequest, svc.handle_play, worker=True)
    ctx.serve(k.generator("stop"), generator_pb2.StopRequest, svc.handle_stop, worker=True)
    ctx.serve(k.generator("state"), generator_pb2.StopRequest, svc.handle_state)
    log.info("streaming at %.0f Hz", config.rate_hz)

    def stream(stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                svc.run_stream(stop)
            except BusError as exc:  # the robot is not up yet: wait for it
                log.warning("%s; retrying", exc)
                stop.wait(1.0)
    return stream


def run(bus_config: bus.BusConfig, config: GeneratorConfig, stop: threading.Event) -> None:
    # Torch's pools capped (and a launcher's priority) before any thread starts: docs/realtime.md.
    realtime.apply_env(torch_threads=True)
    bus.run_service("generator", bus_config, lambda ctx: setup(ctx, config), stop)
