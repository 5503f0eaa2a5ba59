"""Which learned primitive is this motion? (Tani's mirror system, over the bus.)

The PB of an observed motion is inferred with the network's weights frozen
(`palro_svc.rnnpb.recognize`); here the motion comes from a take on the
recorder or from the robot's live joint states.
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from palro.v1 import robot_pb2
from palro_svc import bus
from palro_svc.errors import BadRequest
from palro_svc.bus.keys import RobotKeys
from palro_svc.trainer.models import LoadedModel, fetch_model


def load(session, model_id: str) -> LoadedModel:
    return fetch_model(session, model_id)


def of_window(model: LoadedModel, stamps_ns, positions, joint_names):
    """Recognise raw samples (L,) ns and (L, len(joint_names)) rad."""
    from palro_svc.rnnpb.data import resample
    from palro_svc.rnnpb.recognize import recognize

    names = list(joint_names)
    missing = [j for j in model.joint_names if j not in names]
    if missing:
        raise BadRequest(f"the motion lacks joints the model needs: {', '.join(missing)}")
    cols = [names.index(j) for j in model.joint_names]
    series = resample(np.asarray(stamps_ns, dtype=np.int64), np.asarray(positions)[:, cols], model.step_s)
    if len(series) < 5:
        raise BadRequest("the motion is too short to recognise (under 0.5 s)")
    return recognize(model.net, series, raw=True)


def of_take(session, model: LoadedModel, robot: str, name: str):
    from palro_svc.recorder.client import TakesClient

    take = TakesClient(session, robot, timeout=15.0).get(name)
    return of_window(model, take.stamps_ns.astype(np.int64), take.positions, take.joint_names)


def live(session, model: LoadedModel, robot: str, window_s: float = 5.0, every_s: float = 0.5):
    """Yield a recognition of the last `window_s` seconds of joint states, every `every_s`."""
    from palro_svc.robot.client import RobotClient

    names = list(RobotClient(session, robot).model().names)
    buf: collections.deque = collections.deque()
    lock = threading.Lock()

    def on_state(msg: robot_pb2.JointState) -> None:
        with lock:
            buf.append((msg.stamp_ns, list(msg.position)))
            while buf and buf[-1][0] - buf[0][0] > window_s * 1e9:
                buf.popleft()

    sub = bus.subscribe(session, RobotKeys(robot).state, robot_pb2.JointState, on_state)
    try:
        while True:
            time.sleep(every_s)
            with lock:
                samples = list(buf)
            if len(samples) < 2 or (samples[-1][0] - samples[0][0]) < 0.6e9:
                continue
            stamps = np.array([s for s, _ in samples], dtype=np.int64)
            keep = np.concatenate([[True], np.diff(stamps) > 0])
            pos = np.array([p for _, p in samples])[keep]
            yield of_window(model, stamps[keep], pos, names)
    finally:
        sub.undeclare()
