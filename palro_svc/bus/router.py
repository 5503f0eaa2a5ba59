"""`palro router`: a zenoh router, as a Python session in router mode.

zenohd is not on PyPI; a zenoh-python session with `mode: "router"` routes
for the clients connected to it, and takes the same JSON5 config (TLS,
user/password authentication, access control) as zenohd.
"""

from __future__ import annotations

import dataclasses
import logging
import threading

from palro_svc import bus
from palro_svc.bus.keys import alive_global

log = logging.getLogger("palro.router")

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def router_config(cfg: bus.BusConfig) -> bus.BusConfig:
    """`cfg` as a router's: router mode, the default listener when none is
    given. A copy: the caller's config is left as it was."""
    listen = cfg.listen or ([] if cfg.config_file is not None else [DEFAULT_LISTEN])
    return dataclasses.replace(cfg, mode="router", listen=list(listen))


def run(cfg: bus.BusConfig, stop: threading.Event) -> None:
    """The router is the bus, not a service on it: no role, no robot; it
    says it is alive (`palro/alive/router`) once it routes."""
    cfg = router_config(cfg)
    with bus.open_session(cfg) as session:
        token = bus.declare_alive(session, alive_global("router"))
        try:
            log.info("router %s listening on %s", session.zid(), ", ".join(cfg.listen) or "(config file)")
            stop.wait()
        finally:
            token.undeclare()
            log.info("router stopping")
