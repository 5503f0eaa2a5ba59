"""Demonstrations over the bus: what the CLI and the trainer use.

The recorder serves the store; nobody else opens its files. `TakesClient`
turns its replies into numpy arrays, `RecorderClient` starts and stops
recordings.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from palro.v1 import common_pb2, recorder_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys, check_chunk

METHODS = {
    "kinesthetic": recorder_pb2.TEACH_METHOD_KINESTHETIC,
    "keyframes": recorder_pb2.TEACH_METHOD_KEYFRAMES,
    "import": recorder_pb2.TEACH_METHOD_IMPORT,
}


@dataclass(frozen=True)
class Take:
    """One demonstration as arrays."""

    meta: recorder_pb2.TakeMeta
    stamps_ns: np.ndarray  # (T,) uint64, ns since the Unix epoch
    positions: np.ndarray  # (T, N) rad, columns in `joint_names` order

    @property
    def name(self) -> str:
        return self.meta.name

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.meta.joint_names)

    @property
    def times(self) -> np.ndarray:
        """(T,) s since the first sample."""
        return (self.stamps_ns.astype(np.int64) - int(self.stamps_ns[0])) / 1e9 if len(self.stamps_ns) else np.zeros(0)

    def joints(self, names: Sequence[str]) -> np.ndarray:
        """(T, len(names)) rad, the named columns."""
        idx = [self.joint_names.index(n) for n in names]
        return self.positions[:, idx]

    @classmethod
    def from_message(cls, msg: recorder_pb2.Take) -> "Take":
        n = len(msg.meta.joint_names)
        stamps = np.array(msg.stamp_ns, dtype=np.uint64)
        pos = np.array(msg.position, dtype=float).reshape(len(stamps), n) if n else np.zeros((len(stamps), 0))
        return cls(meta=msg.meta, stamps_ns=stamps, positions=pos)

    def to_message(self) -> recorder_pb2.Take:
        return recorder_pb2.Take(
            meta=self.meta, stamp_ns=[int(s) for s in self.stamps_ns],
            position=np.asarray(self.positions, dtype=float).ravel().tolist(),
        )


class _Client:
    def __init__(self, session, robot: str, timeout: float = 10.0):
        self.session = session
        self.keys = RobotKeys(robot)
        self.timeout = timeout

    def _call(self, key: str, req, reply_type):
        return bus.call(self.session, key, req, reply_type, self.timeout, service="recorder")


class TakesClient(_Client):
    def list(self) -> list[recorder_pb2.TakeMeta]:
        return list(self._call(self.keys.takes("list"), common_pb2.Empty(), recorder_pb2.TakeList).takes)

    def get_message(self, name: str) -> recorder_pb2.Take:
        return self._call(self.keys.takes("get"), recorder_pb2.TakeRef(name=name), recorder_pb2.Take)

    def get(self, name: str) -> Take:
        return Take.from_message(self.get_message(name))

    def delete(self, name: str) -> recorder_pb2.TakeMeta:
        return self._call(self.keys.takes("delete"), recorder_pb2.TakeRef(name=name), recorder_pb2.TakeMeta)

    def rename(self, name: str, new_name: str, overwrite: bool = False) -> recorder_pb2.TakeMeta:
        return self._call(self.keys.takes("rename"),
                          recorder_pb2.RenameTake(name=name, new_name=new_name, overwrite=overwrite),
                          recorder_pb2.TakeMeta)

    def put(self, take: Take | recorder_pb2.Take, overwrite: bool = False) -> recorder_pb2.TakeMeta:
        msg = take.to_message() if isinstance(take, Take) else take
        return self._call(self.keys.takes("put"), recorder_pb2.PutTake(take=msg, overwrite=overwrite),
                          recorder_pb2.TakeMeta)

    def put_arrays(self, name: str, times_s: np.ndarray, positions: np.ndarray, joint_names: Sequence[str],
                   overwrite: bool = False, notes: str = "", tags: Sequence[str] = (), source: str = "",
                   method: int = recorder_pb2.TEACH_METHOD_IMPORT) -> recorder_pb2.TakeMeta:
        """Store (T,) times in s from 0 and (T, N) positions in rad as take `name`."""
        created = time.time_ns()
        stamps = created + np.round(np.asarray(times_s, dtype=float) * 1e9).astype(np.int64)
        meta = recorder_pb2.TakeMeta(name=name, joint_names=list(joint_names), created_ns=created,
                                     notes=notes, tags=list(tags), source=source, method=method)
        return self.put(Take(meta, stamps.astype(np.uint64), np.asarray(positions, dtype=float)), overwrite)


class RecorderClient(_Client):
    """Starts and stops takes. While a take it started runs, it holds the
    liveliness token `palro/<robot>/recorder/requester/<take>`: if this
    process dies mid-take, the token goes and the recorder ends the take."""

    _token = None

    def start(self, name: str, method: str = "kinesthetic", notes: str = "", tags: Sequence[str] = (),
              source: str = "", overwrite: bool = False, max_duration_s: float = 0.0) -> recorder_pb2.RecorderStatus:
        req = recorder_pb2.StartRecording(name=name, notes=notes, tags=list(tags), method=METHODS[method],
                                          source=source, overwrite=overwrite, max_duration_s=max_duration_s)
        self._release()
        self._token = bus.declare_alive(self.session, self.keys.recorder_requester(check_chunk(name, "take name")))
        try:
            return self._call(self.keys.recorder_start, req, recorder_pb2.RecorderStatus)
        except BaseException:
            self._release()
            raise

    def stop(self, discard: bool = False) -> recorder_pb2.RecorderStatus:
        try:
            return self._call(self.keys.recorder_stop, recorder_pb2.StopRecording(discard=discard),
                              recorder_pb2.RecorderStatus)
        finally:
            self._release()

    def _release(self) -> None:
        token, self._token = self._token, None
        if token is not None:
            token.undeclare()

    def status(self) -> recorder_pb2.RecorderStatus:
        return self._call(self.keys.recorder_status, common_pb2.Empty(), recorder_pb2.RecorderStatus)

    def watch(self) -> tuple[bus.Latest[recorder_pb2.RecorderStatus], object]:
        """The newest progress message (and the subscriber, to undeclare)."""
        return bus.subscribe_latest(self.session, self.keys.recorder_progress, recorder_pb2.RecorderStatus)
