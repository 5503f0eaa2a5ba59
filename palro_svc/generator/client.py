"""Playing learned primitives on the robot and checking what it really did.

`play` asks the generator over the bus and follows its status to the end.
`play_and_compare` also records the robot's joint states through the
recorder while it plays, then measures, per primitive, the RMSE between the
angles the robot reached and the teacher take, and whether it stayed upright.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from palro.v1 import generator_pb2, robot_pb2
from palro_svc import bus
from palro_svc.errors import PalroError
from palro_svc.robot.posture import all_upright, tilt_known
from palro_svc.bus.keys import RobotKeys


@dataclass
class Timeline:
    """What the generator played when, and how the robot stood meanwhile.

    Times are the generator's own stamps (`segment_start_ns`), so a status
    that arrives late does not shift a primitive's window.
    """

    segments: list[tuple[int, str, int, str]] = field(default_factory=list)  # (start_ns, state, index, primitive)
    end_ns: int = 0
    robot: list[tuple[int, bool, float]] = field(default_factory=list)  # (stamp_ns, upright, tilt)

    def add(self, st: generator_pb2.GeneratorStatus) -> None:
        if st.segment_start_ns and (not self.segments or self.segments[-1][0] != st.segment_start_ns):
            self.segments.append((st.segment_start_ns, st.state, st.index, st.primitive))
        self.end_ns = max(self.end_ns, st.stamp_ns)

    @property
    def spans(self) -> dict[int, tuple[int, int, str]]:
        """index -> (start_ns, end_ns, primitive) of each primitive played."""
        out = {}
        segs = sorted(self.segments)
        for k, (start, state, index, name) in enumerate(segs):
            if state == "playing":
                end = segs[k + 1][0] if k + 1 < len(segs) else self.end_ns
                out[index] = (start, end, name)
        return out

    def _during(self, t0: int | None = None, t1: int | None = None) -> list[tuple[int, bool, float]]:
        t0 = t0 if t0 is not None else (min(s[0] for s in self.segments) if self.segments else 0)
        t1 = t1 if t1 is not None else (self.end_ns or 2**63)
        return [r for r in self.robot if t0 <= r[0] <= t1]

    @staticmethod
    def _verdict(rows) -> bool | None:
        # A robot without an IMU reports a NaN tilt: unknown, never "upright".
        return all_upright(up if tilt_known(tilt) else None for _, up, tilt in rows)

    def upright_between(self, t0: int, t1: int) -> bool | None:
        """Upright throughout [t0, t1]; None when the robot reported no tilt."""
        return self._verdict(self._during(t0, t1))

    @property
    def upright_always(self) -> bool | None:
        return self._verdict(self._during())

    @property
    def max_tilt(self) -> float:
        """rad; NaN when the robot reported no tilt."""
        return max((tilt for _, _, tilt in self._during() if tilt_known(tilt)), default=float("nan"))


class PlayCancelled(Exception):
    """`play` stopped waiting because its caller's cancel event was set."""


def play(session, robot: str, request: generator_pb2.PlayRequest, on_status=None,
         timeout: float | None = None,
         cancel: threading.Event | None = None) -> tuple[generator_pb2.PlayReply, Timeline]:
    """Start a play and wait for it to end; returns its reply and timeline.

    With `cancel`, setting it ends the wait within half a second
    (PlayCancelled); the motion itself goes on to its end on the generator.
    """
    keys = RobotKeys(robot)
    statuses: bus.Latest = bus.Latest()
    timeline = Timeline()
    reply_box: list = []

    def on_gen(st: generator_pb2.GeneratorStatus) -> None:
        statuses.offer(st)
        if reply_box and st.play_id == reply_box[0].play_id:
            timeline.add(st)

    def on_robot(st: robot_pb2.RobotStatus) -> None:
        timeline.robot.append((st.stamp_ns, st.upright, st.torso_tilt))

    subs = [
        bus.subscribe(session, keys.generator("status"), generator_pb2.GeneratorStatus, on_gen),
        bus.subscribe(session, keys.status, robot_pb2.RobotStatus, on_robot),
    ]
    try:
        reply = bus.call(session, keys.generator("play"), request, generator_pb2.PlayReply, timeout=60.0,
                         service="generator")
        reply_box.append(reply)
        deadline = time.monotonic() + (timeout or reply.duration_s * 3 + 30)
        while True:
            if cancel is not None and cancel.is_set():
                raise PlayCancelled(f"stopped waiting for play {reply.play_id}")
            st = statuses.wait(0.5)
            if st is None:
                st = bus.call(session, keys.generator("state"), generator_pb2.StopRequest(),
                              generator_pb2.GeneratorStatus, service="generator")
            if on_status is not None:
                on_status(st)
            if st.last_finished_id >= reply.play_id and st.play_id != reply.play_id:
                return reply, timeline
            if st.last_stopped_id >= reply.play_id and st.play_id != reply.play_id:
                raise PalroError(f"play {reply.play_id} was stopped before its end")
            if time.monotonic() > deadline:
                raise PalroError(f"play {reply.play_id} did not finish in time")
    except KeyboardInterrupt:
        bus.call(session, keys.generator("stop"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus,
                 service="generator")
        raise
    finally:
        for s in subs:
            s.undeclare()


@dataclass
class Tracking:
    primitive: str
    rmse_rad: float       # measured vs teacher, over the model's joints
    rmse_scaled: float
    upright: bool | None  # None: the robot reports no tilt
    steps: int


def play_and_compare(session, robot: str, request: generator_pb2.PlayRequest, name: str,
                     on_status=None) -> tuple[list[Tracking], Timeline]:
    """Play while the recorder records; compare each primitive with its teacher."""
    from palro_svc.recorder.client import TakesClient, RecorderClient
    from palro_svc.trainer.models import fetch_model, teacher_signal
    from palro_svc.rnnpb.data import resample

    rec = RecorderClient(session, robot)
    rec.start(name, method="keyframes", notes="recorded by palro act --compare", tags=["act"], overwrite=True)
    try:
        reply, timeline = play(session, robot, request, on_status)
        time.sleep(0.3)
    finally:
        rec.stop()
    take = TakesClient(session, robot).get(name)
    model = fetch_model(session, reply.model_id)
    stamps = take.stamps_ns.astype(np.int64)
    measured = take.joints(model.joint_names)
    sc = model.net.scaling
    out = []
    for index, (t0, t1, name) in sorted(timeline.spans.items()):
        prim = model.primitive(name)
        inside = (stamps >= t0) & (stamps <= t1)
        if inside.sum() < 10:
            continue
        seg = resample(stamps[inside], measured[inside], model.step_s)
        teacher = teacher_signal(session, model, prim)
        n = min(len(seg), len(teacher))
        err = seg[:n] - teacher[:n]
        out.append(Tracking(prim.name, float(np.sqrt(np.mean(err**2))),
                            float(np.sqrt(np.mean((sc.to_net(seg[:n]) - sc.to_net(teacher[:n])) ** 2))),
                            timeline.upright_between(t0, t1), n))
    return out, timeline
