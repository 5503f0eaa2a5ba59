"""The robot keeps its timing while a model trains, renders are drawn, many
clients query it and the rest of the machine is busy (issue 27).

The stack is started the way `palro up` starts it (palro_svc/jobs/stack.py,
with the priorities of palro_svc/realtime.py). Beside the robot, which
follows 100 Hz targets: a training job at full speed, renders asked back to
back (what a page showing the camera asks for), 20 clients each with its own
session asking the description and the mode as fast as answered, and two
processes that spin on the CPU (the other work of a shared 2-core machine).

Counted on the robot's own clock, so a slow reader (this test, starved by
that load) cannot make it fail or pass: from the stamps of consecutive
states (same seq + 1), the states published more than LATE_S after their
period; and, where the robot reports it (RobotStatus.loop_overruns), the
control loop's own overruns. The bounds are generous (a few in a thousand):
the robot of before this change, at the default priority, misses hundreds
under this load (see docs/realtime.md, "The test").
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from palro.v1 import common_pb2, robot_pb2, trainer_pb2
from palro_svc import bus
from palro_svc.bus.keys import TRAINER_CANCEL, TRAINER_TRAIN, RobotKeys
from palro_svc.errors import PalroError
from palro_svc.jobs.stack import LocalStack

pytestmark = [pytest.mark.timeout(300)]

ROBOT = "r1"
KEYS = RobotKeys(ROBOT)
PERIOD_S = 0.01      # the state rate, 100 Hz
LATE_S = 0.005       # a state this much later than its period is late
SETTLE_S = 5.0
MEASURE_S = 20.0     # ~2000 states
MAX_LATE_STATES = 10           # of ~2000: 0.5 %
MAX_LOOP_OVERRUNS = 40         # of ~6800 deadlines (240 Hz steps + 100 Hz states): 0.6 %
CLIENTS = 20
SPINNERS = 2


def _put_takes(session, k: int) -> list[str]:
    from palro_sim.humanoid import load_model
    from palro_svc.recorder.client import TakesClient
    from palro_svc.robot.model import JOINT_NAMES

    model = load_model()
    takes = TakesClient(session, ROBOT, timeout=30)
    t = np.arange(0.0, 4.0, 0.01)
    names = []
    for i in range(k):
        q = np.tile(model.home, (t.size, 1))
        for j, name in enumerate(("l_shoulder_pitch", "r_shoulder_pitch", "head_pan")):
            q[:, JOINT_NAMES.index(name)] += 0.3 * np.sin(2 * np.pi * (0.25 + 0.05 * i) * t + j)
        takes.put_arrays(f"timing_{i}", t, np.clip(q, model.lower, model.upper), JOINT_NAMES, overwrite=True)
        names.append(f"timing_{i}")
    return names


class Loads:
    """Everything that runs beside the robot, each on its own thread."""

    def __init__(self, stack: LocalStack, session, robot_home: np.ndarray):
        self.stop = threading.Event()
        self.stack, self.session, self.home = stack, session, robot_home
        self.renders = self.queries = self.sent = 0
        self.threads: list[threading.Thread] = []
        self.sessions = []

    def start(self) -> None:
        from palro_svc.robot.client import RobotClient

        robot = RobotClient(self.session, ROBOT)
        self._spawn(self._targets, robot)
        self._spawn(self._render)
        for _ in range(CLIENTS):
            cm = bus.open_session(self.stack.bus_config)
            self.sessions.append((cm, cm.__enter__()))
            self._spawn(self._client, self.sessions[-1][1])

    def _spawn(self, fn, *args) -> None:
        t = threading.Thread(target=fn, args=args, daemon=True)
        t.start()
        self.threads.append(t)

    def _targets(self, robot) -> None:
        t0, i = time.monotonic(), 0
        while not self.stop.is_set():
            i += 1
            pose = self.home.copy()
            pose[2] = self.home[2] - 0.4 + 0.3 * np.sin(2 * np.pi * 0.5 * i * PERIOD_S)
            robot.send_target(pose)
            self.sent += 1
            self.stop.wait(max(0.0, t0 + i * PERIOD_S - time.monotonic()))

    def _render(self) -> None:
        while not self.stop.is_set():
            try:
                bus.call(self.session, KEYS.render, robot_pb2.RenderRequest(width=640, height=480),
                         robot_pb2.RenderReply, 30)
                self.renders += 1
            except PalroError:  # busy: the renderer's pause; ask again
                self.stop.wait(0.05)

    def _client(self, session) -> None:
        while not self.stop.is_set():
            try:
                bus.call(session, KEYS.description, common_pb2.Empty(), robot_pb2.RobotDescription, 10)
                bus.call(session, KEYS.mode_get, None, robot_pb2.ModeReply, 10)
                self.queries += 2
            except PalroError:
                self.stop.wait(0.1)

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(35)
        for cm, _ in self.sessions:
            cm.__exit__(None, None, None)


def test_control_loop_keeps_its_deadlines_beside_training_renders_clients_and_a_busy_machine(tmp_path,
                                                                                               monkeypatch):
    monkeypatch.setenv("PALRO_DATA", str(tmp_path / "data"))
    spinners: list[subprocess.Popen] = []
    with LocalStack(tmp_path / "logs") as stack:
        for svc in ("sim", "recorder", "trainer"):
            stack.start(svc, "--robot", ROBOT)
        with bus.open_session(stack.bus_config) as s:
            stack.wait_alive(s, ["sim", "recorder", "trainer"])
            job = bus.call(s, TRAINER_TRAIN, trainer_pb2.TrainRequest(takes=_put_takes(s, 8), iterations=1_000_000,
                                                                      seed=1), trainer_pb2.JobStatus, 60)
            lock = threading.Lock()
            states: list[tuple[int, int]] = []
            statuses: list = []

            def on_state(m):
                with lock:
                    states.append((m.seq, m.stamp_ns))

            def on_status(m):
                with lock:
                    statuses.append(m)

            subs = [bus.subscribe(s, KEYS.state, robot_pb2.JointState, on_state),
                    bus.subscribe(s, KEYS.status, robot_pb2.RobotStatus, on_status)]
            desc = bus.call(s, KEYS.description, common_pb2.Empty(), robot_pb2.RobotDescription, 10)
            bus.call(s, KEYS.mode_set, robot_pb2.ModeRequest(mode=robot_pb2.MODE_FOLLOW), robot_pb2.ModeReply, 10)
            loads = Loads(stack, s, np.array([j.home for j in desc.joints]))
            try:
                loads.start()
                spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(SPINNERS)]
                time.sleep(SETTLE_S)
                with lock:
                    states.clear()
                    first = statuses[-1] if statuses else None
                time.sleep(MEASURE_S)
                with lock:
                    seen, last = list(states), (statuses[-1] if statuses else None)
            finally:
                for p in spinners:
                    p.kill()
                    p.wait(5)
                loads.close()
                for sub in subs:
                    sub.undeclare()
                try:
                    bus.call(s, TRAINER_CANCEL, trainer_pb2.JobRef(job_id=job.job_id), trainer_pb2.JobStatus, 30)
                except PalroError:
                    pass

    intervals = np.array([(t1 - t0) / 1e9 for (s0, t0), (s1, t1) in zip(seen, seen[1:]) if s1 == s0 + 1])
    late = int((intervals > PERIOD_S + LATE_S).sum())
    worst = float(intervals.max()) if intervals.size else float("nan")
    assert intervals.size > 500, f"only {intervals.size} consecutive states reached the test in {MEASURE_S:g} s"
    assert loads.renders > 0 and loads.queries > 0, (loads.renders, loads.queries)
    overruns = None
    if last is not None and hasattr(last, "loop_overruns"):  # a robot that reports its loop
        overruns = last.loop_overruns - (first.loop_overruns if first is not None else 0)
        if "refused" in last.scheduling:
            pytest.skip(f"the robot was refused a real-time policy here ({last.scheduling}); "
                        f"{late} late states, {overruns} overruns")
    report = (f"{late} of {intervals.size} states more than {LATE_S * 1e3:g} ms late (worst interval "
              f"{worst * 1e3:.1f} ms), loop overruns {overruns}, {loads.renders} renders, {loads.queries} queries, "
              f"{loads.sent} targets sent; robot scheduling: {getattr(last, 'scheduling', '?')}")
    print(report)
    # Answering 20 clients' flood of queries is the node's job: it must not
    # read as a loop that spins and cost the robot its real-time policy.
    assert "dropped" not in getattr(last, "scheduling", ""), report
    assert late <= MAX_LATE_STATES, report
    if overruns is not None:
        assert overruns <= MAX_LOOP_OVERRUNS, report


# A robot node whose backend spins for 7 ms in every read (a port polled in a
# loop, as the SDK's own wait did): ~0.7 of a core on the control loop's
# thread, which reads once per state, 100 a second.
SPINNING_NODE = """
import sys, threading, time
from palro_svc.bus import BusConfig
from palro_svc.robot.node import NodeConfig, run
from palro_svc.robot.skeleton import SkeletonBackend

