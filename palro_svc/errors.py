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


_BY_CODE = {c.code: c for c in (BadRequest, NotFound, Conflict, Busy)}


def from_code(code: str, message: str) -> PalroError:
    """Rebuild the domain error a remote service raised."""
    return _BY_CODE.get(code, PalroError)(message, code)
