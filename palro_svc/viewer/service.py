"""`palro view`: a live 3D view of one robot and of what it is learning, in a browser.

Read top to bottom:

1. The process serves rerun's web viewer (static files, `web_port`) and
   rerun's gRPC server (the data, `grpc_port`, at most `memory_limit` of it:
   the oldest is dropped first); `url()` is the address to open.
2. It joins the bus with subscriptions only (the `viewer` role of the secure
   profile: it reads and commands nothing) and declares `alive/viewer`.
   Zenoh callbacks only hand the newest message of each stream to a holder
   (`bus.Latest`), and events (rewards, utterances, trials) to a bounded queue.
3. One logging thread draws at most `rate_hz` times a second, and only what
   changed: the robot posed from `joints/state`, its targets as a ghost from
   `joints/target`, time series of the joints that move, text panels for the
   robot, the generator, the coordinator and the recorder, rewards and trial
   results on the timeline. The software rasteriser of a browser without a
   GPU falls behind beyond a few hundred transforms a second, hence the cap.
4. The robot's URDF comes from its description (`palro/<robot>/description`);
   until the robot answers, the view waits and draws the rest.

Nothing here publishes or serves anything but the liveliness token, so
killing the viewer or closing the browser changes nothing for the others;
when the router restarts, the zenoh client session reconnects by itself and
the subscriptions go on.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from palro.v1 import coordinator_pb2, generator_pb2, recorder_pb2, robot_pb2, voice_pb2
from palro_svc import bus, realtime
from palro_svc.bus.keys import RobotKeys
from palro_svc.errors import BadRequest, BusError, PalroError
from palro_svc.robot.client import RobotClient
from palro_svc.robot.node import MODE_NAMES
from palro_svc.viewer import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, default_host
from palro_svc.viewer import scene as sc

log = logging.getLogger("palro.viewer")

MAX_RATE_HZ = 30.0
# A state stream silent this long and then back is reported (router restart, robot restart).
GAP_S = 2.0
REPORT_S = 30.0  # how often the log says how fast the view follows
SUCCESS_WINDOW = 5  # trials in the running success rate (one run's Figure 5 (a))
GOOD, BAD = (80, 220, 120), (240, 80, 80)


@dataclass
class ViewerConfig:
    web_port: int = DEFAULT_WEB_PORT
    """the web viewer's HTTP port (the page)"""
    grpc_port: int = DEFAULT_GRPC_PORT
    """rerun's gRPC port (the data the page reads)"""
    host: str = ""
    """the name or address browsers use to reach this machine (default: its host name)"""
    rate_hz: float = MAX_RATE_HZ
    """how often the robot's pose is redrawn (the targets, plots and panels at a third of it)"""
    memory_limit: str = "256MiB"
    """what rerun's server keeps for browsers that connect later; the oldest data goes first"""
    save: Path | None = None
    """also write everything shown to this .rrd file"""

    def __post_init__(self):
        if not 1.0 <= self.rate_hz <= MAX_RATE_HZ:
            raise BadRequest(f"the view's rate must be within 1..{MAX_RATE_HZ:g} Hz: a browser without a GPU "
                             "cannot follow more")
        for port in (self.web_port, self.grpc_port):
            if not 0 < port < 65536:
                raise BadRequest(f"port {port} is not in 1..65535")
        if self.web_port == self.grpc_port:
            raise BadRequest("the web port and the gRPC port must differ")
        if self.save is not None and not Path(self.save).parent.is_dir():
            raise BadRequest(f"cannot save the view to {self.save}: no folder {Path(self.save).parent}")


