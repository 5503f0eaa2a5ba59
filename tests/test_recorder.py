"""The recorder on a private bus with the real emulator, driven as users do:
`palro teach record --choreo` for every shipped choreography, the catalogue
from other processes, bad input refused while the recorder keeps serving."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from palro.v1 import common_pb2, recorder_pb2
from palro_svc import bus
from palro_svc.recorder import choreo
from palro_svc.recorder import csv_io as csv_io
from palro_svc.recorder.client import TakesClient
from palro_svc.errors import Conflict
from palro_svc.bus.keys import RobotKeys
from palro_svc.robot.model import JOINT_NAMES
from tests.conftest import ROOT, Stack, wait_for

CHOREOS = sorted((ROOT / "choreo").glob("exp*.toml"))
KEYS = RobotKeys("r1")


def wait_alive(stack, service, timeout=30.0):
    with bus.open_session(stack.bus_config()) as s:
        wait_for(lambda: any(k.endswith(f"/alive/{service}") for k in bus.alive_keys(s)), timeout, 0.2,
                 f"{service} alive")


def store_dir(stack) -> Path:
    return Path(stack.env["PALRO_DATA"]) / "r1" / "takes"


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """Router, free-standing emulator and recorder, shared by this module."""
    s = Stack(tmp_path_factory.mktemp("recorder"))
    try:
        s.start("sim", name="sim")
        s.start("recorder", name="recorder")
        wait_alive(s, "sim")
        wait_alive(s, "recorder")
        yield s
    finally:
        s.close()


def _record(live, paths) -> dict:
    out = {}
    for path in paths:
        r = live.run("teach", "record", path.stem, "--choreo", str(path), "--tag", "shipped", timeout=60)
        assert r.returncode == 0, r.stderr + r.stdout
        assert f"saved {path.stem}" in r.stdout
        out[path.stem] = path
    return out


@pytest.fixture(scope="module")
def recorded_two(live):
    """The first two shipped choreographies recorded through `palro teach record`:
    what the catalogue and export tests need (each take is played in real time,
    ~7 s; all seven are for the slow test below)."""
    assert len(CHOREOS) == 7, CHOREOS
    return _record(live, CHOREOS[:2])


@pytest.fixture(scope="module")
def recorded(live, recorded_two):
    """Every shipped choreography recorded through `palro teach record`."""
    return {**recorded_two, **_record(live, CHOREOS[2:])}


@pytest.mark.timeout(170)
def test_each_shipped_choreography_records_all_20_joints_at_the_state_rate(live, recorded):
    for name, path in recorded.items():
        ch = choreo.load(path)
        with open(store_dir(live) / f"{name}.mcap", "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            msgs = [(s.name, c.topic, m) for s, c, _, m in reader.iter_decoded_messages()]
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}["palro.take"]
        assert {(s, t) for s, t, _ in msgs} == {("palro.v1.JointState", "palro/r1/joints/state")}
        assert all(len(m.position) == 20 for _, _, m in msgs)
        stamps = np.array([m.stamp_ns for _, _, m in msgs], dtype=np.int64)
        dt = np.diff(stamps) / 1e9
        # Raw, at the emulator's 100 Hz: every state of the take, none lost.
        assert np.median(dt) == pytest.approx(0.01, abs=5e-4), name
        assert np.all(np.diff([m.seq for _, _, m in msgs]) == 1), name
        assert len(msgs) >= 100 * ch.duration, (name, len(msgs))
        assert meta["method"] == "keyframes" and meta["source"] == str(path) and meta["tags"] == '["shipped"]'
        assert json.loads(meta["joint_names"]) == list(JOINT_NAMES) and "too_short" not in meta["flags"]
        # The robot really moved the joints the choreography moves.
        pos = np.array([m.position for _, _, m in msgs])
        # The robot really moved: the joint the choreography moves most, by at least half as much.
        commanded = np.ptp(ch.sample_times(np.linspace(0, ch.duration, 500)), axis=0)
        j = int(np.argmax(commanded))
        assert commanded[j] > 0.3 and np.ptp(pos[:, j]) > 0.5 * commanded[j], (name, JOINT_NAMES[j])


GETTER = """
import sys, numpy as np
from palro_svc import bus
from palro_svc.recorder.client import TakesClient
with bus.open_session(bus.BusConfig(mode="client", connect=[sys.argv[1]])) as s:
    c = TakesClient(s, "r1")
    takes = {m.name: c.get(m.name) for m in c.list()}
