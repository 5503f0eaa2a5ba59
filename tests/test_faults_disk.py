"""Disk faults under the recorder, the trainer's model store and the
coordinator's Q tables: a full disk, and damaged files.

The full disk is a real one: a small tmpfs mounted by the test (root only)
as the stack's data dir, filled up to a few kilobytes before a take starts.
The take in progress is then committed as far as it got or refused with a
clear error, the takes before it stay intact, and the recorder keeps
serving — a new take records once there is room again. Damaged take files
(truncated, random bytes) never stop the recorder from listing and serving
the others. The same for the trainer (its model store on a tmpfs of its
own) and the coordinator (its tables on another): a save on a full disk is
refused in one line, nothing stored before changes, the service serves on;
a damaged model or table is refused as damaged, the others served.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from contextlib import contextmanager

import numpy as np
import pytest

from palro.v1 import common_pb2, coordinator_pb2, recorder_pb2, robot_pb2, trainer_pb2
from palro_svc import bus
from palro_svc.bus.keys import MODELS_GET, MODELS_INFO, MODELS_LIST, RobotKeys
from palro_svc.coordinator.client import CoordinatorClient
from palro_svc.errors import Busy, NotFound, PalroError
from palro_svc.recorder.client import TakesClient
from tests.conftest import Stack, wait_for
from tests.learn_helpers import put_choreo_takes, start_learning_stack, train

KEYS = RobotKeys("r1")


def _can_mount() -> bool:
    return os.geteuid() == 0 and subprocess.run(["which", "mount"], capture_output=True).returncode == 0


@contextmanager
def tmpfs(path, size: str = "2m"):
    """`path` (made if missing) on a small tmpfs, unmounted at the end."""
    if not _can_mount():
        pytest.skip("needs root to mount a tmpfs")
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.fixture
def small_disk(tmp_path):
    """tmp_path/data on a 2 MB tmpfs."""
    with tmpfs(tmp_path / "data") as data:
        yield data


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


# -- the trainer's models and the coordinator's tables ---------------------------

PRIMS = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose"]


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """A trained two-primitive model and an idle coordinator, with the model
    store and the coordinator's tables each on a small tmpfs."""
    if not _can_mount():
        pytest.skip("needs root to mount a tmpfs")
    tmp = tmp_path_factory.mktemp("learned")
    with tmpfs(tmp / "data" / "models") as models, tmpfs(tmp / "data" / "r1" / "coordinator") as tables:
        stack = Stack(tmp)
        try:
            start_learning_stack(stack, "sim --fixed-base", "recorder", "trainer")
            put_choreo_takes(stack, PRIMS, seconds=2.0)
            stack.model = train(stack, PRIMS, iterations=30).split()[0]
            start_learning_stack(stack, "generator", "coordinator")
            stack.models, stack.tables = models, tables
            yield stack
            for svc in stack.services:
                assert svc.proc.poll() is None, svc.log
                assert "Traceback" not in svc.log, svc.log
        finally:
            stack.close()


def learn_and_stop(c: CoordinatorClient, task: str, model_id: str, reset: bool = False) -> None:
    c.learn(coordinator_pb2.LearnRequest(task=task, length=2, model_id=model_id, reset=reset))
    c.stop()
    wait_for(lambda: c.state().phase in ("idle", "done"), 30, 0.1, "the coordinator idle")


def model_files(stack, model_id) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in (stack.models / model_id).iterdir()}


