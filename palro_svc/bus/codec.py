"""QoS classes, the payload encoding, and the counting of refused input."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import TypeVar

import zenoh
from google.protobuf.message import DecodeError, Message

from palro_svc.bus.session import _one_line
from palro_svc.errors import BadRequest

M = TypeVar("M", bound=Message)


@dataclass(frozen=True)
class QoS:
    priority: zenoh.Priority
    congestion: zenoh.CongestionControl
    express: bool


# Streams where only the newest sample matters drop under congestion instead
# of blocking the publisher; events that must arrive block.
CONTROL = QoS(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.DROP, True)
STATE = QoS(zenoh.Priority.DATA_HIGH, zenoh.CongestionControl.DROP, True)
STATUS = QoS(zenoh.Priority.DATA, zenoh.CongestionControl.DROP, False)
EVENT = QoS(zenoh.Priority.DATA, zenoh.CongestionControl.BLOCK, False)


def encoding_of(msg_type: type[Message]) -> zenoh.Encoding:
    """`application/protobuf;palro.v1.JointState`."""
    return zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(msg_type.DESCRIPTOR.full_name)


def decode(payload: zenoh.ZBytes | bytes, msg_type: type[M]) -> M:
    """Parse a payload; an undecodable one raises BadRequest."""
    raw = payload.to_bytes() if isinstance(payload, zenoh.ZBytes) else bytes(payload)
    msg = msg_type()
    try:
        msg.ParseFromString(raw)
    except (DecodeError, ValueError, RuntimeError) as exc:
        raise BadRequest(
            f"undecodable {msg_type.DESCRIPTOR.full_name} ({len(raw)} bytes): {_one_line(exc)}"
        ) from exc
    return msg


# Refused input: counted, logged at a bounded rate, never fatal.


class Refusals:
    """Counts refused messages per reason and logs at most once per period.

    A hostile or broken peer can send thousands of bad messages a second;
    the log must stay readable and the service must keep running.
    """

    def __init__(self, logger: logging.Logger, period_s: float = 1.0):
        self._log = logger
        self._period = period_s
        self._lock = threading.Lock()
        self._last_log = 0.0
        self._suppressed = 0
        self.total = 0
        self.by_reason: dict[str, int] = {}
        self.last = ""

    def refuse(self, reason: str, detail: str) -> None:
        with self._lock:
            self.total += 1
            self.by_reason[reason] = self.by_reason.get(reason, 0) + 1
            self.last = f"{reason}: {detail}"
            now = time.monotonic()
            if now - self._last_log >= self._period:
                extra = f" (+{self._suppressed} more since last log)" if self._suppressed else ""
                self._log.warning("refused %s: %s%s", reason, detail, extra)
                self._last_log = now
                self._suppressed = 0
            else:
                self._suppressed += 1
