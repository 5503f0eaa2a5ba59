"""Issue 13 §2: data that must not be lost or wrong."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from palro_svc.errors import BadRequest
from palro_svc.recorder import choreo
from palro_svc.recorder import csv_io
from palro_svc.robot.model import JOINT_NAMES
from tests.conftest import ROOT, wait_for


# -- choreographies ----------------------------------------------------------------

def test_a_choreography_without_keyframes_is_refused():
    with pytest.raises(BadRequest, match="no keyframes"):
        choreo.parse('name = "empty"\nduration = 2.0\n', source="empty.toml")


def test_a_binary_choreography_names_the_file_and_the_problem(tmp_path):
    path = tmp_path / "junk.toml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x01binary")
    with pytest.raises(BadRequest) as exc:
        choreo.load(path)
    msg = str(exc.value)
    assert str(path) in msg and "UTF-8" in msg


def test_a_choreography_has_a_maximum_duration():
    with pytest.raises(BadRequest, match="at most"):
        choreo.parse("duration = 100000.0\n[[keyframe]]\nt = 1.0\nhead_pan = 0.1\n", source="long.toml")
    # A repeat that runs for days is refused the same way (before expanding it).
    with pytest.raises(BadRequest, match="at most"):
        choreo.parse("[[repeat]]\nstart = 0.0\nperiod = 1.0\ncount = 100000000\n"
                     "[[repeat.keyframes]]\nat = 0.5\nhead_pan = 0.1\n", source="many.toml")


# -- CSV import against the robot's limits -------------------------------------------

def _model():
    from palro_sim.humanoid import load_model

    return load_model()


def _csv(rows) -> str:
    head = "time," + ",".join(JOINT_NAMES)
    return head + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n"


def test_import_refuses_values_outside_the_joint_limits():
    model = _model()
    rows = [[0.0, *model.home], [0.1, *model.home], [0.2, *model.home]]
    j = JOINT_NAMES.index("l_elbow")
    rows[2][1 + j] = 99.0
    with pytest.raises(BadRequest) as exc:
        csv_io.parse_csv(_csv(rows), "x.csv", limits=model)
    msg = str(exc.value)
    lo, hi = model.joints[j].lower, model.joints[j].upper
    assert "x.csv: line 4, column" in msg and f"column {j + 2}" in msg
    assert "l_elbow" in msg and "99" in msg and f"{hi:g}" in msg, msg
    # --clip clamps instead, and says how much it changed.
    table = csv_io.parse_csv(_csv(rows), "x.csv", limits=model, clip=True)
    assert table.positions[2, j] == pytest.approx(hi)
    assert table.clipped == 1
    assert lo <= table.positions.min(axis=0)[j]


def test_import_in_degrees_checks_the_limits_in_radians():
    model = _model()
    rows = [[0.0, *np.degrees(model.home)], [0.1, *np.degrees(model.home)]]
    table = csv_io.parse_csv(_csv(rows), "d.csv", degrees=True, limits=model)
    assert np.allclose(table.positions[0], model.home)


def test_export_refuses_a_missing_directory(tmp_path):
    out = tmp_path / "missing" / "dirs" / "x.csv"
    with pytest.raises(BadRequest, match="no such directory"):
        csv_io.write_csv(out, np.array([0.0, 0.1]), np.zeros((2, 2)), ["a", "b"])
    assert not (tmp_path / "missing").exists()


# -- the recorder and its requesters ------------------------------------------------

REQUESTER = r"""
import sys, time
from palro_svc import bus
from palro_svc.recorder.client import RecorderClient
cfg = bus.BusConfig(mode="client", connect=[sys.argv[1]])
with bus.open_session(cfg) as s:
    rc = RecorderClient(s, "r1")
    rc.start("orphan", method="keyframes")
    print("started", flush=True)
    time.sleep(600)
"""


def _up(stack, *services):
    from palro_svc import bus

    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: all(any(k.endswith(f"/alive/{n}") for k in bus.alive_keys(s)) for n in services),
                 30, 0.2, f"{services} alive")


@pytest.mark.timeout(90)
def test_the_recorder_ends_a_take_whose_requester_died(stack, tmp_path):
    from palro_svc import bus
    from palro_svc.recorder.client import RecorderClient, TakesClient

    stack.start("sim", "--backend", "skeleton")
    stack.start("recorder")
    _up(stack, "sim", "recorder")
    proc = subprocess.Popen([sys.executable, "-c", REQUESTER, stack.endpoint], cwd=ROOT, env=stack.env,
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == "started"
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGKILL)  # kill -9 mid-recording
        proc.wait(5)
        with bus.open_session(stack.bus_config()) as s:
            rc = RecorderClient(s, "r1")
            wait_for(lambda: not rc.status().recording, 15, 0.2, "the recorder to end the orphaned take")
            meta = next(m for m in TakesClient(s, "r1").list() if m.name == "orphan")
        assert "requester_gone" in meta.flags
        assert meta.samples > 50  # what was recorded is kept
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


@pytest.mark.timeout(90)
def test_every_take_has_a_maximum_duration(stack):
    from palro_svc import bus
    from palro_svc.recorder.client import RecorderClient

    stack.start("sim", "--backend", "skeleton")
    stack.start("recorder", "--max-take", "2")
    _up(stack, "sim", "recorder")
    with bus.open_session(stack.bus_config()) as s:
        rc = RecorderClient(s, "r1")
        with pytest.raises(BadRequest, match="at most 2"):
            rc.start("too_long", max_duration_s=5.0)
        rc.start("unbounded")  # no max_duration_s: the recorder's maximum applies
        wait_for(lambda: not rc.status().recording, 10, 0.2, "the take to end at the maximum")
        st = rc.status()
        assert st.last.name == "unbounded" and 1.8 <= st.last.duration_s <= 2.6, st.last.duration_s


@pytest.mark.timeout(90)
def test_takes_import_and_export_on_the_bus(stack, tmp_path):
    """`palro takes import` checks the robot's limits (or clips); `export`
    never creates folders."""
    model = _model()
    stack.start("sim", "--backend", "skeleton")
    stack.start("recorder")
    _up(stack, "sim", "recorder")
    rows = [[0.0, *model.home], [0.1, *model.home], [0.2, *model.home]]
    rows[1][1 + JOINT_NAMES.index("l_elbow")] = 99.0
    path = tmp_path / "wild.csv"
    path.write_text(_csv(rows))
    r = stack.run("takes", "import", str(path), timeout=60)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "line 3, column" in r.stderr and "l_elbow = 99 rad is outside its limits" in r.stderr, r.stderr
    r = stack.run("takes", "import", str(path), "--clip", timeout=60)
    assert r.returncode == 0, r.stderr
    assert "1 values clipped" in r.stdout
    r = stack.run("takes", "show", "wild", timeout=60)
    assert r.returncode == 0 and "lower" in r.stdout and "upper" in r.stdout, r.stdout + r.stderr
    out = tmp_path / "missing" / "dirs" / "x.csv"
    r = stack.run("takes", "export", "wild", "-o", str(out), timeout=60)
    assert r.returncode == 1 and "no such directory" in r.stderr, r.stdout + r.stderr
    assert not (tmp_path / "missing").exists()
