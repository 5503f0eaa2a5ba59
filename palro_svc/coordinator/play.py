"""Playing a learned task's greedy policy on the robot, and Figure 5 (b):
the joint angles the robot really went through, from its joint states."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from palro.v1 import generator_pb2, robot_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.coordinator.client import CoordinatorClient
from palro_svc.errors import PalroError


def play_greedy(session, robot: str, task: str, teacher_ratio: float = 0.0, out: Path | None = None,
                timeout: float | None = None) -> dict:
    """Ask the coordinator to play `task`'s greedy sequence; follow the
    generator to its end while keeping the joint states. Returns the
    sequence, the duration, whether the robot stayed upright, the samples
    and (with `out`) the Figure 5 (b) PNG."""
    from palro_svc import figures
    from palro_svc.robot.client import RobotClient

    keys = RobotKeys(robot)
    lock = threading.Lock()
    states: list[tuple[int, list[float]]] = []
    statuses: bus.Latest = bus.Latest()
    segments: list[tuple[int, str, str]] = []
    posture: list[tuple[int, bool, float]] = []  # (stamp_ns, upright, torso tilt)

    def on_state(m: robot_pb2.JointState) -> None:
        with lock:
            states.append((m.stamp_ns, list(m.position)))

    def on_gen(st: generator_pb2.GeneratorStatus) -> None:
        statuses.offer(st)
        if st.segment_start_ns and st.state == "playing":
            with lock:
                if not segments or segments[-1][0] != st.segment_start_ns:
                    segments.append((st.segment_start_ns, st.state, st.primitive))

    def on_robot(st: robot_pb2.RobotStatus) -> None:
        with lock:
            posture.append((st.stamp_ns, st.upright, st.torso_tilt))

    subs = [bus.subscribe(session, keys.state, robot_pb2.JointState, on_state),
            bus.subscribe(session, keys.generator("status"), generator_pb2.GeneratorStatus, on_gen),
            bus.subscribe(session, keys.status, robot_pb2.RobotStatus, on_robot)]
    try:
        t0 = time.time_ns()
        client = CoordinatorClient(session, robot)
        actions = list(client.show(task).actions)
        reply = client.play(task, teacher_ratio)
        deadline = time.monotonic() + (timeout or reply.duration_s * 3 + 30)
        while True:
            st = statuses.wait(0.5) or bus.call(session, keys.generator("state"), generator_pb2.StopRequest(),
                                                generator_pb2.GeneratorStatus, service="generator")
            if st.last_finished_id >= reply.play_id and st.play_id != reply.play_id:
                break
            if st.last_stopped_id >= reply.play_id and st.play_id != reply.play_id:
                raise PalroError(f"the play of {task} was stopped before its end")
            if time.monotonic() > deadline:
                raise PalroError(f"the play of {task} did not finish in time")
        t1 = time.time_ns()
        time.sleep(0.2)
    finally:
        for s in subs:
            s.undeclare()
    with lock:
        rows = [(s, p) for s, p in states if t0 <= s <= t1]
        segs = [(s, name) for s, _, name in segments if t0 <= s <= t1]
        during = [(up, tilt) for s, up, tilt in posture if t0 <= s <= t1]
    stamps = np.array([s for s, _ in rows], dtype=np.int64)
    pos = np.array([p for _, p in rows]) if rows else np.zeros((0, 20))
    result = {"task": task, "sequence": list(reply.primitives), "model_id": reply.model_id,
              "duration_s": (t1 - t0) / 1e9, "upright": all(up for up, _ in during),
              "max_tilt": max((tilt for _, tilt in during), default=0.0), "stamps_ns": stamps, "positions": pos}
    if out is not None and len(rows) > 1:
        with RobotClient(session, robot, source="compose") as rc:
            names = list(rc.model().names)
        tt = (stamps - stamps[0]) / 1e9
        number = {a: str(i + 1) for i, a in enumerate(actions)}  # the paper's "Pattern n"
        bounds = [((s - stamps[0]) / 1e9, f"P{number.get(name, name)}") for s, name in segs]
        seq = "-".join(number.get(p, p) for p in reply.primitives)
        result["figure"] = figures.joint_angles_png(
            Path(out) / f"{task}_dance.png", tt, pos, names,
            f"Figure 5 (b): {task} = {seq} as performed on the robot (20 joints)", bounds)
    return result
