"""`palro recognize` and `palro figures` through the bus, from separate processes."""

import time

import pytest

from palro.v1 import generator_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

EXP1 = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose"]


@pytest.mark.timeout(300)
def test_recognize_a_take_and_the_live_robot_and_draw_figure_4(stack, tmp_path):
    start_learning_stack(stack, "sim", "recorder", "trainer")
    put_choreo_takes(stack, EXP1)
    model_id = train(stack, EXP1, iterations=600)

    for take in EXP1:
        r = stack.run("recognize", take, timeout=120)
        assert r.returncode == 0, r.stderr
        assert f"recognised: {take}" in r.stdout, r.stdout

    out = tmp_path / "figs"
    r = stack.run("figures", model_id, "--out", str(out), timeout=120)
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in out.glob("*.png"))
    assert "fig4a_learning_curve.png" in names and "fig4b_pb_values.png" in names
    assert len([n for n in names if n.endswith("_r0.3.png")]) == 2
    assert len([n for n in names if n.endswith("_r0.png")]) == 2
    # The command says which model it drew, and prints the titles' numbers.
    assert f"model {model_id}" in r.stdout and EXP1[0] in r.stdout
    assert r.stdout.count("r=0.3 RMSE") == 2 and r.stdout.count("r=0 RMSE") == 2 and "var kept" in r.stdout
    # --r 0: each figure once, not twice.
    r = stack.run("figures", model_id, "--out", str(tmp_path / "figs0"), "--r", "0", timeout=120)
    assert r.returncode == 0, r.stderr
    written = r.stdout.split("PNGs to", 1)[1]
    assert written.count("_r0.png") == 2 and len(list((tmp_path / "figs0").glob("*.png"))) == 4
    assert r.stdout.count("r=0 RMSE") == 2 and "r=0.3" not in r.stdout

    # Live: the robot performs the raised-hand primitive; the recogniser
    # watching its joint states names it.
    start_learning_stack(stack, "generator")
    with bus.open_session(stack.bus_config()) as s:
        bus.call(s, RobotKeys("r1").generator("play"),
                 generator_pb2.PlayRequest(model_id=model_id, primitives=["exp1_d_raise_left_hand_pose"]),
                 generator_pb2.PlayReply, 60)
        time.sleep(1.0)  # past the transition to the primitive's start
        r = stack.run("recognize", "--live", "--window", "4", "--count", "8", timeout=120)
    assert r.returncode == 0, r.stderr
    assert "recognised: exp1_d_raise_left_hand_pose" in r.stdout

    r = stack.run("recognize", timeout=30)
    assert r.returncode == 1 and "take name, or --live" in r.stderr
