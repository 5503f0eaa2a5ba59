"""The bus layer: zenoh sessions and typed protobuf publish/subscribe/query.

Every palro process builds its session here (`BusConfig` -> `open_session`)
and moves messages with the helpers below, so no service repeats encoding,
decoding, error replies or the counting of bad messages.

Two zenoh-python facts shape this module:
- a session must be closed (a `with` block) or the process hangs at exit;
- a session opened before `os.fork()` is dead in the child: services are
  started as fresh processes (spawn, or a `palro ...` subprocess).
"""

from __future__ import annotations

import json
import logging
import os
import queue
import re
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Generic, Iterator, TypeVar

import zenoh
from google.protobuf.message import DecodeError, Message

from palro.v1 import common_pb2
from palro_svc.errors import BadRequest, BusError, PalroError, RemoteError

log = logging.getLogger("palro.bus")

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
TX_QUEUE_BATCHES = 16
MODES = ("peer", "client", "router")


# ---------------------------------------------------------------------------
# Session configuration
# ---------------------------------------------------------------------------


def _env_list(name: str) -> list[str]:
    raw = os.environ.get(name, "")
    return [item.strip() for item in raw.split(",") if item.strip()]


@dataclass
class BusConfig:
    """How a process joins the bus.

    Explicit values override the optional zenoh JSON5 file, which in turn
    overrides zenoh's defaults: so TLS, user/password authentication and
    access control come from zenoh's own config format.
    """

    mode: str | None = None  # None: "client", or the file's mode
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config_file: Path | None = None
    multicast: bool = False
    robot: str = "r1"

    @classmethod
    def from_env(cls, **overrides) -> "BusConfig":
        """Defaults from PALRO_MODE, PALRO_CONNECT, PALRO_LISTEN (comma
        separated), PALRO_ZENOH_CONFIG, PALRO_MULTICAST and PALRO_ROBOT."""
        cfg = cls(
            mode=os.environ.get("PALRO_MODE") or None,
            connect=_env_list("PALRO_CONNECT"),
            listen=_env_list("PALRO_LISTEN"),
            config_file=Path(p) if (p := os.environ.get("PALRO_ZENOH_CONFIG")) else None,
            multicast=os.environ.get("PALRO_MULTICAST", "") in ("1", "true", "yes"),
            robot=os.environ.get("PALRO_ROBOT") or "r1",
        )
        for key, value in overrides.items():
            if value is not None and value != []:
                setattr(cfg, key, value)
        return cfg

    def effective_mode(self) -> str:
        return self.mode or ("client" if self.config_file is None else "")

    def zenoh_config(self) -> zenoh.Config:
        if self.mode is not None and self.mode not in MODES:
            raise BadRequest(f"unknown mode {self.mode!r}: use peer, client or router")
        if self.config_file is not None:
            path = Path(self.config_file)
            if not path.is_file():
                raise BadRequest(f"zenoh config file not found: {path}")
            try:
                conf = zenoh.Config.from_file(str(path))
            except Exception as exc:  # zenoh raises ZError or ValueError here
                raise BadRequest(f"invalid zenoh config {path}: {_one_line(exc)}") from exc
        else:
            conf = zenoh.Config()
        for endpoint in [*self.connect, *self.listen]:
            check_endpoint(endpoint)
        mode = self.effective_mode()
        connect = list(self.connect)
        if self.config_file is None and not connect and mode == "client":
            connect = [DEFAULT_ROUTER]
        try:
            if mode:
                conf.insert_json5("mode", json.dumps(mode))
            if connect:
                conf.insert_json5("connect/endpoints", json.dumps(connect))
            if self.listen:
                conf.insert_json5("listen/endpoints", json.dumps(self.listen))
            # Multicast scouting finds whatever else is on the LAN: off unless
            # asked for, so a test or a lab machine only sees what it names.
            if self.config_file is None or self.multicast:
                conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
            if self.config_file is None:
                # zenoh queues 2 batches per priority and drops after 1 ms of
                # congestion: a few ms without CPU then loses a 1 kHz target
                # stream. 16 batches ride out a scheduling hiccup (16 ms at
                # 1 kHz) while a dead link still drops instead of piling up.
                for prio in ("real_time", "data_high"):
                    conf.insert_json5(f"transport/link/tx/queue/size/{prio}", json.dumps(TX_QUEUE_BATCHES))
        except Exception as exc:
            raise BadRequest(f"bad endpoint or option: {_one_line(exc)}") from exc
        return conf

    def describe(self) -> str:
        where = ", ".join(self.connect or ([DEFAULT_ROUTER] if self.effective_mode() == "client" else []))
        return f"{self.effective_mode() or 'file'} mode" + (f" to {where}" if where else "")


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    line = text[0] if text else type(exc).__name__
    # zenoh appends the Rust source location: " at /path/file.rs:123."
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", line)


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe|serial|vsock)/\S+$")


def check_endpoint(endpoint: str) -> str:
    if not _ENDPOINT.match(endpoint):
        raise BadRequest(
            f"bad endpoint {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
        )
    return endpoint


