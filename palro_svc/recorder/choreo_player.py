"""Playing a keyframe choreography into the robot, in follow mode.

The player streams `choreo.sample(t)` on `palro/<robot>/joints/target` at a
fixed rate (50 Hz: well inside the robot's 0.25 s watchdog), paced by the
wall clock from one start instant so that a late tick is caught up, not
accumulated. `glide` first brings the robot from wherever it stands to the
choreography's first pose, so a recording never starts with a jump.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from palro_svc.recorder.choreo import Choreography
from palro_svc.robot.client import RobotClient


@dataclass
class PlayerConfig:
    rate_hz: float = 50.0
    """targets per second"""
    glide_s: float = 1.0
    """time to move from the current pose to the first pose"""
    settle_s: float = 0.3
    """hold the first pose this long before playing, and the last one after"""


def _stream(robot: RobotClient, pose_at: Callable[[float], np.ndarray], seconds: float, rate_hz: float,
            stop: threading.Event | None, on_tick: Callable[[float], None] | None = None) -> bool:
    """Send pose_at(t) for t in [0, seconds]; False when stopped early."""
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    k = 0
    while True:
        t = min(k * period, seconds)
        robot.send_target(pose_at(t))
        if on_tick is not None:
            on_tick(t)
        if t >= seconds:
            return True
        k += 1
        # Catch up after a stall instead of sending a burst of stale targets.
        k = max(k, int((time.monotonic() - t0) / period))
        delay = t0 + k * period - time.monotonic()
        if stop is not None and stop.wait(max(delay, 0.0)):
            return False
        if stop is None and delay > 0:
            time.sleep(delay)


def glide(robot: RobotClient, goal: np.ndarray, config: PlayerConfig = PlayerConfig(),
          stop: threading.Event | None = None) -> bool:
    """From the measured pose to `goal` (smoothstep), then hold it `settle_s`."""
    start = np.array(robot.wait_state().position, dtype=float)
    goal = np.asarray(goal, dtype=float)

    def pose(t: float) -> np.ndarray:
        s = min(t / config.glide_s, 1.0) if config.glide_s > 0 else 1.0
        return start + (goal - start) * (3 * s**2 - 2 * s**3)

    return _stream(robot, pose, config.glide_s + config.settle_s, config.rate_hz, stop)


def play(robot: RobotClient, choreo: Choreography, config: PlayerConfig = PlayerConfig(),
         stop: threading.Event | None = None, on_tick: Callable[[float], None] | None = None) -> bool:
    """Stream the whole choreography, then hold its last pose `settle_s`.
    The robot must be in follow mode; False when `stop` was set."""
    return _stream(robot, choreo.sample, choreo.duration + config.settle_s, config.rate_hz, stop, on_tick)


def record(robot: RobotClient, recorder, name: str, choreo: Choreography, *, source: str = "",
           notes: str = "", tags=(), overwrite: bool = False, config: PlayerConfig = PlayerConfig(),
           stop: threading.Event | None = None, on_tick: Callable[[float], None] | None = None):
    """Record `choreo` as take `name`: glide to its first pose, start the
    recorder, play it in follow mode, stop the recorder. Returns the TakeMeta.

    An unfinished take (an error, Ctrl-C, `stop`) is discarded, and the robot
    is left holding its pose whatever happens.
    """
    from palro_svc.errors import PalroError

    robot.mode("follow")
    started = False
    try:
        glide(robot, choreo.sample(0.0), config, stop)
        recorder.start(name, method="keyframes", notes=notes, tags=list(tags), source=source, overwrite=overwrite)
        started = True
        finished = play(robot, choreo, config, stop, on_tick)
        if not finished:
            raise PalroError(f"the recording of {name} was stopped")
        meta = recorder.stop().last
        started = False
        return meta
    finally:
        if started:
            try:
                recorder.stop(discard=True)
            except PalroError:
                pass
        try:
            robot.mode("hold")
        except PalroError:
            pass
