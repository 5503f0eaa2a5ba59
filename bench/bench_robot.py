"""Robot-on-the-bus benchmarks (issues 2 and 13): real-time factor, latency, jitter.

    python bench/bench_robot.py [--rounds 5] [--seconds 5]

Every figure is measured in `--rounds` interleaved rounds within one run and
reported as the median with its spread (min–max over the rounds), so that
one disturbed stretch on a shared machine neither makes nor breaks a goal:

- Real-time factor of the emulator headless: 240 Hz physics, all 20 joints
  commanded through the SafetyFilter every step, states read at 100 Hz; and
  of the whole `palro sim` process run unpaced (`--speed 0`), from its status.
- Target-to-motor latency: JointTarget publish → the emulator applying it
  (its status reports the age of the targets applied since follow was
  entered, so each round enters follow afresh), alternating round by round with a raw zenoh-python
  one-way publish → callback between two other processes through the same
  router, same QoS, payload size and rate.
- Jitter of the 100 Hz state stream as seen by a subscriber in another process.

The real-time factor goal (≥ 10×) lives here, not in the test suite: a
loaded 2-core machine must not fail the tests on a wall-clock speed.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.common import Stack, percentiles, write_results  # noqa: E402

TARGETS_PER_ROUND = 500  # the robot's statistics restart when follow is entered
TARGET_RATE_HZ = 100.0


def spread(values) -> dict:
    """Median and range of per-round figures."""
    a = np.asarray([v for v in values if v == v], dtype=float)
    if not a.size:
        return {"median": float("nan"), "min": float("nan"), "max": float("nan"), "rounds": []}
    return {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()),
            "rounds": [float(v) for v in values]}


def fmt(s: dict, f: str = "{:.2f}", unit: str = "") -> str:
    return f"{f.format(s['median'])}{unit} ({f.format(s['min'])}–{f.format(s['max'])})"



def emulator_rtf(seconds: float) -> float:
    from palro_svc.robot.safety import SafetyFilter
    from palro_sim.humanoid import load_model
    from palro_sim.pybullet_backend import PyBulletBackend

    model = load_model()
    backend = PyBulletBackend(model)
    f = SafetyFilter(model.lower, model.upper, model.max_velocity)
    f.reset(model.home)
    dt = backend.physics_dt
    steps = int(seconds / dt)
    amp = np.zeros(model.n)
    amp[2:8] = 0.3  # arms swing; the legs hold the stance
    t0 = time.perf_counter()
    for i in range(steps):
        f.set_goal(model.home + amp * math.sin(2 * math.pi * 1.0 * i * dt))
        backend.command(f.step(dt))
        backend.advance(dt)
        if i % 24 in (0, 10):  # ~100 Hz of reads
            backend.read()
    wall = time.perf_counter() - t0
    backend.close()
    return seconds / wall


def node_rtf(stack: Stack, seconds: float) -> float:
    from palro.v1 import robot_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys

    with bus.open_session(stack.bus_config()) as s:
        seen = []
        sub = bus.subscribe(s, RobotKeys("r1").status, robot_pb2.RobotStatus,
                            lambda m: seen.append(m.realtime_factor))
        p = stack.start("sim", "--speed", "0", "--duration", str(seconds * 10), "--robot", "r1")
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds + 5 and len(seen) < 20:
            time.sleep(0.1)
        sub.undeclare()
        p.send_signal(2)
        p.wait(10)
    vals = [v for v in seen[3:] if v > 0]
    return float(np.median(vals)) if vals else float("nan")


def _status(s, robot: str, timeout: float = 3.0):
    from palro.v1 import robot_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys

    st, sub = bus.subscribe_latest(s, RobotKeys(robot).status, robot_pb2.RobotStatus)
    try:
        st.take()
        return st.wait(timeout)
    finally:
        sub.undeclare()


def palro_round(s, robot, seconds_jitter: float) -> tuple[float, float, dict]:
    """One round on the emulator: state jitter (robot in hold), then
    TARGETS_PER_ROUND targets at TARGET_RATE_HZ in a fresh follow session;
    returns (latency p50 µs, p99 µs, jitter)."""
    from palro_svc.bus.keys import RobotKeys

    arrivals = []
    sub = s.declare_subscriber(RobotKeys("r1").state, lambda _s: arrivals.append(time.monotonic_ns()))
    time.sleep(seconds_jitter)
    sub.undeclare()
    gaps_ms = np.diff(np.array(arrivals)) / 1e6
    jitter = percentiles(np.abs(gaps_ms - 10.0), (50, 99))
    jitter["received"], jitter["expected"] = len(arrivals), int(seconds_jitter * 100)
    robot.mode("follow")
    pose = np.array(robot.wait_state().position)
    t0 = time.monotonic()
    for i in range(TARGETS_PER_ROUND):
        while time.monotonic() < t0 + i / TARGET_RATE_HZ:
            time.sleep(0.0002)
        pose[2] = -0.3 + 0.2 * math.sin(i / 50.0)
        robot.send_target(pose)
    time.sleep(0.3)
    status = _status(s, "r1")
    robot.mode("hold")
    return status.target_latency_p50_us, status.target_latency_p99_us, jitter


def raw_round(stack: Stack) -> dict:
    n = TARGETS_PER_ROUND
    sub_p = stack.python("bench/raw_ping.py", "sub", stack.endpoint, str(n), stdout=subprocess.PIPE, text=True)
    assert sub_p.stdout.readline().strip() == "ready"
    time.sleep(0.5)
    pub_p = stack.python("bench/raw_ping.py", "pub", stack.endpoint, str(n), str(TARGET_RATE_HZ))
    pub_p.wait(n / TARGET_RATE_HZ + 30)
    out, _ = sub_p.communicate(timeout=60)
    return percentiles([float(x) for x in out.split()])


def rounds(stack: Stack, n_rounds: int, seconds: float) -> dict:
    from palro_svc import bus
    from palro_svc.robot.client import RobotClient

    stack.start("sim", "--robot", "r1")
    per = {"palro_p50": [], "palro_p99": [], "raw_p50": [], "raw_p99": [], "ratio_p50": [],
           "jitter_p50": [], "jitter_p99": [], "jitter_max": [], "states": []}
    with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1", "bench") as robot:
        deadline = time.monotonic() + 30
        while True:
            try:
                robot.model(timeout=1.0)
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
        robot.wait_state(10)
        for k in range(n_rounds):
            # Alternate which goes first, so a trend over the run hits both alike.
            if k % 2:
                raw = raw_round(stack)
                p50, p99, jit = palro_round(s, robot, seconds)
            else:
                p50, p99, jit = palro_round(s, robot, seconds)
                raw = raw_round(stack)
            per["palro_p50"].append(p50)
            per["palro_p99"].append(p99)
            per["raw_p50"].append(raw["p50"])
            per["raw_p99"].append(raw["p99"])
            per["ratio_p50"].append(p50 / raw["p50"])
            per["jitter_p50"].append(jit["p50"])
            per["jitter_p99"].append(jit["p99"])
            per["jitter_max"].append(jit["max"])
            per["states"].append(f"{jit['received']}/{jit['expected']}")
            print(f"round {k + 1}: palro p50 {p50:.0f} µs, raw p50 {raw['p50']:.0f} µs, "
                  f"ratio {p50 / raw['p50']:.2f}, jitter p99 {jit['p99']:.2f} ms", flush=True)
    return per


def main() -> None:
    import os

    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=5.0, help="per round: jitter window and RTF stretch")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    rtf = spread([emulator_rtf(args.seconds) for _ in range(args.rounds)])
    with Stack() as stack:
        rtf_node = spread([node_rtf(stack, args.seconds) for _ in range(min(args.rounds, 3))])
        per = rounds(stack, args.rounds, args.seconds)
    load1 = os.getloadavg()[0]
    s = {k: spread(v) for k, v in per.items() if k != "states"}
    data = {"rounds": args.rounds, "targets_per_round": TARGETS_PER_ROUND, "target_rate_hz": TARGET_RATE_HZ,
            "load_average": [load0, load1], "emulator_rtf": rtf, "sim_process_rtf": rtf_node, **s,
            "states_received_expected": per["states"]}
    md = f"""| robot on the bus (issues 2, 13) — median (min–max) of {args.rounds} interleaved rounds | measured | goal |
