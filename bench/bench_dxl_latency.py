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
range. The load average is recorded: on a shared machine, waits for a core show.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.common import Stack, machine_load, percentiles, write_results  # noqa: E402

JOINT = "l_shoulder_pitch"
RATE_HZ = 100.0
RAMP_FROM, RAMP_STEP = -2.6, 0.004   # rad; 500 targets end at -0.6, inside [-3.1, 1.0]
# A target whose goal write is not seen within this is counted as unmatched, not as a latency.
MATCH_WINDOW_S = 1.0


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
        # A monotone ramp, 0.004 rad (2.6 ticks) a target, 0.4 rad/s: each target is a new goal tick, never
        # revisited, and far under the velocity limit, so the filter passes it on at once.
        pose[i] = RAMP_FROM + RAMP_STEP * k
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

        def write(servo, address, data, *rest):
            err = original(servo, address, data, *rest)
            if address == 116 and servo.get("ID") == rec.sid and not err:
                # The chain advances a servo to the instruction's end on the
                # emulated wire before it serves it: that is when the goal took.
                t = rest[0] if rest else servo.t
                rec.log.append((t, int.from_bytes(bytes(data[:4]), "little", signed=True)))
            return err

        dynamixel_servo.EmulatedServo.write = write


def goal_latencies(sent, goals, to_ticks) -> list[float]:
    """For each target: the first goal write at its ticks after it was sent, µs."""
    out = []
    times = np.array([t for t, _ in goals])
    ticks = np.array([g for _, g in goals])
    for t_send, value in sent:
        want = to_ticks(value)
        # The ramp rises: the first goal at or past this target's tick after it was sent (a later
        # target may carry it there first, when two arrive within one write).
        idx = np.flatnonzero((times >= t_send) & (times < t_send + MATCH_WINDOW_S) & (ticks >= want))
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
    ap.add_argument("--control-hz", type=float, nargs="+", default=[50.0, 100.0],
                    help="the dynamixel robot's control rates, one robot process each in turn")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    model = load_model()
    servo = jm.load(jm.SHIPPED, model).joints[model.index(JOINT)]
    recorder = GoalRecorder(servo.id)
    keys = ("emu_p50", "emu_p99", "dxl_apply_p50", "dxl_apply_p99", "dxl_goal_p50", "dxl_goal_p99", "dxl_goal_n")
    per = {hz: {k: [] for k in keys} for hz in args.control_hz}
    with EmulatedChain([ServoSpec(id=i, return_delay_us=0) for i in range(1, 21)]) as chain, Stack() as stack:
        stack.start("sim", "--robot", "r1")
        with bus.open_session(stack.bus_config()) as s, RobotClient(s, "r1", "bench") as emu:
            _wait_robot(emu)

            def status_of(robot_id):
                from palro.v1 import robot_pb2
                from palro_svc.bus.keys import RobotKeys

                st, sub = bus.subscribe_latest(s, RobotKeys(robot_id).status, robot_pb2.RobotStatus)
                try:
                    st.take()
                    return st.wait(3.0)
                finally:
                    sub.undeclare()

            for hz in args.control_hz:
                row = per[hz]
                # The dynamixel robot under its own id on the same router, one control rate at a time.
                proc = stack.start("sim", "--robot", "d1", "--backend", "dynamixel", "-O", f"port={chain.path}",
                                   "-O", f"baud={args.baud}", "--physics-hz", str(hz), "--state-hz", str(min(hz, 100.0)),
                                   "--rt-priority", "0")
                with RobotClient(s, "d1", "bench") as dxl:
                    _wait_robot(dxl)

                    def emu_round():
                        send_round(s, emu, args.targets)
                        st = status_of("r1")
                        emu.mode("hold")
                        row["emu_p50"].append(st.target_latency_p50_us)
                        row["emu_p99"].append(st.target_latency_p99_us)

                    def dxl_round():
                        recorder.log.clear()
                        sent = send_round(s, dxl, args.targets)
                        st = status_of("d1")
                        dxl.mode("hold")
                        lat = goal_latencies(sent, list(recorder.log), servo.to_ticks)
                        p = percentiles(lat) if lat else {"p50": float("nan"), "p99": float("nan"), "n": 0}
                        row["dxl_apply_p50"].append(st.target_latency_p50_us)
                        row["dxl_apply_p99"].append(st.target_latency_p99_us)
                        row["dxl_goal_p50"].append(p["p50"])
                        row["dxl_goal_p99"].append(p["p99"])
                        row["dxl_goal_n"].append(p["n"])

                    for k in range(args.rounds):
                        for fn in ((emu_round, dxl_round) if k % 2 == 0 else (dxl_round, emu_round)):
                            fn()
                        print(f"{hz:.0f} Hz round {k + 1}: emulator applied p50 {row['emu_p50'][-1]:.0f} µs; "
                              f"dynamixel applied p50 {row['dxl_apply_p50'][-1]:.0f} µs, in the servo p50 "
                              f"{row['dxl_goal_p50'][-1]:.0f} µs p99 {row['dxl_goal_p99'][-1]:.0f} µs "
                              f"({row['dxl_goal_n'][-1]}/{args.targets} matched)", flush=True)
                proc.send_signal(2)
                proc.wait(20)
        chain_late = chain.stats.late_max_s if hasattr(chain.stats, "late_max_s") else float("nan")
    load1 = os.getloadavg()[0]

    def cell(hz, key):
        a = np.asarray(per[hz][key], dtype=float)
        return f"{np.nanmedian(a):.0f} µs ({np.nanmin(a):.0f}–{np.nanmax(a):.0f})"

    rows = []
    for hz in args.control_hz:
        rows.append(f"| {hz:.0f} Hz | emulator: target → applied by the node (RobotStatus) | {cell(hz, 'emu_p50')} | "
                    f"{cell(hz, 'emu_p99')} |")
        rows.append(f"| {hz:.0f} Hz | dynamixel: target → applied by the node (RobotStatus) | "
                    f"{cell(hz, 'dxl_apply_p50')} | {cell(hz, 'dxl_apply_p99')} |")
        rows.append(f"| {hz:.0f} Hz | dynamixel: target → the servo's Goal Position (end of the Sync Write on the "
                    f"emulated wire) | {cell(hz, 'dxl_goal_p50')} | {cell(hz, 'dxl_goal_p99')} |")
    matched = "; ".join(f"{hz:.0f} Hz: {', '.join(str(n) for n in per[hz]['dxl_goal_n'])}" for hz in args.control_hz)
    rates = " and ".join(f"{hz:.0f}" for hz in args.control_hz)
    table = f"""# Target → goal-position latency: the dynamixel backend on the emulated chain, beside the emulator

`python bench/bench_dxl_latency.py --rounds {args.rounds} --targets {args.targets} --baud {args.baud}` (at `nice -n 5`).
{args.targets} JointTargets at {RATE_HZ:.0f} Hz per round on {JOINT} (a rising ramp, 0.4 rad/s, under its
velocity limit), to the PyBullet emulator (`palro sim`) and to `palro sim --backend dynamixel` (control at
{rates} Hz, `--physics-hz`, states at the control rate up to 100 Hz) on an emulated chain of 20 XM430-W350 (OP3 ids, return delay 0) at {args.baud}
baud, rounds interleaved; median over {args.rounds} rounds (min–max). The emulator's rows are measured
beside each dynamixel rate. Run on {machine_load(load0, load1)}.

| control | | p50 | p99 |
|---|---|---|---|
{chr(10).join(rows)}

The node applies a target the moment it arrives (palro_svc/robot/node.py) and the backend writes the goal
in the same call: one Sync Write of 20 goals, {14 + 5 * 20} bytes, {(14 + 5 * 20) * 10 / args.baud * 1e6:.0f} µs on
the wire at {args.baud} baud. What the emulator does not have to wait for is the bus: the node holds one lock
for every backend call, and a control step's Sync Read of 20 servos holds it for its whole exchange (454 bytes,
{454 * 10 / args.baud * 1e3:.1f} ms on the wire; bench/results/dxl_bus.md has the cycle), so a target that arrives
during a read waits for the rest of it: up to one read's wire time, which is what the p99 rows add to the emulator's.
On a busy core a loop that falls behind takes the lock again at once, and the wait grows with it.
Targets matched to a goal write within {MATCH_WINDOW_S:g} s: {matched} of {args.targets} per round.
The emulated chain's worst lateness serving a packet: {chain_late * 1e3:.1f} ms.
"""
    write_results("dxl_latency", {"args": vars(args), "load": [load0, load1],
                                  "rounds": {f"{hz:g}": v for hz, v in per.items()}}, table)


if __name__ == "__main__":
    main()
