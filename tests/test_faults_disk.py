"""Disk faults under the recorder: a full disk, and damaged take files.

The full disk is a real one: a small tmpfs mounted by the test (root only)
as the stack's data dir, filled up to a few kilobytes before a take starts.
The take in progress is then committed as far as it got or refused with a
clear error, the takes before it stay intact, and the recorder keeps
serving — a new take records once there is room again. Damaged take files
(truncated, random bytes) never stop the recorder from listing and serving
the others.
"""

from __future__ import annotations

import os
import subprocess
import time

import numpy as np
import pytest

from palro.v1 import common_pb2, recorder_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.errors import PalroError
from palro_svc.recorder.client import TakesClient
from tests.conftest import Stack
from tests.learn_helpers import start_learning_stack

KEYS = RobotKeys("r1")


def _can_mount() -> bool:
    return os.geteuid() == 0 and subprocess.run(["which", "mount"], capture_output=True).returncode == 0


@pytest.fixture
def small_disk(tmp_path):
    """tmp_path/data on a 2 MB tmpfs, unmounted at the end."""
    if not _can_mount():
        pytest.skip("needs root to mount a tmpfs")
    data = tmp_path / "data"
    data.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(data)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield data
    finally:
        subprocess.run(["umount", "-l", str(data)], capture_output=True)


def free_bytes(path) -> int:
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


def fill(path, leave: int) -> None:
    """Write a filler file until only `leave` bytes are free."""
    with open(path / "filler", "wb") as f:
        while (room := free_bytes(path) - leave) > 0:
            try:
                f.write(b"\0" * min(room, 1 << 16))
                f.flush()
                os.fsync(f.fileno())
            except OSError:
                break


def start_recorder(stack):
    """A robot and its recorder, both alive; returns the recorder's Service."""
    start_learning_stack(stack, "sim --fixed-base", "recorder")
    return stack.services[-1]


def record(s, name: str, seconds: float) -> recorder_pb2.RecorderStatus:
    bus.call(s, KEYS.recorder_start, recorder_pb2.StartRecording(name=name), recorder_pb2.RecorderStatus, 10)
    time.sleep(seconds)
    return bus.call(s, KEYS.recorder_stop, recorder_pb2.StopRecording(), recorder_pb2.RecorderStatus, 15)


@pytest.mark.timeout(180)
def test_a_full_disk_ends_the_take_cleanly_and_the_recorder_goes_on(small_disk, tmp_path):
    stack = Stack(tmp_path)  # PALRO_DATA = tmp_path/data: the tmpfs
    try:
        recorder = start_recorder(stack)
        with bus.open_session(stack.bus_config()) as s:
            before = record(s, "before", 1.0).last
            assert before.samples > 50
            takes = TakesClient(s, "r1")
            before_take = takes.get("before")

            fill(small_disk, leave=24 * 1024)
            bus.call(s, KEYS.recorder_start, recorder_pb2.StartRecording(name="during"), recorder_pb2.RecorderStatus,
                     10)
            # 100 Hz of 20 joints fills 24 kB within seconds.
            t0 = time.monotonic()
            outcome = None
            while time.monotonic() - t0 < 30 and outcome is None:
                st = bus.call(s, KEYS.recorder_status, common_pb2.Empty(), recorder_pb2.RecorderStatus, 10)
                if not st.recording:
                    outcome = ("ended by itself", st)
                elif free_bytes(small_disk) < 4096 and time.monotonic() - t0 > 5:
                    try:
                        outcome = ("stopped", bus.call(s, KEYS.recorder_stop, recorder_pb2.StopRecording(),
                                                       recorder_pb2.RecorderStatus, 15))
                    except PalroError as exc:
                        outcome = ("refused", exc)
                time.sleep(0.5)
            assert outcome is not None, "the take neither ended nor filled the disk"
            how, what = outcome
            print("full disk:", how, what)
            if how == "refused":
                assert what.code != "internal", what
                assert "disk" in str(what) or "space" in str(what), what
            # The recorder serves on: not recording, the earlier take intact.
            st = bus.call(s, KEYS.recorder_status, common_pb2.Empty(), recorder_pb2.RecorderStatus, 10)
            assert not st.recording
            again = takes.get("before")
            assert again.meta.samples == before_take.meta.samples
            assert np.array_equal(again.positions, before_take.positions)
            if how == "ended by itself":  # a stop then says why, in one line
                with pytest.raises(PalroError) as err:
                    bus.call(s, KEYS.recorder_stop, recorder_pb2.StopRecording(), recorder_pb2.RecorderStatus, 15)
                assert err.value.code == "conflict" and "No space left" in str(err.value), err.value
            assert "before" in [m.name for m in takes.list()]
            # Room again: the next take records and commits, and the one the
            # full disk ended is committed as far as it got.
            (small_disk / "filler").unlink()
            after = record(s, "after", 1.0).last
            assert after.samples > 50
            metas = {m.name: m for m in takes.list()}
            assert {"before", "during", "after"} <= set(metas), metas.keys()
            during = takes.get("during")
            assert during.meta.samples > 50 and np.all(np.isfinite(during.positions))
            assert not during.meta.complete and "recovered" in during.meta.flags
        assert recorder.proc.poll() is None, recorder.log
    finally:
        stack.close()


@pytest.mark.timeout(120)
def test_damaged_take_files_never_stop_the_recorder(stack):
    recorder = start_recorder(stack)
    with bus.open_session(stack.bus_config()) as s:
        good = record(s, "good", 1.0).last
        record(s, "truncated", 1.0)
        root = stack.tmp / "data" / "r1" / "takes"
        blob = (root / "truncated.mcap").read_bytes()
        (root / "truncated.mcap").write_bytes(blob[: len(blob) // 2])
        (root / "random.mcap").write_bytes(np.random.default_rng(1).bytes(5000))
        (root / "empty.mcap").write_bytes(b"")
        listing = bus.call(s, KEYS.takes("list"), common_pb2.Empty(), recorder_pb2.TakeList, 10)
        assert [m.name for m in listing.takes] == ["good"]
        damaged = {d.name: d.reason for d in listing.damaged}
        assert set(damaged) == {"truncated", "random", "empty"}, damaged
        assert all(damaged.values()), damaged
        takes = TakesClient(s, "r1")
        assert takes.get("good").meta.samples == good.samples
        for name in damaged:
            with pytest.raises(PalroError) as err:
                takes.get(name)
            assert err.value.code == "not_found" and "damaged" in str(err.value), err.value
        # A damaged take can be deleted, and the rest stays as it was.
        takes.delete("random")
        listing = bus.call(s, KEYS.takes("list"), common_pb2.Empty(), recorder_pb2.TakeList, 10)
        assert {d.name for d in listing.damaged} == {"truncated", "empty"}
        assert [m.name for m in listing.takes] == ["good"]
        assert recorder.proc.poll() is None, recorder.log
