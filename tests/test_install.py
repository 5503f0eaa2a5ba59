"""A non-editable install works away from the source tree.

The package is built from a copy of the sources and installed (not editable)
into a fresh virtual environment; the copy is then deleted and `palro demo`
runs from another directory, so the shipped choreographies, the URDF and the
.proto files can only come from the package data. The third-party
dependencies (torch, pybullet, ...) are the ones of the running environment,
reached through a .pth line, so the test does not reinstall torch: what it
checks is palro's own packaging. The full install with every dependency is
the image build (tests/test_compose.py), which runs the demo the same way.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from palro_svc.lifecycle import PARENT_ENV
from tests.conftest import ROOT

# Source folder -> installed package (pyproject.toml's package-dir).
PACKAGES = {"choreo": "palro_choreo", "sim": "palro_sim", "proto/palro": "palro", "palro_svc": "palro_svc",
            "cli": "palro_cli"}
NOT_SHIPPED = (".py", ".pyc", ".md")
COPY_IGNORE = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.pyc", "build", "dist", "*.egg-info",
                                     ".pytest_cache", "demo-report", "compose-report")


def data_files() -> dict[str, list[str]]:
    """Every data file of every package in the source tree, by installed package."""
    out = {}
    for src, pkg in PACKAGES.items():
        base = ROOT / src
        out[pkg] = sorted(str(p.relative_to(base)) for p in base.rglob("*")
                          if p.is_file() and "__pycache__" not in p.parts and not p.name.endswith(NOT_SHIPPED))
    return out


def clean_env(tmp: Path) -> dict:
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               # it stops with this worker however the worker ends (a killed suite leaves no demo running)
               **{PARENT_ENV: str(os.getpid())}, PALRO_DATA=str(tmp / "data"))
    for k in ("PALRO_CONNECT", "PALRO_LISTEN", "PALRO_MODE", "PALRO_ZENOH_CONFIG", "PYTHONPATH", "VIRTUAL_ENV"):
        env.pop(k, None)
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv, site-packages) of a fresh non-editable install; the sources are gone."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=COPY_IGNORE)
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    # The running environment's packages (pip, setuptools, torch, ...), after the venv's own.
    (site / "zz_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                        "--no-cache-dir", str(src)], cwd=tmp, env=clean_env(tmp), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    shutil.rmtree(src)
    return venv, site


@pytest.mark.timeout(300)
def test_the_install_is_not_editable_and_carries_every_data_file(installed):
    venv, site = installed
    r = subprocess.run([str(venv / "bin" / "python"), "-c",
                        "import palro_svc, palro_cli, palro_choreo, palro_sim, palro.v1; "
                        "print(palro_svc.__file__); print(palro_choreo.__file__)"],
                       cwd=venv.parent, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for line in r.stdout.split():
        assert Path(line).is_relative_to(site), line
    assert not list(site.glob("__editable__*")), "an editable install"
    missing = [f"{pkg}/{f}" for pkg, files in data_files().items() for f in files if not (site / pkg / f).is_file()]
    assert not missing, f"not installed: {missing}"
    assert len(data_files()["palro_choreo"]) >= 7 and "robot/palro.urdf" in data_files()["palro_svc"]
    # The robots come from the installed metadata (the palro.backends entry points).
    r = subprocess.run([str(venv / "bin" / "python"), "-c",
                        "from palro_svc.robot import registry; print(*registry.names())"],
                       cwd=venv.parent, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and {"pybullet", "skeleton"} <= set(r.stdout.split()), r.stderr


@pytest.mark.timeout(400)
def test_palro_demo_runs_from_another_directory(installed, tmp_path):
    venv, site = installed
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = subprocess.run([str(venv / "bin" / "palro"), "demo", "--out", "report", "--iterations", "100",
                        "--seconds-per-take", "1", "--no-gif"],
                       cwd=elsewhere, env=clean_env(tmp_path), capture_output=True, text=True, timeout=380)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    summary = (elsewhere / "report" / "summary.md").read_text()
    for name in ("exp1_a_turn_left_shake_hands", "exp1_b_turn_right_shake_hands", "exp1_c_bounce_spread_arms",
                 "exp1_d_raise_left_hand_pose"):
        assert name in summary
    assert (elsewhere / "report" / "fig4a_learning_curve.png").stat().st_size > 0


def test_without_the_choreographies_the_error_says_what_is_missing(installed, tmp_path):
    venv, site = installed
    broken = tmp_path / "broken"
    # The same install without its choreographies: a copy, the shared one stays whole.
    shutil.copytree(venv, broken / "venv", symlinks=True)
    bsite = broken / "venv" / site.relative_to(venv)
    for toml in (bsite / "palro_choreo").glob("*.toml"):
        toml.unlink()
    r = subprocess.run([str(broken / "venv" / "bin" / "python"), "-m", "palro_cli.main", "demo", "--out", "report"],
                       cwd=broken, env=clean_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stdout + r.stderr
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1, err
    assert "no shipped choreography exp1_*.toml" in err and "palro_choreo" in err and "reinstall" in err, err
    assert not (broken / "report").exists()
