"""`palro X` imports what X needs and no more (cli/main.py): every service of a
stack is a fresh `palro ...` process, so what each start imports is paid
many times over."""

import subprocess
import sys

import pytest

from palro_cli.main import COMMANDS, build_app
from tests.conftest import ROOT


def imported(*args: str) -> set[str]:
    """The modules `palro ARGS` imported (python -X importtime)."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "palro_cli.main", *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    return {line.split("|")[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}


@pytest.mark.timeout(120)
def test_the_router_imports_neither_numpy_nor_the_other_commands():
    mods = imported("router", "--help")
    assert "palro_svc.robot.registry" in mods  # what `palro router`'s module, palro_cli.services, imports
    assert {m for m in mods if m.startswith("palro_cli.")} <= {"palro_cli.common", "palro_cli.services"}
    assert "numpy" not in mods and "torch" not in mods


@pytest.mark.timeout(120)
def test_the_table_names_every_command_and_help_lists_them_all():
    full = build_app()
    names = {c.name for c in full.registered_commands} | {g.name for g in full.registered_groups}
    assert names == set(COMMANDS)
    r = subprocess.run([sys.executable, "-m", "palro_cli.main", "--help"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60, env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    for name in COMMANDS:
        assert f" {name} " in r.stdout, name


@pytest.mark.timeout(60)
def test_a_mistyped_command_still_gets_did_you_mean():
    r = subprocess.run([sys.executable, "-m", "palro_cli.main", "rooter"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "router" in r.stderr
