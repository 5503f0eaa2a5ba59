"""The compose stack's secure profile (docker/compose.secure.yml): each service
joins with its own role's certificate, and — wherever a Docker engine is
usable — the stack comes up with host networking on loopback behind a
mutual-TLS router, the operator runs the demo through it, a viewer watches
but cannot move the robot or change its mode, and a client without a
certificate cannot join.

The image and its base are those of tests/test_compose.py (the same
`docker-compose build`, cached when that test ran first).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import time

import pytest
import yaml

from palro_svc.bus import secure
from palro_svc.bus.registry import SERVICES
from tests.conftest import ROOT
from tests.test_compose import COMPOSE, HOST, STACK, TAKES, Stack, base_image, docker_unusable

SECURE = ROOT / "docker" / "compose.secure.yml"
SECURE_HOST = ROOT / "docker" / "compose.secure-host.yml"
FILES_BRIDGE = [COMPOSE, SECURE]
FILES_HOST = [COMPOSE, HOST, SECURE, SECURE_HOST]
# A service's command -> the role it runs as (`palro listen` runs as the listener, `palro view` as the viewer).
ROLE_OF_COMMAND = {s.cli: s.name for s in SERVICES.values()}


def _merged(files) -> dict:
    r = subprocess.run(["docker-compose", *[a for f in files for a in ("-f", str(f))], "config"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return yaml.safe_load(r.stdout)["services"]


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose is not installed here")
@pytest.mark.parametrize("files", [FILES_BRIDGE, FILES_HOST], ids=["bridge", "host"])
def test_every_service_joins_over_tls_with_its_own_roles_config(files):
    svcs = _merged(files)
    robot = svcs["sim"]["environment"]["PALRO_ROBOT"]
    for name, svc in svcs.items():
        if name == "secure-init":
            continue
        env = svc["environment"]
        # Only its own volume (its own role's file), read-only; the whole profile only in secure-init.
        profile = [v for v in svc["volumes"] if v.startswith("secure") or ":/secure" in v]
        assert profile == [f"secure-{name}:/secure:ro"], (name, svc["volumes"])
        if name == "router":
            assert svc["command"][:3] == ["router", "--zenoh-config", "/secure/router.json5"]
            assert svc["command"][4].startswith("tls/")
            # Its healthcheck watches as the viewer; the router itself dials nobody.
            assert env["PALRO_CONNECT"] == "" and env["PALRO_ZENOH_CONFIG"] == "/secure/viewer.json5"
            continue
        assert env["PALRO_CONNECT"].startswith("tls/"), name
        if name == "cli":
            assert env["PALRO_ZENOH_CONFIG"] == "/secure/operator.json5"
            continue
        role = ROLE_OF_COMMAND.get(svc["command"][0], svc["command"][0])
        bound = secure.ROLES[role].robot_bound
        # Never the operator's certificate, and a robot's service only that robot's.
        assert env["PALRO_ZENOH_CONFIG"] == f"/secure/{secure.role_id(role, robot if bound else None)}.json5", name
    assert svcs["router"]["depends_on"]["secure-init"]["condition"] == "service_completed_successfully"
    assert sorted(svcs["secure-init"]["volumes"]) == sorted(
        ["secure:/secure:rw"] + [f"secure-{name}:/deploy/{name}:rw" for name in svcs if name != "secure-init"])
    if files is FILES_HOST:
        assert all(svcs[s]["environment"]["PALRO_CONNECT"].startswith("tls/127.0.0.1:") for s in STACK[1:])
        assert svcs["router"]["command"][4].startswith("tls/127.0.0.1:")


# -- the secure stack, for real -------------------------------------------------
class SecureStack(Stack):
    """test_compose's host-networking stack with the secure profile stacked on."""

    def __init__(self, tmp, base):
        super().__init__(tmp, base)
        self.project = self.project.replace("palrotest", "palrosecure")
        self.cmd = ["docker-compose", "-p", self.project, *[a for f in FILES_HOST for a in ("-f", str(f))]]

    def cli(self, *args, role: str | None = None, timeout=120, check=True):
        env = ["-e", f"PALRO_ZENOH_CONFIG={'' if role == '' else f'/secure/{role}.json5'}"] if role is not None else []
        return self("run", "--rm", "-T", *env, "cli", *args, timeout=timeout, check=check)


def one_line_error(r) -> str:
    """palro's own stderr: exit 1 and one line. docker-compose run adds its
    "Creating ..." progress and, on failure, the exit code as a last line."""
    assert r.returncode == 1, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.replace("\r", "").splitlines()
             if ln.strip() and not re.match(r"^(Creating|Starting) \S+ \.\.\.", ln) and ln.strip() != "1"]
    assert len(lines) == 1, r.stderr
    return lines[0]


def mode_and_targets(stack) -> tuple[str, int]:
    out = stack.cli("status", "--once", role="viewer").stdout
    m = re.search(r"mode (\w+) .*targets (\d+) ok", out)
    assert m, out
    return m.group(1), int(m.group(2))


