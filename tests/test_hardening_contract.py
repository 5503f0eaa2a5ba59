"""Issue 13 §1: the robot contract as an adapter author meets it.

Unit tests drive the shared robot node around the numpy-only skeleton
backend (no bus, no PyBullet); process-level ones run `palro sim --backend
skeleton` on a private router.
"""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest

from palro.v1 import robot_pb2
from palro_svc.bus.keys import RobotKeys
from palro_svc.robot.node import NodeConfig, RobotNode
from palro_svc.robot.skeleton import SkeletonBackend
from tests.conftest import ROOT, wait_for


def make_node(**kw) -> tuple[RobotNode, SkeletonBackend]:
    backend = SkeletonBackend()
    node = RobotNode(backend, RobotKeys("r1"), NodeConfig(speed=0, **kw))
    node.filter.reset(backend.read().position)
    node._running = True
    node._wall0 = time.monotonic()
    return node, backend


def target(node, pose, seq, stamp_ns=None, source="test"):
    return robot_pb2.JointTarget(stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns, seq=seq,
                                 position=list(map(float, pose)), source=source)


# -- the skeleton backend ----------------------------------------------------------

def test_skeleton_tracks_commands_within_limits_and_has_no_imu():
    b = SkeletonBackend()
    model = b.model
    goal = model.home.copy()
    goal[2] = model.lower[2]  # l_shoulder_pitch to its limit
    for _ in range(400):      # 2 s at 200 Hz
        b.command(goal)
        b.advance(b.physics_dt)
    m = b.read()
    assert abs(m.position[2] - goal[2]) < 0.01
    assert np.all(m.position >= model.lower) and np.all(m.position <= model.upper)
    assert math.isnan(m.torso_tilt), "no IMU: the tilt is unknown, not made up"
    # No renderer: the contract's default answers "unsupported" at once.
    from palro_svc.errors import PalroError

    with pytest.raises(PalroError) as exc:
        b.render_png(64, 48, 0.0, 0.0, 1.0)
    assert exc.value.code == "unsupported" and "no renderer" in str(exc.value)


# -- rule 5 and the counters ------------------------------------------------------

def test_an_older_target_arriving_later_is_dropped_and_counted():
    node, b = make_node()
    node._set_mode(robot_pb2.MODE_FOLLOW)
    home = b.model.home
    newer, older = home.copy(), home.copy()
    newer[2], older[2] = -0.5, -1.0
    t = time.time_ns()
    node._on_target(target(node, newer, seq=10, stamp_ns=t))
    node._on_target(target(node, older, seq=9, stamp_ns=t - 1_000_000))   # older stamp, lower seq
    node._on_target(target(node, older, seq=11, stamp_ns=t - 1_000_000))  # older stamp alone
    node._on_target(target(node, older, seq=10, stamp_ns=t))              # same stamp, no newer seq
    assert node.filter.goal[2] == pytest.approx(-0.5)
    assert node.accepted == 1
    st = node.status()
    assert st.targets_rejected == 3
    assert "older" in st.last_rejection
    # A sender that restarts (seq from 1 again) with a fresh stamp is heard.
    node._on_target(target(node, older, seq=1, stamp_ns=time.time_ns()))
    assert node.filter.goal[2] == pytest.approx(-1.0)
    # Another sender has its own order.
    node._on_target(target(node, newer, seq=1, stamp_ns=time.time_ns(), source="other"))
    assert node.filter.goal[2] == pytest.approx(-0.5)


def test_malformed_targets_are_counted_in_every_mode():
    node, b = make_node()
    for mode in (robot_pb2.MODE_HOLD, robot_pb2.MODE_TEACH, robot_pb2.MODE_FOLLOW):
        node._set_mode(mode)
        node._on_target(robot_pb2.JointTarget(seq=1, position=[0.0, 1.0], source="bad"))
    assert node.status().targets_rejected == 3
    assert node.accepted == 0


def test_latency_statistics_ignore_bogus_stamps():
    node, b = make_node()
    node._set_mode(robot_pb2.MODE_FOLLOW)
    pose = b.model.home
    for seq in range(1, 50):
        node._on_target(target(node, pose, seq=seq))
    node._on_target(target(node, pose, seq=50, stamp_ns=1))                        # 1970
    node._on_target(target(node, pose, seq=51, stamp_ns=time.time_ns() + 10**15))  # years ahead
    st = node.status()
    assert 0 <= st.target_latency_p99_us < 1e6, st.target_latency_p99_us


