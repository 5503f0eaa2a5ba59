"""Issue 13 §4 and §5: input checks, messages, and a new user's first hour."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest
import typer

from palro_cli.common import cli_errors
from palro_svc.errors import BadRequest
from tests.conftest import PALRO, ROOT, free_port


# -- the error boundary -------------------------------------------------------------

def test_the_cli_turns_domain_errors_into_one_line_and_lets_bugs_through(monkeypatch):
    monkeypatch.delenv("PALRO_DEBUG", raising=False)

    @cli_errors
    def domain():
        raise BadRequest("bad input")

    @cli_errors
    def bug():
        raise ValueError("a real bug")

    with pytest.raises(typer.Exit) as exc:
        domain()
    assert exc.value.exit_code == 1
    with pytest.raises(ValueError, match="a real bug"):  # not hidden behind one line
        bug()
    monkeypatch.setenv("PALRO_DEBUG", "1")
    with pytest.raises(BadRequest):  # PALRO_DEBUG=1: the traceback, even for a domain error
        domain()


def _run(*args, env=None):
    e = dict(os.environ, PALRO_CONNECT=f"tcp/127.0.0.1:{free_port()}", PALRO_MODE="client")
    e.pop("PALRO_DEBUG", None)
    e.update(env or {})
    return subprocess.run(PALRO + list(args), cwd=ROOT, env=e, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("args, needle", [
    (["train", "t1", "--iterations", "-5"], "--iterations must be"),
    (["train", "t1", "--iterations", "100000000"], "--iterations must be"),
    (["train", "t1", "--set", "n_hidden=1000000000"], "n_hidden"),
    (["act", "--pb", "nan,1"], "finite"),
])
def test_bad_numbers_get_one_line_before_anything_is_sent(args, needle):
    r = _run(*args)  # nothing listens on the bus: the check comes first
    assert r.returncode == 1, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr and "ValueError" not in r.stderr


def test_network_sizes_are_bounded():
    from palro_svc.rnnpb.config import config_from_preset

    with pytest.raises(BadRequest, match="n_hidden"):
        config_from_preset("exp1", n_hidden=1_000_000_000)
    with pytest.raises(BadRequest, match="max_iters"):
        config_from_preset("exp1", max_iters=10**9)


# -- first hour ------------------------------------------------------------------------

@pytest.mark.timeout(90)
def test_up_prints_how_the_other_commands_find_the_stack(tmp_path):
    port = free_port()
    env = dict(os.environ, PALRO_DATA=str(tmp_path / "data"), PYTHONUNBUFFERED="1")
    for k in ("PALRO_CONNECT", "PALRO_LISTEN", "PALRO_MODE", "PALRO_ZENOH_CONFIG"):
        env.pop(k, None)
    proc = subprocess.Popen(PALRO + ["up", "--port", str(port), "--services", "recorder"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "export PALRO_CONNECT" in line:
                break
        assert any(f"export PALRO_CONNECT=tcp/127.0.0.1:{port}" in ln for ln in lines), lines
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(20)


def test_takes_show_puts_the_limits_beside_min_and_max():
    import numpy as np
    from rich.console import Console

    from palro_cli.takes_cmds import range_table
    from palro_sim.humanoid import load_model

    model = load_model()
    positions = np.tile(model.home, (3, 1))
    console = Console(width=200, record=True)
    console.print(range_table(model.names, positions, model))
    text = console.export_text()
    assert "lower" in text and "upper" in text
    j = model.names.index("l_elbow")
    assert f"{model.joints[j].upper:+.3f}" in text
    console = Console(width=200, record=True)
    console.print(range_table(model.names, positions, None))  # no robot answering: still the ranges
    assert "min" in console.export_text()
