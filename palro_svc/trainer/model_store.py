"""The trainer's versioned model store, on disk.

    <data>/models/m0003-exp1/info.pb    palro.v1.ModelInfo
    <data>/models/m0003-exp1/model.pt   the RNNPB blob (palro_svc.rnnpb)

A model is written into a hidden temporary folder, every file fsynced, then
the folder is renamed into place: a crash leaves either no model or a whole
one. Other processes never read these files; they ask the trainer over the bus
(`palro/models/*`).

A model whose files cannot be read (truncated, overwritten, half deleted) is
damaged: it is left out of the listing and of `latest`, asking for it by id
is `not_found` with the reason, and it hides no other model. A full disk
fails the save with `busy` and leaves no partial model behind.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
from pathlib import Path

from palro.v1 import trainer_pb2
from palro_svc.errors import Busy, NotFound
from palro_svc.store_io import atomic_write_bytes, fsync_dir

_ID = re.compile(r"^m(\d{4,})-[A-Za-z0-9_\-]+$")
FILES = ("info.pb", "model.pt")

log = logging.getLogger("palro.models")


class ModelStore:
    def __init__(self, root: Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        # Leftovers of a crash mid-write are incomplete by construction.
        for tmp in self.root.glob(".tmp-*"):
            shutil.rmtree(tmp, ignore_errors=True)
        # model id -> (the files' (mtime, size), why it is damaged or None):
        # a model is checked once, and again only when its files change.
        self._checked: dict[str, tuple[tuple, str | None]] = {}

    def _ids(self) -> list[str]:
        ids = [p.name for p in self.root.iterdir() if p.is_dir() and _ID.match(p.name)]
        return sorted(ids, key=lambda i: int(_ID.match(i).group(1)))

    def next_id(self, label: str) -> str:
        ids = self._ids()
        n = int(_ID.match(ids[-1]).group(1)) + 1 if ids else 1
        label = re.sub(r"[^A-Za-z0-9_\-]", "-", label)[:40] or "model"
        return f"m{n:04d}-{label}"

    def damage(self, model_id: str) -> str | None:
        """Why a stored model cannot be served, in one line, or None."""
        folder = self.root / model_id
        try:
            key = tuple((st.st_mtime_ns, st.st_size) for st in ((folder / f).stat() for f in FILES))
        except OSError as exc:
            return f"{exc.filename and Path(exc.filename).name}: {exc.strerror or exc}"
        hit = self._checked.get(model_id)
        if hit is None or hit[0] != key:
            hit = (key, self._check(folder))
            self._checked[model_id] = hit
            if hit[1]:
                log.warning("model %s is damaged: %s", model_id, hit[1])
        return hit[1]

    @staticmethod
    def _check(folder: Path) -> str | None:
        from google.protobuf.message import DecodeError

        from palro_svc.rnnpb.errors import RNNPBError
        from palro_svc.rnnpb.store_format import TrainedRNNPB

        try:
            info = trainer_pb2.ModelInfo.FromString((folder / "info.pb").read_bytes())
        except (DecodeError, OSError) as exc:
            return f"info.pb: not a ModelInfo ({exc})"
        if info.model_id != folder.name:
            return f"info.pb names model {info.model_id!r}"
        try:
            TrainedRNNPB.from_bytes((folder / "model.pt").read_bytes())
        except (RNNPBError, OSError) as exc:
            return f"model.pt: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
        except Exception as exc:  # whatever else a foreign blob makes torch raise
            return f"model.pt: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        return None

    def damaged(self) -> list[tuple[str, str]]:
        """(model id, reason) of every damaged model."""
        return [(i, why) for i in self._ids() if (why := self.damage(i))]

    def resolve(self, model_id: str) -> str:
        ids = self._ids()
        if model_id in ("", "latest"):
            good = [i for i in ids if not self.damage(i)]
            if not good:
                hint = f" ({len(ids)} damaged)" if ids else ""
                raise NotFound(f"the model store is empty{hint}: train a model first (`palro train`)")
            return good[-1]
        if model_id not in ids:
            raise NotFound(f"no model {model_id!r}; models: {', '.join(ids) or 'none'}")
        if why := self.damage(model_id):
            raise NotFound(f"model {model_id} is damaged and cannot be read ({why}): train it again, "
                           f"or remove {self.root / model_id}")
        return model_id

    def put(self, info: trainer_pb2.ModelInfo, blob: bytes) -> str:
        final = self.root / info.model_id
        if final.exists():
            raise FileExistsError(f"model {info.model_id} exists")
        tmp = self.root / f".tmp-{info.model_id}-{os.getpid()}"
        try:
            tmp.mkdir()
            atomic_write_bytes(tmp / "model.pt", blob)
            atomic_write_bytes(tmp / "info.pb", info.SerializeToString())
            os.rename(tmp, final)
            fsync_dir(self.root)
        except OSError as exc:  # a full disk, most often: no partial model stays
            shutil.rmtree(tmp, ignore_errors=True)
            raise Busy(f"cannot save model {info.model_id}: {exc.strerror or exc} in {self.root}: "
                       "free some space and train again") from None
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
        """The models that can be served; the damaged ones are logged (see damaged())."""
        return trainer_pb2.ModelList(models=[self.info(i) for i in self._ids() if not self.damage(i)])
