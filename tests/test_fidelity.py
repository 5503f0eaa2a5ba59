"""Fidelity measures (palro_svc/rnnpb/fidelity.py) on signals whose answer is known, and the
motion suite (bench/motion_suite.py) they are benchmarked on."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from palro_svc.rnnpb.fidelity import dominant_frequency, fidelity, is_periodic, shifted_corr

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import motion_suite as ms  # noqa: E402

STEP = 0.1
T = np.arange(61) * STEP
NAMES = ["a", "still", "b"]
LO, HI = np.full(3, -1.0), np.full(3, 1.0)


def _motion(shift_s=0.0, f_a=1.0, f_b=0.5, gain=1.0):
    t = T - shift_s
    return np.stack([gain * 0.3 * np.sin(2 * np.pi * f_a * t), np.full_like(t, 0.2),
                     gain * 0.5 * np.sin(2 * np.pi * f_b * t)], 1)


@pytest.mark.timeout(10)
def test_the_teacher_itself_is_perfect_and_only_moving_joints_count():
    f = fidelity(_motion(), _motion(), NAMES, LO, HI, step_s=STEP)
    assert f.moving == ("a", "b")  # the still joint is left out
    assert f.var_kept_min == pytest.approx(1.0) and f.phase_min == pytest.approx(1.0)
    assert f.freq_ratio_worst == pytest.approx(1.0) and f.rmse_rad_max == 0.0 and f.ok


@pytest.mark.timeout(10)
def test_a_frozen_rollout_keeps_no_variance_and_has_no_phase():
    x = _motion()
    frozen = np.tile(x[0], (len(x), 1))
    f = fidelity(frozen, x, NAMES, LO, HI, step_s=STEP)
    assert f.var_kept_min < 1e-6 and f.var_kept_median < 1e-6
    assert f.phase_min == 0.0 and not f.ok
    # the old 20-joint RMSE would call this small: the still joint dilutes it
    assert f.rmse_rad_all < f.rmse_rad_max


@pytest.mark.timeout(10)
def test_a_late_copy_gets_its_shift_and_full_phase():
    f = fidelity(_motion(shift_s=0.2), _motion(), NAMES, LO, HI, step_s=STEP)
    assert [j.shift_s for j in f.joints] == pytest.approx([0.2, 0.2])
    assert f.phase_min > 0.99 and 0.9 < f.var_kept_min <= 1.1
    # beyond ±0.5 s the shift is not searched: a half-period-late 0.5 Hz joint is out of phase
    g = fidelity(_motion(shift_s=1.0), _motion(), NAMES, LO, HI, step_s=STEP)
    assert g.joints[1].phase < 0.5


@pytest.mark.timeout(10)
def test_frequency_ratio_and_amplitude_are_measured():
    f = fidelity(_motion(f_a=1.2, f_b=0.6, gain=0.5), _motion(), NAMES, LO, HI, step_s=STEP)
    assert [j.freq_ratio for j in f.joints] == pytest.approx([1.2, 1.2], abs=0.06)
    assert [j.var_kept for j in f.joints] == pytest.approx([0.25, 0.25], abs=0.05)
    assert not f.ok
    assert dominant_frequency(0.3 * np.sin(2 * np.pi * 0.8 * T), STEP)[0] == pytest.approx(0.8, abs=0.03)
    ramp_hold = np.clip(T / 2.0, 0, 1)  # reach and hold: not an oscillation
    assert not is_periodic(ramp_hold, STEP) and is_periodic(np.sin(2 * np.pi * T), STEP)


@pytest.mark.timeout(10)
def test_shifted_corr_of_a_flat_signal_is_zero_not_nan():
    assert shifted_corr(np.zeros(30), np.sin(np.arange(30.0)), 5) == (0.0, 0)


@pytest.mark.timeout(10)
def test_bad_shapes_are_refused():
    with pytest.raises(ValueError):
        fidelity(np.zeros((10, 3)), np.zeros((11, 3)), NAMES, LO, HI)
    with pytest.raises(ValueError):
        fidelity(np.zeros((10, 2)), np.zeros((10, 2)), NAMES, LO, HI)


@pytest.mark.timeout(30)
def test_motion_suite_is_within_80_percent_of_every_range_and_honestly_split():
    assert len(ms.GESTURES) >= 10
    for name in [*ms.GESTURES, *ms.UNKNOWN]:
        t, x = ms.gesture(name)
        assert ms.check_limits(x) == [], name
        assert np.allclose(x[0], ms.HOME_POSE, atol=1e-9), name  # every take starts at home
        for v in ms.variants(x).values():
            assert ms.check_limits(v, use=0.9) == [], name  # ±10 % amplitude stays inside the range
    assert not set(ms.DEV) & set(ms.TEST10) and set(ms.TEST6) <= set(ms.TEST10)
    # the two gestures that share a start really share it, then differ
    up, side = ms.at_steps("point_up"), ms.at_steps("point_side")
    assert np.abs(up[:20] - side[:20]).max() < 1e-9 and np.abs(up - side).max() > 0.5


@pytest.mark.timeout(30)
def test_motion_suite_writes_take_csvs(tmp_path):
    from palro_svc.recorder.csv_io import read_csv

    paths = ms.write_csvs(tmp_path)
    assert len(paths) == len(ms.GESTURES) * 6 + len(ms.UNKNOWN)
    tab = read_csv(tmp_path / "nod_yes.csv")
    assert tab.positions.shape[1] == 20 and np.all(np.diff(tab.times) > 0)
