"""The trainer service through the real bus, from separate processes."""

import signal
import time

import pytest

from palro.v1 import trainer_pb2
from palro_svc import bus
from palro_svc.errors import RemoteError
from palro_svc.bus.keys import TRAINER_CANCEL, TRAINER_JOB, TRAINER_PROGRESS, TRAINER_TRAIN
from tests.conftest import wait_for
from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

EXP1 = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose"]
EXP2 = ["exp2_a_shake_hand", "exp2_b_raise_both_hands", "exp2_c_handclap"]


@pytest.mark.timeout(300)
def test_train_from_the_cli_and_get_the_model_from_another_process(stack):
    start_learning_stack(stack, "sim", "recorder", "trainer")
    put_choreo_takes(stack, EXP1, seconds=4.0)
    model_id = train(stack, EXP1, "--seed", "3", "--primitive", "left", "--primitive", "raise")
    listing = stack.run("models", "list")
    assert listing.returncode == 0 and model_id in listing.stdout
    from palro_svc.trainer.models import fetch_model

    with bus.open_session(stack.bus_config()) as s:
        m = fetch_model(s, "latest")
    assert m.model_id == model_id
    assert [p.name for p in m.info.primitives] == ["left", "raise"]
    assert [p.take for p in m.info.primitives] == EXP1
    assert len(m.joint_names) == 20 and m.net.cfg.n_in == 20 and m.net.cfg.n_hidden == 30
    assert all(len(p.pb) == m.net.cfg.n_pb >= 2 for p in m.info.primitives)
    # 4 s at 0.1 s/step, start pose in radians.
    assert all(p.steps == 40 for p in m.info.primitives)
    assert m.info.curve_rmse[-1] < 0.5 * m.info.curve_rmse[0]
    assert len(m.info.take_fingerprint) == 64
    show = stack.run("models", "show", model_id)
    assert show.returncode == 0 and "left" in show.stdout and "raise" in show.stdout


@pytest.mark.timeout(300)
def test_experiment_ii_preset_models_the_eight_upper_body_joints(stack):
    start_learning_stack(stack, "sim", "recorder", "trainer")
    put_choreo_takes(stack, EXP2, seconds=3.0)
    put_choreo_takes(stack, EXP1[:1], seconds=3.0)  # not an exp2_* take: left out
    train(stack, [], "--preset", "exp2", iterations=100)  # no names: the recorder's exp2_* takes
    from palro_svc.trainer.models import fetch_model

    with bus.open_session(stack.bus_config()) as s:
        m = fetch_model(s, "latest")
    assert [p.take for p in m.info.primitives] == sorted(EXP2)
    assert m.joint_names == ["head_pan", "head_tilt", "l_shoulder_pitch", "l_shoulder_roll", "l_elbow",
                             "r_shoulder_pitch", "r_shoulder_roll", "r_elbow"]
    assert (m.net.cfg.n_in, m.net.cfg.n_hidden, m.net.cfg.beta, m.net.cfg.eta1, m.net.cfg.k2) == (8, 20, 0.01, 0.1, 0.5)


@pytest.mark.timeout(200)
def test_bad_requests_get_clear_errors_and_the_trainer_keeps_serving(stack):
    start_learning_stack(stack, "sim", "recorder", "trainer")
    put_choreo_takes(stack, EXP1[:1], seconds=2.0)
    with bus.open_session(stack.bus_config()) as s:
        def refused(**kw):
            with pytest.raises(RemoteError) as e:
                bus.call(s, TRAINER_TRAIN, trainer_pb2.TrainRequest(**kw), trainer_pb2.JobStatus, 30)
            return e.value

        assert refused(takes=["nope"]).code == "not_found"
        assert "preset" in str(refused(takes=EXP1[:1], preset="exp9"))
        assert "optimizer" in str(refused(takes=EXP1[:1], optimizer="sgd"))
        assert refused(takes=[]).code == "bad_request"
        assert "unknown RNNPB config key" in str(refused(takes=EXP1[:1], overrides_json='{"hidden": 3}'))
        assert "joint" in str(refused(takes=EXP1[:1], joints=["nose"]))
        replies = list(s.get(TRAINER_TRAIN, payload=b"\xff\xfe\xfd", timeout=10))
        assert replies and replies[0].err is not None
    r = stack.run("train", "nope")
    assert r.returncode == 1 and "nope" in r.stderr and "Traceback" not in r.stderr
    train(stack, EXP1[:1], iterations=20)  # still serving


@pytest.mark.timeout(300)
def test_kill_9_mid_training_resumes_from_the_last_checkpoint(stack):
    start_learning_stack(stack, "sim", "recorder")
    put_choreo_takes(stack, EXP1, seconds=3.0)
    trainer = stack.start("trainer", "--checkpoint-s", "0.5")
    seen = []
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith("/alive/trainer") for k in bus.alive_keys(s)), 30, 0.2, "trainer")
        sub = bus.subscribe(s, TRAINER_PROGRESS, trainer_pb2.JobStatus, seen.append)
        st = bus.call(s, TRAINER_TRAIN, trainer_pb2.TrainRequest(takes=EXP1, iterations=200000),
                      trainer_pb2.JobStatus, 60)
        job = st.job_id
        wait_for(lambda: seen and seen[-1].iteration > 300, 120, 0.05, "training progress")
        t_kill = time.monotonic()
        at_kill = seen[-1].iteration
        rate = at_kill / max(seen[-1].elapsed_s, 1e-3)
        trainer.signal(signal.SIGKILL)
        trainer.proc.wait(10)
        stack.start("trainer", "--checkpoint-s", "0.5")
        wait_for(lambda: any(m.job_id == job and m.resumed_from > 0 for m in seen), 60, 0.1, "resume")
        resumed = next(m for m in seen if m.job_id == job and m.resumed_from > 0)
        # At most one checkpoint interval (0.5 s of iterations) is lost, plus
        # what ran between the last progress message and the kill.
        assert resumed.resumed_from >= at_kill - rate * (0.5 + 0.5) - 5, (resumed.resumed_from, at_kill, rate)
        assert resumed.resumed_from <= at_kill + rate * (time.monotonic() - t_kill)
        wait_for(lambda: seen[-1].job_id == job and seen[-1].iteration > resumed.resumed_from, 60, 0.1, "continues")
        st = bus.call(s, TRAINER_CANCEL, trainer_pb2.JobRef(job_id=job), trainer_pb2.JobStatus)
        wait_for(lambda: bus.call(s, TRAINER_JOB, trainer_pb2.JobRef(job_id=job),
                                  trainer_pb2.JobStatus).state == "cancelled", 30, 0.2, "cancelled")
        sub.undeclare()