# -- unknown tilt -----------------------------------------------------------------

def test_unknown_tilt_reads_as_unknown_in_status_and_act():
    from palro_cli.robot_cmds import _status_view
    from palro_svc.generator.client import Timeline
    from palro_svc.robot.posture import upright_of
    from rich.console import Console

    node, b = make_node()
    node._publish_state(type("P", (), {"put": lambda self, m: None})())
    st = node.status()
    assert math.isnan(st.torso_tilt)
    assert upright_of(st) is None
    console = Console(width=200, record=True)
    state = robot_pb2.JointState(position=b.model.home.tolist())
    console.print(_status_view([], b.model, state, 100.0, st))
    text = console.export_text()
    assert "FALLEN" not in text and "nan" not in text
    assert "upright unknown" in text
    tl = Timeline()
    tl.segments.append((1, "playing", 0, "p"))
    tl.end_ns = 10
    tl.robot += [(2, False, math.nan), (5, False, math.nan)]
    assert tl.upright_always is None
    assert tl.upright_between(1, 10) is None
    tl.robot.append((6, True, 0.1))
    assert tl.upright_always is True


# -- error codes and the written contract -----------------------------------------

def test_one_list_of_error_codes():
    from palro_svc import errors

    proto = (ROOT / "proto" / "palro" / "v1" / "common.proto").read_text()
    in_proto = set(re.findall(r'"([a-z_]+)"', proto.split("message Error")[1].split("}")[0]))
    readme = (ROOT / "proto" / "README.md").read_text()
    table = readme.split("### Error codes")[1].split("\n#")[0]
    in_readme = set(re.findall(r"^\| `([a-z_]+)` \|", table, re.M))
    in_code = set(errors.ERROR_CODES)
    assert in_proto == in_readme == in_code, (in_proto, in_readme, in_code)
    assert {"bad_request", "not_found", "conflict", "busy", "unsupported", "unreachable", "internal"} == in_code
    for code in in_code:
        assert errors.remote_error("k", code, "x").code == code


def test_proto_readme_answers_the_adapter_authors_questions():
    text = " ".join((ROOT / "proto" / "README.md").read_text().split())  # line breaks do not matter
    for needle in (
        "initial mode",               # the robot's initial mode
        "counted in `RobotStatus.targets_rejected` in every mode",
        "palro sim --watchdog",       # how the watchdog timeout is configured
        "service name is free",
        "client mode",                # how to join
        "multicast scouting off",
        "The URDF in the description",
        "joint limits come from the description",
        "no IMU",
        "this robot has no renderer",
        "older `stamp_ns`",           # rule 5
    ):
        assert needle in text, needle


# -- on the bus -------------------------------------------------------------------

@pytest.mark.timeout(60)
def test_render_on_a_robot_without_renderer_fails_at_once(stack, tmp_path):
    stack.start("sim", "--backend", "skeleton")
    from palro_svc import bus

    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/sim") for k in bus.alive_keys(s)), 30, 0.2, "sim alive")
    t0 = time.monotonic()
    r = stack.run("robot", "render", str(tmp_path / "x.png"), timeout=30)
    took = time.monotonic() - t0
    assert r.returncode == 1, r.stdout + r.stderr
    assert "this robot has no renderer" in r.stderr
    assert "Traceback" not in r.stderr
    assert took < 10, took
    r = stack.run("status", "--once", timeout=30)
    assert r.returncode == 0, r.stderr
    assert "upright unknown" in r.stdout and "FALLEN" not in r.stdout


@pytest.mark.timeout(60)
def test_render_against_an_adapter_that_serves_no_render_key(stack):
    """A foreign adapter that never declares palro/<robot>/render: the client
    says so at once instead of waiting out its timeout."""
    from palro.v1 import common_pb2
    from palro_svc import bus
    from palro_svc.errors import PalroError
    from palro_svc.robot.client import RobotClient

    model = SkeletonBackend().model
    with bus.open_session(stack.bus_config()) as s:
        served = bus.serve(s, RobotKeys("r1").description, common_pb2.Empty, lambda _r: model.to_description())
        try:
            with RobotClient(s, "r1") as robot:
                t0 = time.monotonic()
                with pytest.raises(PalroError) as exc:
                    robot.render(64, 48)
                assert time.monotonic() - t0 < 10
                assert exc.value.code == "unsupported" and "no renderer" in str(exc.value)
        finally:
            served.undeclare()
