"""The live view's cost (issue 18): the robot with and without `palro view`, and the viewer over minutes.

    python bench/bench_viewer.py [--rounds 6] [--seconds 10] [--soak-minutes 10] [--browser]

1. A/B rounds in one run, interleaved ABBA (off, on, on, off, ...) so that a
   trend of the shared machine hits both alike: in each round the robot
   follows a 100 Hz sinusoidal arm target stream for `--seconds` (so the
   viewer has something to draw at every state); measured are the robot's
   state rate as a subscriber in another process receives it, and the
   target → motor latency p50/p99 the robot reports (its status, since follow
   was entered afresh). "On" rounds have `palro view` running and following.
2. A soak: the viewer follows the moving robot for `--soak-minutes`; its CPU
   (from /proc, % of one core) and RSS are sampled every 5 s, and its log
   says how many robot poses a second it drew. With `--browser` a headless
   chromium (software rasteriser) watches the page meanwhile, on the same
   machine: the worst case for a 2-core host.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.bench_robot import fmt, spread  # noqa: E402
from bench.common import Stack, free_port, write_results  # noqa: E402

TARGET_RATE_HZ = 100.0


class Mover:
    """Streams a sinusoidal arm target at 100 Hz from this process until stopped."""

    def __init__(self, robot):
        self.robot = robot
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        pose = np.array(self.robot.wait_state().position)
        t0 = time.monotonic()
        i = 0
        while not self.stop.is_set():
            while time.monotonic() < t0 + i / TARGET_RATE_HZ:
                time.sleep(0.0002)
            ph = i / TARGET_RATE_HZ
            pose[2] = -0.6 + 0.5 * math.sin(2 * math.pi * 0.5 * ph)  # l_shoulder_pitch
            pose[5] = -0.6 + 0.5 * math.sin(2 * math.pi * 0.5 * ph + 1.0)  # r_shoulder_pitch
            pose[0] = 0.5 * math.sin(2 * math.pi * 0.25 * ph)  # head_pan
            self.robot.send_target(pose)
            i += 1

    def __enter__(self):
        self.robot.mode("follow")
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)
        self.robot.mode("hold")


def _status(s):
    from palro.v1 import robot_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys

    st, sub = bus.subscribe_latest(s, RobotKeys("r1").status, robot_pb2.RobotStatus)
    try:
        return st.wait(3.0)
    finally:
        sub.undeclare()


def one_round(s, robot, seconds: float) -> dict:
    from palro_svc.bus.keys import RobotKeys

    arrivals = []
    with Mover(robot):
        time.sleep(0.5)  # settle into follow
        sub = s.declare_subscriber(RobotKeys("r1").state, lambda _s: arrivals.append(time.monotonic()))
        time.sleep(seconds)
        sub.undeclare()
        status = _status(s)
    rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) if len(arrivals) > 1 else 0.0
    return {"rate": rate, "p50": status.target_latency_p50_us, "p99": status.target_latency_p99_us}


def start_view(stack: Stack, log_path: Path, *extra: str):
    import subprocess

    from bench.common import PALRO, ROOT

    web, grpc = free_port(), free_port()
    logf = open(log_path, "w")
    p = subprocess.Popen(PALRO + ["view", "--port", str(web), "--grpc-port", str(grpc), "--host", "127.0.0.1",
                                  *extra], env=stack.env, cwd=ROOT, stdout=logf, stderr=subprocess.STDOUT,
                         start_new_session=True)
    stack.procs.append(p)
    deadline = time.monotonic() + 60
    while "following" not in log_path.read_text():
        if time.monotonic() > deadline or p.poll() is not None:
            raise RuntimeError(f"the viewer did not follow the robot: {log_path.read_text()[-2000:]}")
        time.sleep(0.2)
    url = re.search(r"open (http://\S+)", log_path.read_text()).group(1)
    return p, url


def stop_view(p) -> None:
    import signal

    os.killpg(p.pid, signal.SIGINT)
    p.wait(15)


def proc_sample(pid: int) -> tuple[float, float]:
    """(CPU seconds so far, RSS MiB) of a process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    rss_kb = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                  if line.startswith("VmRSS:"))
    return cpu, rss_kb / 1024.0