np.savez(sys.argv[2], **{n: d.positions for n, d in takes.items()},
         **{n + ".t": d.times for n, d in takes.items()})
"""


@pytest.mark.timeout(120)
def test_a_separate_process_gets_every_take_with_the_numbers_of_its_csv_export(live, recorded_two, tmp_path):
    out = tmp_path / "got.npz"
    r = subprocess.run([sys.executable, "-c", GETTER, live.endpoint, str(out)], env=live.env, cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    got = np.load(out)
    assert set(recorded_two) <= set(got.files)
    for name in recorded_two:
        csv = tmp_path / f"{name}.csv"
        r = live.run("takes", "export", name, "-o", str(csv))
        assert r.returncode == 0, r.stderr
        table = csv_io.read_csv(csv)
        assert np.array_equal(table.positions, got[name]), name  # the very same doubles
        assert np.array_equal(table.times, got[name + ".t"]), name
    deg = tmp_path / "deg.csv"
    assert live.run("takes", "export", name, "-o", str(deg), "--degrees").returncode == 0
    np.testing.assert_allclose(csv_io.read_csv(deg, degrees=True).positions, got[name], atol=1e-12)


@pytest.mark.timeout(120)
def test_catalogue_from_other_processes_list_show_rename_delete_plot(live, recorded_two, tmp_path):
    r = live.run("takes", "list", "--json")
    assert r.returncode == 0, r.stderr
    listed = {json.loads(line)["name"]: json.loads(line) for line in r.stdout.splitlines()}
    assert set(recorded_two) <= set(listed) and listed[next(iter(recorded_two))]["samples"] > 500
    r = live.run("takes", "list")
    assert r.returncode == 0 and "exp1_a" in r.stdout
    first = next(iter(recorded_two))
    r = live.run("takes", "show", first)
    assert r.returncode == 0 and "keyframes" in r.stdout and "l_shoulder_pitch" in r.stdout
    png = tmp_path / "fig4.png"
    r = live.run("takes", "plot", first, "-o", str(png))
    assert r.returncode == 0 and png.read_bytes()[:4] == b"\x89PNG", r.stderr

    # A taken name is refused and changes nothing; then rename, rename back, delete a copy.
    second = list(recorded_two)[1]
    r = live.run("takes", "mv", first, second)
    assert r.returncode == 1 and "exists" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = live.run("takes", "mv", first, "renamed-1")
    assert r.returncode == 0, r.stderr
    with bus.open_session(live.bus_config()) as s:
        c = TakesClient(s, "r1")
        values = c.get("renamed-1").positions
        names = {m.name for m in c.list()}
        assert "renamed-1" in names and first not in names
        assert c.get("renamed-1").meta.name == "renamed-1"
        c.rename("renamed-1", first)
        assert np.array_equal(c.get(first).positions, values) and c.get(first).meta.name == first
        assert not (store_dir(live) / "renamed-1.mcap").exists()
        d = c.get(first)
        d.meta.name = "copy"
        c.put(d)
        with pytest.raises(Conflict):
            c.put(d)
    r = live.run("takes", "rm", "copy")
    assert r.returncode == 0 and not (store_dir(live) / "copy.mcap").exists()
    r = live.run("takes", "rm", "copy")
    assert r.returncode == 1 and "no take named 'copy'" in r.stderr


@pytest.mark.timeout(90)
def test_bad_names_duplicates_and_bad_csv_are_refused_and_leave_nothing(live, recorded_two, tmp_path):
    before = sorted(p.name for p in store_dir(live).iterdir())
    first = next(iter(recorded_two))
    for bad in ["../x", "a b", "", ".x"]:
        r = live.run("teach", "record", bad, "--choreo", str(recorded_two[first]))
        assert r.returncode == 1 and "invalid take name" in r.stderr, (bad, r.stderr)
        assert "Traceback" not in r.stderr
    r = live.run("teach", "record", first, "--choreo", str(recorded_two[first]))
    assert r.returncode == 1 and "exists" in r.stderr, r.stderr
    lines = ["time," + ",".join(JOINT_NAMES)] + [",".join([str(i)] + ["0.1"] * 20) for i in range(5)]
    lines[3] = lines[3].replace("0.1", "x", 1)
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("\n".join(lines) + "\n")
    r = live.run("takes", "import", str(bad_csv))
    assert r.returncode == 1 and "line 4, column 2: 'x' is not a number (head_pan)" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in store_dir(live).iterdir()) == before

    good = tmp_path / "good.csv"
    good.write_text("\n".join(lines[:3] + lines[4:]) + "\n")
    r = live.run("takes", "import", str(good), "--name", "imported", "--degrees")
    assert r.returncode == 0, r.stderr
    r = live.run("takes", "import", str(good), "--name", "imported")
    assert r.returncode == 1 and "exists" in r.stderr
    with bus.open_session(live.bus_config()) as s:
        d = TakesClient(s, "r1").get("imported")
        assert d.meta.method == recorder_pb2.TEACH_METHOD_IMPORT and "too_short" in d.meta.flags
        np.testing.assert_allclose(d.positions, np.radians(0.1))
        TakesClient(s, "r1").delete("imported")


def raw_query(session, key, payload: bytes):
    for reply in session.get(key, payload=payload, timeout=5):
        if reply.ok is not None:
            return "ok", reply.ok.payload.to_bytes()
        return "err", common_pb2.Error.FromString(reply.err.payload.to_bytes())
    return "none", None


@pytest.mark.timeout(60)
def test_malformed_requests_get_error_replies_and_the_recorder_keeps_serving(live):
    garbage = b"\xff\xff\xff\xff\x0f not protobuf"
    keys = [KEYS.recorder_start, KEYS.recorder_stop, KEYS.takes("get"), KEYS.takes("delete"),
            KEYS.takes("rename"), KEYS.takes("put")]
    with bus.open_session(live.bus_config()) as s:
        for key in keys:
            for _ in range(20):
                kind, err = raw_query(s, key, garbage)
                assert kind == "err" and err.code == "bad_request", (key, kind, err)
        bad = [
            (KEYS.recorder_start, recorder_pb2.StartRecording(name="../etc"), "bad_request"),
            (KEYS.recorder_start, recorder_pb2.StartRecording(name="ok", max_duration_s=-1), "bad_request"),
            (KEYS.recorder_stop, recorder_pb2.StopRecording(), "conflict"),
            (KEYS.takes("get"), recorder_pb2.TakeRef(name="missing"), "not_found"),
            (KEYS.takes("get"), recorder_pb2.TakeRef(name="a/../../b"), "bad_request"),
            (KEYS.takes("put"), recorder_pb2.PutTake(take=recorder_pb2.Take(
                meta=recorder_pb2.TakeMeta(name="p", joint_names=["a"]), stamp_ns=[1, 2], position=[0.0])),
             "bad_request"),
        ]
        for key, msg, code in bad:
            kind, err = raw_query(s, key, msg.SerializeToString())
            assert kind == "err" and err.code == code, (key, msg, err)
        kind, payload = raw_query(s, KEYS.takes("list"), b"")
        assert kind == "ok" and len(recorder_pb2.TakeList.FromString(payload).takes) >= 1
        assert not recorder_pb2.RecorderStatus.FromString(raw_query(s, KEYS.recorder_status, b"")[1]).recording
    [recorder] = [svc for svc in live.services if svc.args[0] == "recorder"]
    assert recorder.proc.poll() is None and "refused bad_request" in recorder.log
