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
