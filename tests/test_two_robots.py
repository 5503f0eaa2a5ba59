"""Two emulated robots on one bus, taught, trained and played at the same time.

r1 and r2 each have their own emulator, recorder and generator, all under
their own `palro/<robot>/...` keys; one trainer serves both (a model knows
its robot). Each robot is taught a different motion. Nothing of one may
reach the other: not a target, not a take, not a motion.
"""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

from palro.v1 import robot_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.recorder.client import TakesClient
from palro_svc.robot.client import RobotClient
from palro_svc.trainer.models import model_info
from tests.conftest import PALRO, ROOT, wait_for

# A different motion per robot: r1 raises its left hand, r2 turns its head
# left and reaches out its right hand.
TAKES = {"r1": "exp1_d_raise_left_hand_pose", "r2": "exp1_a_turn_left_shake_hands"}


def _put_take(stack, robot: str, name: str, seconds: float = 3.0) -> None:
    from palro_sim.humanoid import load_model
    from palro_svc.recorder import choreo
    from palro_svc.robot.model import JOINT_NAMES

    ch = choreo.load(ROOT / "choreo" / f"{name}.toml", home=load_model().home)
    t = np.arange(0.0, min(ch.duration, seconds), 0.01)
    with bus.open_session(stack.bus_config(robot=robot)) as s:
        TakesClient(s, robot).put_arrays(name, t, ch.sample_times(t), JOINT_NAMES, overwrite=True)


def _palro(stack, *args: str) -> subprocess.Popen:
    return subprocess.Popen(PALRO + list(args), env=stack.env, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _finish(proc: subprocess.Popen, timeout: float) -> str:
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out
    return out


@pytest.mark.timeout(400)
def test_two_robots_learn_and_play_at_once_without_touching_each_other(stack):
    for robot in TAKES:
        stack.start("sim", "--fixed-base", "--robot", robot, name=f"sim-{robot}")
        stack.start("recorder", "--robot", robot, name=f"recorder-{robot}")
    stack.start("trainer")
    with bus.open_session(stack.bus_config()) as s:
        wanted = [f"palro/{r}/alive/{svc}" for r in TAKES for svc in ("sim", "recorder")] + ["palro/alive/trainer"]
        wait_for(lambda: set(wanted) <= set(bus.alive_keys(s)), 90, 0.2, "both robots' services")
    for robot, take in TAKES.items():
        _put_take(stack, robot, take)

    # Train both at once: the trainer fetches each take from its robot's recorder.
    jobs = {r: _palro(stack, "train", take, "--iterations", "150", "--robot", r) for r, take in TAKES.items()}
    models = {r: _finish(p, 300).split("model ")[1].split(":")[0].strip() for r, p in jobs.items()}
    for robot in TAKES:
        stack.start("generator", "--robot", robot, name=f"generator-{robot}")

    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: all(f"palro/{r}/alive/generator" in bus.alive_keys(s) for r in TAKES), 60, 0.2,
                 "both generators")
        for robot, take in TAKES.items():
            info = model_info(s, models[robot])
            assert info.robot == robot and [p.take for p in info.primitives] == [take]
            # Each recorder holds its own robot's take only.
            assert [m.name for m in TakesClient(s, robot).list()] == [take]

        # Every target sent to either robot.
        targets: dict[str, list[robot_pb2.JointTarget]] = {r: [] for r in TAKES}
        subs = [bus.subscribe(s, RobotKeys(r).target, robot_pb2.JointTarget, targets[r].append) for r in TAKES]
        clients = {r: RobotClient(s, r, "test") for r in TAKES}
        model = clients["r1"].model()
        start = {r: np.array(c.wait_state().position) for r, c in clients.items()}
        accepted0 = {r: _status(s, r).targets_accepted for r in TAKES}

        # Play both at the same time.
        plays = {r: _palro(stack, "act", TAKES[r], "--model", models[r], "--robot", r) for r in TAKES}
        for p in plays.values():
            _finish(p, 120)
        time.sleep(0.5)
        end = {r: np.array(c.wait_state().position) for r, c in clients.items()}
        accepted = {r: _status(s, r).targets_accepted - accepted0[r] for r in TAKES}
        for h in subs:
            h.undeclare()
        for c in clients.values():
            c.close()

    # Each robot's targets came from its own generator only...
    for robot in TAKES:
        assert targets[robot], robot
        assert {t.source for t in targets[robot]} == {"generator"}
        seqs = [t.seq for t in targets[robot]]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), f"{robot}: targets of two senders"
        # ...and the robot applied no more targets than its own stream had.
        assert 0.8 * len(targets[robot]) <= accepted[robot] <= len(targets[robot]), (robot, accepted[robot])
    # Each robot did its own motion, not the other's: it ended nearer its own
    # take's last pose than the other robot's, on the joints where they differ.
    final = {r: _take_end(TAKES[r]) for r in TAKES}
    differ = np.abs(final["r1"] - final["r2"]) > 0.2
    assert differ.sum() >= 3
    for robot, other in (("r1", "r2"), ("r2", "r1")):
        own = np.abs(end[robot] - final[robot])[differ].mean()
        theirs = np.abs(end[robot] - final[other])[differ].mean()
        assert own < 0.5 * theirs, (robot, own, theirs)
        assert np.abs(end[robot] - start[robot]).max() > 0.5, f"{robot} did not move"
    assert model.names  # both robots describe the same 20 joints


def _take_end(name: str, seconds: float = 3.0) -> np.ndarray:
    from palro_sim.humanoid import load_model
    from palro_svc.recorder import choreo

    ch = choreo.load(ROOT / "choreo" / f"{name}.toml", home=load_model().home)
    return np.asarray(ch.sample_times(np.arange(0.0, min(ch.duration, seconds), 0.01))[-1])


def _status(session, robot: str) -> robot_pb2.RobotStatus:
    latest, sub = bus.subscribe_latest(session, RobotKeys(robot).status, robot_pb2.RobotStatus)
    try:
        msg = latest.wait(3.0)
        assert msg is not None, f"no status from {robot}"
        return msg
    finally:
        sub.undeclare()