@contextmanager
def open_session(cfg: BusConfig) -> Iterator[zenoh.Session]:
    """Open a session for the whole life of a `with` block.

    A client fails fast when no router answers; that becomes a BusError with
    the endpoints tried, not a traceback.
    """
    conf = cfg.zenoh_config()
    try:
        session = zenoh.open(conf)
    except Exception as exc:
        hint = (" — is another router on that port?" if cfg.effective_mode() == "router"
                else " — is `palro router` running there?")
        raise BusError(f"cannot join the bus ({cfg.describe()}): {_one_line(exc)}{hint}") from exc
    with session:
        yield session


# ---------------------------------------------------------------------------
# QoS and encoding
# ---------------------------------------------------------------------------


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


def encode(msg: Message) -> bytes:
    return msg.SerializeToString()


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


# ---------------------------------------------------------------------------
# Refused input: counted, logged at a bounded rate, never fatal
# ---------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------
# Publish / subscribe
# ---------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------
# Queries
# ---------------------------------------------------------------------------


def _error_payload(exc: PalroError) -> bytes:
    return common_pb2.Error(code=exc.code, message=str(exc)).SerializeToString()


class Served:
    """A queryable, optionally with its own worker thread."""

    def __init__(self, queryable, work: "queue.SimpleQueue | None" = None, thread=None):
        self._queryable = queryable
        self._work = work
        self._thread = thread

    def undeclare(self) -> None:
        self._queryable.undeclare()
        if self._work is not None:
            self._work.put(None)
            self._thread.join(5)


def serve(
    session: zenoh.Session,
    key: str,
    request_type: type[M],
    handler: Callable[[M], Message],
    refusals: Refusals | None = None,
    worker: bool = False,
) -> Served:
    """Declare a queryable that decodes requests and encodes replies.

    A PalroError raised by the handler becomes an error reply carrying a
    `palro.v1.Error`; any other exception is logged and answered as
    "internal", and the service goes on. With `worker=True` the handler runs
    on a thread of its own instead of zenoh's, so it may take its time or
    query the bus itself.
    """

    def _handle(query: zenoh.Query) -> None:
        try:
            payload = query.payload
            req = decode(payload, request_type) if payload is not None else request_type()
            reply = handler(req)
            query.reply(query.key_expr, reply.SerializeToString(), encoding=encoding_of(type(reply)))
        except PalroError as exc:
            if refusals is not None and exc.code == "bad_request":
                refusals.refuse("bad_request", str(exc))
            _reply_err(query, exc)
        except Exception as exc:
            log.exception("query on %s failed", key)
            _reply_err(query, PalroError(f"internal error: {_one_line(exc)}"))
        finally:
            query.drop()  # the reply is final once the query is dropped

    if not worker:
        return Served(session.declare_queryable(key, _handle))

    work: queue.SimpleQueue = queue.SimpleQueue()

    def _loop() -> None:
        while (query := work.get()) is not None:
            _handle(query)

    thread = threading.Thread(target=_loop, name=f"serve {key}", daemon=True)
    thread.start()
    return Served(session.declare_queryable(key, work.put), work, thread)


def _reply_err(query: zenoh.Query, exc: PalroError) -> None:
    try:
        query.reply_err(_error_payload(exc), encoding=encoding_of(common_pb2.Error))
    except Exception:
        log.exception("could not send error reply")


def call(
    session: zenoh.Session,
    key: str,
    request: Message | None,
    reply_type: type[R],
    timeout: float = 5.0,
) -> R:
    """Query one service and return its decoded reply.

    Raises RemoteError (with the remote error's code) on an error reply and
    BusError when nobody answers within `timeout` seconds.
    """
    kwargs = {}
    if request is not None:
        kwargs = dict(payload=request.SerializeToString(), encoding=encoding_of(type(request)))
    replies = session.get(key, timeout=timeout, **kwargs)
    for reply in replies:
        if reply.ok is not None:
            return decode(reply.ok.payload, reply_type)
        err = reply.err
        try:
            e = decode(err.payload, common_pb2.Error)
            raise RemoteError(key, e.code or "internal", e.message or "error reply")
        except BadRequest:
            text = err.payload.to_bytes().decode("utf-8", "replace")
            raise RemoteError(key, "internal", text or "error reply") from None
    raise BusError(f"no answer on {key} within {timeout:g}s: is the service running?")


# ---------------------------------------------------------------------------
# Liveliness
# ---------------------------------------------------------------------------


def declare_alive(session: zenoh.Session, key: str):
    """A liveliness token: visible on the bus while this process lives."""
    return session.liveliness().declare_token(key)


def alive_keys(session: zenoh.Session, pattern: str = "palro/**", timeout: float = 1.0) -> list[str]:
    """Keys of the liveliness tokens currently on the bus."""
    out = []
    for reply in session.liveliness().get(pattern, timeout=timeout):
        if reply.ok is not None:
            out.append(str(reply.ok.key_expr))
    return sorted(set(out))


def now_ns() -> int:
    return time.time_ns()
