"""`palro router`: a zenoh router, as a Python session in router mode.

zenohd is not on PyPI; a zenoh-python session with `mode: "router"` routes
for the clients connected to it, and takes the same JSON5 config (TLS,
user/password authentication, access control) as zenohd.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from contextlib import ExitStack
from pathlib import Path

from palro_svc import bus
from palro_svc.bus.keys import alive_global
from palro_svc.errors import BusError, PalroError

log = logging.getLogger("palro.router")

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def router_config(cfg: bus.BusConfig) -> bus.BusConfig:
    """`cfg` as a router's: router mode, the default listener when none is
    given. A copy: the caller's config is left as it was."""
    listen = cfg.listen or ([] if cfg.config_file is not None else [DEFAULT_LISTEN])
    return dataclasses.replace(cfg, mode="router", listen=list(listen))


def _stamp(path: Path | None) -> tuple[int, int] | None:
    try:
        st = os.stat(path) if path is not None else None
    except OSError:
        return None
    return (st.st_mtime_ns, st.st_size) if st else None


def run(cfg: bus.BusConfig, stop: threading.Event, poll_s: float = 0.5) -> None:
    """The router is the bus, not a service on it: no role, no robot; it
    says it is alive (`palro/alive/router`) once it routes.

    With a config file, a change to the file (`palro secure rotate` or
    `revoke` writing a new access control list) restarts the zenoh runtime
    in this process with the new file: zenoh 1.10 cannot change a running
    router's access control or certificates. Every client is cut off for
    that moment and reconnects by itself; a file that does not load is
    logged and the running router kept.
    """
    cfg = router_config(cfg)
    seen = _stamp(cfg.config_file)
    while not stop.is_set():
        with ExitStack() as stack:
            session = _enter(stack, cfg, stop)
            if session is None:
                return
            token = bus.declare_alive(session, alive_global("router"))
            try:
                log.info("router %s listening on %s", session.zid(), ", ".join(cfg.listen) or "(config file)")
                while not stop.wait(poll_s):
                    now = _stamp(cfg.config_file)
                    if now == seen:
                        continue
                    seen = now
                    try:
                        cfg.zenoh_config()
                    except PalroError as e:
                        log.error("%s changed but does not load (%s): kept the running router", cfg.config_file, e)
                        continue
                    log.info("%s changed: restarting the router with it (clients reconnect)", cfg.config_file)
                    break
            finally:
                token.undeclare()
                log.info("router stopping" if stop.is_set() else "router closing for the reload")


def _enter(stack: ExitStack, cfg: bus.BusConfig, stop: threading.Event, retry_s: float = 10.0):
    """open_session into `stack`, retried for a while: after a reload the
    old listener's port may take a moment to be free. None if `stop` came
    first."""
    deadline = time.monotonic() + retry_s
    while True:
        try:
            return stack.enter_context(bus.open_session(cfg))
        except BusError:
            if time.monotonic() > deadline or stop.is_set():
                raise
            if stop.wait(0.2):
                return None
