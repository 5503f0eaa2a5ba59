"""Scale (issue 19): the sizing rule (rnnpb/config.py `sized_for`), the generated gestures of the
motion suite, naming takes too alike to be told apart, the fast BPTT's buffers, and a K = 8
training in CI time."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import pytest
import torch

from palro_svc.rnnpb import gru
from palro_svc.rnnpb.config import (ITERS_PER_EXTRA_PRIMITIVE, SIZE_BASE, SIZE_BASE_K, config_from_preset,
                                    sized_for)
from palro_svc.rnnpb.data import JointScaling
from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.recognize import alike_takes, close_pbs, recognize, take_distance
from palro_svc.rnnpb.train import Trainer

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import motion_suite as ms  # noqa: E402

torch.set_num_threads(1)


@pytest.mark.timeout(30)
def test_sizes_grow_with_the_number_of_primitives_by_the_documented_rule():
    assert all(sized_for(K) == SIZE_BASE for K in range(1, SIZE_BASE_K + 1))
    prev = SIZE_BASE
    for K in range(SIZE_BASE_K + 1, 65):
        s = sized_for(K)
        H = SIZE_BASE["gru_hidden"] * math.sqrt(K / SIZE_BASE_K)
        assert s["gru_hidden"] % 16 == 0 and H - 16 < s["gru_hidden"] <= max(H, SIZE_BASE["gru_hidden"])
        assert 2 ** s["n_pb"] >= K  # at least one corner of the PB space per primitive
        assert s["max_iters"] - prev["max_iters"] == ITERS_PER_EXTRA_PRIMITIVE  # linear in K
        assert all(s[k] >= prev[k] for k in s)
        prev = s
    with pytest.raises(RNNPBError, match="at least one"):
        sized_for(0)


@pytest.mark.timeout(30)
def test_a_config_for_k_primitives_takes_the_rule_and_what_is_given_wins():
    s = sized_for(16)
    cfg = config_from_preset("exp1", primitives=16)
    assert (cfg.gru_hidden, cfg.n_pb, cfg.max_iters) == (s["gru_hidden"], s["n_pb"], s["max_iters"])
    cfg = config_from_preset("exp1", primitives=16, max_iters=100, gru_hidden=32)
    assert (cfg.gru_hidden, cfg.n_pb, cfg.max_iters) == (32, s["n_pb"], 100)
    plain = config_from_preset("exp1")  # no K: the sizes of before (bench_rnnpb, the tests)
    assert (plain.gru_hidden, plain.n_pb, plain.max_iters) == (64, 4, 4000)
    elman = config_from_preset("exp1", primitives=16, cell="elman")  # the rule sizes the GRU only
    assert (elman.n_pb, elman.max_iters) == (2, 4000)


@pytest.mark.timeout(60)
def test_generated_gestures_are_distinct_in_range_and_dev_and_test_do_not_overlap():
    dev, test = ms.generated("dev", 32), ms.generated("test", 32)
    assert list(ms.generated("dev", 8)) == list(dev)[:8]  # a split's first k are the same for any k
    assert not set(dev) & set(test)
    for name in [*dev, *test]:
        assert not ms.check_limits(ms.gesture(name)[1]), name
    X = {n: ms.to_scaled(ms.at_steps(n)) for n in [*dev, *test]}
    for split in (dev, test):  # at K = 32 no two takes of a split are too alike to tell apart
        assert alike_takes([X[n] for n in split], list(split)) == []
    assert min(take_distance(X[a], X[b]) for a in dev for b in test) > 0.25  # TEST holds no near-copy of DEV
    with pytest.raises(KeyError):
        ms.generated("train", 3)


@pytest.mark.timeout(30)
def test_takes_too_alike_and_primitives_with_close_pbs_are_named():
    a, b = ms.to_scaled(ms.at_steps("nod_yes")), ms.to_scaled(ms.at_steps("shrug"))
    copy = a[0] + 1.1 * (a - a[0])  # the same nod, 10 % bigger
    assert take_distance(a, a) == 0.0 and take_distance(a, copy) < 0.15
    assert take_distance(a, b) > 1.0
    pairs = alike_takes([a, b, copy], ["nod", "shrug", "nod_again"])
    assert [(p[0], p[1]) for p in pairs] == [("nod", "nod_again")]

    class Model:  # close_pbs needs names and PB vectors only
        names = ["p", "q", "s"]
        pb = torch.tensor([[0.1, 0.9], [0.12, 0.9], [0.9, 0.1]])

    assert [(x, y) for x, y, _ in close_pbs(Model())] == [("p", "q")]


@pytest.mark.timeout(30)
def test_a_reused_workspace_gives_the_same_gradients_as_fresh_buffers():
    cfg = config_from_preset("exp1", n_in=5, gru_hidden=7)
    m = gru.GRUPB(cfg, torch.Generator().manual_seed(1))
    g = torch.Generator().manual_seed(2)
    ws = gru.Workspace()
    for K, T in ((3, 12), (2, 9), (3, 12)):  # shape changes remake the buffers
        X = torch.rand(K, T, 5, generator=g, dtype=torch.float64)
        wm = torch.rand(T - 1, K, 5, generator=g, dtype=torch.float64)
        u = torch.randn(K, 1, cfg.n_pb, generator=g, dtype=torch.float64).requires_grad_()
        got = []
        for w in (None, ws, ws):
            m.zero_grad()
            u.grad = None
            L, _ = gru.bptt(m, X, wm, u, 0.3, ws=w)
            got.append((L, [p.grad.clone() for p in m.parameters()] + [u.grad.clone()]))
        for L, grads in got[1:]:
            assert L == got[0][0] and all(torch.equal(a, b) for a, b in zip(grads, got[0][1]))


@pytest.mark.timeout(170)
def test_eight_primitives_train_and_are_told_apart_in_ci_time():
    """K = 8 (the DEV draw) with the sizes the rule gives, 500 iterations instead of its 4400:
    the loop, selection and calibration at this K, bounded for a loaded 2-core CI machine
    (~100 s wall at load 12, ~14 s CPU)."""
    names = list(ms.generated("dev", 8))
    raw = [ms.at_steps(n) for n in names]
    # 500 iterations leave primitives off target: the finishing check would add its whole budget (it is
    # tested in tests/test_rnnpb_finish.py); this test bounds the loop at this K
    cfg = config_from_preset("exp1", primitives=8, max_iters=500, gru_finish_iters=0.0)
    assert cfg.gru_hidden == sized_for(8)["gru_hidden"]
    t0, c0 = time.perf_counter(), time.process_time()
    tr = Trainer(cfg, [ms.to_scaled(x) for x in raw], names)
    _, rmse = tr.run()
    tm = tr.export(scaling=JointScaling(ms.NAMES, ms.LOWER, ms.UPPER))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert wall < 150, f"K = 8, 500 iterations and calibration took {wall:.0f} s wall ({cpu:.0f} s CPU)"
    assert tr.iteration == 500 and math.isfinite(rmse) and min(e for _, e in tr.curve) < 0.5 * tr.curve[0][1]
    assert tr.best is not None  # the closed-loop selection ran at this K
    close = close_pbs(tm)  # 500 iterations are too few for every PB to reach its own corner: reported, named
    assert all(a in names and b in names and d < 0.05 for a, b, d in close)
    named = [recognize(tm, x, raw=True).name for x in raw]
    # measured 5 of 8 takes named after these 500 iterations (the rule's 4400: bench/results/scale.md)
    assert sum(n == want for n, want in zip(named, names)) >= 4, named
