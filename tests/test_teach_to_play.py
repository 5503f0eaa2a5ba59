"""Teach to play (issue 28): `palro teach record NAME --learn` records a take, teaches it to the
current model as one more primitive on the trainer service, and the generator plays it on its own
(r = 0) — one command, through the real bus between real processes."""

from __future__ import annotations

import re
import threading

import pytest

from palro_svc import bus
from tests.learn_helpers import put_choreo_takes, start_learning_stack, train


@pytest.mark.timeout(420)
def test_teach_record_learn_adds_the_take_to_the_model_and_the_robot_plays_it(stack):
    from palro.v1 import generator_pb2
    from palro_svc.bus.keys import RobotKeys
    from palro_svc.trainer.models import fetch_model

    old = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose"]
    start_learning_stack(stack, "sim", "recorder", "trainer", "generator")
    put_choreo_takes(stack, old, seconds=3.0)
    base = train(stack, old, iterations=100)

    seen: list[tuple[str, str, str]] = []  # (state, primitive, model) of the generator, as anyone on the bus sees it
    lock = threading.Lock()

    def on_status(st: generator_pb2.GeneratorStatus) -> None:
        with lock:
            seen.append((st.state, st.primitive, st.model_id))

    with bus.open_session(stack.bus_config()) as s:
        sub = bus.subscribe(s, RobotKeys("r1").generator("status"), generator_pb2.GeneratorStatus, on_status)
        try:
            r = stack.run("teach", "record", "bounce", "--choreo", "exp1_c_bounce_spread_arms", "--learn",
                          "--iterations", "200", timeout=300)
        finally:
            sub.undeclare()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "saved bounce" in r.stdout, r.stdout
    m = re.search(r"model (m\d{4}-\S+) learned bounce \((\d+) iterations, from (\S+)\).*first target of bounce "
                  r"([\d.]+) s", r.stdout.replace("\n", " "))
    assert m, r.stdout
    new_id, iterations, from_id, first_s = m.group(1), int(m.group(2)), m.group(3), float(m.group(4))
    # 200 asked for; the trainer's finishing check may go on by up to half as many while a
    # primitive is off target (docs/rnnpb.md, "Off the suite"), and says how many it ran.
    assert from_id == base and new_id != base and 200 <= iterations <= 300, r.stdout
    assert 0 < first_s < 240, r.stdout  # a number measured, end of the take -> the new primitive's first target
    with bus.open_session(stack.bus_config()) as s:
        model = fetch_model(s, "latest")
    assert model.model_id == new_id
    assert [p.name for p in model.info.primitives] == old + ["bounce"]
    assert len(model.net.takes) == 3
    with lock:
        played = [x for x in seen if x[0] == "playing"]
    assert ("playing", "bounce", new_id) in played, seen[-20:]
