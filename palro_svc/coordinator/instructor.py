"""`palro instructor --target 3,1,2,3,4`: a simulated person who says good/bad.

It watches what the robot does, not what the coordinator chose: the joint
states on `palro/<robot>/joints/state`, cut into steps by the coordinator's
step status (when a step starts playing and when it waits) and the
generator's segment times (to leave out the transition to a primitive's
start pose). Each step's motion is compared with the teacher takes of the
model's primitives, fetched from the recorder — no RNNPB involved — and the
nearest take is what it "saw". Good when that is the target's primitive for
the step, else bad. A robot that moves badly makes it judge wrongly, as a
person would.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from palro.v1 import coordinator_pb2, generator_pb2, robot_pb2
from palro_svc import bus
from palro_svc.bus.keys import MODELS_INFO, RobotKeys
from palro_svc.coordinator.client import make_reward
from palro_svc.coordinator.qlearning import parse_target
from palro_svc.errors import BadRequest, BusError, NotFound

log = logging.getLogger("palro.instructor")

GRID = 40  # points a motion is compared at
WAIT_SAY_EVERY_S = 10.0  # while waiting for the trainer, robot or recorder: how often to say so


class MotionJudge:
    """Which teacher take a motion is nearest to.

    Both the motion and each take are cut to the shorter of the two
    durations (a shortened play is compared with the beginning of each
    take), sampled at GRID points over that time, and compared by the RMS
    angle difference over all joints (rad).
    """

    def __init__(self, takes: Sequence[tuple[np.ndarray, np.ndarray]], names: Sequence[str]):
        """`takes`: per primitive (times s from 0 (T,), positions rad (T, J)), J
        in the same joint order as the observed motion."""
        if len(takes) != len(names) or len(takes) < 2:
            raise BadRequest("the judge needs the takes of at least 2 primitives")
        self.takes = [(np.asarray(t, float) - float(t[0]), np.asarray(x, float)) for t, x in takes]
        self.names = list(names)

    @staticmethod
    def _sample(t: np.ndarray, x: np.ndarray, duration: float) -> np.ndarray:
        grid = np.linspace(0.0, duration, GRID)
        return np.stack([np.interp(grid, t, x[:, j]) for j in range(x.shape[1])], axis=1)

    def distances(self, times_s: np.ndarray, positions: np.ndarray) -> np.ndarray:
        t = np.asarray(times_s, float)
        t = t - t[0]
        x = np.asarray(positions, float)
        out = []
        for tt, xx in self.takes:
            d = min(t[-1], tt[-1])
            if d <= 0:
                out.append(np.inf)
                continue
            diff = self._sample(t, x, d) - self._sample(tt, xx, d)
            out.append(float(np.sqrt(np.mean(diff**2))))
        return np.array(out)

    def classify(self, times_s, positions) -> tuple[int, float]:
        """(index of the nearest take, confidence in 0..1 from the margin to
        the second nearest)."""
        if len(times_s) < 5:
            raise BadRequest(f"too few joint states to judge a motion ({len(times_s)})")
        d = self.distances(times_s, positions)
        order = np.argsort(d)
        best, second = d[order[0]], d[order[1]]
        conf = float((second - best) / second) if np.isfinite(second) and second > 0 else 0.0
        return int(order[0]), conf


@dataclass
class InstructorConfig:
    target: str = "3,1,2,3,4"
    model_id: str = "latest"
    task: str = ""                  # judge only this task (empty: any)
    history_s: float = 60.0         # joint states kept


def load_judge(session, robot: str, model_id: str) -> tuple[MotionJudge, list[str], list[str]]:
    """The judge of a model's primitives from their teacher takes (recorder),
    in the robot's joint order. Returns (judge, primitive names, joint names)."""
    from palro_svc.recorder.client import TakesClient
    from palro_svc.robot.client import RobotClient
    from palro_svc.trainer.models import model_info

    info = model_info(session, model_id)
    with RobotClient(session, robot, source="instructor") as rc:
        joints = list(rc.model().names)
    takes_client = TakesClient(session, info.robot or robot, timeout=15.0)
    takes, names = [], []
    for prim in info.primitives:
        take = takes_client.get(prim.take)
        have = [j for j in joints if j in take.joint_names]
        takes.append((take.times, take.joints(have)))
        names.append(prim.name)
    return MotionJudge(takes, names), names, joints


