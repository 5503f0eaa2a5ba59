"""A sender's clock stepping back (rule 5): the robot follows it again within
the watchdog time, while a single late target among fresh ones is still
dropped as stale.

Real processes: `palro sim` on a private bus, the test as the sender, its
clock stepped back by adding an offset to every stamp it sends.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from palro.v1 import robot_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.robot.client import RobotClient
from tests.conftest import wait_for

KEYS = RobotKeys("r1")
WATCHDOG_S = 0.25  # the emulator's default (NodeConfig.watchdog_s)
PERIOD_S = 0.01


class Sender:
    """One sender (`source`) whose clock can be stepped back."""

    def __init__(self, session, source: str, with_seq: bool):
        self.pub = bus.publisher(session, KEYS.target, robot_pb2.JointTarget, bus.CONTROL)
        self.source = source
        self.with_seq = with_seq
        self.seq = 0
        self.offset_ns = 0

    def send(self, pose, stamp_ns: int | None = None) -> None:
        self.seq += 1
        self.pub.put(robot_pb2.JointTarget(
            stamp_ns=stamp_ns if stamp_ns is not None else time.time_ns() + self.offset_ns,
            seq=self.seq if self.with_seq else 0, position=list(map(float, pose)), source=self.source))

    def stream(self, pose, seconds: float, until=None) -> float | None:
        """Send `pose` every period for `seconds`; returns the time since the
        start at which `until()` first held (None if never)."""
        t0 = time.monotonic()
        seen = None
        while time.monotonic() - t0 < seconds:
            self.send(pose)
            if seen is None and until is not None and until():
                seen = time.monotonic() - t0
            time.sleep(PERIOD_S)
        return seen


@pytest.fixture
def robot(stack):
    stack.start("sim", "--fixed-base")
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1", "test") as robot:
        wait_for(lambda: any(k.endswith("/alive/sim") for k in bus.alive_keys(s)), 30, 0.2, "sim alive")
        status, sub = bus.subscribe_latest(s, KEYS.status, robot_pb2.RobotStatus)
        robot.model()
        robot.mode("follow")
        robot.wait_state()
        yield s, robot, status
        sub.undeclare()
    log = stack.services[-1].log
    assert "Traceback" not in log, log


@pytest.mark.timeout(120)
@pytest.mark.parametrize("step_s, with_seq", [(30.0, True), (59.0, False)], ids=["30s-stamp-and-seq", "59s-stamp-only"])
def test_the_robot_follows_a_sender_again_within_the_watchdog_time_after_its_clock_steps_back(
        robot, stack, step_s, with_seq):
    s, client, status = robot
    j = client.model().index("r_shoulder_pitch")
    pose = np.array(client.wait_state().position)
    sender = Sender(s, f"clock-{int(step_s)}", with_seq)
    at = lambda value: abs(client.states.peek().position[j] - value) < 0.03  # noqa: E731
    pose[j] = -0.3
    assert sender.stream(pose, 3.0, lambda: at(-0.3)) is not None, "the robot does not follow the sender at all"
    rejected_before = status.wait(3.0).targets_rejected

    # The sender's clock steps back (its stamps still within 60 s of the
    # robot's clock, so still usable), and it goes on sending a new pose.
    sender.offset_ns = -int(step_s * 1e9)
    pose[j] = -1.0
    moved = sender.stream(pose, 4.0, lambda: client.states.peek().position[j] < -0.35)
    print(f"step back {step_s:g} s: following again after {moved} s")
    assert moved is not None, "the robot never followed the sender again"
    # Within the watchdog time; the rest is the sender's own period, one
    # state period and a loaded machine.
    assert moved < WATCHDOG_S + 1.0, moved
    wait_for(lambda: at(-1.0), 5, 0.05, "the new pose reached")
    # Meanwhile its targets were stale: dropped and counted, not applied.
    st = wait_for(lambda: (m := status.peek()) is not None and m.targets_rejected > rejected_before and m, 3, 0.05,
                  "stale targets counted")
    assert "older" in st.last_rejection, st.last_rejection
    # Followed from then on, with the clock as it is now, without new refusals.
    rejected = status.wait(3.0).targets_rejected
    pose[j] = -0.6
    assert sender.stream(pose, 3.0, lambda: at(-0.6)) is not None
    assert status.wait(3.0).targets_rejected == rejected
    assert not status.peek().watchdog_holding


@pytest.mark.timeout(120)
def test_a_single_late_target_among_fresh_ones_is_still_dropped(robot):
    s, client, status = robot
    j = client.model().index("r_shoulder_pitch")
    pose = np.array(client.wait_state().position)
    sender = Sender(s, "late", with_seq=True)
    pose[j] = -0.3
    assert sender.stream(pose, 3.0, lambda: abs(client.states.peek().position[j] + 0.3) < 0.03) is not None
    rejected_before = status.wait(3.0).targets_rejected
    # Every 0.5 s (longer than the watchdog time) one target made 2 s ago,
    # of another pose, arrives among the fresh ones: each one is dropped.
    late = pose.copy()
    late[j] = -1.5
    lowest = 0.0
    for _ in range(6):
        t0 = time.monotonic()
        sender.send(late, stamp_ns=time.time_ns() - 2_000_000_000)
        while time.monotonic() - t0 < 0.5:
            sender.send(pose)
            lowest = min(lowest, client.states.peek().position[j])
            time.sleep(PERIOD_S)
    wait_for(lambda: (m := status.peek()) is not None and m.targets_rejected >= rejected_before + 6, 3, 0.05,
             "late targets counted")
    assert status.peek().targets_rejected == rejected_before + 6
    assert lowest > -0.35, f"a late target moved the arm to {lowest}"
    # The sender falls silent; late targets still trickle in, apart by more
    # than the watchdog time: no streak, each one is dropped.
    for _ in range(4):
        sender.send(late, stamp_ns=time.time_ns() - 2_000_000_000)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.4:
            lowest = min(lowest, client.states.peek().position[j])
            time.sleep(PERIOD_S)
    wait_for(lambda: status.peek().targets_rejected >= rejected_before + 10, 3, 0.05, "late targets counted")
    assert status.peek().targets_rejected == rejected_before + 10
    assert lowest > -0.35, f"a late target moved the arm to {lowest}"