class ViewerService:
    def __init__(self, session, robot: str, config: ViewerConfig, rec):
        self.session = session
        self.keys = RobotKeys(robot)
        self.config = config
        self.rec = rec
        self.robot = RobotClient(session, robot, source="viewer")
        self.scene: sc.RobotScene | None = None
        self.series: sc.JointSeries | None = None
        self.latest: dict[str, bus.Latest] = {}
        self.events: deque = deque(maxlen=1000)  # a burst beyond this drops the oldest
        self._texts: dict[str, str] = {}  # what each text panel shows now
        self._styled: set[str] = set()  # plot series given their colour and name
        self._trials: deque = deque(maxlen=SUCCESS_WINDOW)
        self._last_state_at = 0.0
        self.states_seen = 0
        self.poses_logged = 0
        self.frames = 0  # robot poses drawn (states that moved a joint)
        self._pb: dict[str, dict[str, list[float]]] = {}  # model id -> primitive -> PB
        self._pb_asked: set[str] = set()
        self._last_primitive = ""

    # -- the bus side: callbacks only hand over ---------------------------------
    def subscribe(self, ctx: bus.ServiceContext) -> None:
        k = self.keys
        for name, key, msg_type in (
            ("state", k.state, robot_pb2.JointState),
            ("target", k.target, robot_pb2.JointTarget),
            ("status", k.status, robot_pb2.RobotStatus),
            ("generator", k.generator("status"), generator_pb2.GeneratorStatus),
            ("coordinator", k.coordinator("step"), coordinator_pb2.StepStatus),
            ("recorder", k.recorder_progress, recorder_pb2.RecorderStatus),
        ):
            self.latest[name] = bus.Latest()
            ctx.subscribe(key, msg_type, self.latest[name].offer)
        for name, key, msg_type in (
            ("reward", k.reward, coordinator_pb2.Reward),
            ("trial", k.coordinator("trial"), coordinator_pb2.TrialResult),
            ("utterance", k.voice("utterance"), voice_pb2.Utterance),
            ("instruction", k.voice("instruction"), voice_pb2.Instruction),
        ):
            ctx.subscribe(key, msg_type, lambda msg, name=name: self.events.append((name, msg)))

    # -- the drawing side -----------------------------------------------------
    def _ensure_scene(self) -> bool:
        if self.scene is not None:
            return True
        try:
            model = self.robot.model(timeout=2.0)
        except BusError:
            return False
        self.scene = sc.RobotScene(self.rec, model.urdf, model.names)
        self.series = sc.JointSeries(self.rec, model.names)
        if self.scene.urdf_name != "palro":  # the layout hides the collision shapes by the URDF's name
            self.rec.send_blueprint(sc.live_blueprint(self.keys.robot, self.scene.urdf_name))
        log.info("drawing robot %s (%s, %d joints)", self.keys.robot, model.backend or "?", len(model.names))
        return True

    def run_logger(self, stop: threading.Event) -> None:
        period = 1.0 / self.config.rate_hz
        tick = 0
        next_scene_try = 0.0
        report_at, drawn_before = time.monotonic() + REPORT_S, 0
        while not stop.is_set():
            t0 = time.monotonic()
            if t0 >= report_at:  # what the view follows, for the log and bench/bench_viewer.py
                log.info("drew %.1f robot poses/s over the last %.0f s (%d joint transforms)",
                         (self.frames - drawn_before) / REPORT_S, REPORT_S, self.poses_logged)
                report_at, drawn_before = t0 + REPORT_S, self.frames
            if self.scene is None and t0 >= next_scene_try:
                if not self._ensure_scene():
                    next_scene_try = t0 + 1.0
            try:
                self._draw_state()
                if tick % 3 == 0:
                    self._draw_target()
                    self._draw_panels()
                    self._draw_events()
            except PalroError as exc:
                log.warning("%s", exc)
            except Exception:  # a drawing bug must not end the view
                log.exception("drawing failed")
            tick += 1
            stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def _draw_state(self) -> None:
        msg = self.latest["state"].take()
        if msg is None:
            return
        now = time.monotonic()
        if self._last_state_at and now - self._last_state_at > GAP_S:
            log.info("state stream of %s resumed after %.1f s", self.keys.robot, now - self._last_state_at)
        if not self._last_state_at:
            log.info("state stream of %s: following", self.keys.robot)
        self._last_state_at = now
        self.states_seen += 1
        if self.scene is None:
            return
        sc.set_time(self.rec, msg.stamp_ns or time.time_ns())
        moved = self.scene.pose("robot", msg.position)
        self.poses_logged += moved
        self.frames += moved > 0
        if self.latest["target"].count == 0:
            # No target yet: the ghost hides inside the robot rather than
            # standing in the URDF's zero pose as if it were a target.
            self.scene.pose("target", msg.position)
        self.series.log("state", msg.stamp_ns * 1e-9, msg.position)

    def _draw_target(self) -> None:
        msg = self.latest["target"].take()
        if msg is None or self.scene is None:
            return
        sc.set_time(self.rec, msg.stamp_ns or time.time_ns())
        self.scene.pose("target", msg.position)
        self.series.log("target", msg.stamp_ns * 1e-9, msg.position)

    def _text(self, path: str, markdown: str) -> None:
        if self._texts.get(path) != markdown:  # only what changed
            self._texts[path] = markdown
            sc.text(self.rec, path, markdown)

    def _draw_panels(self) -> None:
        if (st := self.latest["status"].take()) is not None:
            sc.set_time(self.rec, st.stamp_ns or time.time_ns())
            self._text("status/robot", robot_markdown(st))
        if (g := self.latest["generator"].take()) is not None:
            sc.set_time(self.rec, g.stamp_ns or time.time_ns())
            self._text("status/generator", generator_markdown(g, self._pb_of(g.model_id, g.primitive)))
            if g.state == "playing" and g.primitive and g.primitive != self._last_primitive:
                sc.event(self.rec, f"playing {g.primitive} ({g.index + 1}/{g.count}), r = {g.teacher_ratio:g}")
            self._last_primitive = g.primitive if g.state == "playing" else ""
        if (c := self.latest["coordinator"].take()) is not None:
            sc.set_time(self.rec, c.stamp_ns or time.time_ns())
            self._text("status/coordinator", coordinator_markdown(c))
        if (r := self.latest["recorder"].take()) is not None:
            self._text("status/recorder", recorder_markdown(r))

    def _draw_events(self) -> None:
        while self.events:
            kind, msg = self.events.popleft()
            stamp = getattr(msg, "stamp_ns", 0) or time.time_ns()
            sc.set_time(self.rec, stamp)
            if kind == "reward":
                good = msg.value > 0
                path = "learning/reward_good" if good else "learning/reward_bad"
                if path not in self._styled:
                    sc.style_points(self.rec, path, GOOD if good else BAD, "good" if good else "bad")
                    self._styled.add(path)
                sc.scalar(self.rec, path, msg.value)
                words = f" '{msg.utterance}'" if msg.utterance else ""
                sc.event(self.rec, f"reward {msg.value:+g} ({'good' if good else 'bad'}) from {msg.source or '?'}"
                                   f"{words}" + (f", trial {msg.trial} step {msg.step + 1}" if msg.HasField("trial")
                                                 and msg.HasField("step") else ""),
                         "INFO" if good else "WARN")
            elif kind == "trial":
                self._trials.append(1.0 if msg.success else 0.0)
                if "learning/success_rate" not in self._styled:
                    sc.style_line(self.rec, "learning/success_rate", (250, 200, 60),
                                  f"success rate, last {SUCCESS_WINDOW} trials")
                    sc.style_points(self.rec, "learning/trial_success", (250, 200, 60), "trial success (1) / not (0)",
                                    4.0)
                    self._styled.add("learning/success_rate")
                sc.scalar(self.rec, "learning/trial_success", 1.0 if msg.success else 0.0)
                sc.scalar(self.rec, "learning/success_rate", sum(self._trials) / len(self._trials))
                sc.event(self.rec, f"trial {msg.trial} of {msg.task}: {'success' if msg.success else 'no success'}; "
                                   f"played {' '.join(msg.played)}", "INFO" if msg.success else "WARN")
            elif kind == "utterance":
                if msg.accepted:
                    sc.event(self.rec, f"heard '{msg.text}' ({msg.kind}, confidence {msg.confidence:.2f})")
                else:
                    sc.event(self.rec, f"not taken: '{msg.heard}' ({msg.reason or 'rejected'}, "
                                       f"confidence {msg.confidence:.2f})", "DEBUG")
            elif kind == "instruction":
                sc.event(self.rec, f"instruction '{msg.text}' (heard '{msg.heard}', {msg.source})")

    def _pb_of(self, model_id: str, primitive: str) -> list[float] | None:
        """The primitive's PB vector, from the model's info; fetched once per
        model on a thread of its own, so a slow trainer never stalls the view."""
        if not model_id:
            return None
        if model_id not in self._pb_asked:
            self._pb_asked.add(model_id)

            def fetch():
                from palro_svc.trainer.models import model_info

                try:
                    info = model_info(self.session, model_id)
                    self._pb[model_id] = {p.name: list(p.pb) for p in info.primitives}
                except PalroError as exc:
                    log.info("no PB vectors for model %s: %s", model_id, exc)

            threading.Thread(target=fetch, name="viewer-model-info", daemon=True).start()
        return self._pb.get(model_id, {}).get(primitive)


