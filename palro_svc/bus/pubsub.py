"""Typed publishers and subscribers: every payload is one protobuf message."""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Generic, TypeVar

import zenoh
from google.protobuf.message import Message

from palro_svc.bus.codec import STATE, QoS, Refusals, decode, encoding_of
from palro_svc.errors import BadRequest

log = logging.getLogger("palro.bus")

M = TypeVar("M", bound=Message)


class TypedPublisher(Generic[M]):
    def __init__(self, session: zenoh.Session, key: str, msg_type: type[M], qos: QoS):
        self.key = key
        self.msg_type = msg_type
        self._pub = session.declare_publisher(
            key,
            encoding=encoding_of(msg_type),
            priority=qos.priority,
            congestion_control=qos.congestion,
            express=qos.express,
        )

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.msg_type):
            raise TypeError(f"{self.key} carries {self.msg_type.__name__}, not {type(msg).__name__}")
        self._pub.put(msg.SerializeToString())

    def undeclare(self) -> None:
        self._pub.undeclare()


def publisher(session: zenoh.Session, key: str, msg_type: type[M], qos: QoS = STATE) -> TypedPublisher[M]:
    return TypedPublisher(session, key, msg_type, qos)


def subscribe(
    session: zenoh.Session,
    key: str,
    msg_type: type[M],
    on_message: Callable[[M], None],
    refusals: Refusals | None = None,
):
    """Callback subscriber that decodes; undecodable samples are refused.

    The callback runs on a zenoh thread: keep it short.
    """

    def _callback(sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload, msg_type)
        except BadRequest as exc:
            if refusals is not None:
                refusals.refuse("undecodable", str(exc))
            return
        try:
            on_message(msg)
        except Exception:  # a bug in a handler must not kill zenoh's thread
            log.exception("handler for %s failed", key)

    return session.declare_subscriber(key, _callback)


class Latest(Generic[M]):
    """The newest message of a stream (a ring of depth one), with waiting.

    Control streams want the latest target, not a queue of stale ones.
    """

    def __init__(self):
        self._cond = threading.Condition()
        self._msg: M | None = None
        self._count = 0
        self._taken = 0

    def offer(self, msg: M) -> None:
        with self._cond:
            self._msg = msg
            self._count += 1
            self._cond.notify_all()

    @property
    def count(self) -> int:
        return self._count

    def peek(self) -> M | None:
        return self._msg

    def take(self) -> M | None:
        """The newest message not yet taken, or None."""
        with self._cond:
            if self._count == self._taken:
                return None
            self._taken = self._count
            return self._msg

    def wait(self, timeout: float) -> M | None:
        """Wait for a message newer than the last one taken."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._count == self._taken:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            self._taken = self._count
            return self._msg


def subscribe_latest(
    session: zenoh.Session, key: str, msg_type: type[M], refusals: Refusals | None = None
) -> tuple[Latest[M], object]:
    """Subscribe and keep only the newest message; returns (latest, subscriber)."""
    latest: Latest[M] = Latest()
    sub = subscribe(session, key, msg_type, latest.offer, refusals)
    return latest, sub
