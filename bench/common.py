"""Shared bench plumbing: a private router, services as subprocesses, results."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

# PALRO and free_port: the benches import them from here.
from palro_svc.jobs.stack import PALRO, free_port, spawn, stack_env, stop_processes, wait_listening  # noqa: F401

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"


class Stack:
    """A router on a free loopback port and services started on it, as `palro
    up` starts them (palro_svc/jobs/stack.py: each dies with the bench); their
    output is discarded. `procs` takes any process to stop at close."""

    def __init__(self):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.env = stack_env(self.endpoint)
        self.procs: list[subprocess.Popen] = []
        self.start("router", "--listen", self.endpoint)
        wait_listening(int(self.endpoint.rsplit(":", 1)[1]), 10.0, self.procs)

    def start(self, *args: str) -> subprocess.Popen:
        p = spawn(list(args), self.env, None, cwd=ROOT)
        self.procs.append(p)
        return p

    def python(self, script: str, *args: str, **kw) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, script, *args], env=self.env, cwd=ROOT, start_new_session=True, **kw)

    def bus_config(self):
        from palro_svc.bus import BusConfig

        return BusConfig(mode="client", connect=[self.endpoint])

    def close(self):
        stop_processes([(" ".join(map(str, p.args[len(PALRO):len(PALRO) + 1])) or str(p.pid), p)
                        for p in self.procs])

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


def machine_load(load0: float, load1: float) -> str:
    """How busy the machine was, in words a results page can say: a figure
    above a wire's or a clock's floor means something else on a quiet machine
    than on one shared with other jobs."""
    cores = os.cpu_count() or 1
    where = (f"{cores} cores; load average {load0:.1f} at the start, {load1:.1f} at the end")
    if max(load0, load1) < cores:
        return f"a quiet machine ({where})"
    return (f"a machine shared with other jobs ({where}), so every figure above the floor is inflated "
            f"by waiting for a core")


def write_results(name: str, data: dict, table_md: str) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    data = {"bench": name, "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "machine": machine(), **data}
    (RESULTS / f"{name}.json").write_text(json.dumps(data, indent=2) + "\n")
    (RESULTS / f"{name}.md").write_text(table_md.rstrip() + "\n")
    print(table_md)
