"""Domain errors. The core raises these; the CLI turns them into one line.

Each carries a stable `code` so that an error crossing the bus (as a
`palro.v1.Error` reply) keeps its meaning on the other side.
"""

from __future__ import annotations


class PalroError(Exception):
    """An expected failure, explained in one line for a person."""

    code = "internal"

    def __init__(self, message: str, code: str | None = None):
        super().__init__(message)
        if code is not None:
            self.code = code


class BadRequest(PalroError):
    code = "bad_request"


class NotFound(PalroError):
    code = "not_found"


class Conflict(PalroError):
    code = "conflict"


class Busy(PalroError):
    code = "busy"


class BusError(PalroError):
    """The bus could not be reached, or nobody answered."""

    code = "unreachable"


class RemoteError(PalroError):
    """A service answered a query with an error reply."""

    def __init__(self, key: str, code: str, message: str):
        super().__init__(message, code)
        self.key = key


class Unsupported(PalroError):
    """The robot or service does not offer this (an optional capability)."""

    code = "unsupported"


# The one list of error codes on the wire (common.proto's Error.code).
ERROR_CODES = ("bad_request", "not_found", "conflict", "busy", "unsupported", "unreachable", "internal")

_BY_CODE = {c.code: c for c in (BadRequest, NotFound, Conflict, Busy, Unsupported, BusError)}
_REMOTE_CLASSES: dict[str, type] = {}


def remote_error(key: str, code: str, message: str) -> RemoteError:
    """The domain error a remote service raised, rebuilt on this side.

    It is both a RemoteError (it came over the bus, from `key`) and the domain
    class of its code, so `except NotFound` works the same for a local and a
    remote failure.
    """
    domain = _BY_CODE.get(code, PalroError)
    cls = _REMOTE_CLASSES.get(code)
    if cls is None:
        cls = RemoteError if domain is PalroError else type(f"Remote{domain.__name__}", (RemoteError, domain), {})
        _REMOTE_CLASSES[code] = cls
    return cls(key, code, message)
