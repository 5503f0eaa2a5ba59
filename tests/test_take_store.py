"""The demonstration store on disk: MCAP files a standard reader opens, safe
names, no silent overwrite, quality flags, and recovery of torn recordings."""

import os
import shutil

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from palro.v1 import recorder_pb2, robot_pb2
from palro_svc.recorder.take_file import read_meta
from palro_svc.recorder.store import TakeStore
from palro_svc.errors import BadRequest, Busy, Conflict, NotFound
from palro_svc.robot.model import JOINT_NAMES

T0 = 1_700_000_000_000_000_000
N = len(JOINT_NAMES)


def meta(name, **kw):
    return recorder_pb2.TakeMeta(name=name, robot_id="r1", joint_names=JOINT_NAMES,
                                 method=recorder_pb2.TEACH_METHOD_KINESTHETIC, **kw)


def pose(i):
    return (np.sin(0.05 * i + np.arange(N)) * 0.5).tolist()


def record(store, name, samples=200, skip=(), sync_every=None, commit=True, overwrite=False, **kw):
    rec = store.begin(meta(name, **kw), overwrite=overwrite)
    for i in range(samples):
        if i in skip:
            continue
        rec.write(robot_pb2.JointState(stamp_ns=T0 + i * 10_000_000, seq=i + 1, position=pose(i),
                                       velocity=[0.1] * N), T0 + i * 10_000_000 + 500)
        if sync_every and i % sync_every == sync_every - 1:
            rec._sync()
    return rec.commit() if commit else rec


