"""Target -> goal-position latency on the emulated Dynamixel chain, beside the emulator's (issue 26).

    python bench/bench_dxl_latency.py [--rounds 3] [--targets 500] [--baud 2000000]

Each round sends `--targets` JointTargets at 100 Hz from this process (a slow
ramp on l_shoulder_pitch, well under its velocity limit, so the SafetyFilter
passes each target on at once) to two robots in turn, each a real `palro
sim` process on a private router:

- the PyBullet emulator: the age of the targets when the node applied them,
  from its RobotStatus (target_latency_p50/p99_us), as bench/bench_robot.py
  measures it;
- the dynamixel backend on an emulated chain of 20 XM430-W350 (return delay
  0, OP3 ids) in this process: the same status figure, and the time from the
  target's publication until the servo's Goal Position register held it —
  the moment the Sync Write carrying it ended on the emulated wire (10 bits
  a byte at the port's baud rate), recorded inside the chain, on the same
  monotonic clock as the send.

Rounds alternate which robot goes first; medians over the rounds, with their
range. The machine is shared with other work (its load average is recorded).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.common import Stack, percentiles, write_results  # noqa: E402

JOINT = "l_shoulder_pitch"
RATE_HZ = 100.0


def _wait_robot(robot, timeout=60.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            robot.model(timeout=1.0)
            return robot.wait_state(10)
        except Exception:
            if time.monotonic() > deadline:
                raise


def send_round(s, robot, n: int) -> list[tuple[float, float]]:
    """n targets at RATE_HZ, a ramp on JOINT; returns (monotonic send time, value) of each."""
    robot.mode("follow")
    pose = np.array(robot.wait_state().position)
    i = robot.model().index(JOINT)
    sent = []
    t0 = time.monotonic()
    for k in range(n):
        while time.monotonic() < t0 + k / RATE_HZ:
            time.sleep(0.0002)
        pose[i] = -0.5 + 0.4 * math.sin(k / 60.0)  # at most 0.67 rad/s: the filter passes it at once
        t = time.monotonic()
        robot.send_target(pose)
        sent.append((t, float(pose[i])))
    time.sleep(0.3)
    return sent


class GoalRecorder:
    """Every Goal Position the chain's servo `sid` takes, with the emulated
    time the instruction ended on the wire."""

    def __init__(self, sid: int):
        from palro_sim import dynamixel_servo

        self.sid = sid
        self.log: list[tuple[float, int]] = []
        self._lock = threading.Lock()
        original = dynamixel_servo.EmulatedServo.write
        rec = self

        def write(servo, address, data, t):
            err = original(servo, address, data, t)
            if address == 116 and servo.get("ID") == rec.sid and not err:
                rec.log.append((t, int.from_bytes(data[:4], "little", signed=True)))
            return err

        dynamixel_servo.EmulatedServo.write = write


def goal_latencies(sent, goals, to_ticks) -> list[float]:
    """For each target: the first goal write at its ticks after it was sent, µs."""
    out = []
    times = np.array([t for t, _ in goals])
    ticks = np.array([g for _, g in goals])
    for t_send, value in sent:
        want = to_ticks(value)
        idx = np.flatnonzero((times >= t_send) & (np.abs(ticks - want) <= 1))
        if idx.size:
            out.append((times[idx[0]] - t_send) * 1e6)
    return out


def main() -> None:
    from palro_sim.dynamixel_chain import EmulatedChain, ServoSpec
    from palro_svc import bus
    from palro_svc.robot.client import RobotClient
    from palro_svc.robot.dynamixel import joint_map as jm
    from palro_svc.robot.palro import load_model

    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--targets", type=int, default=500)
    ap.add_argument("--baud", type=int, default=2_000_000)
    ap.add_argument("--control-hz", type=float, default=100.0, help="the dynamixel robot's control rate")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    model = load_model()
    servo = jm.load(jm.SHIPPED, model).joints[model.index(JOINT)]
    recorder = GoalRecorder(servo.id)
    per = {k: [] for k in ("emu_p50", "emu_p99", "dxl_apply_p50", "dxl_apply_p99", "dxl_goal_p50", "dxl_goal_p99",
                           "dxl_goal_n")}
    with EmulatedChain([ServoSpec(id=i, return_delay_us=0) for i in range(1, 21)]) as chain, Stack() as stack:
        stack.start("sim", "--robot", "r1")
        # A second robot id for the dynamixel robot, on the same router.
        stack.start("sim", "--robot", "d1", "--backend", "dynamixel", "-O", f"port={chain.path}",
                    "-O", f"baud={args.baud}", "--physics-hz", str(args.control_hz), "--rt-priority", "0")
        with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1", "bench") as emu, \
                RobotClient(s, "d1", "bench") as dxl:
            _wait_robot(emu)
            _wait_robot(dxl)

            def status_of(robot_id):
                from palro.v1 import robot_pb2
                from palro_svc.bus.keys import RobotKeys

                st, sub = bus.subscribe_latest(s, RobotKeys(robot_id).status, robot_pb2.RobotStatus)
                try:
                    st.take()
                    return st.wait(3.0)
                finally:
                    sub.undeclare()

            def emu_round():
                send_round(s, emu, args.targets)
                st = status_of("r1")
                emu.mode("hold")
                per["emu_p50"].append(st.target_latency_p50_us)
                per["emu_p99"].append(st.target_latency_p99_us)

            def dxl_round():
                recorder.log.clear()
                sent = send_round(s, dxl, args.targets)
                st = status_of("d1")
                dxl.mode("hold")
                lat = goal_latencies(sent, list(recorder.log), servo.to_ticks)
                p = percentiles(lat) if lat else {"p50": float("nan"), "p99": float("nan"), "n": 0}
                per["dxl_apply_p50"].append(st.target_latency_p50_us)
                per["dxl_apply_p99"].append(st.target_latency_p99_us)
                per["dxl_goal_p50"].append(p["p50"])
                per["dxl_goal_p99"].append(p["p99"])
                per["dxl_goal_n"].append(p["n"])

            for k in range(args.rounds):
                for fn in ((emu_round, dxl_round) if k % 2 == 0 else (dxl_round, emu_round)):
                    fn()
                print(f"round {k + 1}: emulator applied p50 {per['emu_p50'][-1]:.0f} µs; dynamixel applied p50 "
                      f"{per['dxl_apply_p50'][-1]:.0f} µs, in the servo p50 {per['dxl_goal_p50'][-1]:.0f} µs "
                      f"p99 {per['dxl_goal_p99'][-1]:.0f} µs ({per['dxl_goal_n'][-1]}/{args.targets} matched)",
                      flush=True)
        chain_late = chain.stats.late_max_s if hasattr(chain.stats, "late_max_s") else float("nan")
    load1 = os.getloadavg()[0]

    def med(key):
        a = np.asarray(per[key], dtype=float)
        return float(np.nanmedian(a)), float(np.nanmin(a)), float(np.nanmax(a))

    def cell(key):
        m, lo, hi = med(key)
        return f"{m:.0f} µs ({lo:.0f}–{hi:.0f})"

    table = f"""# Target → goal-position latency: the dynamixel backend on the emulated chain, beside the emulator

