"""Regenerate the Python bindings of proto/palro/v1/*.proto.

    python proto/generate.py            # writes beside the .proto files
    python proto/generate.py --out DIR  # writes into DIR (the staleness test)

The bindings are committed so that installing palro needs no protoc; a test
regenerates them and fails when they differ from the committed files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def proto_files() -> list[Path]:
    return sorted((HERE / "palro" / "v1").glob("*.proto"))


def generate(out: Path) -> list[Path]:
    from grpc_tools import protoc  # test extra: grpcio-tools

    out.mkdir(parents=True, exist_ok=True)
    args = ["protoc", f"-I{HERE}", f"--python_out={out}", f"--pyi_out={out}"]
    args += [str(p.relative_to(HERE)) for p in proto_files()]
    if protoc.main(args) != 0:
        raise SystemExit("protoc failed")
    return sorted((out / "palro" / "v1").glob("*_pb2.py*"))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE)
    for path in generate(ap.parse_args().out):
        print(path.name, file=sys.stderr)
