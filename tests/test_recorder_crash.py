"""The recorder survives: kill -9 mid-recording, SIGTERM mid-recording, and a
hand-taught (kinesthetic) take driven by keys from a plain pipe."""

import signal
import subprocess
import time

import numpy as np
import pytest

from palro.v1 import recorder_pb2, robot_pb2
from palro_svc import bus
from palro_svc.recorder.client import TakesClient, RecorderClient
from palro_svc.bus.keys import RobotKeys
from palro_svc.robot.model import JOINT_NAMES
from tests.conftest import PALRO, ROOT, wait_for
from tests.test_recorder import store_dir, wait_alive


def start_recorder(stack):
    svc = stack.start("recorder", name="recorder")
    wait_alive(stack, "recorder")
    return svc


def take(rc, name, seconds):
    rc.start(name, method="kinesthetic")
    time.sleep(seconds)
    return rc.stop().last


@pytest.mark.timeout(120)
def test_kill_9_mid_recording_keeps_every_earlier_take_and_recovers_the_partial_one(stack):
    stack.start("sim", "--fixed-base", name="sim")
    wait_alive(stack, "sim")
    rec = start_recorder(stack)
    with bus.open_session(stack.bus_config()) as s:
        rc, dc = RecorderClient(s, "r1"), TakesClient(s, "r1")
        for name in ("before-1", "before-2"):
            assert take(rc, name, 0.6).samples > 40
        files = {p.name: p.read_bytes() for p in store_dir(stack).glob("*.mcap")}
        values = {n: dc.get(n).positions for n in ("before-1", "before-2")}
        assert set(files) == {"before-1.mcap", "before-2.mcap"}

        progress, sub = rc.watch()
        rc.start("partial", method="kinesthetic")
        wait_for(lambda: (p := progress.peek()) is not None and p.samples >= 150, 10, 0.02, "150 samples")
        at_kill = progress.peek().samples
        rec.signal(signal.SIGKILL)
        rec.proc.wait(5)
        assert rec.proc.returncode == -signal.SIGKILL
        part = store_dir(stack) / ".recording" / "partial.mcap.part"
        assert part.is_file() and part.stat().st_size > 0
        assert {p.name: p.read_bytes() for p in store_dir(stack).glob("*.mcap")} == files

        start_recorder(stack)
        metas = {m.name: m for m in dc.list()}
        assert set(metas) == {"before-1", "before-2", "partial"}
        for n in ("before-1", "before-2"):
            assert (store_dir(stack) / f"{n}.mcap").read_bytes() == files[f"{n}.mcap"]
            assert np.array_equal(dc.get(n).positions, values[n]) and metas[n].complete
        m = metas["partial"]
        assert not m.complete and "recovered" in m.flags
        # At most one flush period (0.25 s = 25 states) before the progress count is lost.
        assert at_kill - 30 <= m.samples, (at_kill, m.samples)
        got = dc.get("partial")
        assert got.positions.shape == (m.samples, len(JOINT_NAMES))
        assert np.all(np.diff(got.stamps_ns.astype(np.int64)) > 0)
        assert not part.exists()
        # And the restarted recorder records again.
        assert take(rc, "after", 0.4).complete
        sub.undeclare()


@pytest.mark.timeout(90)
def test_sigterm_mid_recording_commits_the_take_and_exits_within_5s(stack):
    stack.start("sim", "--fixed-base", name="sim")
    wait_alive(stack, "sim")
    rec = start_recorder(stack)
    with bus.open_session(stack.bus_config()) as s:
        rc = RecorderClient(s, "r1")
        rc.start("cut-short")
        time.sleep(0.8)
        t0 = time.monotonic()
        rec.signal(signal.SIGTERM)
        rec.proc.wait(5)
        assert time.monotonic() - t0 < 5 and rec.proc.returncode == 0, rec.log
        start_recorder(stack)
        [m] = TakesClient(s, "r1").list()
        assert m.name == "cut-short" and m.complete and "interrupted" in m.flags and m.samples > 50


@pytest.mark.timeout(90)
def test_a_hand_taught_take_with_keys_from_a_pipe_records_what_the_hand_did(stack):
    """Kinesthetic teaching headless: the emulator's teach/guide is the
    demonstrator's hand; r starts, d discards, r starts again, s saves."""
    stack.start("sim", "--fixed-base", name="sim")
    wait_alive(stack, "sim")
    start_recorder(stack)
    proc = subprocess.Popen(PALRO + ["teach", "record", "by-hand", "--notes", "left arm up"], env=stack.env,
                            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    j = JOINT_NAMES.index("l_shoulder_roll")
    try:
        with bus.open_session(stack.bus_config()) as s:
            rc = RecorderClient(s, "r1")
            from palro_svc.robot.client import RobotClient

            robot = RobotClient(s, "r1", "test")
            wait_for(lambda: robot.mode() == "teach", 20, 0.1, "teach mode")
            guide = bus.publisher(s, RobotKeys("r1").teach_guide, robot_pb2.JointTarget, bus.CONTROL)
            start = np.array(robot.wait_state().position)

            def press(key):
                proc.stdin.write(key)
                proc.stdin.flush()

            def hand(to, seconds):
                pose = start.copy()
                t_end = time.monotonic() + seconds
                while time.monotonic() < t_end:
                    pose[j] = to
                    guide.put(robot_pb2.JointTarget(position=pose.tolist(), source="hand"))
                    time.sleep(0.02)

            press(b"r")
            wait_for(lambda: rc.status().recording, 10, 0.05, "recording")
            press(b"d")
            wait_for(lambda: not rc.status().recording, 10, 0.05, "discarded")
            press(b"r")
            wait_for(lambda: rc.status().recording, 10, 0.05, "recording again")
            hand(1.2, 1.5)
            press(b"s")
            out, err = proc.communicate(timeout=20)
            assert proc.returncode == 0, err.decode()
            assert b"saved by-hand" in out
            assert robot.mode() == "hold"
            d = TakesClient(s, "r1").get("by-hand")
            guide.undeclare()
            robot.close()
        assert d.meta.method == recorder_pb2.TEACH_METHOD_KINESTHETIC and d.meta.notes == "left arm up"
        lifted = d.positions[:, j]
        assert lifted.max() - lifted[0] > 0.5, (lifted[0], lifted.max())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
