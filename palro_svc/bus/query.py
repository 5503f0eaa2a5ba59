"""Queries: a typed queryable (`serve`) and a typed call (`call`).

Errors cross the bus as a `palro.v1.Error` reply carrying the domain error's
code; `call` turns it back into that domain error (a remote NotFound is a
NotFound here too), in this one place, so no client maps codes by hand.
"""

from __future__ import annotations

import logging
import queue
import threading
from typing import Callable, TypeVar

import zenoh
from google.protobuf.message import Message

from palro.v1 import common_pb2
from palro_svc.bus.codec import Refusals, decode, encoding_of
from palro_svc.bus.registry import running_hint
from palro_svc.bus.session import CONFIGURED_SESSIONS, _one_line
from palro_svc.errors import BadRequest, BusError, PalroError, remote_error

log = logging.getLogger("palro.bus")

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)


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
    request_type: type[M] | None,
    handler: Callable[[M | None], Message],
    refusals: Refusals | None = None,
    worker: bool = False,
) -> Served:
    """Declare a queryable that decodes requests and encodes replies.

    A PalroError raised by the handler becomes an error reply carrying a
    `palro.v1.Error`; any other exception is logged and answered as
    "internal", and the service goes on. With `worker=True` the handler runs
    on a thread of its own instead of zenoh's, so it may take its time or
    query the bus itself. `request_type` None: a query whose payload, if
    any, is ignored unread (the handler gets None), for keys the contract
    says take no request (`mode/get`).
    """

    def _handle(query: zenoh.Query) -> None:
        try:
            payload = query.payload
            if request_type is None:
                req = None
            else:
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
    service: str | None = None,
) -> R:
    """Query one service and return its decoded reply.

    Raises the remote domain error (a RemoteError that is also, say, a
    NotFound, with the remote error's code) on an error reply and
    BusError when nobody answers within `timeout` seconds; `service`, its
    name in bus/registry.py, lets that message say how to start it.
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
        except BadRequest:
            text = err.payload.to_bytes().decode("utf-8", "replace")
            raise remote_error(key, "internal", text or "error reply") from None
        # Outside the try: a remote bad_request is itself a BadRequest.
        raise remote_error(key, e.code or "internal", e.message or "error reply")
    who = f"the {service} does not answer" if service else "no answer"
    ask = running_hint(service).rstrip("?") if service else "is the service running"
    if id(session) in CONFIGURED_SESSIONS:
        # The router's access control drops a query it refuses, unanswered.
        ask += ", and may this certificate's role use it"
    raise BusError(f"{who} on {key} within {timeout:g}s: {ask}?")
