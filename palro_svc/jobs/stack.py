"""Start palro services as separate processes, and stop every one of them.

`palro demo` and `palro up` use it to bring up a local stack: a router on a
loopback port, then each service as a fresh `palro ...` process (never a
fork of a process that holds a zenoh session). Every process is in its own
process group and is stopped by SIGINT, then SIGKILL, whatever happens in
between — an exception, Ctrl-C or SIGTERM.

The pieces (`free_port`, `stack_env`, `spawn`, `wait_listening`,
`stop_processes`) are also how the benches (bench/common.py) and the tests'
private stacks (tests/conftest.py) start and stop the same processes.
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
from typing import Sequence

from palro_svc import bus, realtime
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


def stack_env(endpoint: str | None = None) -> dict:
    """The environment of a stack's processes: unbuffered output, and each
    dies with this process however it ends (PALRO_PARENT_PID,
    palro_svc.lifecycle.watch_parent), so a SIGKILLed launcher leaves no
    orphan behind. With `endpoint`, they are clients of that router and
    nothing else: no listening, no other zenoh config."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", **{PARENT_ENV: str(os.getpid())})
    if endpoint is not None:
        env.update(PALRO_CONNECT=endpoint, PALRO_MODE="client")
        for k in ("PALRO_LISTEN", "PALRO_ZENOH_CONFIG"):
            env.pop(k, None)
    return env


def spawn(args: list[str], env: dict, log_path: Path | None, cwd: Path | None = None) -> subprocess.Popen:
    """`palro ARGS` as a fresh process in its own process group (so that its
    children are stopped with it), its output appended to `log_path` (None:
    discarded)."""
    logf = open(log_path, "ab") if log_path is not None else subprocess.DEVNULL
    try:
        return subprocess.Popen(PALRO + list(args), env=env, cwd=cwd, stdout=logf, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    finally:
        if log_path is not None:
            logf.close()  # the child holds its own copy


def wait_listening(port: int, timeout: float, procs: Sequence[subprocess.Popen] = ()) -> bool:
    """Whether something listens on the loopback `port` within `timeout` s;
    False at once if one of `procs` (the router) exits."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        if any(p.poll() is not None for p in procs):
            return False
        time.sleep(0.05)
    return False


def signal_group(proc: subprocess.Popen, sig: int) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass


def stop_processes(procs: list[tuple[str, subprocess.Popen]], timeout: float = 8.0) -> None:
    """SIGINT to each (name, process), last started first, so that services
    say goodbye on the bus before the router goes; SIGKILL to whoever has
    not exited `timeout` s later."""
    for _, proc in reversed(procs):
        signal_group(proc, signal.SIGINT)
    deadline = time.monotonic() + timeout
    for name, proc in procs:
        try:
            proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop in time: killing it", name)
            signal_group(proc, signal.SIGKILL)
            proc.wait(5)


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
        self.env = stack_env()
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
            self.env = stack_env(self.endpoint)
            self.start("router", *router_args)
            try:
                if not wait_listening(port, 15.0, [p for _, p in self.procs]):
                    raise BusError(f"the local router did not come up on port {port} "
                                   f"(see {self.log_dir}/router.log)")
            except BaseException:
                self.stop()
                raise
        else:
            assert bus_config is not None
            self.bus_config = bus_config
            self.endpoint = ",".join(bus_config.connect)

    def start(self, *args: str, name: str | None = None, extra_env: dict | None = None) -> subprocess.Popen:
        """`palro ARGS` in this stack, at the priority its service runs at
        (palro_svc.realtime.STACK_NICE: the trainer and the view nicer, so
        the robot, which asks for a real-time policy itself, keeps its
        timing; docs/realtime.md)."""
        name = name or args[0]
        env = dict(self.env, **realtime.stack_env(args[0]), **(extra_env or {}))
        if self.secure_dir is not None and args[0] != "router":
            env["PALRO_ZENOH_CONFIG"] = str(self._role_config(args))
        proc = spawn(list(args), env, self.log_dir / f"{name}.log")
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
        stop_processes(self.procs, timeout)
        self.procs.clear()

    def __enter__(self) -> "LocalStack":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
