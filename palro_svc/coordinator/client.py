"""The coordinator over the bus: what the CLI, the instructor, the voice
listener and the main job use. Nobody else opens the coordinator's tables."""

from __future__ import annotations

import math
import time

from palro.v1 import common_pb2, coordinator_pb2, generator_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.errors import BadRequest, BusError

SOURCES = ("keys", "voice", "instructor", "cli")


def make_reward(good: bool | float, source: str, utterance: str = "", confidence: float = 1.0,
                task: str = "", trial: int | None = None, step: int | None = None,
                good_value: float = 0.1, bad_value: float = -0.1) -> coordinator_pb2.Reward:
    """A Reward message; `good` True/False gives Table 2's +0.1 / −0.1 (the
    coordinator applies its task's R by the sign), a number is sent as is."""
    if source not in SOURCES:
        raise BadRequest(f"reward source must be one of {', '.join(SOURCES)}, not {source!r}")
    value = (good_value if good else bad_value) if isinstance(good, bool) else float(good)
    if not math.isfinite(value) or value == 0.0:
        raise BadRequest(f"a reward must be finite and non-zero (good > 0, bad < 0), not {value!r}")
    msg = coordinator_pb2.Reward(stamp_ns=time.time_ns(), value=value, source=source, utterance=utterance,
                                 confidence=confidence, task=task)
    if trial is not None:
        msg.trial = trial
    if step is not None:
        msg.step = step
    return msg


class CoordinatorClient:
    def __init__(self, session, robot: str, timeout: float = 15.0):
        self.session = session
        self.keys = RobotKeys(robot)
        self.timeout = timeout
        self._reward_pub = None

    def _call(self, verb: str, req, reply_type, timeout: float | None = None):
        return bus.call(self.session, self.keys.coordinator(verb), req, reply_type, timeout or self.timeout,
                        service="coordinator")

    def learn(self, req: coordinator_pb2.LearnRequest) -> coordinator_pb2.TaskInfo:
        return self._call("learn", req, coordinator_pb2.TaskInfo, 60.0)

    def stop(self) -> coordinator_pb2.StepStatus:
        return self._call("stop", coordinator_pb2.ComposeStopRequest(), coordinator_pb2.StepStatus, 150.0)

    def state(self) -> coordinator_pb2.StepStatus:
        return self._call("state", common_pb2.Empty(), coordinator_pb2.StepStatus)

    def show(self, task: str, model_id: str = "") -> coordinator_pb2.TaskInfo:
        return self._call("show", coordinator_pb2.TaskRef(task=task, model_id=model_id), coordinator_pb2.TaskInfo)

    def tasks(self) -> list[coordinator_pb2.TaskInfo]:
        return list(self._call("tasks", common_pb2.Empty(), coordinator_pb2.TaskList).tasks)

    def play(self, task: str, teacher_ratio: float = 0.0) -> generator_pb2.PlayReply:
        return self._call("play", coordinator_pb2.ComposePlayRequest(task=task, teacher_ratio=teacher_ratio),
                          generator_pb2.PlayReply, 60.0)

    def watch(self) -> tuple[bus.Latest[coordinator_pb2.StepStatus], object]:
        """The newest step status (and the subscriber, to undeclare)."""
        return bus.subscribe_latest(self.session, self.keys.coordinator("step"), coordinator_pb2.StepStatus)

    def send_reward(self, msg: coordinator_pb2.Reward) -> None:
        if self._reward_pub is None:
            self._reward_pub = bus.publisher(self.session, self.keys.reward, coordinator_pb2.Reward, bus.EVENT)
        self._reward_pub.put(msg)

    def reward_and_wait(self, msg: coordinator_pb2.Reward, timeout: float = 5.0) -> tuple[str, int, int, float]:
        """Send a reward and wait for the coordinator's answer. Returns what
        happened to it: "applied", or why it was ignored ("stale",
        "duplicate", "no_active_step", "refused"); the trial (1-based) and
        step (0-based) it answered; the R applied. The coordinator counts a
        reward applied only once it has saved the update."""
        latest, sub = self.watch()
        try:
            before = self.state()
            trial = msg.trial if msg.HasField("trial") else before.trial
            step = msg.step if msg.HasField("step") else before.step
            self.send_reward(msg)
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                st = latest.wait(0.2) or self.state()
                for field in ("applied", "stale", "duplicate", "no_active_step", "refused"):
                    if getattr(st.counters, field) > getattr(before.counters, field):
                        return field, trial, step, st.last_reward
            raise BusError(f"the coordinator did not answer the reward within {timeout:g}s")
        finally:
            sub.undeclare()
