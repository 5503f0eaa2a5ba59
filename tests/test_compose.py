"""docker-compose.yml: its commands are real, and — wherever a Docker engine
is usable — the image builds, the stack comes up healthy with host
networking on loopback, and `docker-compose run --rm cli demo` runs the main
job through it, writing its report to a bind mount.

The image's base is python:3.11-slim when the engine has it or can pull it;
otherwise (no registry reachable) docker/build-base.sh builds a local
stand-in from a Debian bookworm rootfs, which needs root and debootstrap.
PALRO_BASE names another base image.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.conftest import ROOT, free_port

COMPOSE = ROOT / "docker-compose.yml"
HOST = ROOT / "docker" / "compose.host.yml"
STACK = ["router", "sim", "recorder", "trainer", "generator", "coordinator"]
TAKES = ["exp1_a_turn_left_shake_hands", "exp1_b_turn_right_shake_hands", "exp1_c_bounce_spread_arms",
         "exp1_d_raise_left_hand_pose"]


def services():
    return yaml.safe_load(COMPOSE.read_text())["services"]


def test_every_service_runs_a_real_palro_command_that_joins_the_router():
    svcs = services()
    assert set(STACK) | {"listener", "cli"} <= set(svcs)
    assert svcs["router"]["command"][:1] == ["router"]
    for name, svc in svcs.items():
        command = svc["command"]
        # The same subcommand the process-level tests start; --help parses every option given.
        r = subprocess.run([sys.executable, "-m", "palro_cli.main", *command, "--help"], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, (name, r.stderr)
        if name != "router":
            assert svc["environment"]["PALRO_CONNECT"] == "tcp/router:7447"
        if name != "cli":
            # The healthcheck asks the bus for this very service's liveliness token.
            assert svc["healthcheck"]["test"][-1] == name, name


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose is not installed here")
def test_docker_compose_parses_the_file_and_the_host_override():
    for files in (["-f", str(COMPOSE)], ["-f", str(COMPOSE), "-f", str(HOST)]):
        r = subprocess.run(["docker-compose", *files, "config", "-q"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr


# -- the stack, for real --------------------------------------------------------
def _run(args, timeout, **kw):
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, **kw)


def docker_unusable() -> str | None:
    """Why no stack can run here, or None."""
    for tool in ("docker", "docker-compose"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    try:
        r = _run(["docker", "info", "--format", "{{.ServerVersion}}"], 30)
    except subprocess.TimeoutExpired:
        return "docker info timed out"
    if r.returncode != 0:
        return f"no usable Docker engine: {(r.stderr or r.stdout).strip().splitlines()[-1:]}"
    return None


def base_image() -> str:
    """A base image the engine has, pulled or built here; skips the test when there is none."""
    if os.environ.get("PALRO_BASE"):
        return os.environ["PALRO_BASE"]
    have = lambda tag: _run(["docker", "image", "inspect", tag], 30).returncode == 0  # noqa: E731
    if have("python:3.11-slim") or _run(["docker", "pull", "python:3.11-slim"], 600).returncode == 0:
        return "python:3.11-slim"
    stand_in = "palro-base:bookworm"
    if have(stand_in):
        return stand_in
    if os.geteuid() != 0 or shutil.which("debootstrap") is None:
        pytest.skip("no registry for python:3.11-slim, and building the local stand-in base needs root and debootstrap")
    r = _run([str(ROOT / "docker" / "build-base.sh")], 1200, env=dict(os.environ, BASE_TAG=stand_in))
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return stand_in


class Stack:
    """One docker-compose project with host networking on a free loopback port."""

    def __init__(self, tmp: Path, base: str):
        self.project = f"palrotest{os.getpid()}"
        self.port = free_port()
        self.reports = tmp / "reports"
        self.reports.mkdir()
        self.env = dict(os.environ, PALRO_BASE=base, PALRO_PORT=str(self.port), PALRO_ROUTER_HOST="127.0.0.1",
                        PALRO_REPORTS=str(self.reports), PALRO_HEALTH_INTERVAL="10s", PALRO_ROBOT="r1")
        self.cmd = ["docker-compose", "-p", self.project, "-f", str(COMPOSE), "-f", str(HOST)]

    def __call__(self, *args, timeout=300, check=True):
        r = _run([*self.cmd, *args], timeout, cwd=ROOT, env=self.env)
        if check:
            assert r.returncode == 0, (args, r.stdout[-3000:], r.stderr[-3000:])
        return r

    def wait_healthy(self, services, one_shot=(), timeout: float = 300.0) -> None:
        """Until every service is healthy; `one_shot` containers (they run and exit) are not counted."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            health = self.health()
            for name in one_shot:
                health.pop(name, None)
            if sorted(health) == sorted(services) and set(health.values()) == {"healthy"}:
                return
            # Unhealthy may pass on a loaded host (the next check can succeed); exited does not.
            assert "exited" not in health.values(), (health, self.logs())
            time.sleep(2)
        pytest.fail(f"the stack did not become healthy: {self.health()}\n{self.logs()}")

    def health(self) -> dict[str, str]:
        out = {}
        for cid in self("ps", "-q").stdout.split():
            info = json.loads(_run(["docker", "inspect", cid], 30).stdout)[0]
            name = info["Config"]["Labels"]["com.docker.compose.service"]
            out[name] = info["State"].get("Health", {}).get("Status", info["State"]["Status"])
        return out

    def logs(self) -> str:
        return self("logs", "--no-color", "--tail", "40", check=False).stdout[-6000:]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    reason = docker_unusable()
    if reason:
        pytest.skip(reason)
    s = Stack(tmp_path_factory.mktemp("compose"), base_image())
    t0 = time.monotonic()
    s("build", timeout=1800)
    s.build_s = time.monotonic() - t0
    try:
        s("up", "-d", timeout=300)
        s.wait_healthy(STACK)
        s.up_s = time.monotonic() - t0 - s.build_s
        yield s
    finally:
        s("down", "-v", "--remove-orphans", "-t", "10", timeout=300, check=False)