def soak(stack: Stack, robot, minutes: float, log_path: Path, browser: bool) -> dict:
    view, url = start_view(stack, log_path)
    page = None
    if browser:
        from palro_svc.viewer.browser import HeadlessPage

        page = HeadlessPage(url)
    samples = []
    try:
        with Mover(robot):
            t0 = time.monotonic()
            c0, _ = proc_sample(view.pid)
            while time.monotonic() - t0 < minutes * 60:
                time.sleep(5.0)
                cpu, rss = proc_sample(view.pid)
                samples.append((time.monotonic() - t0, cpu, rss))
            if page is not None:
                page.save(log_path.with_suffix(".png"))
    finally:
        if page is not None:
            page.close()
        stop_view(view)
    t = np.array([x[0] for x in samples])
    cpu = np.array([x[1] for x in samples])
    rss = np.array([x[2] for x in samples])
    cpu_pct = np.diff(np.concatenate([[c0], cpu])) / np.diff(np.concatenate([[0.0], t])) * 100
    rates = [float(x) for x in re.findall(r"drew ([\d.]+) robot poses/s", log_path.read_text())]
    half = len(rss) // 2
    slope = float(np.polyfit(t[half:] / 60, rss[half:], 1)[0]) if len(rss) > 4 else float("nan")
    return {"minutes": minutes, "browser": browser, "cpu_pct_mean": float(cpu_pct.mean()),
            "cpu_pct_p95": float(np.percentile(cpu_pct, 95)), "rss_start_mib": float(rss[0]),
            "rss_end_mib": float(rss[-1]), "rss_max_mib": float(rss.max()), "rss_slope_mib_per_min": slope,
            "draw_rates_hz": rates}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--soak-minutes", type=float, default=10.0)
    ap.add_argument("--browser", action="store_true", help="a headless chromium watches the page during the soak")
    args = ap.parse_args()
    from palro_svc import bus
    from palro_svc.robot.client import RobotClient

    load0 = os.getloadavg()[0]
    import tempfile

    logs = Path(tempfile.mkdtemp(prefix="palro-bench-viewer-"))  # the viewers' logs, named at the end
    per = {"off": [], "on": []}
    with Stack() as stack:
        stack.start("sim", "--robot", "r1")
        with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1", "bench") as robot:
            deadline = time.monotonic() + 60
            while not any(k.endswith("/r1/alive/sim") for k in bus.alive_keys(s)) and time.monotonic() < deadline:
                time.sleep(0.2)
            robot.model(timeout=10.0)
            robot.wait_state(10)
            order = ["off", "on", "on", "off"] * ((args.rounds + 3) // 4)
            for k, which in enumerate(order[:args.rounds]):
                view = start_view(stack, logs / f"round{k}.log")[0] if which == "on" else None
                time.sleep(3.0)  # past the viewer's start (imports, the URDF): its steady state is measured
                try:
                    r = one_round(s, robot, args.seconds)
                finally:
                    if view is not None:
                        stop_view(view)
                per[which].append(r)
                print(f"round {k + 1} ({which}): state {r['rate']:.1f} Hz, latency p50 {r['p50']:.0f} µs, "
                      f"p99 {r['p99']:.0f} µs", flush=True)
            sk = soak(stack, robot, args.soak_minutes, logs / "soak.log", args.browser)
    load1 = os.getloadavg()[0]
    agg = {w: {k: spread([r[k] for r in per[w]]) for k in ("rate", "p50", "p99")} for w in per}
    change = {k: (agg["on"][k]["median"] / agg["off"][k]["median"] - 1) * 100 for k in ("rate", "p50", "p99")}
    rates = sk["draw_rates_hz"]
    lat = agg["off"]["p50"], agg["on"]["p50"]
    overlap = ("The latency p50 ranges with and without the viewer overlap: the difference of the medians is "
               "within the spread between rounds of the same kind on this machine.\n\n"
               if lat[0]["min"] <= lat[1]["max"] and lat[1]["min"] <= lat[0]["max"] else "")
    n = args.rounds
    table = f"""| the live view (issue 18) — median (min–max) of {n // 2} rounds each, ABBA-interleaved in one run | without viewer | with `palro view` | change | goal |
|---|---|---|---|---|
| robot state rate, a subscriber in another process (arms moving, 100 Hz targets) | {fmt(agg['off']['rate'], '{:.1f}', ' Hz')} | {fmt(agg['on']['rate'], '{:.1f}', ' Hz')} | {change['rate']:+.1f} % | ≤ 5 % |
| target → motor latency p50 | {fmt(agg['off']['p50'], '{:.0f}', ' µs')} | {fmt(agg['on']['p50'], '{:.0f}', ' µs')} | {change['p50']:+.1f} % | ≤ 5 % |
| target → motor latency p99 | {fmt(agg['off']['p99'], '{:.0f}', ' µs')} | {fmt(agg['on']['p99'], '{:.0f}', ' µs')} | {change['p99']:+.1f} % | — |

| the viewer over {sk['minutes']:g} min, robot moving{', a headless chromium watching on the same host' if sk['browser'] else ''} | measured | goal |
|---|---|---|
| robot poses drawn per second (the view's log, every 30 s) | median {np.median(rates):.1f}, min {min(rates):.1f} | ≥ 30 Hz (the cap) |
| viewer CPU, % of one core (5 s samples) | mean {sk['cpu_pct_mean']:.0f} %, p95 {sk['cpu_pct_p95']:.0f} % | — |
| viewer RSS | {sk['rss_start_mib']:.0f} MiB after 5 s, {sk['rss_end_mib']:.0f} MiB at the end (max {sk['rss_max_mib']:.0f}) | bounded |
| RSS growth over the second half | {sk['rss_slope_mib_per_min']:+.2f} MiB/min | rerun's data limit: 256 MiB (`--memory-limit`), oldest dropped |

{overlap}Load average {load0:.1f} at the start, {load1:.1f} at the end (2 cores, shared). Per-round numbers:
{', '.join(f"{w} {r['rate']:.1f} Hz/{r['p50']:.0f} µs" for w in ('off', 'on') for r in per[w])}.
"""
    write_results("viewer", {"rounds": per, "aggregate": agg, "change_pct": change, "soak": sk}, table)
    print(f"viewer logs in {logs}")


if __name__ == "__main__":
    main()
