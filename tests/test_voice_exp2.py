"""Experiment II learned end to end by synthesised voice, every part a separate process.

The listener reads the simulated instructor's speech from its spool; the
learner (`palro instruct learn --simulate`) gets instructions and rewards
from the bus only. Bounded: the tried primitive is not played on the robot
(`--no-play`) in the first test; the second trains a small Table 3 model
and plays every try on the emulated robot.
"""

from __future__ import annotations

import json
import time

import pytest

from palro_svc.coordinator import instructions as instruct
from palro_svc.voice.simulated import LISTENER_SYNONYMS
from palro_svc.voice.synth import espeak_available
from tests.conftest import wait_for

pytestmark = pytest.mark.skipif(not espeak_available(), reason="espeak-ng is not installed")

ACTIONS = ["exp2_c_handclap", "exp2_a_shake_hand", "exp2_b_raise_both_hands"]


@pytest.mark.timeout(240)
def test_instructions_are_learned_by_voice_and_then_obeyed(stack, tmp_path):
    spool = tmp_path / "spool"
    table = tmp_path / "table.json"
    syn = [a for s in LISTENER_SYNONYMS for a in ("--synonym", s)]
    stack.start("listen", "--watch", str(spool), *syn, name="listener")
    from palro_svc import bus

    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/listener") for k in bus.alive_keys(s)), 30, 0.2, "listener")
    r = stack.run("instruct", "learn", "--simulate", str(spool), "--no-play", "--actions", ",".join(ACTIONS),
                  "--trials", "60", "--seed", "2", "--table", str(table), timeout=200)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "all right now" in r.stdout, r.stdout
    learned = json.loads(table.read_text())
    assert learned["mapping"] == instruct.INTENDED
    # Rewards arrived by voice: some trials were judged bad (R = -0.1), some good.
    assert "R=+0.1" in r.stdout and "R=-0.1" in r.stdout

    # After learning: every instruction, typed, is answered right (100 %).
    obey = stack.start("instruct", "run", "--no-play", "--count", "3", "--table", str(table), name="obey")
    time.sleep(2.0)
    for text in instruct.INSTRUCTIONS:
        said = stack.run("say", text, timeout=30)
        assert said.returncode == 0, said.stderr
    wait_for(lambda: obey.proc.poll() is not None, 30, 0.2, "instruct run to finish")
    for text, prim in instruct.INTENDED.items():
        assert f"'{text}' (say) -> {prim}" in obey.log


@pytest.mark.timeout(600)
def test_exp2_by_voice_with_a_trained_model_playing_on_the_robot(stack, tmp_path):
    """The whole Experiment II: the three exp2 takes, a small Table 3 model,
    and every tried behaviour played on the emulated robot."""
    from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

    takes = list(instruct.INTENDED.values())
    start_learning_stack(stack, "sim", "recorder", "trainer")
    put_choreo_takes(stack, takes, seconds=2.0)
    model_id = train(stack, takes, "--preset", "exp2", iterations=60)
    spool = tmp_path / "spool"
    syn = [a for s in LISTENER_SYNONYMS for a in ("--synonym", s)]
    stack.start("listen", "--watch", str(spool), *syn, name="listener")
    start_learning_stack(stack, "generator --rate 100")
    from palro_svc import bus

    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/listener") for k in bus.alive_keys(s)), 30, 0.2, "listener")
    table = tmp_path / "table.json"
    r = stack.run("instruct", "learn", "--simulate", str(spool), "--model", model_id,
                  "--trials", "40", "--seed", "2", "--table", str(table), timeout=500)
    assert r.returncode == 0, r.stdout + r.stderr
    learned = json.loads(table.read_text())
    assert learned["model_id"] == model_id and sorted(learned["actions"]) == sorted(takes)
    assert learned["mapping"] == instruct.INTENDED, r.stdout