`python bench/bench_dxl_latency.py --rounds {args.rounds} --targets {args.targets} --baud {args.baud}` (at `nice -n 5`).
{args.targets} JointTargets at {RATE_HZ:.0f} Hz per round on {JOINT} (a ramp under its velocity limit), to
the PyBullet emulator (`palro sim`) and to `palro sim --backend dynamixel` at {args.control_hz:.0f} Hz on an
emulated chain of 20 XM430-W350 (OP3 ids, return delay 0) at {args.baud} baud, rounds interleaved; median
over {args.rounds} rounds (min–max). **Shared machine**: 2 cores used by other engineers' builds and tests at
the same time (load average {load0:.1f} at start, {load1:.1f} at the end).

| | p50 | p99 |
|---|---|---|
| emulator: target → applied by the node (RobotStatus) | {cell('emu_p50')} | {cell('emu_p99')} |
| dynamixel: target → applied by the node (RobotStatus) | {cell('dxl_apply_p50')} | {cell('dxl_apply_p99')} |
| dynamixel: target → the servo's Goal Position (end of the Sync Write on the emulated wire) | {cell('dxl_goal_p50')} | {cell('dxl_goal_p99')} |

The node applies a target the moment it arrives (palro_svc/robot/node.py) and the backend writes the goal
in the same call (one Sync Write of 20 goals, {14 + 5 * 20} bytes: {(14 + 5 * 20) * 10 / args.baud * 1e6:.0f} µs
on the wire at {args.baud} baud), so the servo holds a target about one bus write after the emulator would
have applied it; the control loop's own step writes any remainder the velocity limit held back.
Targets matched to a goal write: {', '.join(str(n) for n in per['dxl_goal_n'])} of {args.targets} per round.
The emulated chain's worst lateness serving a packet: {chain_late * 1e3:.1f} ms.
"""
    write_results("dxl_latency", {"args": vars(args), "load": [load0, load1], "rounds": per}, table)


if __name__ == "__main__":
    main()
