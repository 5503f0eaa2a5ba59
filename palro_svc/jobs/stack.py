"""Start palro services as separate processes, and stop every one of them.

`palro demo` and `palro up` use it to bring up a local stack: a router on a
loopback port, then each service as a fresh `palro ...` process (never a
fork of a process that holds a zenoh session). Every process is in its own
process group and is stopped by SIGINT, then SIGKILL, whatever happens in
between — an exception, Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from palro_svc import bus
from palro_svc.errors import BusError
from palro_svc.lifecycle import PARENT_ENV

log = logging.getLogger("palro.launcher")

PALRO = [sys.executable, "-m", "palro_cli.main"]

# Commands whose liveliness token and secure role have another name than the
# command: `palro view` is alive as, and joins as, the viewer (bus.SERVICES).
TOKEN_OF = {s.cli: s.name for s in bus.SERVICES.values() if s.cli != s.name}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LocalStack:
    """Processes of one stack. Use as a context manager."""

    def __init__(self, log_dir: Path, bus_config: bus.BusConfig | None = None, start_router: bool = True,
                 router_port: int | None = None, secure_dir: Path | None = None):
        """`secure_dir`: a `palro secure init` folder; the router then listens
        with mutual TLS and access control, and each service joins with its
        own role's certificate (the stack's own session is the operator)."""
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: list[tuple[str, subprocess.Popen]] = []
        # PALRO_PARENT_PID: each service dies with this process, however it
        # ends (palro_svc.lifecycle.watch_parent), so a SIGKILLed launcher
        # leaves no orphan behind.
        self.env = dict(os.environ, PYTHONUNBUFFERED="1", **{PARENT_ENV: str(os.getpid())})
        self.secure_dir = Path(secure_dir) if secure_dir is not None else None
        if start_router:
            router_args = ["--listen"]
            if self.secure_dir is not None:
                from palro_svc.bus import secure

                listen, port = secure.router_listen(self.secure_dir, router_port)
                # Local services reach it on loopback, which its certificate names.
                self.endpoint = f"tls/127.0.0.1:{port}"
                self.bus_config = bus.BusConfig(mode="client", connect=[self.endpoint],
                                                config_file=secure.config_path(self.secure_dir, "operator"))
                router_args = ["--zenoh-config", str(secure.config_path(self.secure_dir, "router")), "--listen", listen]
            else:
                port = router_port or free_port()
                self.endpoint = f"tcp/127.0.0.1:{port}"
                self.bus_config = bus.BusConfig(mode="client", connect=[self.endpoint])
                router_args.append(self.endpoint)
            self.env.update(PALRO_CONNECT=self.endpoint, PALRO_MODE="client")
            for k in ("PALRO_LISTEN", "PALRO_ZENOH_CONFIG"):
                self.env.pop(k, None)
            self.start("router", *router_args)
            try:
                self._wait_port(port)
            except BaseException:
                self.stop()
                raise
        else:
            assert bus_config is not None
            self.bus_config = bus_config
            self.endpoint = ",".join(bus_config.connect)

    def _wait_port(self, port: int, timeout: float = 15.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    return
            if any(p.poll() is not None for _, p in self.procs):
                break
            time.sleep(0.05)
        raise BusError(f"the local router did not come up on port {port} (see {self.log_dir}/router.log)")

    def start(self, *args: str, name: str | None = None, extra_env: dict | None = None) -> subprocess.Popen:
        name = name or args[0]
        logf = open(self.log_dir / f"{name}.log", "ab")
        env = dict(self.env, **(extra_env or {}))
        if self.secure_dir is not None and args[0] != "router":
            env["PALRO_ZENOH_CONFIG"] = str(self._role_config(args))
        proc = subprocess.Popen(PALRO + list(args), env=env, stdout=logf, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        logf.close()
        self.procs.append((name, proc))
        # A record of what was started, so anyone can check it all stopped.
        with open(self.log_dir / "pids.txt", "a") as f:
            f.write(f"{name} {proc.pid}\n")
        log.info("started %s (pid %d)", name, proc.pid)
        return proc

    def _role_config(self, args: tuple[str, ...]) -> Path:
        """The config of the role a `palro SERVICE ... --robot R` process runs as."""
        from palro_svc.bus import secure
        from palro_svc.bus.keys import DEFAULT_ROBOT

        robot = args[args.index("--robot") + 1] if "--robot" in args[:-1] else self.env.get("PALRO_ROBOT") or DEFAULT_ROBOT
        role = TOKEN_OF.get(args[0], args[0])
        role = role if role in secure.ROLES else "operator"
        return secure.config_path(self.secure_dir, role, robot if secure.ROLES[role].robot_bound else None)

    def wait_alive(self, session, services: list[str], timeout: float = 60.0) -> None:
        """Wait until each service's liveliness token is on the bus."""
        services = [TOKEN_OF.get(s, s) for s in services]
        deadline = time.monotonic() + timeout
        missing = list(services)
        while time.monotonic() < deadline:
            keys = bus.alive_keys(session, timeout=0.5)
            missing = [s for s in services if not any(k.endswith(f"/alive/{s}") for k in keys)]
            if not missing:
                return
            for name, proc in self.procs:
                if proc.poll() is not None:
                    raise BusError(f"{name} exited with code {proc.returncode} (see {self.log_dir}/{name}.log)")
            time.sleep(0.2)
        raise BusError(f"services not up after {timeout:g}s: {', '.join(missing)}")

    def stop(self, timeout: float = 8.0) -> None:
        # Services first, the router last, so they can say goodbye on the bus.
        for name, proc in reversed(self.procs):
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for name, proc in self.procs:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in time: killing it", name)
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(5)
        self.procs.clear()

    def __enter__(self) -> "LocalStack":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