@pytest.fixture(scope="module")
def sstack(tmp_path_factory):
    reason = docker_unusable()
    if reason:
        pytest.skip(reason)
    s = SecureStack(tmp_path_factory.mktemp("compose-secure"), base_image())
    t0 = time.monotonic()
    s("build", timeout=1800)
    s.build_s = time.monotonic() - t0
    try:
        s("up", "-d", timeout=300)
        s.wait_healthy(STACK, one_shot=("secure-init",))
        s.up_s = time.monotonic() - t0 - s.build_s
        yield s
    finally:
        s("down", "-v", "--remove-orphans", "-t", "10", timeout=300, check=False)


@pytest.mark.timeout(3600)
def test_the_secure_stack_refuses_viewers_and_strangers_and_runs_the_operators_demo(sstack):
    print(f"build {sstack.build_s:.0f} s, healthy after {sstack.up_s:.0f} s more")
    # secure-init made the profile once; the router listens on TLS only.
    assert "Clients connect to" in sstack("logs", "--no-color", "secure-init").stdout
    r = sstack.cli("health", *STACK)
    assert "alive: " + ", ".join(STACK) in r.stdout

    # No certificate: refused at the door, and told so.
    line = one_line_error(sstack.cli("status", "--once", role="", check=False))
    assert "authentication failed" in line, line
    # Plain TCP to the TLS port: the same.
    line = one_line_error(sstack.cli("status", "--once", "--connect", f"tcp/127.0.0.1:{sstack.port}",
                                     role="", check=False))
    assert "authentication failed" in line, line

    # The viewer watches ...
    mode, accepted = mode_and_targets(sstack)
    assert mode == "hold"
    assert sstack.cli("robot", "mode", role="viewer").stdout.strip() == "hold"
    # ... but cannot change the mode or move the robot: one line, exit 1, nothing changed.
    line = one_line_error(sstack.cli("robot", "mode", "follow", role="viewer", check=False))
    assert "mode/set" in line, line
    line = one_line_error(sstack.cli("robot", "pose", "l_shoulder_pitch=-1.2", "--timeout", "5", role="viewer",
                                     check=False))
    assert "mode/set" in line, line
    assert mode_and_targets(sstack) == ("hold", accepted)

    # The operator (the cli container's default) runs the main job.
    t0 = time.monotonic()
    r = sstack.cli("demo", "--out", "/reports/demo", "--iterations", "100", "--seconds-per-take", "1", "--no-gif",
                   timeout=1200, check=False)
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:], sstack.logs())
    print(f"secure demo through the stack: {time.monotonic() - t0:.0f} s")
    summary = (sstack.reports / "demo" / "summary.md").read_text()
    for name in TAKES:
        assert name in summary
    takes = sstack("exec", "-T", "recorder", "find", "/data", "-type", "f").stdout
    assert all(name in takes for name in TAKES), takes
    # The operator's targets did reach the robot (the viewer's refusal above was not a dead robot).
    assert mode_and_targets(sstack)[1] > accepted


def _started(stack) -> dict[str, str]:
    """Each running service's container start time."""
    out = {}
    for name in STACK:
        cid = stack("ps", "-q", name).stdout.strip()
        out[name] = subprocess.run(["docker", "inspect", "-f", "{{.State.StartedAt}}", cid], capture_output=True,
                                   text=True, timeout=60, check=True).stdout.strip()
    return out


@pytest.mark.timeout(900)
def test_each_container_holds_its_own_key_and_a_rotated_key_is_refused(sstack, tmp_path):
    # Each container sees its own role's file only (the router also the viewer's, the cli the operator's and
    # the viewer's); the CA and the other roles' keys stay in secure-init's volume.
    robot = "r1"
    own = {"router": "router.json5 viewer.json5", "sim": f"sim.{robot}.json5",
           "recorder": f"recorder.{robot}.json5", "trainer": "trainer.json5",
           "generator": f"generator.{robot}.json5", "coordinator": f"coordinator.{robot}.json5"}
    for name in STACK:
        if name in own:
            assert sstack("exec", "-T", name, "ls", "/secure").stdout.split() == own[name].split(), name
    # The viewer's key leaks: keep a copy, rotate it, give the services their files again.
    (tmp_path / "old").mkdir()
    old = sstack("run", "--rm", "-T", "--entrypoint", "cat", "secure-init", "/secure/viewer.json5").stdout
    (tmp_path / "old" / "viewer.json5").write_text(old)
    before = _started(sstack)
    r = sstack("run", "--rm", "-T", "--entrypoint", "palro", "secure-init", "secure", "rotate", "/secure", "viewer")
    assert "viewer#2" in r.stdout, r.stdout
    sstack("run", "--rm", "-T", "secure-init")
    # The router rereads its config: the new key works, the old one is refused; no other container restarted.
    deadline = time.monotonic() + 120
    while sstack("logs", "--no-color", "router").stdout.count("changed: restarting the router") < 1:
        assert time.monotonic() < deadline, sstack.logs()
        time.sleep(1)
    time.sleep(3)  # the clients reconnect
    assert sstack.cli("robot", "mode", role="viewer").stdout.strip() in ("hold", "follow", "teach")
    line = one_line_error(sstack("run", "--rm", "-T", "-v", f"{tmp_path / 'old'}:/old:ro",
                                 "-e", "PALRO_ZENOH_CONFIG=/old/viewer.json5", "cli", "robot", "mode",
                                 check=False))
    assert "may this certificate's role use it" in line, line
    assert _started(sstack) == before
    r = sstack.cli("health", *STACK)
    assert "alive: " + ", ".join(STACK) in r.stdout
