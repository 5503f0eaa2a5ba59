"""The emulator's side of its render worker (palro_sim.render_worker).

PyBullet holds the GIL while it draws, so the emulator renders in a process
of its own; this module starts that process and speaks its framing (see
render_worker's docstring). No PyBullet here.
"""

from __future__ import annotations

import dataclasses
import json
import struct
import sys
from typing import BinaryIO

from palro_svc.robot.camera import Camera


def read_frame(f: BinaryIO) -> bytes | None:
    head = f.read(4)
    if len(head) < 4:
        return None
    (n,) = struct.unpack(">I", head)
    data = f.read(n)
    if len(data) < n:
        return None
    return data


def write_frame(f: BinaryIO, data: bytes) -> None:
    f.write(struct.pack(">I", len(data)))
    f.write(data)
    f.flush()


class RenderProcess:
    """The emulator's side: starts the worker on first use and asks it for
    PNGs. Not thread-safe; the caller allows one render at a time."""

    def __init__(self, urdf: str, names, fixed_base: bool, timeout_s: float = 30.0):
        self._setup = json.dumps({"urdf": urdf, "names": list(names), "fixed_base": bool(fixed_base)}).encode()
        self._timeout = timeout_s
        self._proc = None

    def _start(self):
        import os
        import subprocess

        # The emulator's threads may run at a real-time priority, which a
        # child inherits: the worker is started with the normal policy (the
        # calling thread drops to it for the spawn, then takes its own back)
        # and makes itself nicer first thing (render_worker.main), so a
        # render never competes with the control loop on equal terms.
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        demoted = policy != os.SCHED_OTHER
        if demoted:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "palro_sim.render_worker"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
            )
        finally:
            if demoted:
                os.sched_setscheduler(0, policy, param)
        write_frame(self._proc.stdin, self._setup)

    def render(self, q, base, orn, camera: Camera) -> bytes:
        import select

        if self._proc is None or self._proc.poll() is not None:
            self._start()
        req = {"q": [float(v) for v in q], "base": [float(v) for v in base], "orn": [float(v) for v in orn],
               "camera": dataclasses.asdict(camera)}
        try:
            write_frame(self._proc.stdin, json.dumps(req).encode())
            ready, _, _ = select.select([self._proc.stdout], [], [], self._timeout)
            head = read_frame(self._proc.stdout) if ready else None
            if head is None:
                raise RuntimeError("the render worker did not answer")
            status = json.loads(head)
            if not status.get("ok"):
                raise RuntimeError(status.get("error", "render failed"))
            png = read_frame(self._proc.stdout)
            if png is None:
                raise RuntimeError("the render worker stopped mid-image")
            return png
        except (OSError, RuntimeError, ValueError):
            self.close()  # a fresh worker next time
            raise

    def close(self) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            proc.stdin.close()
            proc.wait(3)
        except Exception:
            proc.kill()
            proc.wait()
