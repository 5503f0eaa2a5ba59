"""The trainer's versioned model store, on disk.

    <data>/models/m0003-exp1/info.pb    palro.v1.ModelInfo
    <data>/models/m0003-exp1/model.pt   the RNNPB blob (palro_svc.rnnpb)

A model is written into a hidden temporary folder, every file fsynced, then
the folder is renamed into place: a crash leaves either no model or a whole
one. Other processes never read these files; they ask the trainer over the bus
(`palro/models/*`).
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from palro.v1 import trainer_pb2
from palro_svc.errors import NotFound
from palro_svc.store_io import atomic_write_bytes, fsync_dir

_ID = re.compile(r"^m(\d{4,})-[A-Za-z0-9_\-]+$")


class ModelStore:
    def __init__(self, root: Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        # Leftovers of a crash mid-write are incomplete by construction.
        for tmp in self.root.glob(".tmp-*"):
            shutil.rmtree(tmp, ignore_errors=True)

    def _ids(self) -> list[str]:
        ids = [p.name for p in self.root.iterdir() if p.is_dir() and _ID.match(p.name)]
        return sorted(ids, key=lambda i: int(_ID.match(i).group(1)))

    def next_id(self, label: str) -> str:
        ids = self._ids()
        n = int(_ID.match(ids[-1]).group(1)) + 1 if ids else 1
        label = re.sub(r"[^A-Za-z0-9_\-]", "-", label)[:40] or "model"
        return f"m{n:04d}-{label}"

    def resolve(self, model_id: str) -> str:
        ids = self._ids()
        if model_id in ("", "latest"):
            if not ids:
                raise NotFound("the model store is empty: train a model first (`palro train`)")
            return ids[-1]
        if model_id not in ids:
            raise NotFound(f"no model {model_id!r}; models: {', '.join(ids) or 'none'}")
        return model_id

    def put(self, info: trainer_pb2.ModelInfo, blob: bytes) -> str:
        final = self.root / info.model_id
        if final.exists():
            raise FileExistsError(f"model {info.model_id} exists")
        tmp = self.root / f".tmp-{info.model_id}-{os.getpid()}"
        tmp.mkdir()
        atomic_write_bytes(tmp / "model.pt", blob)
        atomic_write_bytes(tmp / "info.pb", info.SerializeToString())
        os.rename(tmp, final)
        fsync_dir(self.root)
        return info.model_id

    def info(self, model_id: str) -> trainer_pb2.ModelInfo:
        mid = self.resolve(model_id)
        msg = trainer_pb2.ModelInfo()
        msg.ParseFromString((self.root / mid / "info.pb").read_bytes())
        return msg

    def get(self, model_id: str) -> trainer_pb2.ModelBlob:
        mid = self.resolve(model_id)
        return trainer_pb2.ModelBlob(info=self.info(mid), data=(self.root / mid / "model.pt").read_bytes())

    def list(self) -> trainer_pb2.ModelList:
        return trainer_pb2.ModelList(models=[self.info(i) for i in self._ids()])
