"""RNNPB core: config presets, BPTT gradients, eq.(5), determinism, resume, storage, data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from palro_svc.rnnpb.config import PRESETS, RNNPBConfig, config_from_preset, paper_faithful
from palro_svc.rnnpb.data import EXP2_JOINTS, PALRO_JOINTS, JointScaling, resample
from synthetic_motions import SYNTHETIC_EXP2, standin_scaling, synthetic_take
from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.generate import generate
from palro_svc.rnnpb.model import PARAM_NAMES, RNNPB
from palro_svc.rnnpb.store_format import TrainedRNNPB
from palro_svc.rnnpb.train import Trainer, bptt, pb_delta_update, step_mask

TABLE1 = dict(n_in=20, n_hidden=30, n_pb=2, n_context=30, beta=0.02, eta1=0.9, eta2=0.9, l=20, k1=0.9, k2=0.9,
              alpha=2.0, alpha_pb=5.0)
TABLE3 = dict(n_in=8, n_hidden=20, n_pb=2, n_context=30, beta=0.01, eta1=0.1, eta2=0.9, l=20, k1=0.8, k2=0.5,
              alpha=2.0, alpha_pb=5.0)


def exp2_takes(duration=4.0):
    sc = standin_scaling(EXP2_JOINTS)
    names = list(SYNTHETIC_EXP2)
    return names, [sc.to_net(sc.pick(resample(*synthetic_take(n, duration)))) for n in names], sc


@pytest.mark.timeout(10)
@pytest.mark.parametrize("name,table", [("exp1", TABLE1), ("exp2", TABLE3)])
def test_presets_equal_paper_tables(name, table):
    cfg = config_from_preset(name, cell="elman")  # the Tables size the paper's cell (the GRU has P = 4)
    assert {k: getattr(cfg, k) for k in table} == table
    assert set(PRESETS[name]) == set(table)


@pytest.mark.timeout(10)
def test_config_rejects_unknown_keys_and_wrong_types():
    with pytest.raises(RNNPBError, match="unknown RNNPB config key"):
        config_from_preset("exp1", n_hiden=10)
    with pytest.raises(RNNPBError, match="must be int"):
        config_from_preset("exp1", n_hidden=10.5)
    with pytest.raises(RNNPBError, match="must be float"):
        config_from_preset("exp1", beta="0.1")
    with pytest.raises(RNNPBError, match="unknown RNNPB preset"):
        config_from_preset("exp3")
    with pytest.raises(ValueError):  # RNNPBError is a ValueError too
        config_from_preset("exp1", optimizer="sgd")
    assert config_from_preset("exp1", beta=1).beta == 1.0  # an int for a float field is fine
    pf = paper_faithful(config_from_preset("exp2"))
    assert (pf.optimizer, pf.closed_loop, pf.input_noise, pf.pb_step_clip) == ("paper", "none", 0.0, 0.0)


def _tiny(tv=True, norm=False, **kw):
    cfg = RNNPBConfig(n_in=3, n_hidden=6, n_pb=2, n_context=4, pb_time_varying=tv, **kw)
    m = RNNPB(cfg, torch.Generator().manual_seed(1))
    if norm:  # a non-identity joint normalisation (io_norm="data") must not change the maths
        m.set_io_norm(torch.tensor([0.3, -0.2, 0.5]), torch.tensor([0.5, 2.0, 0.1]))
    with torch.no_grad():  # non-zero biases and c0 so that their gradients are exercised
        for n in ("b_h", "b_o", "b_c", "c0"):
            getattr(m, n).normal_(generator=torch.Generator().manual_seed(2))
    K, T = 3, 8
    g = torch.Generator().manual_seed(3)
    X = torch.rand(K, T, 3, generator=g, dtype=torch.float64)
    mask = step_mask(torch.tensor([8, 5, 4]), T - 1).double()  # ragged lengths: padding must not leak
    u = torch.randn(K, T - 1 if tv else 1, 2, generator=g, dtype=torch.float64) * 0.3
    noise = torch.randn(K, T - 1, 3, generator=g, dtype=torch.float64) * 0.1
    return m, X, mask, u, noise


@pytest.mark.timeout(20)
@pytest.mark.parametrize("tv", [True, False])
@pytest.mark.parametrize("ratio", ["teacher", "mixed", "closed"])
@pytest.mark.parametrize("norm", [False, True])
def test_bptt_matches_autograd_of_independent_forward(tv, ratio, norm):
    m, X, mask, u, noise = _tiny(tv, norm)
    S = X.shape[1] - 1
    r = {"teacher": torch.ones(S), "mixed": torch.linspace(0, 1, S), "closed": torch.zeros(S)}[ratio].double()
    L, _, grads, g_u = bptt(m, X, mask, u, r, noise)
    uu = u.clone().requires_grad_()
    Y = m(X, m.pb_output(uu), r, noise)  # RNNPB.forward: the step-by-step reference, differentiated by autograd
    e = (Y - X[:, 1:]) * mask[..., None]
    L_ref = 0.5 * (e**2).sum() / mask.sum()
    L_ref.backward()
    assert torch.allclose(L, L_ref.detach(), atol=1e-14)
    for n in PARAM_NAMES:
        assert torch.allclose(grads[n], getattr(m, n).grad, atol=1e-12), n
    assert torch.allclose(g_u, uu.grad, atol=1e-12)


@pytest.mark.timeout(20)
def test_bptt_matches_finite_differences():
    m, X, mask, u, noise = _tiny(True, norm=True)
    r = torch.full((X.shape[1] - 1,), 0.5, dtype=torch.float64)
    _, _, grads, g_u = bptt(m, X, mask, u, r, noise)
    rng = np.random.default_rng(0)
    h = 1e-6
    for n in PARAM_NAMES:
        p = getattr(m, n)
        for _ in range(3):
            i = tuple(int(rng.integers(s)) for s in p.shape)
            with torch.no_grad():
                p[i] += h
                Lp = bptt(m, X, mask, u, r, noise)[0]
                p[i] -= 2 * h
                Lm = bptt(m, X, mask, u, r, noise)[0]
                p[i] += h
            assert abs(float((Lp - Lm) / (2 * h)) - float(grads[n][i])) < 1e-7, n
    du = torch.zeros_like(u)
    du[0, 2, 1] = h
    fd = (bptt(m, X, mask, u + du, r, noise)[0] - bptt(m, X, mask, u - du, r, noise)[0]) / (2 * h)
    assert abs(float(fd) - float(g_u[0, 2, 1])) < 1e-7



@pytest.mark.timeout(20)
@pytest.mark.parametrize("ratio", ["teacher", "closed"])
@pytest.mark.parametrize("norm", [False, True])
def test_bptt_var_loss_matches_autograd_and_finite_differences(ratio, norm):
    """The anti-collapse term λ Σ_k Σ_j w (var_t y − var_t x_d)² over real steps only (ragged lengths)."""
    m, X, mask, u, noise = _tiny(False, norm=True)
    S = X.shape[1] - 1
    r = (torch.ones(S) if ratio == "teacher" else torch.zeros(S)).double()
    lam = 0.7
    L, sse, grads, g_u = bptt(m, X, mask, u, r, noise, var_loss=lam, var_loss_norm=norm)
    L0, sse0, _, _ = bptt(m, X, mask, u, r, noise)
    assert torch.equal(sse, sse0) and L > L0  # the term enters L, not the reported error
    uu = u.clone().requires_grad_()
    Y = m(X, m.pb_output(uu), r, noise)
    D = X[:, 1:]
    e = (Y - D) * mask[..., None]
    L_ref = 0.5 * (e**2).sum() / mask.sum()
    for k in range(X.shape[0]):  # per primitive, its real steps only: no padding in the variance
        n = int(mask[k].sum())
        vy, vd = Y[k, :n].var(0, unbiased=False), D[k, :n].var(0, unbiased=False)
        w = 1.0 / (vd + 1e-4) ** 2 if norm else torch.ones_like(vd)
        L_ref = L_ref + lam * (w * (vy - vd) ** 2).sum()
    L_ref.backward()
    assert torch.allclose(L, L_ref.detach(), atol=1e-12)
    for n in PARAM_NAMES:
        assert torch.allclose(grads[n], getattr(m, n).grad, atol=1e-10), n
    assert torch.allclose(g_u, uu.grad, atol=1e-10)
    h = 1e-6  # and by finite differences on a few weights
    for n in ("v_i", "w_o", "v_c"):
        p = getattr(m, n)
        with torch.no_grad():
            p[1, 2] += h
            Lp = bptt(m, X, mask, u, r, noise, var_loss=lam, var_loss_norm=norm)[0]
            p[1, 2] -= 2 * h
            Lm = bptt(m, X, mask, u, r, noise, var_loss=lam, var_loss_norm=norm)[0]
            p[1, 2] += h
        assert abs(float((Lp - Lm) / (2 * h)) - float(grads[n][1, 2])) < 1e-6 * max(1.0, abs(float(grads[n][1, 2]))), n


def _eq5_numpy(u, delta, du_prev, lengths, cfg):
    """eq.(5) written out with loops, independent of the vectorised version."""
    K, S, P = u.shape
    du = np.zeros_like(u)
    for k in range(K):
        Sk = lengths[k] - 1
        prev_t = np.zeros(P)
        for t in range(Sk):
            lo, hi = max(0, t - cfg.l // 2), min(Sk - 1, t + cfg.l // 2)
            win = delta[k, lo:hi + 1].sum(0)
            up = u[k, t + 1] if t + 1 < Sk else u[k, t]
            um = u[k, t - 1] if t > 0 else u[k, t]
            g = cfg.eta1 * (cfg.k1 * win + cfg.k2 * (up - 2 * u[k, t] + um))
            mom = du_prev[k, t] if cfg.pb_momentum == "iteration" else prev_t
            du[k, t] = g + cfg.eta2 * mom
            prev_t = du[k, t]
    return u + du, du


@pytest.mark.timeout(10)
@pytest.mark.parametrize("momentum", ["iteration", "time"])
def test_pb_update_is_eq5(momentum):
    cfg = dataclasses.replace(config_from_preset("exp2"), l=4, pb_momentum=momentum, pb_step_clip=0.0)
    rng = np.random.default_rng(0)
    K, S, P = 3, 9, 2
    lengths = np.array([10, 7, 4])
    u, delta, du_prev = (rng.normal(size=(K, S, P)) for _ in range(3))
    mask = step_mask(torch.tensor(lengths), S).double()
    delta *= mask.numpy()[..., None]
    du_prev *= mask.numpy()[..., None]
    u_new, du = pb_delta_update(*(torch.tensor(a) for a in (u, delta, du_prev)), mask, cfg)
    u_ref, du_ref = _eq5_numpy(u, delta, du_prev, lengths, cfg)
    valid = mask.numpy() > 0
    np.testing.assert_allclose(du.numpy()[valid], du_ref[valid], atol=1e-12)
    np.testing.assert_allclose(u_new.numpy()[valid], u_ref[valid], atol=1e-12)


def _trainer(**kw):
    names, takes, _ = exp2_takes(3.0)
    cfg = config_from_preset("exp2", max_iters=40, **kw)
    return Trainer(cfg, takes, names)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("mode", [dict(cell="elman"), dict(optimizer="paper", closed_loop="none")])
def test_training_is_deterministic_and_resumes_exactly(mode):  # the GRU's: tests/test_rnnpb_gru.py
    a, b = _trainer(**mode), _trainer(**mode)
    ca = [a.step() for _ in range(20)]
    cb = [b.step() for _ in range(20)]
    assert ca == cb  # bit-identical curves
    sd = a.state_dict()
    later_a = [a.step() for _ in range(10)]
    c = _trainer(**mode)
    c.load_state_dict(sd)  # a fresh trainer resumed from the checkpoint
    assert [c.step() for _ in range(10)] == later_a
    assert torch.equal(c.u.detach(), a.u.detach())
    assert all(torch.equal(p, q) for p, q in zip(c.model.state_dict().values(), a.model.state_dict().values()))


@pytest.mark.timeout(30)
@pytest.mark.parametrize("mode", [dict(cell="elman", closed_loop="none"),
                                  dict(optimizer="paper", closed_loop="none", beta=0.5)])
def test_training_lowers_rmse(mode):
    tr = _trainer(**mode)
    first = tr.step()[1]
    tr.run(150)
    assert tr.curve[-1][1] < 0.5 * first


@pytest.mark.timeout(20)
def test_model_bytes_round_trip_gives_identical_outputs():
    names, takes, sc = exp2_takes(3.0)
    tr = _trainer()
    tr.run(20)
    tm = tr.export(scaling=sc, calibrate=False)
    tm.calibration = {"pb_threshold": 0.3, "err_threshold": 0.05, "sigma": 0.1}
    back = TrainedRNNPB.from_bytes(tm.to_bytes())
    assert back.names == names and back.cfg == tm.cfg and back.curve == tm.curve
    assert back.calibration == tm.calibration and back.scaling.to_dict() == sc.to_dict()
    g1 = generate(tm.model, tm.pb, tm.start_poses, 25)
    g2 = generate(back.model, back.pb, back.start_poses, 25)
    assert np.array_equal(g1, g2)
    with pytest.raises(RNNPBError):
        TrainedRNNPB.from_bytes(b"not a model")


@pytest.mark.timeout(10)
def test_resample_interpolates_onto_the_0_1s_grid():
    stamps = np.array([0, 50_000_000, 130_000_000, 260_000_000], dtype=np.int64)  # irregular, like a recorder
    pos = np.array([[0.0, 1.0], [0.5, 1.0], [1.3, 0.0], [2.6, 2.6]])
    out = resample(stamps, pos)  # grid 0, 0.1, 0.2 s (0.3 would extrapolate)
    assert out.shape == (3, 2)
    np.testing.assert_allclose(out[:, 0], [0.0, 1.0, 2.0])  # column 0 is 10·t: exact under linear interpolation
    np.testing.assert_allclose(out[1, 1], 1.0 - (0.10 - 0.05) / 0.08)  # between 50 ms (1.0) and 130 ms (0.0)
    with pytest.raises(RNNPBError):
        resample(stamps[::-1], pos)


@pytest.mark.timeout(10)
def test_joint_scaling_maps_limits_and_picks_by_name():
    sc = standin_scaling(EXP2_JOINTS)
    full = np.random.default_rng(0).normal(size=(5, 20))
    part = sc.pick(full)
    assert np.array_equal(part, full[:, :8])
    np.testing.assert_allclose(sc.to_raw(sc.to_net(part)), part)
    np.testing.assert_allclose(sc.to_net(sc.lower), 0.0)
    np.testing.assert_allclose(sc.to_net(sc.upper), 1.0)
    legs = standin_scaling(("r_knee", "head_pan"))
    back = legs.put(np.zeros((5, 20)), legs.pick(full))
    assert np.array_equal(back[:, PALRO_JOINTS.index("r_knee")], full[:, PALRO_JOINTS.index("r_knee")])
    assert np.count_nonzero(back.any(0)) == 2
    with pytest.raises(RNNPBError):
        JointScaling(["a"], [1.0], [0.0])
