"""Shared bench plumbing: a private router, services as subprocesses, results."""

from __future__ import annotations

import json
import os
import platform
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
PALRO = [sys.executable, "-m", "palro_cli.main"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    """A router on a free loopback port and services started on it."""

    def __init__(self):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.env = dict(os.environ, PALRO_CONNECT=self.endpoint, PALRO_MODE="client", PYTHONUNBUFFERED="1")
        self.procs: list[subprocess.Popen] = []
        self.start("router", "--listen", self.endpoint)
        port = int(self.endpoint.rsplit(":", 1)[1])
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.05)

    def start(self, *args: str) -> subprocess.Popen:
        p = subprocess.Popen(PALRO + list(args), env=self.env, cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
        self.procs.append(p)
        return p

    def python(self, script: str, *args: str, **kw) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, script, *args], env=self.env, cwd=ROOT, start_new_session=True, **kw)

    def bus_config(self):
        from palro_svc.bus import BusConfig

        return BusConfig(mode="client", connect=[self.endpoint])

    def close(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(8)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def percentiles(values, qs=(50, 99)) -> dict:
    a = np.asarray(values, dtype=float)
    out = {f"p{q}": float(np.percentile(a, q)) for q in qs}
    out["max"] = float(a.max())
    out["n"] = int(a.size)
    return out


def machine() -> dict:
    return {"cpus": os.cpu_count(), "python": platform.python_version(), "machine": platform.machine()}


def write_results(name: str, data: dict, table_md: str) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    data = {"bench": name, "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "machine": machine(), **data}
    (RESULTS / f"{name}.json").write_text(json.dumps(data, indent=2) + "\n")
    (RESULTS / f"{name}.md").write_text(table_md.rstrip() + "\n")
    print(table_md)
