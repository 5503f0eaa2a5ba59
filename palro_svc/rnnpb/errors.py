"""The one error type the RNNPB library raises for expected failures.

It is a ValueError (callers that only know Python see a bad value) and a
palro BadRequest (the CLI / bus boundary turns it into one line with a stable
code instead of a traceback).
"""

from __future__ import annotations

from palro_svc.errors import BadRequest


class RNNPBError(BadRequest, ValueError):
    """Bad configuration, bad data shape, or a model blob that cannot be used."""
