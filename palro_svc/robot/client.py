"""Talking to a robot over the bus: what the CLI and the other services use."""

from __future__ import annotations

import time
from typing import Mapping

import numpy as np

from palro.v1 import common_pb2, robot_pb2
from palro_svc import bus
from palro_svc.errors import BadRequest, BusError, RemoteError, Unsupported
from palro_svc.bus.keys import RobotKeys
from palro_svc.robot.model import RobotModel
from palro_svc.robot.node import MODE_BY_NAME, MODE_NAMES


class RobotClient:
    def __init__(self, session, robot: str, source: str = "cli"):
        self.session = session
        self.keys = RobotKeys(robot)
        self.source = source
        self._model: RobotModel | None = None
        self._seq = 0
        self._target_pub = None
        self.states: bus.Latest[robot_pb2.JointState] | None = None
        self._state_sub = None

    def close(self) -> None:
        for h in (self._state_sub, self._target_pub):
            if h is not None:
                h.undeclare()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- queries -----------------------------------------------------------
    def model(self, timeout: float = 5.0) -> RobotModel:
        if self._model is None:
            desc = bus.call(self.session, self.keys.description, common_pb2.Empty(),
                            robot_pb2.RobotDescription, timeout, service="sim")
            self._model = RobotModel.from_description(desc)
        return self._model

    def mode(self, set_to: str | None = None, timeout: float = 5.0) -> str:
        """Read the mode (`mode/get`), or set it (`mode/set`) and return it."""
        if set_to is None:
            rep = bus.call(self.session, self.keys.mode_get, common_pb2.Empty(), robot_pb2.ModeReply, timeout)
            return MODE_NAMES.get(rep.mode, "unknown")
        if set_to not in MODE_BY_NAME:
            raise BadRequest(f"unknown mode {set_to!r}: use hold, follow or teach")
        req = robot_pb2.ModeRequest(mode=MODE_BY_NAME[set_to])
        rep = bus.call(self.session, self.keys.mode_set, req, robot_pb2.ModeReply, timeout)
        return MODE_NAMES.get(rep.mode, "unknown")

    def render(self, width: int = 640, height: int = 480, yaw: float = 30.0,
               pitch: float = -15.0, distance: float = 1.0) -> bytes:
        """A PNG from the robot's renderer (optional in the contract). A robot
        without one answers `unsupported`, or serves no render key at all:
        then, if the robot itself answers, that is said at once."""
        req = robot_pb2.RenderRequest(width=width, height=height, yaw=yaw, pitch=pitch, distance=distance)
        try:
            return bus.call(self.session, self.keys.render, req, robot_pb2.RenderReply, 30.0).png
        except RemoteError:
            raise  # the robot's own answer: "this robot has no renderer", busy, a bad size
        except BusError:
            self.model()  # raises "robot ... does not answer" when the robot itself is gone
            raise Unsupported(f"this robot has no renderer: robot {self.keys.robot!r} answers its description "
                              f"but nothing answers {self.keys.render}") from None

    # -- streams -----------------------------------------------------------
    def watch_states(self) -> bus.Latest[robot_pb2.JointState]:
        if self.states is None:
            self.states, self._state_sub = bus.subscribe_latest(
                self.session, self.keys.state, robot_pb2.JointState)
        return self.states

    def wait_state(self, timeout: float = 3.0) -> robot_pb2.JointState:
        latest = self.watch_states()
        msg = latest.peek() or latest.wait(timeout)
        if msg is None:
            raise BusError(f"no joint state on {self.keys.state} within {timeout:g}s")
        return msg

    def send_target(self, position) -> None:
        if self._target_pub is None:
            self._target_pub = bus.publisher(self.session, self.keys.target, robot_pb2.JointTarget, bus.CONTROL)
        self._seq += 1
        self._target_pub.put(robot_pb2.JointTarget(
            stamp_ns=time.time_ns(), seq=self._seq, position=list(map(float, position)), source=self.source))

    def move_to(self, pose: Mapping[str, float], tolerance: float = 0.02, timeout: float = 10.0,
                rate_hz: float = 50.0, then_hold: bool = True) -> np.ndarray:
        """Move the named joints to `pose` (the others keep their position) and
        return the measured position. Limits are checked before anything moves."""
        model = self.model()
        for name, value in pose.items():
            model.check_within_limits(name, value)
        start = np.array(self.wait_state().position)
        goal = start.copy()
        for name, value in pose.items():
            goal[model.index(name)] = value
        idx = model.indices(list(pose))
        self.mode("follow")
        deadline = time.monotonic() + timeout
        period = 1.0 / rate_hz
        # Keep streaming: the robot's watchdog holds the pose when targets stop.
        while True:
            self.send_target(goal)
            time.sleep(period)
            now = np.array(self.states.peek().position)
            if np.all(np.abs(now[idx] - goal[idx]) <= tolerance):
                break
            if time.monotonic() > deadline:
                worst = model.names[idx[int(np.argmax(np.abs(now[idx] - goal[idx])))]]
                if then_hold:
                    self.mode("hold")
                raise BusError(f"the robot did not reach the pose within {timeout:g}s ({worst} is off)")
        if then_hold:
            self.mode("hold")
        return now
