"""`palro router`: a zenoh router, as a Python session in router mode.

zenohd is not on PyPI; a zenoh-python session with `mode: "router"` routes
for the clients connected to it, and takes the same JSON5 config (TLS,
user/password authentication, access control) as zenohd.
"""

from __future__ import annotations

import logging
import threading

from palro_svc import bus
from palro_svc.bus.keys import alive_global

log = logging.getLogger("palro.router")

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def run(cfg: bus.BusConfig, stop: threading.Event) -> None:
    cfg.mode = "router"
    if not cfg.listen and cfg.config_file is None:
        cfg.listen = [DEFAULT_LISTEN]
    with bus.open_session(cfg) as session:
        token = bus.declare_alive(session, alive_global("router"))
        log.info("router %s listening on %s", session.zid(), ", ".join(cfg.listen) or "(config file)")
        stop.wait()
        token.undeclare()
        log.info("router stopping")
