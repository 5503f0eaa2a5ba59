"""Test isolation: every test that needs the bus gets its own router.

Each router listens on a free loopback port with multicast scouting off, so
tests never see each other (or anything else on the machine). Services run as
real `palro ...` subprocesses in their own process group and are stopped by
signal at teardown; a hang fails the test through pytest-timeout.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PALRO = [sys.executable, "-m", "palro_cli.main"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listens on port {port}")


class Service:
    """A `palro ...` subprocess with its output in a log file."""

    def __init__(self, args: list[str], env: dict, log_path: Path):
        self.args = args
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(
            PALRO + args, env=env, cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    @property
    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, sig)

    def stop(self, timeout: float = 8.0) -> int:
        """SIGINT, then SIGKILL if it does not exit in time. Returns the code."""
        self.signal(signal.SIGINT)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.proc.wait(5)
        self._log.close()
        return self.proc.returncode


class Stack:
    """A private bus: one router plus whatever services a test starts."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.env = dict(os.environ)
        self.env.update(
            PALRO_CONNECT=self.endpoint,
            PALRO_MODE="client",
            PALRO_DATA=str(tmp / "data"),
            PYTHONUNBUFFERED="1",
        )
        for k in ("PALRO_LISTEN", "PALRO_ZENOH_CONFIG", "PALRO_ROBOT", "PALRO_MULTICAST"):
            self.env.pop(k, None)
        self.services: list[Service] = []
        self.router = self.start("router", "--listen", self.endpoint, name="router")
        wait_port(self.port)

    def start(self, *args: str, name: str | None = None) -> Service:
        name = name or args[0]
        svc = Service(list(args), self.env, self.tmp / f"{name}-{len(self.services)}.log")
        self.services.append(svc)
        return svc

    def run(self, *args: str, timeout: float = 60.0, input: str | None = None) -> subprocess.CompletedProcess:
        """Run a `palro ...` command to completion."""
        return subprocess.run(
            PALRO + list(args), env=self.env, cwd=ROOT, capture_output=True, text=True,
            timeout=timeout, input=input,
        )

    def bus_config(self, **kw):
        from palro_svc.bus import BusConfig

        return BusConfig(mode="client", connect=[self.endpoint], **kw)

    def close(self) -> None:
        for svc in reversed(self.services):
            svc.stop()


@pytest.fixture
def stack(tmp_path):
    s = Stack(tmp_path)
    try:
        yield s
    finally:
        s.close()


def wait_for(predicate, timeout: float = 10.0, interval: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout}s waiting for {what}")
