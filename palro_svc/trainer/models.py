"""Getting trained models and their teacher signals over the bus.

The generator, the coordinator and the CLI use this; none of them reads the
trainer's files.
"""

from __future__ import annotations

import threading

import numpy as np

from palro.v1 import common_pb2, trainer_pb2
from palro_svc import bus
from palro_svc.errors import BadRequest, NotFound
from palro_svc.rnnpb.data import STEP_S
from palro_svc.bus.keys import DEFAULT_ROBOT, MODELS_GET, MODELS_INFO, MODELS_LIST


def _call(session, key, req, reply_type, timeout=15.0):
    return bus.call(session, key, req, reply_type, timeout, service="trainer")


def list_models(session) -> list[trainer_pb2.ModelInfo]:
    return list(_call(session, MODELS_LIST, common_pb2.Empty(), trainer_pb2.ModelList).models)


def model_info(session, model_id: str = "latest") -> trainer_pb2.ModelInfo:
    return _call(session, MODELS_INFO, trainer_pb2.ModelRef(model_id=model_id), trainer_pb2.ModelInfo)


def model_line(info: trainer_pb2.ModelInfo) -> str:
    """One line naming a model and its primitives, for every command that
    chooses one (`latest` moves when a model is trained: say which it was)."""
    prims = ", ".join(f"{i} {p.name}" for i, p in enumerate(info.primitives, 1))
    name = f" \"{info.name}\"" if info.name and info.name != info.model_id else ""
    return f"model {info.model_id}{name} ({info.preset or '?'}): primitives {prims or 'none'}"


class LoadedModel:
    """A model's info with its network, ready to generate or recognise."""

    def __init__(self, blob: trainer_pb2.ModelBlob):
        from palro_svc.rnnpb.store_format import TrainedRNNPB

        self.info = blob.info
        self.net = TrainedRNNPB.from_bytes(blob.data)
        self.joint_names = list(self.info.joint_names)
        self.primitives = {p.name: p for p in self.info.primitives}
        self.order = [p.name for p in self.info.primitives]

    @property
    def model_id(self) -> str:
        return self.info.model_id

    @property
    def step_s(self) -> float:
        """Seconds per network step (older models did not store it: the paper's 0.1 s)."""
        return self.info.step_s or STEP_S

    def primitive(self, ref: str) -> trainer_pb2.Primitive:
        """By name, or by 1-based index as text ("3" is the third primitive).
        Digits that are no index ("²", or thousands of them, which int()
        refuses) make a malformed request, not a missing primitive."""
        if ref in self.primitives:
            return self.primitives[ref]
        shown = repr(ref[:40]) + ("…" if len(ref) > 40 else "")  # a huge ref must not make a huge error
        if ref.isdigit():
            if not ref.isascii() or len(ref) > 9:
                raise BadRequest(f"primitive {shown} is neither a name of model {self.model_id} nor a 1-based "
                                 f"number (at most {len(self.order)}, digits 0-9)")
            if 1 <= int(ref) <= len(self.order):
                return self.primitives[self.order[int(ref) - 1]]
        raise NotFound(
            f"model {self.model_id} has no primitive {shown}; it has: "
            + ", ".join(f"{i + 1}={n}" for i, n in enumerate(self.order))
        )

    def generate(self, pb, start_raw, steps: int, r: float = 0.0, teacher_raw=None) -> np.ndarray:
        """Eq. (7) rollout in radians: (steps, J) over the model's joints."""
        from palro_svc.rnnpb.generate import generate

        sc = self.net.scaling
        teacher = sc.to_net(teacher_raw) if teacher_raw is not None else None
        out = generate(self.net.model, np.asarray(pb, dtype=float), sc.to_net(start_raw), steps, r=r, teacher=teacher)
        return sc.to_raw(out)


def fetch_model(session, model_id: str = "latest") -> LoadedModel:
    return LoadedModel(_call(session, MODELS_GET, trainer_pb2.ModelRef(model_id=model_id), trainer_pb2.ModelBlob, 30.0))


class ModelCache:
    """Models by id; `latest` is resolved on every request (a new one may exist)."""

    def __init__(self, session):
        self.session = session
        self._lock = threading.Lock()
        self._models: dict[str, LoadedModel] = {}

    def get(self, model_id: str) -> LoadedModel:
        mid = model_info(self.session, model_id or "latest").model_id
        with self._lock:
            if mid not in self._models:
                self._models[mid] = fetch_model(self.session, mid)
            return self._models[mid]


def teacher_signal(session, model: LoadedModel, prim: trainer_pb2.Primitive) -> np.ndarray:
    """The primitive's take from the recorder, resampled to the network step,
    in radians over the model's joints: (T, J)."""
    from palro_svc.rnnpb.data import resample

    from palro_svc.recorder.client import TakesClient

    take = TakesClient(session, model.info.robot or DEFAULT_ROBOT, timeout=15.0).get(prim.take)
    return resample(take.stamps_ns.astype(np.int64), take.joints(model.joint_names), model.step_s)
