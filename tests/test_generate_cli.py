"""`palro generate`: the network's own rollout as a take CSV, from a separate process."""

import numpy as np
import pytest

from palro_svc.recorder.csv_io import read_csv
from palro_svc.robot.model import JOINT_NAMES
from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

TAKES = ["exp1_d_raise_left_hand_pose", "exp1_c_bounce_spread_arms"]


@pytest.mark.timeout(400)
def test_generate_writes_a_take_csv_and_refuses_bad_requests(stack, tmp_path):
    start_learning_stack(stack, "sim", "recorder", "trainer")
    put_choreo_takes(stack, TAKES)
    model_id = train(stack, TAKES, iterations=150)

    out = tmp_path / "gen.csv"
    r = stack.run("generate", model_id, TAKES[0], "-o", str(out), timeout=120)
    assert r.returncode == 0, r.stderr
    tab = read_csv(out)  # the take format: every joint, radians, increasing time
    assert tab.joint_names == tuple(JOINT_NAMES) or set(tab.joint_names) == set(JOINT_NAMES)
    assert len(tab.times) == 60 and np.allclose(np.diff(tab.times), 0.1)  # the 6 s take: 60 network steps
    # by number, at r = 0.3, a given length, from the other take
    out2 = tmp_path / "gen2.csv"
    r = stack.run("generate", model_id, "2", "--r", "0.3", "--steps", "30", "--from-take", TAKES[0], "-o", str(out2),
                  timeout=120)
    assert r.returncode == 0, r.stderr
    assert len(read_csv(out2).times) == 30

    r = stack.run("generate", model_id, "no_such_primitive", "-o", str(out), timeout=60)
    assert r.returncode == 1 and "no primitive" in r.stderr and "Traceback" not in r.stderr
    r = stack.run("generate", model_id, "1", "--r", "0.3", "--steps", "500", "-o", str(out), timeout=60)
    assert r.returncode == 1 and "at most" in r.stderr
