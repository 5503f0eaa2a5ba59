"""RNNPB behaviour on small synthetic cases: closed-loop generation, recognition."""

from __future__ import annotations

import numpy as np
import pytest

from palro_svc.rnnpb.config import CLOSED_LOOP_HOLD, config_from_preset
from palro_svc.rnnpb.data import EXP2_JOINTS, PALRO_JOINTS, resample
from synthetic_motions import standin_scaling, synthetic_take
from palro_svc.rnnpb.generate import generate, rollout_rmse, variance_kept
from palro_svc.rnnpb.recognize import amplitude, recognize, time_warp
from palro_svc.rnnpb.store_format import TrainedRNNPB
from palro_svc.rnnpb.train import Trainer

SC = standin_scaling(EXP2_JOINTS)


def takes(names, duration=4.0):
    return [SC.to_net(SC.pick(resample(*synthetic_take(n, duration)))) for n in names]


@pytest.fixture(scope="module")
def reach_models():
    """Two reaching motions (no sustained oscillation) on the 8 Exp II joints,
    trained closed loop (default) and teacher forced (the paper's setting)."""
    names = ["raise_two_hands", "raise_left_pose"]
    ds = takes(names)
    cl = Trainer(config_from_preset("exp2", max_iters=1000), ds, names)
    cl.run()
    tf = Trainer(config_from_preset("exp2", cell="elman", max_iters=700, closed_loop="none", pb_time_varying=True),
                 ds, names)
    tf.run()
    return names, ds, cl, tf


@pytest.mark.timeout(240)  # the fixture trains two models; the 2 cores are shared
def test_closed_loop_generation_keeps_quality_and_variance(reach_models):
    names, ds, cl, _ = reach_models
    pb = cl.pb_vectors()
    for k, d in enumerate(ds):
        r03, r0 = rollout_rmse(cl.model, pb[k], d, 0.3), rollout_rmse(cl.model, pb[k], d, 0.0)
        assert r0 <= 2 * r03, (names[k], r0, r03)
        vmin, vtot = variance_kept(generate(cl.model, pb[k], d[0], len(d)), d)
        assert vmin >= 0.8, (names[k], vmin, vtot)  # every moving joint keeps >= 80 % of its variance


@pytest.mark.timeout(60)
def test_closed_loop_training_beats_teacher_forcing_at_r0(reach_models):
    _, ds, cl, tf = reach_models
    cl_r0 = np.mean([rollout_rmse(cl.model, cl.pb_vectors()[k], d, 0.0) for k, d in enumerate(ds)])
    tf_r0 = np.mean([rollout_rmse(tf.model, tf.pb_vectors()[k], d, 0.0) for k, d in enumerate(ds)])
    assert cl_r0 < 0.7 * tf_r0, (cl_r0, tf_r0)


@pytest.mark.timeout(60)
def test_closed_loop_does_not_collapse_on_an_oscillation():
    """A hand shake (1.2 Hz, 12 steps per period) must keep oscillating at r = 0. Default
    training damps it into a static pose (min per-joint variance kept ~0.4); the opt-in
    CLOSED_LOOP_HOLD recipe keeps it (~1.0). Fails if r = 0 generation collapses."""
    names = ["shake_hand"]
    ds = takes(names)
    tr = Trainer(config_from_preset("exp2", cell="elman", max_iters=1500, **CLOSED_LOOP_HOLD), ds, names)
    tr.run()
    pb, d = tr.pb_vectors()[0], ds[0]
    r03, r0 = rollout_rmse(tr.model, pb, d, 0.3), rollout_rmse(tr.model, pb, d, 0.0)
    vmin, vtot = variance_kept(generate(tr.model, pb, d[0], len(d)), d)
    assert r0 <= 2 * r03 and r0 < 0.01, (r0, r03)
    assert vmin >= 0.8 and vtot >= 0.8, (vmin, vtot)


@pytest.fixture(scope="module")
def exp2_model():
    names = ["shake_hand", "raise_two_hands", "handclap"]
    tr = Trainer(config_from_preset("exp2", max_iters=600), takes(names), names)
    tr.run()
    return names, takes(names), TrainedRNNPB.from_bytes(tr.export(scaling=SC).to_bytes())


@pytest.mark.timeout(60)
def test_recognition_names_noisy_warped_and_scaled_variants(exp2_model):
    names, ds, tm = exp2_model
    rng = np.random.default_rng(99)  # not the calibration seed
    for n, d in zip(names, ds):
        for v in (d + rng.normal(0, 0.01, d.shape), time_warp(d, 1.1), time_warp(d, 0.9), amplitude(d, 0.9)):
            r = recognize(tm, v)
            assert r.name == n, (n, r.name, r.pb_distance, r.error, tm.calibration)
            assert r.confidence > 0.5


@pytest.mark.timeout(60)
def test_recognition_rejects_an_unrelated_motion_and_reads_raw_20_joint_input(exp2_model):
    names, ds, tm = exp2_model
    squat = SC.to_net(SC.pick(resample(*synthetic_take("squat", 4.0))))
    r = recognize(tm, squat)
    assert r.name == "unknown" and r.confidence == 0.0, r
    # the same take as raw radians over all 20 joints: picked and scaled by the stored scaling
    _, raw20 = synthetic_take("handclap", 4.0, rate_hz=10.0)
    assert recognize(tm, raw20, raw=True, full_names=PALRO_JOINTS).name == "handclap"