# -- the text panels (markdown) ----------------------------------------------------


def _yes(flag: bool) -> str:
    return "yes" if flag else "**no**"


def _lines(lines: list[str]) -> str:
    """Markdown keeps line breaks only as a list."""
    return "\n".join(f"- {line}" for line in lines if line)


def robot_markdown(st: robot_pb2.RobotStatus) -> str:
    return _lines([
        f"**mode** {MODE_NAMES.get(st.mode, '?')}" + (" (watchdog holding)" if st.watchdog_holding else ""),
        f"**upright** {_yes(st.upright)} (tilt {st.torso_tilt:.2f} rad)",
        f"**targets** {st.targets_accepted} accepted, {st.targets_rejected} rejected, {st.targets_clamped} clamped",
        f"**last from** {st.last_target_source or '—'}",
        f"**target→motor** p50 {st.target_latency_p50_us / 1000:.1f} ms, p99 {st.target_latency_p99_us / 1000:.1f} ms",
        f"**sim time** {st.sim_time:.1f} s (×{st.realtime_factor:.2f})",
    ] + ([f"**last refused** {st.last_rejection}"] if st.last_rejection else []))


def generator_markdown(g: generator_pb2.GeneratorStatus, pb: list[float] | None = None) -> str:
    if g.state in ("", "idle"):
        return f"**idle** ({g.targets_sent} targets sent)"
    lines = [
        f"**{g.state}** {g.primitive or '—'} ({g.index + 1}/{g.count}), step {g.step}/{g.steps}",
        f"**r** = {g.teacher_ratio:g}, model {g.model_id}",
        f"**PB** ({', '.join(f'{v:.3f}' for v in pb)})" if pb else "**PB** —",
        f"**progress** {100 * g.progress:.0f} %, {g.stream_rate_hz:.0f} Hz, {g.queued} queued",
    ]
    if g.tag:
        lines.append(f"**tag** {g.tag}")
    return _lines(lines)


