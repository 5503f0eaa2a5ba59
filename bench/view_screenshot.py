"""The README's picture of the live view: `palro demo --view`, watched by a
headless chromium while the coordinator learns the dance.

    python bench/view_screenshot.py [--out docs/img/view.png] [--trials 3]

Runs a short demo (2 s per take, 200 training iterations, no GIF) with the
viewer on free ports, opens the page as soon as the viewer is up, follows
the coordinator's steps on the demo's bus, and takes the screenshot once
`--trials` trials are done and a primitive is playing (robot moving,
rewards and the success curve on the plots); then stops the demo. The demo
runs at a lower priority (nice 10) than the browser: on a busy 2-core
machine a software-rasterised page that shares the CPU equally with the
stack falls minutes behind.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.common import PALRO, ROOT, free_port  # noqa: E402

MAX_BYTES = 500_000


def save_small(png: bytes, out: Path) -> int:
    """Write the PNG, as a 256-colour palette image if it is too big for the README."""
    import io

    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    img.save(out, optimize=True)
    if out.stat().st_size > MAX_BYTES:
        img.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    return out.stat().st_size


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "view.png")
    ap.add_argument("--trials", type=int, default=3, help="screenshot after this many Q-learning trials")
    ap.add_argument("--timeout", type=float, default=1200.0)
    args = ap.parse_args()
    from palro.v1 import coordinator_pb2, generator_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys
    from palro_svc.viewer import view_url
    from palro_svc.viewer.browser import HeadlessPage

    web, grpc = free_port(), free_port()
    tmp = Path(tempfile.mkdtemp(prefix="palro-view-shot-"))
    env = dict(os.environ, PYTHONUNBUFFERED="1", PALRO_DATA=str(tmp / "data"), PALRO_VIEW_PORT=str(web),
               PALRO_VIEW_GRPC_PORT=str(grpc), COLUMNS="200")
    for k in ("PALRO_CONNECT", "PALRO_LISTEN", "PALRO_MODE", "PALRO_ZENOH_CONFIG"):
        env.pop(k, None)
    demo = subprocess.Popen(PALRO + ["demo", "--view", "--out", str(tmp / "report"), "--iterations", "200",
                                     "--seconds-per-take", "2", "--no-gif"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            # The browser shares this machine with the whole stack: the stack
                            # yields to it, as it would if the browser were on another machine.
                            preexec_fn=lambda: os.nice(10))
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(line) for line in demo.stdout], daemon=True).start()
    deadline = time.monotonic() + args.timeout

    def wait_line(pattern: str) -> re.Match:
        while time.monotonic() < deadline:
            for line in list(lines):
                if m := re.search(pattern, line):
                    return m
            if demo.poll() is not None:
                raise SystemExit("the demo ended early:\n" + "".join(lines[-40:]))
            time.sleep(0.5)
        raise SystemExit("timed out:\n" + "".join(lines[-40:]))

    try:
        endpoint = wait_line(r"stack up on (tcp/\S+):").group(1)
        wait_line(r"watch it live")
        print(f"demo stack on {endpoint}; viewer on ports {web}/{grpc}", flush=True)
        keys = RobotKeys("r1")
        with bus.open_session(bus.BusConfig(mode="client", connect=[endpoint])) as s:
            step, sub = bus.subscribe_latest(s, keys.coordinator("step"), coordinator_pb2.StepStatus)
            gen, sub2 = bus.subscribe_latest(s, keys.generator("status"), generator_pb2.GeneratorStatus)
            page = HeadlessPage(view_url("127.0.0.1", web, grpc), width=1500, height=860)
            while time.monotonic() < deadline:
                st, g = step.peek(), gen.peek()
                if st is not None and st.trials_done >= args.trials and g is not None and g.state == "playing":
                    time.sleep(1.5)  # into the primitive: a pose, not a transition
                    break
                if demo.poll() is not None:
                    raise SystemExit("the demo ended before the trials:\n" + "".join(lines[-40:]))
                time.sleep(0.5)
            try:
                size = save_small(page.png(), args.out)
            finally:
                page.close()
            sub.undeclare()
            sub2.undeclare()
        print(f"wrote {args.out} ({size / 1000:.0f} kB) after {st.trials_done} trials", flush=True)
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGINT)
            try:
                demo.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(demo.pid, signal.SIGKILL)


if __name__ == "__main__":
    main()
