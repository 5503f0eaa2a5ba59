"""Process lifecycle: a stop event set by SIGINT/SIGTERM, and logging setup.

Every service's main loop waits on the event, so a signal unwinds the
`with` blocks (closing the zenoh session) instead of killing mid-write.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading


def install_stop_signals() -> threading.Event:
    """An Event that SIGINT and SIGTERM set. Call from the main thread."""
    stop = threading.Event()

    def _handler(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return stop


def setup_logging(service: str) -> logging.Logger:
    level = os.environ.get("PALRO_LOG", "INFO").upper()
    logging.basicConfig(
        level=getattr(logging, level, logging.INFO),
        format=f"%(asctime)s {service} %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    return logging.getLogger(f"palro.{service}")