|---|---|---|
| emulator real-time factor, 240 Hz physics, 20 joints in follow (core loop) | {fmt(rtf, '{:.1f}', '×')} | ≥ 10× |
| `palro sim --speed 0` real-time factor (whole process, publishing states) | {fmt(rtf_node, '{:.1f}', '×')} | — |
| target → motor latency p50 ({TARGETS_PER_ROUND} targets at {TARGET_RATE_HZ:.0f} Hz per round) | {fmt(s['palro_p50'], '{:.0f}', ' µs')} | p50 ≤ 1.5× raw |
| target → motor latency p99 | {fmt(s['palro_p99'], '{:.0f}', ' µs')} | — |
| raw zenoh one-way latency p50 (same router, rounds interleaved) | {fmt(s['raw_p50'], '{:.0f}', ' µs')} | — |
| raw zenoh one-way latency p99 | {fmt(s['raw_p99'], '{:.0f}', ' µs')} | — |
| latency ratio p50 (palro / raw, per round) | {fmt(s['ratio_p50'])} | ≤ 1.5 |
| 100 Hz state stream jitter p99 (subscriber in another process) | {fmt(s['jitter_p99'], '{:.2f}', ' ms')} | p99 ≤ 2 ms |
| 100 Hz state stream jitter p50 / max | {fmt(s['jitter_p50'], '{:.3f}', ' ms')} / {fmt(s['jitter_max'], '{:.1f}', ' ms')} | — |
| states received / expected per round | {', '.join(per['states'])} | — |

Load average {load0:.1f} at the start, {load1:.1f} at the end (2 cores, shared).
"""
    write_results("robot", data, md)


if __name__ == "__main__":
    main()
