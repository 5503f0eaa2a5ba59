"""Playing learned primitives on the robot and checking what it really did.

`play` asks the generator over the bus and follows its status to the end.
`play_and_compare` also records the robot's joint states through the
recorder while it plays, then measures, per primitive, the RMSE between the
angles the robot reached and the teacher demo, and whether it stayed upright.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from palro.v1 import generator_pb2, robot_pb2
from palro_svc import bus
from palro_svc.errors import BusError, PalroError
from palro_svc.keys import RobotKeys


@dataclass
class Timeline:
    """When each primitive of a play was being played (ns), from the status."""

    spans: dict[int, list[int]] = field(default_factory=dict)  # index -> [first_ns, last_ns]
    names: dict[int, str] = field(default_factory=dict)
    upright_always: bool = True
    max_tilt: float = 0.0


def play(session, robot: str, request: generator_pb2.PlayRequest, on_status=None,
         timeout: float | None = None) -> tuple[generator_pb2.PlayReply, Timeline]:
    """Start a play and wait for it to end; returns its reply and timeline."""
    keys = RobotKeys(robot)
    statuses: bus.Latest = bus.Latest()
    timeline = Timeline()
    reply_box: list = []

    def on_gen(st: generator_pb2.GeneratorStatus) -> None:
        statuses.offer(st)
        if reply_box and st.play_id == reply_box[0].play_id and st.state == "playing":
            now = time.time_ns()
            span = timeline.spans.setdefault(st.index, [now, now])
            span[1] = now
            timeline.names[st.index] = st.primitive

    def on_robot(st: robot_pb2.RobotStatus) -> None:
        if reply_box:
            timeline.upright_always &= st.upright
            timeline.max_tilt = max(timeline.max_tilt, st.torso_tilt)

    subs = [
        bus.subscribe(session, keys.generator("status"), generator_pb2.GeneratorStatus, on_gen),
        bus.subscribe(session, keys.status, robot_pb2.RobotStatus, on_robot),
    ]
    try:
        try:
            reply = bus.call(session, keys.generator("play"), request, generator_pb2.PlayReply, timeout=60.0)
        except BusError:
            raise BusError(f"the generator of robot {robot!r} does not answer: is `palro generator` running?") from None
        reply_box.append(reply)
        deadline = time.monotonic() + (timeout or reply.duration_s * 3 + 30)
        while True:
            st = statuses.wait(0.5)
            if st is None:
                st = bus.call(session, keys.generator("state"), generator_pb2.StopRequest(),
                              generator_pb2.GeneratorStatus)
            if on_status is not None:
                on_status(st)
            if st.last_finished_id >= reply.play_id and st.play_id != reply.play_id:
                return reply, timeline
            if st.last_stopped_id >= reply.play_id and st.play_id != reply.play_id:
                raise PalroError(f"play {reply.play_id} was stopped before its end")
            if time.monotonic() > deadline:
                raise PalroError(f"play {reply.play_id} did not finish in time")
    except KeyboardInterrupt:
        bus.call(session, keys.generator("stop"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus)
        raise
    finally:
        for s in subs:
            s.undeclare()


@dataclass
class Tracking:
    primitive: str
    rmse_rad: float       # measured vs teacher, over the model's joints
    rmse_scaled: float
    upright: bool
    steps: int


def play_and_compare(session, robot: str, request: generator_pb2.PlayRequest, name: str,
                     on_status=None) -> tuple[list[Tracking], Timeline]:
    """Play while the recorder records; compare each primitive with its teacher."""
    from palro_svc.demos_client import DemosClient, RecorderClient
    from palro_svc.models_client import fetch_model, teacher_signal
    from palro_svc.rnnpb.data import resample

    rec = RecorderClient(session, robot)
    rec.start(name, method="keyframes", notes="recorded by palro act --compare", tags=["act"], overwrite=True)
    try:
        reply, timeline = play(session, robot, request, on_status)
        time.sleep(0.3)
    finally:
        rec.stop()
    demo = DemosClient(session, robot).get(name)
    model = fetch_model(session, reply.model_id)
    stamps = demo.stamps_ns.astype(np.int64)
    measured = demo.joints(model.joint_names)
    sc = model.net.scaling
    out = []
    for index, (t0, t1) in sorted(timeline.spans.items()):
        prim = model.primitive(timeline.names[index])
        inside = (stamps >= t0) & (stamps <= t1 + 100_000_000)
        if inside.sum() < 10:
            continue
        seg = resample(stamps[inside], measured[inside], model.info.step_s or 0.1)
        teacher = teacher_signal(session, model, prim)
        n = min(len(seg), len(teacher))
        err = seg[:n] - teacher[:n]
        out.append(Tracking(prim.name, float(np.sqrt(np.mean(err**2))),
                            float(np.sqrt(np.mean((sc.to_net(seg[:n]) - sc.to_net(teacher[:n])) ** 2))),
                            timeline.upright_always, n))
    return out, timeline
