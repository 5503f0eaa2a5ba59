"""The robot on the bus: the protocol side of the emulator and of any adapter.

`run(backend, bus, config)` serves one `RobotBackend` on the palro keys:

- publishes `JointState` on `palro/<robot>/joints/state` (100 Hz) and
  `RobotStatus` on `palro/<robot>/status` (10 Hz);
- answers `palro/<robot>/description` and `palro/<robot>/mode/get` and `mode/set`, and
  `palro/<robot>/render` when the backend can render;
- in `follow`, tracks the newest `JointTarget` from
  `palro/<robot>/joints/target` through the SafetyFilter (limits and
  velocity), and holds the pose when targets stop for `watchdog_s` seconds;
- in `teach`, makes the joints compliant and keeps streaming states.

Everything that touches the backend holds one lock. A target is applied on
zenoh's thread the moment it arrives (the target-to-motor latency is then
the bus's, not a control period); every other request is handed over to the
control loop.

Timing (docs/realtime.md): nothing but stepping, applying and publishing
states runs on the control loop's thread. The description and the mode are
answered from replies built beforehand, the status is published by a thread
of its own, renders are drawn in another process. The node asks for a
real-time policy before its session opens, so its zenoh threads inherit it
(`palro_svc.realtime`), the loop one level above them; each deadline the loop
wakes up for is timed on the robot's monotonic clock, and one missed by more
than `overrun_s` is an overrun, reported in the status.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import sys
import threading
import time
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np

from palro.v1 import common_pb2, robot_pb2
from palro_svc import bus, realtime
from palro_svc.robot.backend import RobotBackend
from palro_svc.errors import BadRequest, Busy
from palro_svc.bus.keys import RobotKeys
from palro_svc.robot.safety import SafetyFilter, TargetRejected, validate_target

log = logging.getLogger("palro.robot")

MODE_NAMES = {
    robot_pb2.MODE_HOLD: "hold",
    robot_pb2.MODE_FOLLOW: "follow",
    robot_pb2.MODE_TEACH: "teach",
}
MODE_BY_NAME = {v: k for k, v in MODE_NAMES.items()}

# Latency statistics count only ages in [0, MAX_LATENCY_S): one target with a
# bogus stamp (a sender's clock years off) must not poison p99.
MAX_LATENCY_S = 10.0
# Rule 5 orders one sender's targets by stamp only when the stamp is this
# close to the robot's clock; a sender with a wrong clock is ordered by seq.
ORDER_WINDOW_S = 60.0
# Senders whose order the node remembers (oldest forgotten first).
MAX_SOURCES = 256
# Renders: at most this many pixels a side; one at a time, and the next may
# start only after a pause as long as the last render took (capped).
MAX_RENDER = (1920, 1080)
RENDER_PAUSE_MAX_S = 0.5
# The control loop's wake-ups whose lateness the status summarises (p99 and
# worst): 340 per second at 240 Hz physics and 100 Hz states, so ~3 s.
LATE_WINDOW = 1000
# The window over which the node's CPU use is checked against rt_max_cpu, s.
RT_CPU_WINDOW_S = 3.0


@dataclass
class NodeConfig:
    state_rate_hz: float = 100.0
    status_rate_hz: float = 10.0
    # Follow mode holds the pose when no target came for this long (robot time).
    watchdog_s: float = 0.25
    # Robot seconds per wall second; 0 runs a simulated robot unpaced.
    speed: float = 1.0
    # Control period for backends without a physics step (hardware), Hz.
    control_hz: float = 200.0
    # The entry of bus.SERVICES it runs as: its ACL role and liveliness name
    # (an emulator and a hardware adapter are the same service to the bus).
    service: str = "sim"
    initial_mode: str = "hold"
    # Stop after this much robot time (0: run until stopped); for benchmarks.
    duration_s: float = 0.0
    # Real-time priority (SCHED_FIFO, 1..99) asked for the node's threads, the
    # control loop one above (0: ask for none). Refused, the node says so and
    # asks for `fallback_nice` instead. Never asked for unpaced (speed 0): a
    # loop that never sleeps must not hold a core at real-time priority.
    rt_priority: int = realtime.ROBOT_RT_PRIORITY
    fallback_nice: int = realtime.ROBOT_FALLBACK_NICE
    # CPUs to pin the node to ("1", "0-1"; empty: wherever the OS likes).
    cpus: str = ""
    # A deadline of the loop (a physics step or a state) woken up for later
    # than this is an overrun (RobotStatus.loop_overruns), s.
    overrun_s: float = 0.002
    # A real-time policy is for a loop that sleeps between its deadlines: a
    # control loop that uses more than this share of one core (over
    # RT_CPU_WINDOW_S) would starve every normal process on it (a backend
    # polling its port, a peer process it waits for), so the node drops back
    # to the normal policy at `fallback_nice` and says so. The emulator's
    # loop uses ~0.2 of a core.
    rt_max_cpu: float = 0.5
    # The same for all the node's threads together. Higher: answering a flood
    # of queries is the node doing its job (20 clients asking as fast as
    # answered, 1300 queries/s, took the node to 0.51 of a core), but all of
    # its threads near a whole core is one of them spinning.
    rt_max_process_cpu: float = 0.9


class RobotNode:
    def __init__(self, backend: RobotBackend, keys: RobotKeys, config: NodeConfig):
        if config.speed < 0:
            raise ValueError("speed must be >= 0")
        if config.speed == 0 and not backend.simulated:
            raise ValueError("only a simulated robot can run unpaced")
        self.backend = backend
        self.keys = keys
        self.config = config
        model = backend.model
        self.n = model.n
        self.filter = SafetyFilter(model.lower, model.upper, model.max_velocity)
        self.dt = backend.physics_dt or 1.0 / config.control_hz
        self.mode = MODE_BY_NAME[config.initial_mode]
        self.refusals = bus.Refusals(log)
        self._work: queue.SimpleQueue = queue.SimpleQueue()
        # Everything that touches the backend or the filter holds this lock:
        # the control loop, and zenoh's thread applying a target on arrival.
        self._lock = threading.Lock()
        self._running = False
        self.t = 0.0  # robot time, s
        self.accepted = 0
        self.clamped = 0
        self.last_target_t = -1e9
        self.last_source = ""
        self.holding = False
        # Issue 26: estop latched until mode/set; the backend's faults as last seen.
        self.estopped = False
        self._faults: list = []
        self.faults_total, self.last_fault = 0, ""
        self._latency_us: deque[float] = deque(maxlen=2000)
        # Rule 5: source -> [stamp_ns, seq, robot time of the first and of
        # the last stale target since] of its newest applied target.
        self._order: dict[str, list] = {}
        self._render_lock = threading.Lock()
        # The control loop thread's CPU clock, set when it starts (the real-time guard reads it).
        self._loop_clock: int | None = None
        self._render_free_at = 0.0
        # Built once: a description query costs the loop's GIL nothing but
        # the serialisation (it was rebuilt per query: bench/results/load.md).
        self._description = self._build_description()
        # The loop's timing, on the robot's monotonic clock: overruns since
        # start and the lateness of the last LATE_WINDOW wake-ups, µs.
        self.overruns = 0
        self._late_us: deque[float] = deque(maxlen=LATE_WINDOW)
        # Times follow went to hold because targets stopped (not counting
        # the hold on entering follow).
        self.watchdog_holds = 0
        self._followed = False  # a target was accepted since follow was entered
        self.scheduling = "not asked"
        self._wall0 = 0.0
        self._state_seq = 0
        self._last_measured = None
        self._rtf = 0.0
        # Velocity budget of the current step already spent on targets that
        # were applied the moment they arrived.
        self._spent = 0.0

    # -- work handed over from zenoh threads --------------------------------
    def _on_loop(self, fn, timeout: float = 5.0):
        """Run `fn` on the control loop and wait for its result."""
        fut: Future = Future()
        self._work.put((fn, fut))
        try:
            return fut.result(timeout=timeout)
        except TimeoutError:
            raise Busy("the robot's control loop did not answer in time") from None

    def _run_work(self) -> None:
        while True:
            try:
                fn, fut = self._work.get_nowait()
            except queue.Empty:
                return
            try:
                fut.set_result(fn())
            except BaseException as exc:  # delivered to the waiting query
                fut.set_exception(exc)

    # -- queryables --------------------------------------------------------
    def _build_description(self) -> robot_pb2.RobotDescription:
        desc = self.backend.model.to_description()
        desc.robot_id = self.keys.robot
        desc.state_rate_hz = self.config.state_rate_hz
        return desc

    def _handle_description(self, _req) -> robot_pb2.RobotDescription:
        return self._description

    def _handle_mode_get(self, _req) -> robot_pb2.ModeReply:
        return robot_pb2.ModeReply(mode=self.mode, previous=self.mode)

    def _handle_mode_set(self, req: robot_pb2.ModeRequest) -> robot_pb2.ModeReply:
        if req.mode == robot_pb2.MODE_UNSPECIFIED:
            raise BadRequest("mode/set needs a mode (hold, follow or teach); read the mode on mode/get")
        if req.mode not in MODE_NAMES:
            raise BadRequest(f"unknown mode value {req.mode}")
        return self._on_loop(lambda: self._set_mode(req.mode))

    def _handle_render(self, req: robot_pb2.RenderRequest) -> robot_pb2.RenderReply:
        """On the render queryable's own thread, never the control loop's: a
        render takes up to a second of CPU, and control must not wait."""
        w = req.width or 640
        h = req.height or 480
        if not (16 <= w <= MAX_RENDER[0] and 16 <= h <= MAX_RENDER[1]):
            raise BadRequest(f"render size {w}x{h}: at least 16x16 and at most {MAX_RENDER[0]}x{MAX_RENDER[1]}")
        yaw = req.yaw if req.HasField("yaw") else 30.0
        pitch = req.pitch if req.HasField("pitch") else -15.0
        dist = req.distance or 1.0
        # The contract: a value out of range is bad_request, never internal.
        if not (math.isfinite(yaw) and math.isfinite(pitch)):
            raise BadRequest(f"render yaw {yaw} and pitch {pitch}: both must be finite degrees")
        if not (math.isfinite(dist) and dist > 0):
            raise BadRequest(f"render distance {dist}: a positive length in m")
        if not self.backend.supports("render_png"):
            self.backend.render_png(w, h, yaw, pitch, dist)  # raises Unsupported: "this robot has no renderer"
        if not self._render_lock.acquire(blocking=False):
            raise Busy("a render is in progress: one runs at a time")
        try:
            now = time.monotonic()
            if now < self._render_free_at:
                raise Busy(f"renders are rate-limited: try again in {self._render_free_at - now:.1f} s")
            png = self.backend.render_png(w, h, yaw, pitch, dist)
            done = time.monotonic()
            # A pause as long as the render took (at most RENDER_PAUSE_MAX_S):
            # back-to-back requests keep the renderer busy half the time at most.
            self._render_free_at = done + min(done - now, RENDER_PAUSE_MAX_S)
        finally:
            self._render_lock.release()
        return robot_pb2.RenderReply(png=png, width=w, height=h)

    def _on_guide(self, msg: robot_pb2.JointTarget) -> None:
        try:
            pose = validate_target(msg.position, self.n)
        except TargetRejected as exc:
            self.refusals.refuse(exc.reason, str(exc))
            return
        pose, _ = self.filter.clamp(pose)
        self._work.put((lambda: self.backend.set_guide(pose), Future()))

    # -- estop and faults (issue 26) ------------------------------------------
    def _handle_estop(self, _req) -> robot_pb2.RobotStatus:
        """On zenoh's thread, ahead of the control loop's queue: torque off
        now, latched until the operator sets a mode."""
        with self._lock:
            self.backend.estop()
            self.estopped = True
        log.warning("estop: every servo's torque off, until a mode is set")
        return self.status()

    def _release(self) -> None:
        """mode/set: recover the faults that need a person; end an estop where the limbs are now."""
        self.backend.clear_faults()
        if self.estopped:
            self.estopped = False
            self.filter.reset(self.backend.read().position)
            self.backend.set_compliant(False)
            if self.mode == robot_pb2.MODE_TEACH:
                self.backend.set_compliant(True)
            log.info("estop released: the servos hold where they are")

    def _watch_faults(self) -> bool:
        """True while a servo is faulted. Each change of the faults holds the
        pose measured then, so neither a fault nor its recovery makes a jump."""
        faults = self.backend.faults()
        if faults is not self._faults and faults != self._faults:
            new = [f for f in faults if (f.servo, f.kind) not in {(g.servo, g.kind) for g in self._faults}]
            if new:
                self.faults_total += len(new)
                self.last_fault = new[-1].message
            self._faults = faults
            self.filter.reset(self.backend.read().position)
        return bool(faults)

    # -- modes -------------------------------------------------------------
    def _set_mode(self, mode: int) -> robot_pb2.ModeReply:
        self._release()
        previous = self.mode
        if mode == previous:
            return robot_pb2.ModeReply(mode=mode, previous=previous)
        if previous == robot_pb2.MODE_TEACH:
            # Leave teach where the demonstrator left the limbs: no jump.
            self.filter.reset(self.backend.read().position)
            self.backend.set_compliant(False)
        if mode == robot_pb2.MODE_TEACH:
            self.backend.set_compliant(True)
        self.filter.hold()
        self.holding = mode == robot_pb2.MODE_FOLLOW
        self._followed = False
        if mode == robot_pb2.MODE_FOLLOW:
            self._latency_us.clear()  # the statistics describe this follow session's targets
        self.mode = mode
        log.info("mode %s -> %s", MODE_NAMES.get(previous), MODE_NAMES[mode])
        return robot_pb2.ModeReply(mode=mode, previous=previous)

    # -- control -----------------------------------------------------------
    def _accept_target(self, msg: robot_pb2.JointTarget) -> bool:
        try:
            goal = validate_target(msg.position, self.n)
        except TargetRejected as exc:
            self.refusals.refuse(exc.reason, f"{exc} (source {msg.source or '?'})")
            return False
        now_ns = time.time_ns()
        if self._stale(msg, now_ns):
            return False
        if self.filter.set_goal(goal):
            self.clamped += 1
        self.accepted += 1
        self.last_target_t = self.t
        self.last_source = msg.source
        self.holding = False
        self._followed = True
        if msg.stamp_ns:
            age_s = (now_ns - msg.stamp_ns) / 1e9
            if 0.0 <= age_s < MAX_LATENCY_S:
                self._latency_us.append(age_s * 1e6)
        return True

    def _stale(self, msg: robot_pb2.JointTarget, now_ns: int) -> bool:
        """Rule 5, the newest target wins: a target of one sender (`source`)
        that arrives after a newer one of the same sender is dropped and
        counted. Newer = a later stamp, or the same stamp and a greater seq;
        a stamp far off the robot's clock is ignored (ordered by seq alone),
        a seq of 1 again with no usable stamp is a sender's restart. A sender
        whose every target has been stale for the watchdog time has had its
        clock stepped back (a late straggler is one target, and the sender's
        fresh ones keep arriving between): its order starts afresh, so the
        robot follows it again within the watchdog time."""
        stamp = msg.stamp_ns if abs(now_ns - msg.stamp_ns) < ORDER_WINDOW_S * 1e9 else 0
        seq = msg.seq
        if not stamp and not seq:
            return False  # an unordered sender: arrival order
        last = self._order.get(msg.source)
        if last is not None:
            last_stamp, last_seq, stale_since, stale_last = last
            if stamp and last_stamp:
                stale = stamp < last_stamp or (stamp == last_stamp and seq <= last_seq)
            else:
                stale = 1 < seq <= last_seq
            if stale:
                # A streak is stale targets arriving on and on; stragglers
                # apart by a silence as long as the watchdog time make none.
                if stale_since is None or self.t - stale_last > self.config.watchdog_s:
                    last[2] = stale_since = self.t
                last[3] = self.t
                if self.t - stale_since < self.config.watchdog_s:
                    older = "an older stamp_ns" if stamp and last_stamp and stamp < last_stamp else f"seq {seq}"
                    self.refusals.refuse("stale", f"target from {msg.source or '?'} is older than one already "
                                                  f"applied ({older} after seq {last_seq})")
                    return True
                log.warning("every target from %s has been stale for %.2f s: its clock or seq went back; "
                            "following it again from this one", msg.source or "?", self.t - stale_since)
        self._order.pop(msg.source, None)
        self._order[msg.source] = [stamp, seq, None, None]
        if len(self._order) > MAX_SOURCES:
            self._order.pop(next(iter(self._order)))
        return False

    def _control(self, budget: float) -> None:
        """Move the command by at most `budget` seconds of velocity limit."""
        faulted = self._watch_faults()
        if self.mode == robot_pb2.MODE_TEACH or self.estopped:
            return
        if faulted:
            self.filter.hold()  # the servos that answer hold; targets move nothing
        if self.mode == robot_pb2.MODE_FOLLOW and not self.holding:
            if self.t - self.last_target_t > self.config.watchdog_s:
                self.filter.hold()
                self.holding = True
                if self._followed:
                    self.watchdog_holds += 1
                log.info("no target for %.2fs: holding the pose", self.config.watchdog_s)
        self.backend.command(self.filter.step(budget))

    def _wall_of(self, robot_t: float) -> float:
        return self._wall0 + robot_t / self.config.speed

    def _on_target(self, msg: robot_pb2.JointTarget) -> None:
        """zenoh's thread: apply a target the moment it arrives, so the
        target-to-motor latency is not a control period."""
        with self._lock:
            if not self._running:
                return
            if self.mode != robot_pb2.MODE_FOLLOW:
                # Targets act only in follow; a malformed one is counted in
                # every mode, so a sender learns of its bug whatever the mode.
                try:
                    validate_target(msg.position, self.n)
                except TargetRejected as exc:
                    self.refusals.refuse(exc.reason, f"{exc} (source {msg.source or '?'})")
                return
            if not self._accept_target(msg):
                return
            if self.config.speed == 0:
                self._control(0.0)
                return
            # Spend the part of this step that has already passed, so the
            # velocity limit holds however targets and steps interleave.
            now_t = (time.monotonic() - self._wall0) * self.config.speed
            used = min(max(now_t - (self.t + self._spent), 0.0), self.dt - self._spent)
            self._control(used)
            self._spent += used

    def _wait_until(self, robot_t: float, stop: threading.Event) -> None:
        """Sleep until the wall time of `robot_t` (sub-millisecond); then
        time how late the loop woke up (an overrun past `overrun_s`)."""
        if self.config.speed == 0:
            return
        deadline = self._wall_of(robot_t)
        while not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                late = -left
                self._late_us.append(late * 1e6)
                if late > self.config.overrun_s:
                    self.overruns += 1
                return
            # Sleep coarse, then in short naps for the last 2 ms.
            time.sleep(left - 0.0005 if left > 0.002 else min(left, 0.0002))

    def _publish_state(self, pub_state) -> None:
        m = self.backend.read()
        self._last_measured = m
        self._state_seq += 1
        pub_state.put(
            robot_pb2.JointState(
                stamp_ns=time.time_ns(),
                seq=self._state_seq,
                position=m.position.tolist(),
                velocity=m.velocity.tolist(),
                effort=m.effort.tolist(),
            )
        )
        if self.mode == robot_pb2.MODE_TEACH:
            self.filter.reset(m.position)

    def status(self) -> robot_pb2.RobotStatus:
        m = self._last_measured
        tilt = float(m.torso_tilt) if m is not None else float("nan")
        upright = bool(np.isfinite(tilt) and tilt < self.backend.upright_threshold) if m else False
        # Copied under the lock (zenoh's thread appends to it), sorted outside.
        with self._lock:
            lat = list(self._latency_us)
        lat.sort()
        late = sorted(self._late_us.copy())  # one C call under the GIL: no mutation mid-copy
        return robot_pb2.RobotStatus(
            stamp_ns=time.time_ns(),
            mode=self.mode,
            torso_tilt=tilt,
            upright=upright,
            targets_accepted=self.accepted,
            targets_rejected=self.refusals.total,
            targets_clamped=self.clamped,
            watchdog_holding=self.holding and self.mode == robot_pb2.MODE_FOLLOW,
            last_rejection=self.refusals.last,
            sim_time=self.t,
            realtime_factor=self._rtf,
            last_target_source=self.last_source,
            target_latency_p50_us=lat[len(lat) // 2] if lat else 0.0,
            target_latency_p99_us=lat[min(len(lat) - 1, int(len(lat) * 0.99))] if lat else 0.0,
            loop_overruns=self.overruns,
            loop_late_p99_us=late[min(len(late) - 1, int(len(late) * 0.99))] if late else 0.0,
            loop_late_max_us=late[-1] if late else 0.0,
            watchdog_holds=self.watchdog_holds,
            scheduling=self.scheduling,
            faults=[robot_pb2.ServoFault(joint=f.joint, servo=f.servo, kind=f.kind, message=f.message,
                                         since_ns=f.since_ns) for f in self._faults],
            estopped=self.estopped, faults_total=self.faults_total, last_fault=self.last_fault,
        )

    # -- main loop ---------------------------------------------------------
    def declare(self, ctx: bus.ServiceContext) -> bus.service.Body:
        """The robot's keys (the service's setup); returns the control loop."""
        # A target handed over by zenoh's thread must not wait out Python's
        # default 5 ms GIL switch interval behind this loop.
        sys.setswitchinterval(0.0005)
        k = self.keys
        self.refusals = ctx.refusals
        pub_state = ctx.publisher(k.state, robot_pb2.JointState, bus.STATE)
        pub_status = ctx.publisher(k.status, robot_pb2.RobotStatus, bus.STATUS)
        ctx.subscribe(k.target, robot_pb2.JointTarget, self._on_target)
        ctx.serve(k.description, common_pb2.Empty, self._handle_description)
        # The contract: mode/get ignores its payload, whatever it is.
        ctx.serve(k.mode_get, None, self._handle_mode_get)
        ctx.serve(k.mode_set, robot_pb2.ModeRequest, self._handle_mode_set)
        ctx.serve(k.render, robot_pb2.RenderRequest, self._handle_render, worker=True)
        ctx.serve(k.estop, None, self._handle_estop)  # any payload: an estop is never refused
        if self.backend.supports("set_guide"):
            ctx.subscribe(k.teach_guide, robot_pb2.JointTarget, self._on_guide)
        # The status off the loop's path: building it sorts 3000 numbers.
        ctx.thread(self._publish_status, pub_status, ctx.stop, name="robot status")
        return lambda stop: self._loop(pub_state, stop)

    def _publish_status(self, pub_status, stop: threading.Event) -> None:
        """Every 1/status_rate_hz s of wall time, once the loop runs."""
        period = 1.0 / self.config.status_rate_hz
        rtf_wall, rtf_t = time.monotonic(), 0.0
        cpu_wall, cpu0, loop_cpu0 = rtf_wall, time.process_time(), None
        while not stop.wait(period):
            if not self._running:
                continue
            now, t = time.monotonic(), self.t
            if now > rtf_wall:
                self._rtf = (t - rtf_t) / (now - rtf_wall)
            rtf_wall, rtf_t = now, t
            if loop_cpu0 is None:
                cpu_wall, cpu0, loop_cpu0 = now, time.process_time(), self._loop_cpu()
            elif now - cpu_wall >= RT_CPU_WINDOW_S:
                cpu, loop_cpu = time.process_time(), self._loop_cpu()
                self._check_rt_cpu((loop_cpu - loop_cpu0) / (now - cpu_wall), (cpu - cpu0) / (now - cpu_wall))
                cpu_wall, cpu0, loop_cpu0 = now, cpu, loop_cpu
            pub_status.put(self.status())

    def _loop_cpu(self) -> float:
        """CPU seconds the control loop's thread has used (0 before it runs)."""
        return time.clock_gettime(self._loop_clock) if self._loop_clock is not None else 0.0

    def _check_rt_cpu(self, loop_cores: float, node_cores: float) -> None:
        if loop_cores > self.config.rt_max_cpu:
            what, cores, limit = "the control loop", loop_cores, self.config.rt_max_cpu
        elif node_cores > self.config.rt_max_process_cpu:
            what, cores, limit = "the node", node_cores, self.config.rt_max_process_cpu
        else:
            return
        if os.sched_getscheduler(0) not in (os.SCHED_FIFO, os.SCHED_RR):
            return
        got = realtime.drop_realtime(self.config.fallback_nice)
        self.scheduling = f"{got} (real-time dropped: {what} used {cores:.0%} of a core, more than {limit:.0%})"
        log.warning("%s used %.0f%% of a core at a real-time priority (more than %.0f%%: it would starve "
                    "the machine's other processes): back to %s", what, cores * 100, limit * 100, got)

    def _loop(self, pub_state, stop: threading.Event) -> None:
        k = self.keys
        if self.config.speed > 0 and os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            # One level above the node's other threads (zenoh's, the status'):
            # a deadline preempts a query being answered.
            try:
                os.sched_setparam(0, os.sched_param(os.sched_getparam(0).sched_priority + 1))
                self.scheduling = f"{realtime.current()} (the loop; the node's other threads one below)"
            except OSError as exc:
                log.warning("the control loop stays at its threads' priority: %s", exc)
        self._loop_clock = time.pthread_getcpuclockid(threading.get_ident())
        with self._lock:
            start = self.backend.read()
            self.filter.reset(start.position)
            if self.mode == robot_pb2.MODE_TEACH:
                self.backend.set_compliant(True)
            self._wall0 = time.monotonic()
            self._running = True
        state_period = 1.0 / self.config.state_rate_hz
        next_pub = 0.0
        n_pub = 0
        log.info(
            "robot %s up: %d joints, state %.0f Hz, step %.2f ms, speed %s",
            k.robot, self.n, self.config.state_rate_hz, self.dt * 1e3, self.config.speed or "unpaced",
        )
        try:
            while not stop.is_set():
                if self.config.duration_s and self.t >= self.config.duration_s:
                    break
                with self._lock:
                    self._run_work()
                next_step = self.t + self.dt
                if next_pub <= next_step - 1e-12:
                    # A state falls due before the next step: publish on time.
                    self._wait_until(next_pub, stop)
                    with self._lock:
                        self._publish_state(pub_state)
                        n_pub += 1
                        next_pub = n_pub * state_period
                    continue
                self._wait_until(next_step, stop)
                with self._lock:
                    self._control(max(self.dt - self._spent, 0.0))
                    self._spent = 0.0
                    self.backend.advance(self.dt)
                    self.t = next_step
        finally:
            with self._lock:
                self._running = False
            log.info(
                "robot %s stopping: %.1f s robot time, %d targets accepted, %d refused",
                k.robot, self.t, self.accepted, self.refusals.total,
            )


def run(backend: RobotBackend, bus_config: bus.BusConfig, config: NodeConfig, stop: threading.Event) -> None:
    """Serve `backend` on the bus until `stop` is set (or `duration_s` passes)."""
    node = RobotNode(backend, RobotKeys(bus_config.robot), config)
    # Before the session opens: zenoh's threads, started with it, inherit
    # the policy and the cores of the thread that opens it (this one).
    if config.cpus:
        realtime.pin(realtime.parse_cpus(config.cpus))
    if config.speed > 0:
        node.scheduling = str(realtime.request_realtime(config.rt_priority, config.fallback_nice))
    else:
        node.scheduling = f"{realtime.current()} (unpaced: no real-time policy asked)"
    bus.run_service(config.service, bus_config, node.declare, stop)
