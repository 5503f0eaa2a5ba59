"""How a process joins the bus: `BusConfig` -> `open_session`, and liveliness.

Two zenoh-python facts shape this module:
- a session must be closed (a `with` block) or the process hangs at exit;
- a session opened before `os.fork()` is dead in the child: services are
  started as fresh processes (spawn, or a `palro ...` subprocess).
"""

from __future__ import annotations

import json
import logging
import os
import re
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import zenoh

from palro_svc.bus.keys import DEFAULT_ROBOT
from palro_svc.bus.registry import running_hint
from palro_svc.errors import BadRequest, BusError

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
TX_QUEUE_BATCHES = 16
# A service started before its router tries again this often, and says it
# is still waiting this often.
ROUTER_RETRY_S = 1.0
SAY_WAITING_S = 30.0
MODES = ("peer", "client", "router")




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
    robot: str = DEFAULT_ROBOT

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
            robot=os.environ.get("PALRO_ROBOT") or DEFAULT_ROBOT,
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


def _join(cfg: BusConfig, conf: zenoh.Config) -> tuple[zenoh.Session | None, BusError | None, bool]:
    """(session, None, _) once joined, else (None, why, whether waiting for
    a router could help: not for a router that cannot listen, nor for a
    certificate the router refuses)."""
    try:
        return zenoh.open(conf), None, False
    except Exception as exc:
        if cfg.effective_mode() != "router":
            # zenoh's message is the same for a dead router and a refused
            # certificate: probe the endpoints to tell them apart.
            from palro_svc.bus.join_probe import explain_join_failure

            why = explain_join_failure(_connect_endpoints(conf), cfg.config_file)
            if why:
                err = BusError(f"cannot join the bus: {why}")
                err.__cause__ = exc
                return None, err, False
        hint = (" — is another router on that port?" if cfg.effective_mode() == "router"
                else f" — {running_hint('router')}")
        err = BusError(f"cannot join the bus ({cfg.describe()}): {_one_line(exc)}{hint}")
        err.__cause__ = exc
        return None, err, cfg.effective_mode() == "client"


def _wait_for_router(cfg: BusConfig, conf: zenoh.Config, stop, log) -> zenoh.Session | None:
    """Join, retrying while no router answers, until `stop` is set (None)."""
    waited, said = 0.0, -1e9
    while True:
        session, err, retry = _join(cfg, conf)
        if session is not None:
            if waited:
                log.info("joined the bus after waiting %.0f s for the router", waited)
            return session
        if not retry:
            raise err
        if waited - said >= SAY_WAITING_S:
            where = ", ".join(_connect_endpoints(conf)) or cfg.describe()
            log.warning("waiting for the router at %s%s (%s); trying every %g s", where,
                        f": still nothing after {waited:.0f} s" if waited else "", running_hint("router"),
                        ROUTER_RETRY_S)
            said = waited
        if stop.wait(ROUTER_RETRY_S):
            return None
        waited += ROUTER_RETRY_S


@contextmanager
def open_session(cfg: BusConfig, wait=None, log=None) -> Iterator[zenoh.Session | None]:
    """Open a session for the whole life of a `with` block.

    A client fails fast when no router answers; that becomes a BusError with
    the endpoints tried, not a traceback. A service passes `wait` (its stop
    event) instead: it then waits for its router, saying so on `log`, since
    services are often started before the router (a compose file, a script);
    it yields None if stopped before it could join. A refused certificate or
    a bad config fails at once all the same.
    """
    conf = cfg.zenoh_config()
    if wait is None:
        session, err, _ = _join(cfg, conf)
        if err is not None:
            raise err
    else:
        session = _wait_for_router(cfg, conf, wait, log or logging.getLogger("palro.bus"))
        if session is None:
            yield None
            return
    # Sessions from a config file may be under access control: a query that
    # gets no answer may have been refused (see `query.call`).
    if cfg.config_file is not None:
        CONFIGURED_SESSIONS.add(id(session))
    try:
        with session:
            yield session
    finally:
        CONFIGURED_SESSIONS.discard(id(session))


CONFIGURED_SESSIONS: set[int] = set()


def _connect_endpoints(conf: zenoh.Config) -> list[str]:
    try:
        value = json.loads(conf.get_json("connect/endpoints"))
    except Exception:
        return []
    if isinstance(value, dict):  # per-mode endpoints: {"client": [...], ...}
        value = [e for v in value.values() for e in (v or [])]
    return [e for e in value or [] if isinstance(e, str)]


def declare_alive(session: zenoh.Session, key: str):
    """A liveliness token: visible on the bus while this process lives."""
    return session.liveliness().declare_token(key)


def watch_alive(session: zenoh.Session, pattern: str, on_change) -> object:
    """Call `on_change(key, alive)` whenever a liveliness token matching
    `pattern` appears (True) or goes (False), those present now included.
    Returns the subscriber (undeclare it). The callback runs on zenoh's
    thread: keep it short."""

    def _cb(sample: zenoh.Sample) -> None:
        on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    return session.liveliness().declare_subscriber(pattern, _cb, history=True)


def alive_keys(session: zenoh.Session, pattern: str = "palro/**", timeout: float = 1.0) -> list[str]:
    """Keys of the liveliness tokens currently on the bus."""
    out = []
    for reply in session.liveliness().get(pattern, timeout=timeout):
        if reply.ok is not None:
            out.append(str(reply.ok.key_expr))
    return sorted(set(out))
