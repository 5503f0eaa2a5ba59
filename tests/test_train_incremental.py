"""Teaching a trained model more primitives (rnnpb/train.py `extend`, `palro train --from`)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from palro_svc.rnnpb import gru
from palro_svc.rnnpb.config import INCREMENTAL_ITERS, config_from_preset, incremental_iters, sized_for
from palro_svc.rnnpb.data import JointScaling
from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.generate import generate
from palro_svc.rnnpb.store_format import TrainedRNNPB
from palro_svc.rnnpb.train import Trainer, extend

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import motion_suite as ms  # noqa: E402

torch.set_num_threads(1)
SC = JointScaling(ms.NAMES, ms.LOWER, ms.UPPER)


def scaled(*names):
    return [ms.to_scaled(ms.at_steps(n)) for n in names]


@pytest.mark.timeout(30)
def test_renormalising_keeps_what_the_network_computes():
    cfg = config_from_preset("exp1", n_in=5, gru_hidden=7)
    m = gru.GRUPB(cfg, torch.Generator().manual_seed(1))
    g = torch.Generator().manual_seed(2)
    m.set_io_norm(torch.rand(5, generator=g, dtype=torch.float64), torch.rand(5, generator=g, dtype=torch.float64) + 0.5)
    X = torch.rand(3, 12, 5, generator=g, dtype=torch.float64)
    pb = torch.rand(3, cfg.n_pb, generator=g, dtype=torch.float64)
    before = m(X, pb, 0.3)
    mean, scale = torch.rand(5, dtype=torch.float64), torch.rand(5, dtype=torch.float64) + 0.1
    m.renormalize(mean, scale)
    assert torch.equal(m.x_mean, mean) and torch.equal(m.x_scale, scale)
    assert torch.allclose(m(X, pb, 0.3), before, atol=1e-12)


@pytest.fixture(scope="module")
def base():
    tr = Trainer(config_from_preset("exp1", max_iters=30), scaled("shrug", "head_sweep"), ["shrug", "head_sweep"])
    tr.run()
    return TrainedRNNPB.from_bytes(tr.export(scaling=SC, calibrate=False).to_bytes())


@pytest.mark.timeout(60)
def test_an_extension_starts_where_the_model_is_and_adds_the_new_take_last(base):
    te = extend(base, scaled("bow"), ["bow"])
    assert te.names == ["shrug", "head_sweep", "bow"]
    assert te.cfg.max_iters == INCREMENTAL_ITERS == incremental_iters(3, 1)
    assert incremental_iters(9, 2) == 2 * INCREMENTAL_ITERS and incremental_iters(2, 20) == sized_for(2)["max_iters"]
    assert dataclasses.replace(te.cfg, max_iters=base.cfg.max_iters) == base.cfg  # the model's recipe otherwise
    # before any iteration the old primitives move exactly as in the model (the normalisation of all
    # three takes is absorbed by the weights; the PB internal values invert eq. (1))
    pbs = te.pb_vectors().detach()
    for k, x in enumerate(scaled("shrug", "head_sweep")):
        want = generate(base.model, base.pb[k].numpy(), x[0], len(x))
        assert np.allclose(generate(te.model, pbs[k].numpy(), x[0], len(x)), want, atol=1e-6)
    # the new PB starts at a free point of the grid, away from the learned PBs, where the sigmoid still has a slope
    levels = torch.tensor(Trainer.FREE_PB_LEVELS, dtype=pbs.dtype)
    assert all(float((levels - v).abs().min()) < 1e-9 for v in pbs[2])
    assert float((pbs[:2] - pbs[2]).norm(dim=1).min()) >= Trainer.FREE_PB_MIN_DIST
    centre = extend(base, scaled("bow"), ["bow"], new_pb="centre").pb_vectors().detach()
    assert float((centre[2] - 0.5).abs().max()) < 0.4  # the option of before: random near the centre
    assert not torch.equal(te.model.x_scale, base.model.x_scale)  # the bow moves joints the others keep still


@pytest.mark.timeout(60)
def test_an_extension_refuses_what_it_cannot_do(base):
    with pytest.raises(RNNPBError, match="already has a primitive named shrug"):
        extend(base, scaled("bow"), ["shrug"])
    with pytest.raises(RNNPBError, match="one name per new take"):
        extend(base, scaled("bow", "nod_yes"), ["bow"])
    old = dataclasses.replace(base, takes=None)
    with pytest.raises(RNNPBError, match="does not carry its takes"):
        extend(old, scaled("bow"), ["bow"])
    tr = Trainer(config_from_preset("exp1", cell="elman", max_iters=2), scaled("shrug"), ["shrug"])
    tr.run()
    with pytest.raises(RNNPBError, match="only a GRU model"):
        extend(tr.export(calibrate=False), scaled("bow"), ["bow"])
    with pytest.raises(RNNPBError, match="network differs"):
        extend(base, scaled("bow"), ["bow"], gru_hidden=32)


@pytest.mark.timeout(60)
def test_an_extension_checkpoints_and_resumes_exactly(base):
    a = extend(base, scaled("bow"), ["bow"], max_iters=12, gru_select_every=4)
    a.run(max_iters=5)
    sd = a.state_dict()
    a.run()
    b = extend(base, scaled("bow"), ["bow"], cfg=a.cfg)
    b.load_state_dict(__import__("copy").deepcopy(sd))
    b.run()
    assert a.curve == b.curve
    assert all(torch.equal(p, q) for p, q in zip(a.model.parameters(), b.model.parameters()))


def _on_target(tm, names):
    from palro_svc.rnnpb.fidelity import fidelity

    got = {}
    for k, (name, x) in enumerate(zip(names, scaled(*names))):
        for r in (0.0, 0.3):
            g = generate(tm.model, tm.pb[k].numpy(), x[0], len(x), r=r, teacher=x)
            f = fidelity(SC.to_raw(g), SC.to_raw(x), SC.names, SC.lower, SC.upper, primitive=name, r=r)
            got[(name, r)] = f
    return got


@pytest.mark.timeout(400)
def test_a_model_taught_one_more_primitive_keeps_the_old_on_target_and_learns_the_new():
    """The sweep and the shrug (800 iterations, on target) taught a bow with the default incremental
    length (INCREMENTAL_ITERS of the three from a free PB start, ~4 s of one core): 6/6 on target."""
    names = ["shrug", "head_sweep"]
    tr = Trainer(config_from_preset("exp1", max_iters=800), scaled(*names), names)
    tr.run()
    tm = tr.export(scaling=SC, calibrate=False)
    assert all(f.ok for f in _on_target(tm, names).values())
    te = extend(tm, scaled("bow"), ["bow"])
    assert te.cfg.max_iters == 600  # 400 left the bow at 0.73 of its variance (docs/rnnpb.md)
    te.run()
    after = _on_target(te.export(scaling=SC, calibrate=False), names + ["bow"])
    assert all(f.ok for f in after.values()), [f.line() for f in after.values() if not f.ok]


@pytest.mark.timeout(300)
def test_palro_train_from_a_model_adds_the_new_takes_over_the_bus(stack):
    from palro_svc import bus
    from palro_svc.trainer.models import fetch_model
    from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

    takes = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose", "exp1_c_bounce_spread_arms"]
    start_learning_stack(stack, "sim", "recorder", "trainer")
    put_choreo_takes(stack, takes, seconds=3.0)
    first = train(stack, takes[:2], iterations=20)
    r = stack.run("train", "--from", first, takes[2], "--primitive", "bounce", "--iterations", "150", timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"adding to {first}" in r.stdout and "expected" in r.stdout, r.stdout
    with bus.open_session(stack.bus_config()) as s:
        m = fetch_model(s, "latest")
    assert m.model_id != first
    assert [p.name for p in m.info.primitives] == takes[:2] + ["bounce"]
    # 150 asked; the finishing check may add up to half of it while a primitive is off target, and the
    # model says how many it really ran (docs/rnnpb.md "Off the suite")
    assert [p.take for p in m.info.primitives] == takes and 150 <= m.info.iterations <= 225
    assert len(m.net.takes) == 3 and m.net.names == takes[:2] + ["bounce"]
    # two takes too alike for their PBs: the trainer names them before training (job status), the CLI says it
    from palro_svc.recorder.client import TakesClient

    with bus.open_session(stack.bus_config()) as s:
        got = TakesClient(s, "r1").get_message(takes[0])
        n = len(got.meta.joint_names)
        pos = np.asarray(got.position, dtype=np.float64).reshape(-1, n)
        stamps = np.asarray(got.stamp_ns, dtype=np.int64)
        TakesClient(s, "r1").put_arrays("again", (stamps - stamps[0]) * 1e-9, pos * 1.05 - 0.05 * pos[:1],
                                        list(got.meta.joint_names), overwrite=True)  # 5 % bigger: the same gesture
    twice = stack.run("train", takes[0], "again", "--iterations", "5", timeout=240)
    assert twice.returncode == 0, twice.stdout + twice.stderr
    assert f"takes {takes[0]} and again are alike" in twice.stdout, twice.stdout
    # refused in one line: a name the model has, a model that does not exist, no takes
    for args, needle in (([takes[2], "--primitive", takes[0]], "already has a primitive"),
                         ([takes[2]], None), ([], "needs the new takes")):
        model = "m9999-nope" if needle is None else first
        bad = stack.run("train", "--from", model, *args, "--iterations", "5")
        assert bad.returncode == 1 and "Traceback" not in bad.stderr, bad.stderr
        assert (needle or "m9999-nope") in bad.stderr, bad.stderr
