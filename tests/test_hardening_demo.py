"""Issue 13 §1: the whole `palro demo --no-gif` on the numpy skeleton adapter.

The skeleton has no IMU and no renderer: the demo must do without robot.png
(and say so), and report uprightness as unknown, never as upright or fallen.
It joins a stack the test started, so it must not wait for any service name.
"""

from __future__ import annotations

import json

import pytest

from tests.conftest import wait_for


@pytest.mark.timeout(600)
def test_the_skeleton_adapter_runs_the_whole_demo(stack, tmp_path):
    from palro_svc import bus

    stack.start("sim", "--backend", "skeleton")
    for service in ("recorder", "trainer", "generator"):
        stack.start(service)
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: all(any(k.endswith(f"/alive/{n}") for k in bus.alive_keys(s))
                             for n in ("sim", "recorder", "trainer", "generator")), 60, 0.3, "the stack")
    out = tmp_path / "report"
    r = stack.run("demo", "--out", str(out), "--no-gif", "--iterations", "150", "--seconds-per-take", "2",
                  timeout=560)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "no robot.png: this robot has no renderer" in r.stdout
    assert not (out / "robot.png").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["facts"]["dance_upright"] is None, summary["facts"]
    assert all(row["upright"] is None for row in summary["rows"]), summary["rows"]
    md = (out / "summary.md").read_text()
    assert "FELL" not in md and "upright unknown" in md
    assert "| unknown |" in md
    for name in ("fig4a_learning_curve.png", "fig5b_dance_angles.png"):
        assert (out / name).stat().st_size > 0


@pytest.mark.timeout(120)
def test_the_demo_does_not_overwrite_a_persons_takes(stack, tmp_path):
    import numpy as np

    from palro_sim.humanoid import load_model
    from palro_svc import bus
    from palro_svc.recorder.client import TakesClient

    stack.start("sim", "--backend", "skeleton")
    stack.start("recorder")
    model = load_model()
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: all(any(k.endswith(f"/alive/{n}") for k in bus.alive_keys(s))
                             for n in ("sim", "recorder")), 60, 0.3, "the stack")
        TakesClient(s, "r1").put_arrays("exp1_a_turn_left_shake_hands", np.linspace(0, 1, 30),
                                        np.tile(model.home, (30, 1)), model.names, notes="mine")
    r = stack.run("demo", "--out", str(tmp_path / "report"), "--no-gif", timeout=100)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "exp1_a_turn_left_shake_hands" in r.stderr and "did not record" in r.stderr
    with bus.open_session(stack.bus_config()) as s:
        take = TakesClient(s, "r1").get("exp1_a_turn_left_shake_hands")
    assert take.meta.notes == "mine" and take.meta.samples == 30