class Instructor:
    def __init__(self, session, robot: str, config: InstructorConfig):
        self.session = session
        self.keys = RobotKeys(robot)
        self.config = config
        self.judge, self.names, self.joints = load_judge(session, robot, config.model_id)
        self.target = parse_target(config.target, len(self.names))
        self._lock = threading.Lock()
        self._states: deque = deque(maxlen=int(config.history_s * 200))
        self._segments: deque = deque(maxlen=200)          # (start_ns, state) of the generator's segments
        self._step_start: dict[tuple[int, int], int] = {}  # (trial, step) -> ns it began playing
        self._judged: set[tuple[int, int]] = set()
        self.jobs: queue.SimpleQueue = queue.SimpleQueue()
        self.judged = 0
        self.correct_claims: list[tuple[int, int, str, bool]] = []  # (trial, step, seen, good)

    def on_state(self, msg: robot_pb2.JointState) -> None:
        with self._lock:
            self._states.append((msg.stamp_ns, np.array(msg.position)))

    def on_generator(self, st: generator_pb2.GeneratorStatus) -> None:
        if st.segment_start_ns:
            with self._lock:
                if not self._segments or self._segments[-1][0] != st.segment_start_ns:
                    self._segments.append((st.segment_start_ns, st.state))

    def on_step(self, st: coordinator_pb2.StepStatus) -> None:
        if self.config.task and st.task != self.config.task:
            return
        key = (st.trial, st.step)
        with self._lock:
            if st.phase == "playing" and key not in self._step_start:
                self._step_start[key] = st.stamp_ns
            elif st.phase == "waiting" and key in self._step_start and key not in self._judged:
                self._judged.add(key)
                self.jobs.put((st.task, st.trial, st.step, self._step_start[key], st.stamp_ns))

    def window(self, t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint states of the primitive played between t0 and t1 (ns),
        without the transition before it when the generator's segments tell."""
        with self._lock:
            playing = [s for s, state in self._segments if t0 <= s <= t1 and state == "playing"]
            start = playing[-1] if playing else t0
            rows = [(s, p) for s, p in self._states if start <= s <= t1]
        if not rows:
            return np.zeros(0), np.zeros((0, len(self.joints)))
        return np.array([s for s, _ in rows], dtype=np.int64), np.stack([p for _, p in rows])

    def judge_step(self, task: str, trial: int, step: int, t0: int, t1: int) -> coordinator_pb2.Reward | None:
        if step >= len(self.target):
            log.warning("step %d is beyond the target %s: not judged", step + 1, self.config.target)
            return None
        stamps, pos = self.window(t0, t1)
        if len(stamps) < 5:
            log.warning("trial %d step %d: too few joint states seen (%d)", trial, step + 1, len(stamps))
            return None
        seen, conf = self.judge.classify((stamps - stamps[0]) / 1e9, pos)
        good = seen == self.target[step]
        self.judged += 1
        self.correct_claims.append((trial, step, self.names[seen], good))
        log.info("trial %d step %d: saw %s (%d), want %d: %s", trial, step + 1, self.names[seen], seen + 1,
                 self.target[step] + 1, "good" if good else "bad")
        return make_reward(good, "instructor", utterance=f"saw {self.names[seen]}", confidence=conf,
                           task=task, trial=trial, step=step)

    def declare(self, ctx: bus.ServiceContext) -> None:
        """Watch the robot, the generator and the coordinator; say good/bad."""
        k = ctx.keys
        ctx.subscribe(k.state, robot_pb2.JointState, self.on_state)
        ctx.subscribe(k.generator("status"), generator_pb2.GeneratorStatus, self.on_generator)
        ctx.subscribe(k.coordinator("step"), coordinator_pb2.StepStatus, self.on_step)
        self._reward_pub = ctx.publisher(k.reward, coordinator_pb2.Reward, bus.EVENT)

    def judge_steps(self, stop: threading.Event) -> None:
        """Judge each step the coordinator waits on, until `stop`."""
        while not stop.is_set():
            try:
                job = self.jobs.get(timeout=0.2)
            except queue.Empty:
                continue
            time.sleep(0.05)  # the last joint states of the step are still arriving
            reward = self.judge_step(*job)
            if reward is not None:
                self._reward_pub.put(reward)


def wait_ready(session, robot: str, config: InstructorConfig, stop: threading.Event,
               say_every_s: float = WAIT_SAY_EVERY_S) -> Instructor | None:
    """The instructor, once what it needs answers: the trainer (the model),
    the robot (its joint order) and the recorder (the teacher takes). Until
    then it says what it waits for (at once, then every `say_every_s`) and
    waits, so a start order (compose, a script) need not put it last. With
    `latest` it also waits for a first model; a model id that does not exist,
    or a bad target, is an error at once. None if stopped meanwhile."""
    said, said_at = "", 0.0
    while not stop.is_set():
        try:
            return Instructor(session, robot, config)
        except BusError as exc:
            why = str(exc)
        except NotFound as exc:
            if getattr(exc, "key", "") != MODELS_INFO or config.model_id not in ("", "latest"):
                raise
            why = f"no model yet ({exc})"
        now = time.monotonic()
        if why != said or now - said_at >= say_every_s:
            log.warning("waiting: %s", why)
            said, said_at = why, now
        stop.wait(1.0)
    return None


def setup(ctx: bus.ServiceContext, config: InstructorConfig) -> bus.service.Body | None:
    # Before it comes up: a start order need not put it last (wait_ready).
    instructor = wait_ready(ctx.session, ctx.robot, config, ctx.stop)
    if instructor is None:
        return None
    instructor.declare(ctx)
    log.info("target %s over %s", "-".join(str(i + 1) for i in instructor.target), ", ".join(instructor.names))
    return instructor.judge_steps


def run(bus_config: bus.BusConfig, config: InstructorConfig, stop: threading.Event) -> None:
    bus.run_service("instructor", bus_config, lambda ctx: setup(ctx, config), stop)
