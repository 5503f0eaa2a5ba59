"""The default cell (palro_svc/rnnpb/gru.py): exact hand BPTT, models old and new load, a
short training keeps moving at r = 0, recognition names variants and refuses strangers."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from palro_svc.rnnpb.fidelity import fidelity
from palro_svc.rnnpb import gru
from palro_svc.rnnpb.config import config_from_preset
from palro_svc.rnnpb.data import JointScaling
from palro_svc.rnnpb.generate import generate
from palro_svc.rnnpb.model import RNNPB
from palro_svc.rnnpb.recognize import recognize
from palro_svc.rnnpb.store_format import TrainedRNNPB
from palro_svc.rnnpb.train import Trainer

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import motion_suite as ms  # noqa: E402

torch.set_num_threads(1)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("r", [1.0, 0.3, 0.0])
def test_gru_bptt_matches_autograd_of_the_reference_forward(r):
    cfg = config_from_preset("exp1", n_in=5, gru_hidden=7)
    m = gru.GRUPB(cfg, torch.Generator().manual_seed(1))
    m.set_io_norm(torch.rand(5, dtype=torch.float64), torch.rand(5, dtype=torch.float64) + 0.5)
    with torch.no_grad():
        for p in (m.b, m.b_hn, m.b_o, m.h0):
            p.copy_(torch.randn_like(p) * 0.3)
    g = torch.Generator().manual_seed(2)
    K, T = 3, 12
    X = torch.rand(K, T, 5, generator=g, dtype=torch.float64)
    u = torch.randn(K, 1, cfg.n_pb, generator=g, dtype=torch.float64).requires_grad_()
    wm = torch.rand(T - 1, K, 5, generator=g, dtype=torch.float64)
    nz = torch.randn(K, T - 1, 5, generator=g, dtype=torch.float64) * 0.1
    e = m(X, m.pb_output(u), r, nz) - X[:, 1:]
    L = 0.5 * (e * e * wm.transpose(0, 1)).sum()
    params = list(m.parameters()) + [u]
    ref = torch.autograd.grad(L, params)
    L2, _ = gru.bptt(m, X, wm, u, r, nz)
    assert L2 == pytest.approx(float(L.detach()), rel=1e-12)
    for p, want in zip(params, ref):
        assert torch.allclose(p.grad, want, atol=1e-12), p.shape


@pytest.mark.timeout(30)
def test_models_carry_their_cell_and_old_elman_blobs_still_load():
    x = ms.to_scaled(ms.at_steps("shrug"))
    for cell in ("gru", "elman"):
        tr = Trainer(config_from_preset("exp1", cell=cell, max_iters=3), [x], ["shrug"])
        tr.run()
        tm = tr.export(calibrate=False)
        back = TrainedRNNPB.from_bytes(tm.to_bytes())
        assert back.cfg.cell == cell and type(back.model) is type(tm.model)
        a = generate(tm.model, tm.pb[0].numpy(), x[0], 20)
        assert np.array_equal(a, generate(back.model, back.pb[0].numpy(), x[0], 20))
    # a blob written before the cell existed: its config has no "cell" field
    blob = torch.load(__import__("io").BytesIO(tm.to_bytes()), weights_only=True)
    del blob["config"]["cell"]
    buf = __import__("io").BytesIO()
    torch.save(blob, buf)
    old = TrainedRNNPB.from_bytes(buf.getvalue())
    assert old.cfg.cell == "elman" and isinstance(old.model, RNNPB)
    # the paper's optimiser is the Elman cell's
    assert config_from_preset("exp1", optimizer="paper").cell == "elman"


@pytest.fixture(scope="module")
def trained():
    """Two suite gestures, a slow sweep and a shrug, 800 iterations (~10 s of one core).
    (A 1 Hz nod trained with them for as long still collapses: docs/rnnpb.md, known gap.)"""
    names = ["shrug", "head_sweep"]
    raw = [ms.at_steps(n) for n in names]
    tr = Trainer(config_from_preset("exp1", max_iters=800), [ms.to_scaled(x) for x in raw], names)
    tr.run()
    return tr.export(scaling=JointScaling(ms.NAMES, ms.LOWER, ms.UPPER)), names, raw


@pytest.mark.timeout(180)
def test_a_short_training_keeps_moving_in_phase_at_r0_and_r03(trained):
    tm, names, raw = trained
    for k, (name, x) in enumerate(zip(names, raw)):
        xs = tm.scaling.to_net(x)
        for r in (0.0, 0.3):
            g = tm.scaling.to_raw(generate(tm.model, tm.pb[k].numpy(), xs[0], len(xs), r=r, teacher=xs))
            f = fidelity(g, x, ms.NAMES, ms.LOWER, ms.UPPER, r=r, primitive=name)
            assert 0.7 <= f.var_kept_min and f.var_kept_max <= 1.3, f.line()
            assert f.phase_min >= 0.9, f.line()


@pytest.mark.timeout(180)
def test_recognition_names_variants_and_rejects_unrelated_motions(trained):
    tm, names, raw = trained
    for name, x in zip(names, raw):
        for vname, v in ms.variants(x, seed=7).items():
            got = recognize(tm, v, raw=True)
            assert got.name == name, (vname, got)
    for stranger in ("twitch", "squat", "salute"):
        got = recognize(tm, ms.at_steps(stranger), raw=True)
        assert got.name == "unknown", (stranger, got)
        assert got.confidence == 0.0


@pytest.mark.timeout(60)
def test_training_is_deterministic_and_resumes_exactly_with_the_gru():
    x = [ms.to_scaled(ms.at_steps(n)) for n in ("nod_yes", "bow")]
    cfg = config_from_preset("exp1", max_iters=20)
    a = Trainer(cfg, x)
    a.run(max_iters=10)
    sd = a.state_dict()
    a.run()
    b = Trainer(cfg, x)
    b.load_state_dict(sd)
    b.run()
    assert a.curve == b.curve
    assert all(torch.equal(p, q) for p, q in zip(a.model.parameters(), b.model.parameters()))
    assert dataclasses.asdict(cfg)["cell"] == "gru"


@pytest.mark.timeout(30)
@pytest.mark.parametrize("r", [0.0, 0.4])
def test_the_rollout_variance_term_has_the_autograd_gradient(r):
    cfg = config_from_preset("exp1", n_in=4, gru_hidden=6)
    m = gru.GRUPB(cfg, torch.Generator().manual_seed(3))
    g = torch.Generator().manual_seed(4)
    K, T = 2, 10
    X = torch.rand(K, T, 4, generator=g, dtype=torch.float64)
    lengths = torch.tensor([10, 7])
    mask = (torch.arange(T - 1)[None] < lengths[:, None] - 1).to(torch.float64)
    wm = (mask[..., None] * torch.rand(K, 1, 4, generator=g, dtype=torch.float64)).transpose(0, 1).contiguous()
    var_t, w_mv = gru.variance_targets(X, lengths, moving=0.0)
    assert torch.allclose(w_mv.sum(), torch.tensor(1.0, dtype=torch.float64))
    u = torch.randn(K, 1, cfg.n_pb, generator=g, dtype=torch.float64).requires_grad_()
    Y = m(X, m.pb_output(u), r).transpose(0, 1)
    e = Y - X.transpose(0, 1)[1:]
    valid = (wm[..., :1] > 0).to(torch.float64)
    n = valid.sum(0)
    mu = (Y * valid).sum(0) / n
    vg = (((Y - mu) * valid) ** 2).sum(0) / n
    L = 0.5 * (wm * e * e).sum() + 0.7 * (w_mv * torch.log((vg + 1e-6) / (var_t + 1e-6)) ** 2).sum()
    params = list(m.parameters()) + [u]
    ref = torch.autograd.grad(L, params)
    L2, _ = gru.bptt(m, X, wm, u, r, var_loss=(0.7, var_t, w_mv))
    assert L2 == pytest.approx(float(L.detach()), rel=1e-12)
    for p, want in zip(params, ref):
        assert torch.allclose(p.grad, want, atol=1e-10), p.shape


def test_the_teacher_ratio_holds_its_floor_then_anneals_to_the_closed_loop():
    x = [ms.to_scaled(ms.at_steps("nod_yes"))]
    tr = Trainer(config_from_preset("exp1", max_iters=1000, gru_ramp_frac=0.3, gru_r_floor=0.2, gru_r_floor_end=0.6), x)
    assert tr.teacher_ratio(0) == 1.0
    assert tr.teacher_ratio(150) == pytest.approx(0.6)
    assert tr.teacher_ratio(300) == pytest.approx(0.2) and tr.teacher_ratio(599) == pytest.approx(0.2)
    assert tr.teacher_ratio(725) == pytest.approx(0.1)
    assert tr.teacher_ratio(850) == 0.0 and tr.teacher_ratio(999) == 0.0
    flat = Trainer(config_from_preset("exp1", max_iters=1000, gru_ramp_frac=0.3, gru_r_floor=0.0), x)
    assert flat.teacher_ratio(150) == pytest.approx(0.5) and flat.teacher_ratio(300) == 0.0


@pytest.mark.timeout(60)
def test_closed_loop_selection_keeps_its_best_and_resumes_exactly():
    x = [ms.to_scaled(ms.at_steps(n)) for n in ("nod_yes", "bow")]
    # the finishing check off: its chunks are tested in tests/test_rnnpb_finish.py
    cfg = config_from_preset("exp1", max_iters=24, gru_ramp_frac=0.25, gru_r_floor=0.0, gru_select_every=4,
                             gru_finish_iters=0.0)
    a = Trainer(cfg, x)
    a.run(max_iters=10)
    sd = a.state_dict()
    a.run()
    b = Trainer(cfg, x)
    b.load_state_dict(__import__("copy").deepcopy(sd))
    b.run()
    assert a.best is not None and a.best["iteration"] in (8, 12, 16, 20, 24)
    assert (a.best["iteration"], a.best["score"]) == (b.best["iteration"], b.best["score"])
    n_ok, margin = a.best["score"]
    assert 0 <= n_ok <= 4 and np.isfinite(margin)  # 2 primitives × r in (0, 0.3)
    ta, tb = a.export(calibrate=False), b.export(calibrate=False)
    assert all(torch.equal(p, q) for p, q in zip(ta.model.parameters(), tb.model.parameters()))
    assert torch.equal(ta.pb, tb.pb)
    # the exported weights are the selected ones: their score is the one recorded
    assert a.closed_loop_score() == a.best["score"]


@pytest.mark.timeout(30)
def test_motion_mismatch_refuses_a_still_window_and_old_blobs_skip_it():
    from palro_svc.rnnpb.recognize import motion_mismatch

    x = ms.to_scaled(ms.at_steps("nod_yes"))
    tr = Trainer(config_from_preset("exp1", max_iters=2), [x], ["nod_yes"])
    tr.run()
    tm = TrainedRNNPB.from_bytes(tr.export(calibrate=False).to_bytes())
    assert tm.takes is not None and tm.takes[0].shape == x.shape
    assert motion_mismatch(tm, x, 0) == pytest.approx(0.0, abs=1e-6)
    assert motion_mismatch(tm, x[5:45], 0) == pytest.approx(0.0, abs=1e-6)  # any stretch of the take itself
    still = np.repeat(x[:1], len(x), 0)
    assert motion_mismatch(tm, still, 0) > 0.9  # the nod's head does not move: all of its motion is missing
    other = x.copy()
    other[:, 0] += 0.1 * np.sin(np.arange(len(x)))  # a joint the nod keeps still moves
    assert motion_mismatch(tm, other, 0) > 0.3
    blob = torch.load(__import__("io").BytesIO(tm.to_bytes()), weights_only=True)
    del blob["takes"]
    buf = __import__("io").BytesIO()
    torch.save(blob, buf)
    old = TrainedRNNPB.from_bytes(buf.getvalue())
    assert old.takes is None and np.isnan(motion_mismatch(old, still, 0))
