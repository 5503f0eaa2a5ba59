"""The committed protobuf bindings match the .proto files."""

import filecmp
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "proto"))

from generate import generate, proto_files  # noqa: E402


@pytest.mark.timeout(60)
def test_generated_bindings_are_fresh(tmp_path):
    fresh = generate(tmp_path)
    assert fresh, "protoc generated nothing"
    committed = ROOT / "proto" / "palro" / "v1"
    for path in fresh:
        mine = committed / path.name
        assert mine.exists(), f"{path.name} is not committed: run `make proto`"
        assert filecmp.cmp(path, mine, shallow=False), f"{path.name} is stale: run `make proto`"
    expected = {p.stem for p in proto_files()}
    assert {p.name.split("_pb2")[0] for p in fresh} == expected


def test_every_message_is_in_package_palro_v1():
    from palro.v1 import common_pb2, recorder_pb2, robot_pb2

    for mod in (common_pb2, recorder_pb2, robot_pb2):
        assert mod.DESCRIPTOR.package == "palro.v1"
