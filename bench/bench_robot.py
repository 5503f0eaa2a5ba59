"""Robot-on-the-bus benchmarks (issue 2): real-time factor, latency, jitter.

    python bench/bench_robot.py [--seconds 10]

- Real-time factor of the emulator headless: 240 Hz physics, all 20 joints
  commanded through the SafetyFilter every step, states read at 100 Hz; and
  of the whole `palro sim` process run unpaced (`--speed 0`), from its status.
- Target-to-motor latency: JointTarget publish → the emulator applying it
  (its status reports the age of applied targets), side by side in the same
  run with a raw zenoh-python one-way publish → callback between two other
  processes through the same router, same QoS and payload size.
- Jitter of the 100 Hz state stream as seen by a subscriber in another process.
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


def emulator_rtf(seconds: float) -> float:
    from palro_svc.safety import SafetyFilter
    from sim.humanoid import load_model
    from sim.pybullet_backend import PyBulletBackend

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
    from palro_svc.keys import RobotKeys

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


def latency_and_jitter(stack: Stack, seconds: float) -> dict:
    from palro.v1 import robot_pb2
    from palro_svc import bus
    from palro_svc.keys import RobotKeys
    from palro_svc.robot_client import RobotClient

    n = int(seconds * 100)
    stack.start("sim", "--robot", "r1")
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
        # Jitter: inter-arrival times of the state stream, robot in hold.
        arrivals = []
        sub = s.declare_subscriber(RobotKeys("r1").state, lambda _s: arrivals.append(time.monotonic_ns()))
        time.sleep(seconds)
        sub.undeclare()
        gaps_ms = np.diff(np.array(arrivals)) / 1e6
        jitter = percentiles(np.abs(gaps_ms - 10.0), (50, 99))
        # Latency: stream targets at 100 Hz and read the emulator's figures.
        robot.mode("follow")
        pose = np.array(robot.wait_state().position)
        t0 = time.monotonic()
        for i in range(n):
            while time.monotonic() < t0 + i / 100.0:
                time.sleep(0.0002)
            pose[2] = -0.3 + 0.2 * math.sin(i / 50.0)
            robot.send_target(pose)
        time.sleep(0.3)
        st, ssub = bus.subscribe_latest(s, RobotKeys("r1").status, robot_pb2.RobotStatus)
        status = st.wait(3.0)
        ssub.undeclare()
        robot.mode("hold")
    # Raw zenoh one-way latency between two other processes, same router.
    sub_p = stack.python("bench/raw_ping.py", "sub", stack.endpoint, str(n), stdout=subprocess.PIPE, text=True)
    assert sub_p.stdout.readline().strip() == "ready"
    time.sleep(0.5)
    pub_p = stack.python("bench/raw_ping.py", "pub", stack.endpoint, str(n), "100")
    pub_p.wait(seconds + 30)
    out, _ = sub_p.communicate(timeout=60)
    raw = [float(x) for x in out.split()]
    return {
        "state_jitter_ms": jitter,
        "state_messages": len(arrivals),
        "state_expected": int(seconds * 100),
        "target_latency_us": {"p50": status.target_latency_p50_us, "p99": status.target_latency_p99_us,
                              "accepted": status.targets_accepted},
        "raw_zenoh_latency_us": percentiles(raw),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    rtf = emulator_rtf(args.seconds * 2)
    with Stack() as stack:
        rtf_node = node_rtf(stack, args.seconds)
        lat = latency_and_jitter(stack, args.seconds)
    ratio = lat["target_latency_us"]["p50"] / lat["raw_zenoh_latency_us"]["p50"]
    data = {"emulator_rtf": rtf, "sim_process_rtf": rtf_node, **lat, "latency_p50_ratio": ratio}
    j = lat["state_jitter_ms"]
    md = f"""| robot on the bus (issue 2) | measured | goal |
|---|---|---|
| emulator real-time factor, 240 Hz physics, 20 joints in follow (core loop) | {rtf:.1f}× | ≥ 10× |
| `palro sim --speed 0` real-time factor (whole process, publishing states) | {rtf_node:.1f}× | — |
| target → motor latency p50 / p99 | {lat['target_latency_us']['p50']:.0f} / {lat['target_latency_us']['p99']:.0f} µs | p50 ≤ 1.5× raw |
| raw zenoh one-way latency p50 / p99 (same router, same run) | {lat['raw_zenoh_latency_us']['p50']:.0f} / {lat['raw_zenoh_latency_us']['p99']:.0f} µs | — |
| latency ratio p50 (palro / raw) | {ratio:.2f} | ≤ 1.5 |
| 100 Hz state stream jitter p50 / p99 / max (subscriber in another process) | {j['p50']:.3f} / {j['p99']:.3f} / {j['max']:.2f} ms | p99 ≤ 2 ms |
| states received / expected | {lat['state_messages']} / {lat['state_expected']} | — |
"""
    write_results("robot", data, md)


if __name__ == "__main__":
    main()