@pytest.mark.timeout(300)
def test_a_full_disk_refuses_a_model_or_table_save_and_keeps_what_was_saved(learned):
    stack = learned
    with bus.open_session(stack.bus_config()) as s:
        c = CoordinatorClient(s, "r1")
        learn_and_stop(c, "t1", stack.model)
        table = stack.tables / "t1" / f"{stack.model}.json"
        table_before, model_before = table.read_bytes(), model_files(stack, stack.model)
        fill(stack.models, leave=0)
        fill(stack.tables, leave=0)
        try:
            # The trainer: the job trains, its model cannot be saved.
            r = stack.run("train", *PRIMS, "--iterations", "20", timeout=240)
            print("train on a full disk:", r.returncode, r.stderr.strip())
            assert r.returncode == 1 and "Traceback" not in r.stderr, r.stdout + r.stderr
            assert "No space left" in r.stderr and "cannot save model" in r.stderr, r.stderr
            assert len(r.stderr.strip().splitlines()) == 1, r.stderr
            listing = bus.call(s, MODELS_LIST, common_pb2.Empty(), trainer_pb2.ModelList, 10)
            assert [m.model_id for m in listing.models] == [stack.model]
            blob = bus.call(s, MODELS_GET, trainer_pb2.ModelRef(model_id="latest"), trainer_pb2.ModelBlob, 30)
            assert blob.data == model_before["model.pt"]
            assert model_files(stack, stack.model) == model_before
            # No partial model left behind.
            assert {p.name for p in stack.models.iterdir()} == {"filler", stack.model}

            # The coordinator: a new task cannot be saved, the old one is as it was.
            with pytest.raises(Busy) as err:
                c.learn(coordinator_pb2.LearnRequest(task="t2", length=2, model_id=stack.model))
            print("learn on a full disk:", err.value)
            assert "No space left" in str(err.value) and "t2" in str(err.value), err.value
            assert c.state().phase in ("idle", "done")
            assert [t.task for t in c.tasks()] == ["t1"]
            assert c.show("t1").model_id == stack.model
            assert table.read_bytes() == table_before
        finally:
            (stack.models / "filler").unlink()
            (stack.tables / "filler").unlink()
        # Room again: both save.
        new = train(stack, PRIMS, iterations=20).split()[0]
        assert new != stack.model
        listing = bus.call(s, MODELS_LIST, common_pb2.Empty(), trainer_pb2.ModelList, 10)
        assert [m.model_id for m in listing.models] == [stack.model, new]
        learn_and_stop(c, "t2", stack.model)
        assert sorted(t.task for t in c.tasks()) == ["t1", "t2"]


