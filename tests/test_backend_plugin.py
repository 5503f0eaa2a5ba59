"""Robots as plug-ins: a backend from another installed package appears in
`palro sim --backend` with no edit to palro, and is served on the bus.

The package is tests/backend_plugin (a two-joint pan-tilt head written
against palro_svc.robot.backend alone). It is built from a copy in a temp dir
and installed into the running environment for this module only.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from importlib.metadata import EntryPoint

import numpy as np
import pytest

from palro_svc import bus
from palro_svc.errors import BadRequest, BusError, PalroError
from palro_svc.robot import registry
from palro_svc.robot.backend import BackendOptions
from palro_svc.robot.client import RobotClient
from tests.conftest import PALRO, ROOT, wait_for

PLUGIN = ROOT / "tests" / "backend_plugin"
DIST = "palro-toy-robot"


def pip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", *args],
                          capture_output=True, text=True, timeout=120)


def answers(robot: RobotClient):
    """The robot's model once it answers (None until then)."""
    try:
        return robot.model(timeout=1.0)
    except BusError:
        return None


def backends_seen_by_a_new_process() -> list[str]:
    out = subprocess.run([sys.executable, "-c", "from palro_svc.robot import registry; print(*registry.names())"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT, check=True)
    return out.stdout.split()


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    # A copy, so that the build's egg-info and build/ stay out of the source tree.
    src = tmp_path_factory.mktemp("plugin") / "src"
    shutil.copytree(PLUGIN, src, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "build"))
    r = pip("install", "--no-deps", "--no-build-isolation", "--no-index", "--no-cache-dir", str(src))
    try:
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        yield
    finally:
        r = pip("uninstall", "-y", DIST)
        assert r.returncode == 0, r.stderr[-2000:]
    assert "toy" not in backends_seen_by_a_new_process(), "uninstalled, the backend must be gone"


@pytest.mark.timeout(240)
def test_an_installed_backend_is_registered_and_an_unknown_one_is_refused_naming_it(installed):
    assert {"pybullet", "skeleton", "toy"} <= set(backends_seen_by_a_new_process())
    r = subprocess.run(PALRO + ["sim", "--help"], capture_output=True, text=True, timeout=60, cwd=ROOT,
                       env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0 and "the robot backend: dynamixel, pybullet, skeleton, toy" in r.stdout, r.stdout
    r = subprocess.run(PALRO + ["sim", "--backend", "no-such-robot"], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert r.returncode == 1
    lines = (r.stdout + r.stderr).strip().splitlines()
    assert len(lines) == 1, lines
    assert "unknown backend 'no-such-robot'" in lines[0]
    assert "pybullet" in lines[0] and "skeleton" in lines[0] and "toy" in lines[0]


@pytest.mark.timeout(240)
def test_an_installed_backend_serves_its_own_joints_on_the_bus(installed, stack):
    sim = stack.start("sim", "--backend", "toy", "--physics-hz", "200", name="sim-toy")
    with bus.open_session(stack.bus_config()) as session, RobotClient(session, "r1") as robot:
        model = wait_for(lambda: answers(robot), 60, 0.2, "the toy robot's description")
        assert model.names == ("pan", "tilt") and model.backend == "toy"
        first = robot.wait_state(5.0)
        assert len(first.position) == 2
        later = wait_for(lambda: (s := robot.states.peek()) and s.seq > first.seq and s, 5.0,
                         what="a newer joint state")
        assert len(later.position) == 2
        # The shared node drives it like any robot: follow mode, safety, the state stream.
        reached = robot.move_to({"pan": 0.6, "tilt": -0.3}, timeout=10.0)
        np.testing.assert_allclose(reached, [0.6, -0.3], atol=0.02)
    assert sim.proc.poll() is None, sim.log[-2000:]
    assert sim.stop() == 0, sim.log[-2000:]


# -- the registry's refusals, without installing anything ---------------------------

class _Dist:
    """What registry.registered reads of an installed distribution."""

    def __init__(self, name: str, **backends: str):
        self.metadata = {"Name": name}
        self.entry_points = [EntryPoint(n, v, registry.GROUP) for n, v in backends.items()]


def not_a_backend(options):
    return object()


def refuses_its_options(options):
    raise ValueError(f"no robot called {options.robot_id!r} here")


def _installed(monkeypatch, *dists):
    monkeypatch.setattr(registry, "distributions", lambda: list(dists))


@pytest.mark.timeout(20)
def test_two_packages_claiming_one_name_are_an_error_and_two_copies_of_one_are_not(monkeypatch):
    here = "tests.test_backend_plugin:not_a_backend"
    _installed(monkeypatch, _Dist("palro", a=here), _Dist("Palro", a=here + "_old"), _Dist("other", b=here))
    assert registry.names() == ["a", "b"]
    assert registry.registered()["a"].value == here  # the first copy on sys.path
    _installed(monkeypatch, _Dist("palro", a=here), _Dist("other-pkg", a=here))
    with pytest.raises(PalroError, match="'a' is registered twice: by palro .* and by other-pkg"):
        registry.names()


@pytest.mark.timeout(20)
@pytest.mark.parametrize("value, error, match", [
    ("tests.test_backend_plugin:not_a_backend", PalroError, "returned a object, not a .*RobotBackend"),
    ("tests.test_backend_plugin:refuses_its_options", BadRequest, "backend 'x': no robot called 'r9' here"),
    ("tests.no_such_module:Backend", PalroError, r"backend 'x' \(tests.no_such_module:Backend\) could not be loaded"),
    ("tests.test_backend_plugin:NoSuchClass.from_options", PalroError, "could not be loaded"),
])
def test_a_backend_that_cannot_open_says_so_in_one_line(monkeypatch, value, error, match):
    _installed(monkeypatch, _Dist("somebody", x=value))
    with pytest.raises(error, match=match):
        registry.open_backend(BackendOptions(robot_id="r9", backend="x"))
    with pytest.raises(BadRequest, match="unknown backend 'y': use x"):
        registry.open_backend(BackendOptions(robot_id="r9", backend="y"))
