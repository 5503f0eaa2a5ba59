"""The trainer's finishing check (issue 28, docs/rnnpb.md "Off the suite"): a training whose
selected snapshot still has a primitive off target at max_iters goes on, in bounded chunks, weighted
toward that primitive, and says what it did; one with every primitive on target stops at max_iters;
a checkpoint taken during the extension resumes it exactly. The sizing counts fast takes."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from palro_svc.rnnpb.config import config_from_preset
from palro_svc.rnnpb.train import Trainer

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import motion_suite as ms  # noqa: E402

torch.set_num_threads(1)


def _fast_take() -> np.ndarray:
    # a head nod at 2.4 Hz (4 network steps a period), trimmed: no short training keeps it moving
    return ms.to_scaled(ms.held_out_steps("oosdev06_fast"))[:40]


@pytest.mark.timeout(60)
def test_an_off_target_primitive_extends_training_within_its_budget_and_is_reported():
    cfg = config_from_preset("exp1", max_iters=100, gru_select_every=20, gru_finish_iters=0.4, gru_finish_chunk=0.2)
    tr = Trainer(cfg, [_fast_take()], ["fast_nod"])
    tr.run()
    # today's trainer stopped at max_iters whatever the rollouts did
    assert 100 < tr.iteration <= 140 and tr.iteration == tr.end_iteration
    extended = [e for e in tr.finish_log if e["action"].startswith("extend")]
    assert extended and extended[0]["iteration"] == 100 and extended[0]["weighted"] == ["fast_nod"]
    assert "fast_nod r=0" in extended[0]["off"]
    last = tr.finish_log[-1]
    assert last["action"].startswith("stop") and last["iteration"] == tr.iteration
    assert float(tr.wmask[:, 0].sum() / tr.wmask0[:, 0].sum()) == pytest.approx(cfg.gru_finish_weight)

    off = Trainer(config_from_preset("exp1", max_iters=100, gru_select_every=20, gru_finish_iters=0.0),
                  [_fast_take()], ["fast_nod"])
    off.run()
    assert off.iteration == 100 and off.finish_log == []  # gru_finish_iters = 0: the trainer of before


@pytest.mark.timeout(60)
def test_a_training_on_target_stops_at_max_iters():
    still = np.tile(ms.to_scaled(ms.HOME_POSE), (30, 1))  # nothing moves: every primitive is on target
    tr = Trainer(config_from_preset("exp1", max_iters=40, gru_select_every=10), [still], ["stand"])
    tr.run()
    assert tr.iteration == 40 and tr.extra_iters == 0
    assert [e["action"] for e in tr.finish_log] == ["stop: all on target"]


@pytest.mark.timeout(60)
def test_a_checkpoint_inside_the_extension_resumes_exactly():
    cfg = config_from_preset("exp1", max_iters=40, gru_select_every=10, gru_finish_iters=0.5, gru_finish_chunk=0.25)
    a = Trainer(cfg, [_fast_take()], ["fast_nod"])
    a.run(max_iters=45)  # 40 + 5 of the first chunk
    assert a.extra_iters == 10 and a.iteration == 45
    b = Trainer(cfg, [_fast_take()], ["fast_nod"])
    b.load_state_dict(a.state_dict())
    a.run()
    b.run()
    assert (a.iteration, a.extra_iters, a.finish_log) == (b.iteration, b.extra_iters, b.finish_log)
    for (n, p), q in zip(a.model.state_dict().items(), b.model.state_dict().values()):
        assert torch.equal(p, q), n


def test_fast_takes_size_the_hidden_layer_and_the_suite_keeps_its_sizes():
    from palro_svc.rnnpb.config import fast_takes, sized_for

    oos = [ms.to_scaled(ms.held_out_steps(n)) for n in ms.held_out("oosdev", 12)]
    assert fast_takes(oos) == 6  # the 2-2.5 Hz ones, the mixed ones' fast joint, the punches
    assert config_from_preset("exp1", primitives=12, takes=oos).gru_hidden == 128  # 64·√((12 + 2·6)/6)
    suite = [ms.to_scaled(ms.at_steps(n)) for n in ms.generated("dev", 12)]
    assert fast_takes(suite) == 0
    assert config_from_preset("exp1", primitives=12, takes=suite).gru_hidden == sized_for(12)["gru_hidden"] == 80
