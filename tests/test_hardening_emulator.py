"""Issue 13 §3: the emulator under stress.

- Hostile targets (random, at and past the limits, fast enough to throw the
  free-standing robot over) never push a joint past its limits by more than
  0.002 rad, in what the robot reports and in the physics itself.
- A large render does not stop the control loop or the state stream; renders
  are capped in size and one runs at a time.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pybullet as p
import pytest

from palro_sim.humanoid import load_model
from palro_sim.pybullet_backend import PyBulletBackend
from palro_svc.robot.safety import SafetyFilter
from tests.conftest import wait_for

LIMIT_GOAL = 0.002  # rad


def _excess(q, model) -> float:
    return float(np.maximum(q - model.upper, model.lower - q).max())


@pytest.mark.timeout(120)
@pytest.mark.parametrize("teach", [False, True])
def test_fuzzed_targets_keep_every_joint_within_its_limits(teach):
    model = load_model()
    worst_reported = worst_physical = 0.0
    fell = 0
    for seed in range(2):
        rng = np.random.default_rng(seed)
        with PyBulletBackend(model) as b:
            f = SafetyFilter(model.lower, model.upper, model.max_velocity)
            f.reset(b.read().position)
            if teach:
                b.set_compliant(True)
            dt = b.physics_dt
            for i in range(int(4.0 / dt)):
                if i % 24 == 0:  # a new hostile goal at 10 Hz
                    goal = rng.uniform(model.lower - 1.0, model.upper + 1.0)
                    if rng.random() < 0.5:
                        goal = np.where(rng.random(model.n) < 0.5, model.lower, model.upper)
                    f.set_goal(goal)
                b.command(f.step(dt))
                b.advance(dt)
                physical = np.array([s[0] for s in p.getJointStates(b._body, b._joints, physicsClientId=b._cid)])
                worst_physical = max(worst_physical, _excess(physical, model))
                if i % 2 == 0:
                    worst_reported = max(worst_reported, _excess(b.read().position, model))
            fell += b.read().torso_tilt > 0.5
    print(f"\nworst excess over the limits: reported {worst_reported:.5f} rad, physical {worst_physical:.5f} rad")
    assert fell or teach, "the fuzzer should have thrown the robot over at least once"
    assert worst_reported <= LIMIT_GOAL
    assert worst_physical <= LIMIT_GOAL


@pytest.mark.timeout(120)
def test_a_large_render_does_not_stop_the_state_stream(stack):
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys
    from palro_svc.errors import PalroError
    from palro_svc.robot.client import RobotClient

    stack.start("sim")
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1") as robot:
        wait_for(lambda: any(k.endswith("/alive/sim") for k in bus.alive_keys(s)), 30, 0.2, "sim alive")
        robot.wait_state(10)
        robot.render(64, 48)  # the render worker is up
        arrivals: list[int] = []
        sub = s.declare_subscriber(RobotKeys("r1").state, lambda _s: arrivals.append(time.monotonic_ns()))
        time.sleep(1.0)  # past the pause after the first render
        errors: list[Exception] = []

        def other():
            time.sleep(0.05)
            try:
                robot.render(1280, 720)
            except PalroError as exc:
                errors.append(exc)

        t = threading.Thread(target=other)
        t.start()
        t0 = time.monotonic()
        png = robot.render(1920, 1080)
        took = time.monotonic() - t0
        t.join()
        time.sleep(0.5)
        sub.undeclare()
        assert png.startswith(b"\x89PNG")
        gaps = np.diff(np.array(arrivals)) / 1e9
        print(f"\n1920x1080 render {took:.2f} s; longest state gap meanwhile {gaps.max() * 1e3:.0f} ms")
        # Before: the stream stopped for the whole render (0.59 s on a quiet
        # machine), so its longest gap was the render's duration. Relative to
        # it, the check holds on a loaded 2-core machine too.
        assert gaps.max() < took / 2, (gaps.max(), took)
        # A second render while one runs is refused (busy), not queued behind it.
        assert errors and errors[0].code == "busy", errors
        with pytest.raises(PalroError, match="at most"):
            robot.render(4000, 3000)