class Spinning(SkeletonBackend):
    def read(self):
        t = time.perf_counter()
        while time.perf_counter() - t < 0.007:
            pass
        return super().read()

stop = threading.Event()
threading.Timer(float(sys.argv[2]), stop.set).start()
run(Spinning(control_hz=100.0), BusConfig(mode="client", connect=[sys.argv[1]], robot="r1"),
    NodeConfig(control_hz=100.0), stop)
"""


@pytest.mark.timeout(120)
def test_a_control_loop_that_spins_drops_its_real_time_policy_and_says_so(stack):
    node = subprocess.Popen([sys.executable, "-c", SPINNING_NODE, stack.endpoint, "30"], env=stack.env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with bus.open_session(stack.bus_config()) as s:
            status, sub = bus.subscribe_latest(s, KEYS.status, robot_pb2.RobotStatus)
            deadline, seen = time.monotonic() + 25, ""
            while time.monotonic() < deadline and "dropped" not in seen:
                m = status.peek()
                seen = m.scheduling if m is not None else ""
                time.sleep(0.2)
            sub.undeclare()
    finally:
        node.terminate()
        out = node.communicate(timeout=30)[0]
    if "refused" in seen:
        pytest.skip(f"no real-time policy to drop here ({seen})")
    assert "real-time dropped: the control loop used" in seen, (seen, out[-2000:])
    assert "the control loop used" in out and "back to SCHED_OTHER" in out, out[-2000:]


@pytest.mark.parametrize("field", ["yaw", "pitch", "distance"])
@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_render_with_a_non_finite_angle_or_distance_is_bad_request_not_internal(field, value):
    """The contract (proto/README.md): a value out of range is bad_request;
    it was `internal` ("yaw and pitch must be finite") for yaw and pitch."""
    from palro_svc.errors import BadRequest
    from palro_svc.robot.node import NodeConfig, RobotNode
    from palro_svc.robot.skeleton import SkeletonBackend

    node = RobotNode(SkeletonBackend(), KEYS, NodeConfig())
    with pytest.raises(BadRequest, match="finite|positive"):
        node._handle_render(robot_pb2.RenderRequest(**{field: value}))