@pytest.mark.timeout(3600)
def test_the_stack_comes_up_healthy_and_runs_the_demo(stack):
    print(f"build {stack.build_s:.0f} s, healthy after {stack.up_s:.0f} s more")
    # The healthcheck can fail: the listener (profile voice) is not running.
    r = stack("run", "--rm", "cli", "health", "listener", timeout=120, check=False)
    assert r.returncode == 1 and "not alive on the bus (robot r1): listener" in r.stderr, (r.stdout, r.stderr)
    r = stack("run", "--rm", "cli", "health", *STACK, timeout=120)
    assert "alive: " + ", ".join(STACK) in r.stdout

    t0 = time.monotonic()
    r = stack("run", "--rm", "cli", "demo", "--out", "/reports/demo", "--iterations", "100",
              "--seconds-per-take", "1", "--no-gif", timeout=1200, check=False)
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:], stack.logs())
    print(f"demo through the stack: {time.monotonic() - t0:.0f} s")
    summary = (stack.reports / "demo" / "summary.md").read_text()
    for name in TAKES:
        assert name in summary
    assert (stack.reports / "demo" / "fig4a_learning_curve.png").stat().st_size > 0
    # Each store is its service's own volume: the takes are in the recorder's,
    # the model in the trainer's, and the demo joined the stack: it started none
    # of the stack's services, only the simulated instructor of its Q-learning
    # stage (the person, not a service of the stack).
    takes = stack("exec", "-T", "recorder", "find", "/data", "-type", "f").stdout
    assert all(name in takes for name in TAKES), takes
    assert stack("exec", "-T", "trainer", "find", "/data", "-type", "f").stdout.strip()
    pids = stack.reports / "demo" / "logs" / "pids.txt"
    started = {line.split()[0] for line in pids.read_text().splitlines() if line.strip()} if pids.exists() else set()
    assert started <= {"instructor"}, started
