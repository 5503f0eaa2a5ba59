"""docker-compose.yml stays valid and runs the same commands as the tests."""

import shutil
import subprocess
import sys

import pytest
import yaml

from tests.conftest import ROOT


def services():
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]


def test_every_service_runs_a_real_palro_command_that_joins_the_router():
    svcs = services()
    assert {"router", "sim", "recorder", "trainer", "generator"} <= set(svcs)
    assert svcs["router"]["command"][:1] == ["router"]
    for name, svc in svcs.items():
        command = svc["command"]
        # The same subcommand the process-level tests start; --help parses every option given.
        r = subprocess.run([sys.executable, "-m", "cli.main", *command, "--help"], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, (name, r.stderr)
        if name != "router":
            assert svc["environment"]["PALRO_CONNECT"] == "tcp/router:7447"


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose is not installed here")
def test_docker_compose_parses_the_file():
    r = subprocess.run(["docker-compose", "-f", str(ROOT / "docker-compose.yml"), "config", "-q"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
