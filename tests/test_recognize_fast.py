"""Recognition at K = 8 in CI time (issue 28): time-warped copies are named as their own primitive,
strangers are refused, and a window costs a few ms.

The model is tests/data/rnnpb_dev8.pt: the motion suite's first 8 DEV gestures trained with the
defaults (`config_from_preset("exp1", primitives=8)`, 4400 iterations, 58 s of one core; stored
uncalibrated), made by `python tests/test_recognize_fast.py`. Stored, because training it takes
longer than this test may; the test calibrates it with the recognizer it checks."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from palro_svc.rnnpb import recognize as rec
from palro_svc.rnnpb.store_format import TrainedRNNPB

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
import motion_suite as ms  # noqa: E402

MODEL = Path(__file__).resolve().parent / "data" / "rnnpb_dev8.pt"
DEV8 = list(ms.generated("dev", 8))


@pytest.fixture(scope="module")
def dev8():
    torch.set_num_threads(1)
    tm = TrainedRNNPB.from_bytes(MODEL.read_bytes())
    assert tm.names == DEV8  # the suite's DEV draw has not moved under the stored model
    tm.calibration = rec.calibrate(tm, [tm.scaling.to_net(ms.at_steps(n)) for n in DEV8])
    return tm


@pytest.mark.timeout(60)
def test_time_warped_amplified_and_noisy_copies_are_named_and_strangers_refused(dev8):
    """Issue 28's variants: ±15 % time warp, ±10 % amplitude, noise. Before, a time-warped copy fell
    to one catch-all primitive whose PB predicts any smooth motion one step ahead best (here two of
    the sixteen warps, both named dev00_osc); replayed at REC_SPEEDS, each is its own again."""
    wrong, warps = [], 0
    for n in DEV8:
        for vname, v in ms.variants(ms.at_steps(n), seed=sum(map(ord, n)), warp=0.15).items():
            got = rec.recognize(dev8, dev8.scaling.to_net(v))
            warps += vname.startswith("warp")
            if got.name != n:
                wrong.append((n, vname, got.name, got.nearest))
    assert warps == 16
    assert not [w for w in wrong if w[1].startswith("warp")], wrong  # every time-warped copy named as its take
    assert len(wrong) <= 2, wrong  # >= 95 % of the 40 named
    refused = [s for s in ms.UNKNOWN if rec.recognize(dev8, dev8.scaling.to_net(ms.at_steps(s))).name == "unknown"]
    assert len(refused) >= 9, sorted(set(ms.UNKNOWN) - set(refused))


@pytest.mark.timeout(60)
def test_a_window_costs_a_few_ms_of_cpu_at_k8(dev8):
    """One batched float32 pass over the K learned PBs × 5 replay speeds (before: three float64
    passes over 81 + K PB points and their refinements, 57-124 ms of CPU p95 at K = 8)."""
    cpu = []
    for n in DEV8:
        x = dev8.scaling.to_net(ms.at_steps(n))
        for _ in range(3):
            c0 = time.process_time()
            rec.recognize(dev8, x)
            cpu.append(time.process_time() - c0)
    assert 1e3 * float(np.percentile(cpu, 95)) <= 40, sorted(cpu)[-5:]


@pytest.mark.timeout(60)
def test_float32_scoring_ranks_the_primitives_as_float64_does(dev8):
    for n in DEV8:
        x = dev8.scaling.to_net(ms.time_warp(ms.at_steps(n), 0.9))
        m32, s32 = rec._score_learned(dev8, x, 3)
        m64, s64 = rec._score_learned(dev8, x, 3, dtype=torch.float64)
        assert np.argmin(m32) == np.argmin(m64) and np.allclose(m32, m64, rtol=1e-3, atol=1e-7)
        assert np.array_equal(s32, s64)


def _windows():
    """The DEV takes, their issue-28 variants and the strangers (scaled)."""
    out = []
    for n in DEV8:
        x = ms.at_steps(n)
        out += [(n, "take", x)] + [(n, vn, v) for vn, v in ms.variants(x, seed=sum(map(ord, n)), warp=0.15).items()]
    return out + [("?", s, ms.at_steps(s)) for s in ms.UNKNOWN]


def test_a_teacher_forced_pass_continues_from_a_hidden_state_per_candidate(dev8):
    """gru.forward with h0 (K,H): a window run in chunks, each from the states the one before
    ended in, is the one pass over it (what the pruned scoring relies on)."""
    from palro_svc.rnnpb import gru

    model = rec._scoring_model(dev8)
    X = torch.as_tensor(rec._replayed(dev8.scaling.to_net(ms.at_steps(DEV8[3])), rec.REC_SPEEDS)[0], dtype=torch.float32)
    W4x, W4h, bias, Wo, bo, h0 = gru.effective(model, dev8.pb.float().repeat_interleave(5, 0)[: len(X)])
    Y = gru.forward(W4x, W4h, bias, Wo, bo, h0, X, 1.0)[4].clone()
    h, parts = h0, []
    for a, b in ((0, 12), (12, 20), (20, X.shape[1] - 1)):
        Hs, Yc = gru.forward(W4x, W4h, bias, Wo, bo, h, X[:, a: b + 1], 1.0)[3:]
        parts.append(Yc.clone())
        h = Hs[-1].clone()
    assert torch.allclose(torch.cat(parts), Y, rtol=0, atol=1e-6)


@pytest.mark.timeout(60)
def test_pruned_scoring_answers_as_the_full_pass(dev8):
    """Branch and bound (prune.py) against the full pass on every take, variant and stranger: the
    same primitive at the same speed with the same error, the same confidence; a primitive it
    dropped has a lower bound of its error, more than the margin above the best."""
    T = rec._temperature(dev8.calibration)
    margin = rec.PRUNE_MARGIN_T * T
    dropped = 0
    for n, vname, v in _windows():
        x = dev8.scaling.to_net(v)
        burn = rec._window(dev8, x)[1]
        full, speed = rec._score_learned(dev8, x, burn)
        p = rec._score_pruned(dev8, x, burn, margin)
        k = int(np.argmin(full))
        assert int(np.argmin(p.mse)) == k and p.speed[k] == speed[k] and p.exact[k], (n, vname)
        assert p.mse[k] == pytest.approx(full[k], rel=1e-5), (n, vname)
        assert np.allclose(p.mse[p.exact], full[p.exact], rtol=1e-5, atol=0)
        assert np.all(p.mse[~p.exact] <= full[~p.exact] * (1 + 1e-6)) and np.all(p.mse[~p.exact] > full[k] + margin)
        dropped += int((~p.exact).sum())
        a, b = rec.recognize(dev8, x), rec.recognize(dev8, x, full_pass=True)
        assert (a.name, a.nearest, a.speed) == (b.name, b.nearest, b.speed), (n, vname)
        assert abs(a.confidence - b.confidence) <= 1e-9 and a.error == pytest.approx(b.error, rel=1e-5), (n, vname)
        assert np.array_equal(rec.infer_pb(dev8, x)[0], dev8.pb[k].numpy())
    assert dropped > 0


def test_pruning_runs_fewer_candidate_steps_than_the_full_pass(dev8):
    """On a take's own window most primitives are far from its own: they are dropped early (0.25-0.52
    of the full pass's candidate-steps at K = 8, measured)."""
    T = rec._temperature(dev8.calibration)
    for n in DEV8:
        x = dev8.scaling.to_net(ms.at_steps(n))
        p = rec._score_pruned(dev8, x, rec._window(dev8, x)[1], rec.PRUNE_MARGIN_T * T)
        assert p.steps < 0.6 * p.full_steps, (n, p.steps, p.full_steps)


def _make() -> None:
    """Train and store the fixture (what the module docstring says)."""
    from palro_svc.rnnpb.config import config_from_preset
    from palro_svc.rnnpb.data import JointScaling
    from palro_svc.rnnpb.train import Trainer

    torch.set_num_threads(1)
    tr = Trainer(config_from_preset("exp1", primitives=8), [ms.to_scaled(ms.at_steps(n)) for n in DEV8], DEV8)
    tr.run()
    MODEL.parent.mkdir(exist_ok=True)
    MODEL.write_bytes(tr.export(scaling=JointScaling(ms.NAMES, ms.LOWER, ms.UPPER), calibrate=False).to_bytes())


if __name__ == "__main__":
    _make()