@pytest.mark.timeout(240)
def test_damaged_models_and_tables_are_refused_as_damaged_and_hide_nothing(learned):
    stack = learned
    rng = np.random.default_rng(2)
    with bus.open_session(stack.bus_config()) as s:
        c = CoordinatorClient(s, "r1")
        learn_and_stop(c, "good", stack.model)
        good = bus.call(s, MODELS_INFO, trainer_pb2.ModelRef(model_id="latest"), trainer_pb2.ModelInfo, 10).model_id
        # Models: a truncated blob, random bytes for both files, a missing blob.
        src = stack.models / stack.model
        for bad in ("m0090-truncated", "m0091-random", "m0092-noblob"):
            shutil.copytree(src, stack.models / bad)
            info = trainer_pb2.ModelInfo.FromString((src / "info.pb").read_bytes())
            info.model_id = bad
            (stack.models / bad / "info.pb").write_bytes(info.SerializeToString())
        blob = (src / "model.pt").read_bytes()
        (stack.models / "m0090-truncated" / "model.pt").write_bytes(blob[: len(blob) // 2])
        (stack.models / "m0091-random" / "info.pb").write_bytes(rng.bytes(300))
        (stack.models / "m0091-random" / "model.pt").write_bytes(rng.bytes(5000))
        (stack.models / "m0092-noblob" / "model.pt").unlink()
        listing = bus.call(s, MODELS_LIST, common_pb2.Empty(), trainer_pb2.ModelList, 10)
        assert "m0090-truncated" not in [m.model_id for m in listing.models]
        assert good in [m.model_id for m in listing.models]
        # `latest` is the newest model that can be served.
        latest = bus.call(s, MODELS_INFO, trainer_pb2.ModelRef(model_id="latest"), trainer_pb2.ModelInfo, 10)
        assert latest.model_id == good
        for bad in ("m0090-truncated", "m0091-random", "m0092-noblob"):
            for key, reply in ((MODELS_GET, trainer_pb2.ModelBlob), (MODELS_INFO, trainer_pb2.ModelInfo)):
                with pytest.raises(NotFound) as err:
                    bus.call(s, key, trainer_pb2.ModelRef(model_id=bad), reply, 30)
                assert "damaged" in str(err.value), err.value
            r = stack.run("models", "show", bad)
            assert r.returncode == 1 and "damaged" in r.stderr and "Traceback" not in r.stderr, r.stderr
        print("damaged model:", str(err.value))
        r = stack.run("models", "list")
        assert r.returncode == 0 and good in r.stdout and "m0090" not in r.stdout, r.stdout + r.stderr

        # Tables: random bytes, a truncated record, a damaged pointer.
        record = (stack.tables / "good" / f"{stack.model}.json").read_bytes()
        for task in ("random", "truncated", "pointer"):
            shutil.copytree(stack.tables / "good", stack.tables / task)
        (stack.tables / "random" / f"{stack.model}.json").write_bytes(rng.bytes(3000))
        (stack.tables / "truncated" / f"{stack.model}.json").write_bytes(record[: len(record) // 2])
        (stack.tables / "pointer" / "current.json").write_bytes(b"\x00\xff{")
        assert "good" in [t.task for t in c.tasks()]
        assert not {"random", "truncated", "pointer"} & {t.task for t in c.tasks()}
        for task in ("random", "truncated", "pointer"):
            with pytest.raises(NotFound) as err:
                c.show(task)
            assert "damaged" in str(err.value), err.value
            r = stack.run("compose", "show", task)
            assert r.returncode == 1 and "damaged" in r.stderr and "Traceback" not in r.stderr, r.stderr
        print("damaged table:", str(err.value))
        # A damaged table is learned afresh on request; the good one is served.
        learn_and_stop(c, "random", stack.model, reset=True)
        assert c.show("random").model_id == stack.model
        assert c.show("good").model_id == stack.model


@pytest.mark.timeout(120)
def test_a_primitive_that_is_no_name_nor_index_is_a_bad_request(learned):
    from palro.v1 import generator_pb2

    with bus.open_session(learned.bus_config()) as s:
        for ref, code in (("9" * 100, "bad_request"), ("²", "bad_request"), ("٣", "bad_request"),
                          ("99", "not_found"), ("nope", "not_found")):
            with pytest.raises(PalroError) as err:
                bus.call(s, KEYS.generator("play"), generator_pb2.PlayRequest(model_id=learned.model, primitives=[ref]),
                         generator_pb2.PlayReply, 30)
            assert err.value.code == code, (ref, err.value.code, str(err.value))
            assert len(str(err.value)) < 300, str(err.value)


@pytest.mark.timeout(60)
def test_the_take_store_listing_skips_a_truncated_take(tmp_path):
    from palro_svc.recorder.store import TakeStore

    store = TakeStore(tmp_path / "takes")
    try:
        for name in ("good", "cut"):
            rec = store.begin(recorder_pb2.TakeMeta(name=name, robot_id="r1", joint_names=["a", "b"]))
            for i in range(200):
                rec.write(robot_pb2.JointState(stamp_ns=1_700_000_000_000_000_000 + i * 10_000_000, seq=i + 1,
                                               position=[0.01 * i, -0.01 * i]), 0)
            rec.commit()
        path = store.path("cut")
        blob = path.read_bytes()
        for cut in (len(blob) // 2, len(blob) - 10, 8):  # mcap's EndOfFile, a torn summary, a bare magic
            path.write_bytes(blob[:cut])
            assert [m.name for m in store.list()] == ["good"], cut
    finally:
        store.close()
