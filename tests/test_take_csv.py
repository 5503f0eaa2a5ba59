"""CSV in and out (exact values, degrees on request, one clear error per bad
file), MCAP export a standard reader opens, and the Figure-4 style plot."""

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from palro.v1 import recorder_pb2
from palro_svc.recorder import csv_io as csv_io
from palro_svc.recorder.client import Take
from palro_svc.errors import BadRequest
from palro_svc.robot.model import JOINT_NAMES

N = len(JOINT_NAMES)


def arrays(t=50):
    rng = np.random.default_rng(3)
    times = np.arange(t) * 0.01
    return times, rng.uniform(-2, 2, (t, N))


def test_csv_round_trip_is_exact_in_radians(tmp_path):
    times, pos = arrays()
    path = tmp_path / "d.csv"
    csv_io.write_csv(path, times, pos, JOINT_NAMES)
    assert path.read_text().splitlines()[0] == "time," + ",".join(JOINT_NAMES)
    table = csv_io.read_csv(path)
    assert np.array_equal(table.positions, pos) and np.array_equal(table.times, times)


def test_csv_in_degrees_on_request_and_columns_in_any_order(tmp_path):
    times, pos = arrays()
    order = list(reversed(JOINT_NAMES))
    path = tmp_path / "deg.csv"
    csv_io.write_csv(path, times + 5.0, np.degrees(pos[:, ::-1]), order)
    table = csv_io.read_csv(path, degrees=True)
    assert table.joint_names == JOINT_NAMES
    np.testing.assert_allclose(table.positions, pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(table.times, times, atol=1e-12)  # starts at 0


def good_lines(rows=3):
    lines = ["time," + ",".join(JOINT_NAMES)]
    lines += [",".join([f"{0.1 * i:g}"] + ["0.5"] * N) for i in range(rows)]
    return lines


def with_cell(line, col, value):
    lines = good_lines()
    cells = lines[line - 1].split(",")
    cells[col - 1] = value
    lines[line - 1] = ",".join(cells)
    return lines


@pytest.mark.parametrize("lines, match", [
    (with_cell(1, 1, "t"), r"line 1, column 1: the first column must be 'time'"),
    (with_cell(1, 4, "l_shoulder"), r"line 1, column 4: unknown joint 'l_shoulder'"),
    (with_cell(1, 3, "head_pan"), r"line 1, column 3: joint 'head_pan' appears twice \(also column 2\)"),
    (good_lines()[:1] + [",".join(["0"] + ["0"] * (N - 1))] * 2, r"line 2: 20 fields, the header has 21"),
    (with_cell(3, 5, "abc"), r"line 3, column 5: 'abc' is not a number \(l_shoulder_roll\)"),
    (with_cell(4, 2, "nan"), r"line 4, column 2: nan is not a finite number \(head_pan\)"),
    (with_cell(2, 21, "inf"), r"line 2, column 21: inf is not a finite number \(r_ankle_roll\)"),
    (with_cell(4, 1, "0.1"), r"line 4, column 1: time 0.1 s does not increase"),
    (with_cell(3, 1, "0"), r"line 3, column 1: time 0 s does not increase \(previous row: 0 s\)"),
    (good_lines(1), r"need at least 2 samples"),
    ([], r"empty file"),
])
def test_a_bad_csv_gets_one_error_naming_line_and_column(tmp_path, lines, match):
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(BadRequest, match=match) as info:
        csv_io.read_csv(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_header_missing_joints_names_them(tmp_path):
    path = tmp_path / "few.csv"
    path.write_text("time,head_pan\n0,0\n1,0\n")
    with pytest.raises(BadRequest, match=r"line 1: header lacks joint\(s\): head_tilt, l_shoulder_pitch"):
        csv_io.read_csv(path)


def take(t=80):
    times, pos = arrays(t)
    meta = recorder_pb2.TakeMeta(name="x", robot_id="r1", joint_names=JOINT_NAMES, rate_hz=100.0, samples=t)
    return Take(meta, (1_700_000_000_000_000_000 + times * 1e9).astype(np.uint64), pos)


def test_mcap_export_opens_in_the_standard_reader_with_the_same_values(tmp_path):
    d = take()
    path = tmp_path / "x.mcap"
    csv_io.write_mcap(path, d.to_message())
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got = [(ch.topic, m.position) for _, ch, _, m in reader.iter_decoded_messages()]
        names = [m.name for m in reader.iter_metadata()]
    assert {t for t, _ in got} == {"palro/r1/joints/state"} and "palro.take" in names
    assert np.array_equal(np.array([p for _, p in got]), d.positions)


def test_plot_writes_a_png_of_the_moving_joints(tmp_path):
    d = take()
    still = d.positions.copy()
    still[:, 2:] = 0.0  # only head_pan and head_tilt move
    shown = csv_io.plot_png(Take(d.meta, d.stamps_ns, still), tmp_path / "p.png")
    assert shown == ["head_pan", "head_tilt"]
    data = (tmp_path / "p.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    with pytest.raises(BadRequest, match="unknown joint"):
        csv_io.plot_png(d, tmp_path / "q.png", ["knee"])