def read_standard(path):
    """Every message through the standard mcap reader and protobuf decoder."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        out = [(schema.name, channel.topic, msg.log_time, decoded)
               for schema, channel, msg, decoded in reader.iter_decoded_messages()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return out, metadata


@pytest.fixture
def store(tmp_path):
    s = TakeStore(tmp_path / "takes")
    yield s
    s.close()


def test_a_committed_take_opens_in_the_standard_mcap_reader_with_its_values(store):
    m = record(store, "wave", notes="first try", tags=["exp1", "a"])
    assert (m.samples, m.complete, list(m.flags)) == (200, True, [])
    assert m.rate_hz == pytest.approx(100.0) and m.duration_s == pytest.approx(1.99)
    msgs, metadata = read_standard(store.path("wave"))
    assert len(msgs) == 200
    assert {s for s, *_ in msgs} == {"palro.v1.JointState"}
    for i, (_, _, log_time, decoded) in enumerate(msgs):
        assert decoded.stamp_ns == T0 + i * 10_000_000 and log_time == decoded.stamp_ns + 500
        assert list(decoded.position) == pose(i)  # exact: doubles stored as doubles
        assert list(decoded.velocity) == [0.1] * N
    take = metadata["palro.take"]
    assert take["name"] == "wave" and take["method"] == "kinesthetic" and take["samples"] == "200"
    assert take["notes"] == "first try" and take["tags"] == '["exp1", "a"]'
    loaded = store.load("wave")
    assert np.array_equal(np.array(loaded.position).reshape(200, N), np.array([pose(i) for i in range(200)]))
    assert list(loaded.meta.joint_names) == list(JOINT_NAMES)


@pytest.mark.parametrize("bad", ["", "../x", "a/b", "a b", ".hidden", "x" * 65, "é", "-lead", "a.mcap", "*"])
def test_unsafe_names_are_refused_and_leave_nothing(store, bad):
    with pytest.raises(BadRequest, match="invalid take name"):
        store.begin(meta(bad))
    with pytest.raises(BadRequest, match="invalid take name"):
        store.put(recorder_pb2.Take(meta=meta(bad), stamp_ns=[T0, T0 + 1], position=[0.0] * 2 * N))
    record(store, "ok", samples=30)
    with pytest.raises(BadRequest, match="invalid take name"):
        store.rename("ok", bad)
    assert sorted(os.listdir(store.root)) == [".lock", ".recording", "ok.mcap"]
    assert os.listdir(store.parts) == []


def test_an_existing_name_is_refused_unless_overwrite(store):
    record(store, "dup", samples=30)
    before = store.path("dup").read_bytes()
    with pytest.raises(Conflict, match="exists"):
        store.begin(meta("dup"))
    with pytest.raises(Conflict, match="exists"):
        store.put(store.load("dup"))
    record(store, "other", samples=30)
    with pytest.raises(Conflict, match="exists"):
        store.rename("other", "dup")
    assert store.path("dup").read_bytes() == before
    assert record(store, "dup", samples=40, overwrite=True).samples == 40
    assert store.load("dup").meta.samples == 40


def test_too_few_samples_and_gaps_are_flagged(store):
    assert list(record(store, "short", samples=5).flags) == ["too_short"]
    assert list(record(store, "holey", samples=100, skip={50, 51, 52}).flags) == ["gap"]
    assert list(store.meta("holey").flags) == ["gap"]

    def stamps_with_step(step_s):
        steps = np.full(99, 10_000_000)
        steps[40] = int(step_s * 1e9)
        return (T0 + np.concatenate([[0], np.cumsum(steps)])).tolist()

    for name, step, flags in [("stall", 0.2, ["gap"]), ("jitter", 0.04, [])]:
        take = recorder_pb2.Take(meta=meta(name), stamp_ns=stamps_with_step(step), position=[0.0] * 100 * N)
        assert list(store.put(take).flags) == flags, name


def test_one_recording_at_a_time_and_its_name_is_reserved(store):
    rec = record(store, "live", samples=3, commit=False)
    with pytest.raises(Busy):
        store.begin(meta("another"))
    with pytest.raises(Busy):
        store.put(recorder_pb2.Take(meta=meta("live"), stamp_ns=[T0, T0 + 1], position=[0.0] * 2 * N))
    rec.discard()
    assert not store.exists("live") and os.listdir(store.parts) == []


def test_rename_keeps_the_values_and_updates_the_name_inside(store):
    record(store, "old", samples=50)
    values = store.load("old").position
    store.rename("old", "new")
    assert store.names() == ["new"]
    assert store.load("new").position == values
    assert read_meta(store.path("new")).name == "new"
    with pytest.raises(NotFound):
        store.delete("old")
    store.delete("new")
    assert store.list() == []


def test_put_refuses_bad_arrays_whole(store):
    ok = dict(stamp_ns=[T0, T0 + 10, T0 + 20], position=[0.0] * 3 * N)
    bad = [
        (dict(ok, position=[0.0] * 3 * N + [1.0]), "positions"),
        (dict(ok, position=[float("nan")] + [0.0] * (3 * N - 1)), "finite"),
        (dict(ok, stamp_ns=[T0, T0 + 20, T0 + 10]), "increase"),
    ]
    for fields, match in bad:
        with pytest.raises(BadRequest, match=match):
            store.put(recorder_pb2.Take(meta=meta("imp"), **fields))
    assert store.names() == [] and not any(p.name.endswith(".tmp") for p in store.root.iterdir())
    assert store.put(recorder_pb2.Take(meta=meta("imp"), **ok)).samples == 3


def test_a_second_process_cannot_own_the_same_store(store):
    with pytest.raises(Conflict, match="another recorder"):
        TakeStore(store.root)


def test_a_recording_torn_anywhere_is_recovered_up_to_its_last_chunk(tmp_path):
    """A kill -9 can stop the writer at any byte: cut the in-progress file at
    many places, recover each, and check the earlier take and the prefix."""
    src = TakeStore(tmp_path / "src")
    record(src, "earlier", samples=60)
    rec = record(src, "torn", samples=400, sync_every=50, commit=False)
    rec._f.flush()
    part = rec.path.read_bytes()
    src.close()
    earlier = (tmp_path / "src" / "earlier.mcap").read_bytes()
    seen = set()
    for cut in sorted({*range(0, len(part), max(1, len(part) // 60)), len(part)}):
        root = tmp_path / f"cut{cut}"
        shutil.copytree(tmp_path / "src", root)
        (root / ".recording" / "torn.mcap.part").write_bytes(part[:cut])
        store = TakeStore(root)
        recovered = store.recover()
        assert (root / "earlier.mcap").read_bytes() == earlier
        assert os.listdir(root / ".recording") == []
        if recovered:
            m = recovered[0]
            assert m.name == "torn" and not m.complete and "recovered" in m.flags
            got = np.array(store.load("torn").position).reshape(-1, N)
            assert np.array_equal(got, np.array([pose(i) for i in range(len(got))]))
            assert len(got) % 50 == 0 or len(got) == 400  # whole chunks only
            seen.add(len(got))
            read_standard(root / "torn.mcap")  # and it is a proper MCAP now
        else:
            assert os.listdir(root / ".broken")  # kept aside, not deleted
        store.close()
    assert 400 in seen and len(seen) >= 5


def test_an_overwrite_torn_by_a_crash_keeps_the_old_take(tmp_path):
    store = TakeStore(tmp_path / "d")
    record(store, "take", samples=30)
    old = store.path("take").read_bytes()
    rec = record(store, "take", samples=100, sync_every=20, commit=False, overwrite=True)
    rec._f.flush()
    store.close()
    store = TakeStore(tmp_path / "d")
    [m] = store.recover()
    assert m.name == "take-recovered" and m.samples == 100
    assert store.path("take").read_bytes() == old
    store.close()