def coordinator_markdown(c: coordinator_pb2.StepStatus) -> str:
    if not c.task:
        return "no task"
    lines = [
        f"**{c.mode or 'learn'}** {c.task} ({c.phase}), model {c.model_id}",
        f"**trial** {c.trial}, step {c.step + 1}/{c.length}; {c.successes} successes in {c.trials_done} trials"
        f" (streak {c.success_streak})",
        f"**state** {c.state}: chose {c.primitive or '—'}" + (" (explored)" if c.explored else " (greedy)"),
        f"**played** {' '.join(c.played) or '—'}",
    ]
    if c.actions and len(c.q) == len(c.actions):
        best = max(range(len(c.q)), key=lambda i: c.q[i])
        lines.append("**Q(state, ·)** " + ", ".join(
            (f"**{a} {q:+.3f}**" if i == best else f"{a} {q:+.3f}") for i, (a, q) in enumerate(zip(c.actions, c.q))))
        lines.append(f"**greedy here** {c.actions[best]}")
    n = c.counters
    lines.append(f"**rewards** {n.applied} applied, {n.stale} stale, {n.duplicate} duplicate, {n.timeouts} timeouts")
    if c.message:
        lines.append(f"_{c.message}_")
    return _lines(lines)


def recorder_markdown(r: recorder_pb2.RecorderStatus) -> str:
    if r.recording:
        return _lines([f"**recording** {r.name}", f"{r.elapsed_s:.1f} s, {r.samples} samples"])
    last = f"; last take {r.last.name} ({r.last.duration_s:.1f} s)" if r.last.name else ""
    return f"**not recording**{last}"


# -- the process ----------------------------------------------------------------------


def run(bus_config: bus.BusConfig, config: ViewerConfig, stop: threading.Event,
        on_url: Callable[[str, str], None] | None = None) -> None:
    """Serve the view of `bus_config.robot` until `stop` is set. `on_url(url,
    local_url)` is told the address to open, as soon as the page is served."""
    # A launcher's nicer priority taken before rerun's threads start: docs/realtime.md.
    realtime.apply_env()
    keys = RobotKeys(bus_config.robot)
    rec = sc.new_recording("palro_view")
    server = sc.Server(rec, config.grpc_port, config.web_port, config.memory_limit,
                       sc.live_blueprint(keys.robot), save=config.save)
    host = config.host or default_host()
    url, local = server.url(host), server.url("127.0.0.1")
    log.info("view of robot %s: open %s (on this machine: %s); rerun %s, keeps at most %s",
             keys.robot, url, local, sc.rerun_version(), config.memory_limit)
    if config.save is not None:
        log.info("saving the view to %s", config.save)
    if on_url is not None:
        on_url(url, local)
    seen: list[ViewerService] = []

    def setup(ctx: bus.ServiceContext) -> None:
        svc = ViewerService(ctx.session, keys.robot, config, rec)
        seen.append(svc)
        svc.subscribe(ctx)
        ctx.on_close(svc.robot.close)
        ctx.thread(svc.run_logger, ctx.stop, name="viewer-draw", join_s=5.0)

    try:
        bus.run_service("viewer", bus_config, setup, stop)
    finally:
        rec.flush()
        rec.disconnect()
        for svc in seen:
            log.info("%d states seen, %d joint poses drawn", svc.states_seen, svc.poses_logged)
