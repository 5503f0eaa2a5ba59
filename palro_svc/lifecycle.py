"""Process lifecycle: a stop event set by SIGINT/SIGTERM, and logging setup.

Every service's main loop waits on the event, so a signal unwinds the
`with` blocks (closing the zenoh session) instead of killing mid-write.

A service started by a launcher (`palro up`, `palro demo`: jobs/stack.py)
also dies with it, however the launcher ends (SIGKILL included): the
launcher names itself in PALRO_PARENT_PID, and a watch thread stops the
service when its parent is no longer that process.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time

# Set by a launcher in the environment of each process it starts.
PARENT_ENV = "PALRO_PARENT_PID"
# How often the watch looks at the parent, and how long a service whose
# parent is gone may take to stop cleanly before it is ended hard.
PARENT_POLL_S = 0.2
PARENT_GRACE_S = 5.0

log = logging.getLogger("palro.lifecycle")


def install_stop_signals() -> threading.Event:
    """An Event that SIGINT and SIGTERM set (and the launcher's death, see
    `watch_parent`). Call from the main thread."""
    stop = threading.Event()

    def _handler(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    watch_parent(stop)
    return stop


def watch_parent(stop: threading.Event) -> threading.Thread | None:
    """When PALRO_PARENT_PID names this process's parent, watch it: once the
    parent is gone, set `stop`, and end the process hard if it has not
    exited `PARENT_GRACE_S` later (a main thread stuck in a retry loop).

    A thread polling os.getppid() rather than prctl(PR_SET_PDEATHSIG): the
    kernel sends the death signal when the parent *thread* that forked
    ends, not the parent process, and setting it in the parent needs a
    preexec_fn, which is unsafe in a process with threads (zenoh runs
    many). The variable is removed from the environment, so the service's
    own children are not tied to this service's parent.
    """
    raw = os.environ.pop(PARENT_ENV, "")
    if not raw:
        return None
    try:
        parent = int(raw)
    except ValueError:
        log.warning("ignoring %s=%r: not a process id", PARENT_ENV, raw)
        return None

    def _watch() -> None:
        # Also after `stop` is set: a service stopping slowly whose
        # launcher is killed meanwhile must not be left behind.
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        log.warning("the process that started this one (pid %d) is gone: stopping", parent)
        stop.set()
        time.sleep(PARENT_GRACE_S)
        log.error("not stopped %.0f s after the parent went: exiting now", PARENT_GRACE_S)
        logging.shutdown()
        os._exit(1)

    thread = threading.Thread(target=_watch, name="parent watch", daemon=True)
    thread.start()
    return thread


def stop_with_parent() -> None:
    """For a command that runs a stack from its main thread (`palro up`,
    `palro demo`): once the process named in PALRO_PARENT_PID is gone, a
    SIGINT to this process, so it stops its stack as Ctrl-C does. Without
    it, a launcher killed mid-run (a test worker, a script's SIGKILL) left
    the whole demo running on for minutes."""
    gone = threading.Event()
    if watch_parent(gone) is None:
        return

    def _interrupt() -> None:
        gone.wait()
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=_interrupt, name="parent gone", daemon=True).start()


def setup_logging(service: str) -> logging.Logger:
    level = os.environ.get("PALRO_LOG", "INFO").upper()
    logging.basicConfig(
        level=getattr(logging, level, logging.INFO),
        format=f"%(asctime)s {service} %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    return logging.getLogger(f"palro.{service}")
