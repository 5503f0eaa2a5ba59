"""The Dynamixel bus cycle for 20 servos (issue 26), against the wire's own limit.

    python bench/bench_dxl_bus.py [--rounds 5] [--cycles 150]

One cycle is what the dynamixel backend does each control step: one
GroupSyncRead of Present Current, Velocity and Position (address 126, 10 bytes)
and one GroupSyncWrite of Goal Position (116, 4 bytes) for servos 1..20,
through ROBOTIS' dynamixel_sdk and pyserial, on the emulated chain
(palro_sim.dynamixel_chain) run as its own process, as a USB adapter would be.
The chain delivers every status packet when it would have finished on a real
half-duplex wire, so the measured cycle can be set beside the wire's limit:

    bytes = sync read (14 + N) + N statuses (11 + L) + sync write (14 + N (1 + 4))
    limit = bytes * 10 bits / baud + N * return delay

N = 20 servos, L = 10 bytes read. The baud rates 1, 2, 3 and 4 Mbaud and the
return delays 0 (the OP3's setting) and 500 us (the factory 250) are interleaved
round by round. The host sets the baud rate on the port and the chain reads it
from the pty; the return delay is written to every servo with a sync write.
The same cycle with a Fast Sync Read (one status packet for all 20) runs at
return delay 0 beside them. Then single pings, the floor of one turnaround,
and a few cycles with one servo silent: the SDK waits for its packet timeout.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.common import machine_load, percentiles, write_results  # noqa: E402

IDS = list(range(1, 21))
BAUDS = [1_000_000, 2_000_000, 3_000_000, 4_000_000]
RETURN_DELAYS_US = [0, 500]
READ_ADDR, READ_LEN = 126, 10
N = len(IDS)
BYTES_SYNC_READ = 14 + N
BYTES_STATUS = 11 + READ_LEN
BYTES_SYNC_WRITE = 14 + N * (1 + 4)
BYTES_CYCLE = BYTES_SYNC_READ + N * BYTES_STATUS + BYTES_SYNC_WRITE
# Fast Sync Read: one status packet, header 8 + per servo ERR ID DATA CRC.
BYTES_FAST_STATUS = 8 + N * (READ_LEN + 4)
BYTES_FAST_CYCLE = BYTES_SYNC_READ + BYTES_FAST_STATUS + BYTES_SYNC_WRITE


def wire_limit_s(baud: int, return_delay_us: int, fast: bool = False) -> float:
    return (BYTES_FAST_CYCLE if fast else BYTES_CYCLE) * 10.0 / baud + N * return_delay_us * 1e-6


class Host:
    """The SDK side: a port, a sync read and a sync write for the 20 servos."""

    def __init__(self, path: str):
        import dynamixel_sdk as sdk

        self.sdk = sdk
        self.port = sdk.PortHandler(path)
        assert self.port.openPort(), path
        self.ph = sdk.PacketHandler(2.0)
        self.read = sdk.GroupSyncRead(self.port, self.ph, READ_ADDR, READ_LEN)
        self.write = sdk.GroupSyncWrite(self.port, self.ph, 116, 4)
        for i in IDS:
            self.read.addParam(i)
            self.write.addParam(i, (2048).to_bytes(4, "little"))

    def result_name(self, result: int) -> str:
        names = {getattr(self.sdk, n): n for n in dir(self.sdk) if n.startswith("COMM_")}
        return names.get(result, str(result))

    def set_return_delay(self, us: int, check=(IDS[0], IDS[-1])):
        g = self.sdk.GroupSyncWrite(self.port, self.ph, 9, 1)
        for i in IDS:
            g.addParam(i, [us // 2])
        for i in check:
            # A loaded machine can make the SDK time out now and then: read
            # until an answer comes, then it must be the value written.
            for _ in range(10):
                assert g.txPacket() == self.sdk.COMM_SUCCESS
                value, result, _ = self.ph.read1ByteTxRx(self.port, i, 9)
                if result == self.sdk.COMM_SUCCESS:
                    break
            assert (value, result) == (us // 2, self.sdk.COMM_SUCCESS), (i, value, result)

    def cycle(self, k: int, fast: bool = False) -> tuple[float, float, int]:
        """One read + one write; (read s, write s, SDK result of the read)."""
        t0 = time.perf_counter()
        result = self.read.fastSyncRead() if fast else self.read.txRxPacket()
        t1 = time.perf_counter()
        goal = 2048 + (k % 64)  # a goal that changes, as a trajectory's would
        for i in IDS:
            self.write.changeParam(i, goal.to_bytes(4, "little"))
        self.write.txPacket()
        return t1 - t0, time.perf_counter() - t1, result


def ping_times(host: Host, baud: int, n: int) -> tuple[list[float], int]:
    """Round trips of successful pings to servo 1 (return delay 0: 10 bytes out,
    14 back), and how many failed."""
    assert host.port.setBaudRate(baud)
    out, failed = [], 0
    for _ in range(n):
        t0 = time.perf_counter()
        _, result, _ = host.ph.ping(host.port, IDS[0])
        if result == host.sdk.COMM_SUCCESS:
            out.append(time.perf_counter() - t0)
        else:
            failed += 1
    return out, failed


def run_config(host: Host, baud: int, rd_us: int, fast: bool, cycles: int, check=(IDS[0], IDS[-1])) -> dict:
    assert host.port.setBaudRate(baud)
    host.set_return_delay(rd_us, check)
    for k in range(10):  # warm up the port and the caches
        host.cycle(k, fast)
    reads, writes, results = [], [], Counter()
    for k in range(cycles):
        r, w, result = host.cycle(k, fast)
        reads.append(r)
        writes.append(w)
        if result != host.sdk.COMM_SUCCESS:
            results[host.result_name(result)] += 1
    return {"read": reads, "write": writes, "failed": sum(results.values()), "results": dict(results)}


def chain_stats(proc: subprocess.Popen) -> dict:
    proc.stdin.write("stats\n")
    proc.stdin.flush()
    return json.loads(proc.stdout.readline())


def lateness(before: dict, after: dict) -> tuple[float, int, int]:
    """Mean lateness (s) of the chain's status packets between two snapshots, packets over 1 ms, packets."""
    n = after["status_sent"] - before["status_sent"]
    late = (after["late_sum_s"] - before["late_sum_s"]) / n if n else float("nan")
    return late, after["late_over_1ms"] - before["late_over_1ms"], n


def command(proc: subprocess.Popen, line: str):
    proc.stdin.write(line + "\n")
    proc.stdin.flush()
    assert proc.stdout.readline().strip() == "ok", line


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds over every configuration")
    ap.add_argument("--cycles", type=int, default=150, help="cycles per configuration and round")
    ap.add_argument("--pings", type=int, default=100, help="single pings per baud rate and round")
    ap.add_argument("--silent-cycles", type=int, default=10, help="cycles with servo 20 silent, per baud rate")
    args = ap.parse_args()

    load0 = os.getloadavg()[0]
    configs = [(b, rd, False) for rd in RETURN_DELAYS_US for b in BAUDS] + [(b, 0, True) for b in BAUDS]
    samples = {c: {"read": [], "write": [], "failed": 0, "results": Counter(), "round_medians": [],
                   "late_sum": 0.0, "late_over_1ms": 0, "status_n": 0} for c in configs}
    silent, pings, ping_failed = {}, {b: [] for b in BAUDS}, Counter()
    with tempfile.TemporaryDirectory() as d:
        link = str(Path(d) / "ttyDXL")
        proc = subprocess.Popen([sys.executable, "-m", "palro_sim.dynamixel_chain", "--link", link, "--ids", "1-20"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == link
            host = Host(link)
            for rnd in range(args.rounds):
                # Rotate the order each round so that no configuration always runs first.
                order = configs[rnd % len(configs):] + configs[:rnd % len(configs)]
                for c in order:
                    before = chain_stats(proc)
                    got = run_config(host, *c, args.cycles)
                    late, over, n = lateness(before, chain_stats(proc))
                    s = samples[c]
                    s["read"] += got["read"]
                    s["write"] += got["write"]
                    s["failed"] += got["failed"]
                    s["results"].update(got["results"])
                    s["late_sum"] += late * n
                    s["late_over_1ms"] += over
                    s["status_n"] += n
                    s["round_medians"].append(float(np.median(np.add(got["read"], got["write"]))))
                host.set_return_delay(0)
                for b in BAUDS:
                    ts, bad = ping_times(host, b, args.pings)
                    pings[b] += ts
                    ping_failed[b] += bad
                print(f"round {rnd + 1}/{args.rounds} done", flush=True)
            command(proc, "silence 20")
            for b in (BAUDS[0], BAUDS[-1]):
                got = run_config(host, b, 0, False, args.silent_cycles, check=(IDS[0],))
                silent[b] = {"cycle": np.add(got["read"], got["write"]).tolist(), "failed": got["failed"]}
            command(proc, "heal 20")
            host.port.closePort()
        finally:
            proc.terminate()
            _, err = proc.communicate(timeout=10)
    final_stats = json.loads(err.strip().splitlines()[-1]) if err.strip() else {}
    load1 = os.getloadavg()[0]

    rows, out = [], {"configs": [], "silent": {}, "chain_stats": final_stats,
                     "bytes": {"sync_read": BYTES_SYNC_READ, "status": BYTES_STATUS, "sync_write": BYTES_SYNC_WRITE,
                               "cycle": BYTES_CYCLE, "fast_status": BYTES_FAST_STATUS,
                               "fast_cycle": BYTES_FAST_CYCLE},
                     "rounds": args.rounds, "cycles": args.cycles, "load": [load0, load1],
                     "sdk": importlib.metadata.version("dynamixel-sdk")}
    for (b, rd, fast), s in samples.items():
        cyc = np.add(s["read"], s["write"])
        limit = wire_limit_s(b, rd, fast)
        pc, pr, pw = percentiles(cyc), percentiles(s["read"]), percentiles(s["write"])
        entry = {"baud": b, "return_delay_us": rd, "read": "fast sync read" if fast else "sync read",
                 "wire_limit_ms": limit * 1e3, "cycle_ms": _ms(pc),
                 "read_ms": _ms(pr), "write_ms": _ms(pw), "failed": s["failed"], "failures": dict(s["results"]),
                 "chain_late_mean_us": s["late_sum"] / s["status_n"] * 1e6 if s["status_n"] else float("nan"),
                 "chain_late_over_1ms": s["late_over_1ms"], "chain_status_packets": s["status_n"],
                 "round_medians_ms": [m * 1e3 for m in s["round_medians"]],
                 "max_rate_hz_p50": 1.0 / pc["p50"], "max_rate_hz_p99": 1.0 / pc["p99"],
                 "wire_rate_hz": 1.0 / limit}
        out["configs"].append(entry)
        rm = entry["round_medians_ms"]
        rows.append(f"| {b / 1e6:.0f} Mbaud | {rd} µs | {'fast' if fast else 'sync'} | {limit * 1e3:.2f} ms ({1 / limit:.0f} Hz) | "
                    f"{pc['p50'] * 1e3:.2f} ms ({min(rm):.2f}–{max(rm):.2f}) | {pc['p99'] * 1e3:.2f} ms | "
                    f"{pr['p50'] * 1e3:.2f} / {pw['p50'] * 1e3:.2f} ms | "
                    f"{(pc['p50'] - limit) * 1e3:.2f} ms | {entry['chain_late_mean_us']:.0f} µs | "
                    f"{1 / pc['p50']:.0f} Hz ({1 / pc['p99']:.0f} Hz) | {_failures(s['results'])} |")
    ping_rows = []
    for b, ts in pings.items():
        p = percentiles(ts)
        wire = (10 + 14) * 10 / b
        out.setdefault("ping", {})[str(b)] = {"rtt_ms": _ms(p), "wire_ms": wire * 1e3, "failed": ping_failed[b]}
        ping_rows.append(f"| {b / 1e6:.0f} Mbaud | {wire * 1e6:.0f} µs | {p['p50'] * 1e6:.0f} µs | "
                         f"{p['p99'] * 1e6:.0f} µs | {ping_failed[b]} |")
    for b, s in silent.items():
        p = percentiles(s["cycle"])
        out["silent"][str(b)] = {"cycle_ms": _ms(p), "failed": s["failed"], "n": len(s["cycle"])}

    n_total = args.rounds * args.cycles
    costs = out["cpu_costs_ms"] = cpu_costs()
    fs = final_stats
    sl = {b: out["silent"].get(str(b), {}).get("cycle_ms", {}).get("p50", float("nan")) for b in (BAUDS[0], BAUDS[-1])}
    md = f"""# Dynamixel bus cycle, 20 servos (issue 26)

`python bench/bench_dxl_bus.py --rounds {args.rounds} --cycles {args.cycles}`, run at `nice -n 5` on
{machine_load(load0, load1)}.
One cycle = one GroupSyncRead of address 126, 10 bytes (Present Current, Velocity, Position) + one
GroupSyncWrite of Goal Position (116, 4 bytes), servos 1..20, through dynamixel_sdk {out['sdk']} and pyserial on
the emulated chain (`python -m palro_sim.dynamixel_chain`, its own process), which delivers each status packet
when it would have finished on the wire. {n_total} cycles per row, in {args.rounds} interleaved rounds (rotated
order); the round medians give the spread.

Wire limit = bytes × 10 bits / baud + 20 × return delay, with bytes = sync read {BYTES_SYNC_READ}
(14 + 20 ids) + 20 statuses × {BYTES_STATUS} (11 + 10 data) + sync write {BYTES_SYNC_WRITE} (14 + 20 × 5)
= **{BYTES_CYCLE} bytes** per cycle (byte stuffing would add a byte wherever FF FF FD occurs; none here).
The "fast" rows use Fast Sync Read (0x8A, `GroupSyncRead.fastSyncRead`): one status packet of
{BYTES_FAST_STATUS} bytes (8 + 20 × (1 error + 1 id + 10 data + 2 CRC)) instead of 20 × {BYTES_STATUS},
**{BYTES_FAST_CYCLE} bytes** per cycle; X-series firmware has it from version 46 (the emulated servos say 48).
The highest control rate is 1 / cycle: the wire's in the limit column, the measured one at p50 and p99.

| baud | return delay | read | wire limit (rate) | cycle p50 (round medians) | cycle p99 | read / write p50 | p50 − limit | chain late (mean) | highest rate p50 (p99) | failed reads |
|---|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

"chain late" is how long after its wire-time due the emulator actually wrote a status packet (its own
error, mostly waiting for a core); "failed reads" are GroupSyncRead results other than success, by kind.

## What the rest of a cycle is

"p50 − limit", measured apart on the same machine: the SDK's Python CRC over the cycle's {BYTES_CYCLE} bytes
(byte by byte, as it builds and checks every packet) costs {costs['sdk_crc']:.2f} ms; the emulator's handling
of one 20-servo sync read costs {costs['chain_sync_read']:.2f} ms and of one sync write
{costs['chain_sync_write']:.2f} ms. The SDK busy-polls pyserial for the whole read, keeping a core busy, so
on a busy machine the emulator process waits for a core ("chain late"). The SDK's LATENCY_TIMER (16 ms)
only enters its timeouts: it costs nothing while every servo answers. The host does not wait for its Sync
Write to leave the wire (nobody answers it), so the cycle's "write" column is the SDK's own time, and the
write's wire time is paid by the next Sync Read, whose instruction goes out after it (the bus is half duplex).

## One ping

10 bytes out, 14 back, return delay 0: the floor of one turnaround through the SDK, pyserial, the pty and
the emulator process ({args.rounds} × {args.pings} per row).

| baud | wire | round trip p50 | p99 | failed |
|---|---|---|---|---|
{chr(10).join(ping_rows)}

## A silent servo

Servo 20 never answers (return delay 0): cycle p50 {sl[BAUDS[0]]:.1f} ms at 1 Mbaud, {sl[BAUDS[-1]]:.1f} ms at
4 Mbaud. The SDK's packet timeout dominates, (11 + 10) × 20 bytes × byte time + 2 × LATENCY_TIMER + 2 ms
≈ 38 ms at 1 Mbaud and 35 ms at 4 Mbaud, on every cycle until the backend stops asking that servo.

## Not measured here

The whole run sent {fs.get('status_sent', 0)} status packets, {fs.get('late_mean_s', float('nan')) * 1e6:.0f} µs
late on average (max {fs.get('late_max_s', float('nan')) * 1e3:.1f} ms, {fs.get('late_over_1ms', 0)} over 1 ms).
A USB serial adapter's own latency is not emulated: an FTDI-based one (the U2D2) holds received bytes for up
to its latency timer, 16 ms by default and 1 ms when set low, so on hardware each turnaround can cost up to
that much more than here.
"""
    write_results("dxl_bus", out, md)


def cpu_costs(reps: int = 200) -> dict:
    """ms per cycle of the pieces that are not the wire, timed in this process."""
    import dynamixel_sdk as sdk

    from palro_sim.dynamixel_bus import ServoBus
    from palro_sim.dynamixel_protocol import Framer, Inst, encode
    from palro_sim.dynamixel_servo import ServoSpec

    ph = sdk.PacketHandler(2.0)
    buf = [0x5A] * BYTES_CYCLE
    t0 = time.perf_counter()
    for _ in range(reps):
        ph.updateCRC(0, buf, BYTES_CYCLE)
    crc = (time.perf_counter() - t0) / reps
    bus = ServoBus([ServoSpec(id=i) for i in IDS], time.monotonic(), 0.05)  # the chain's packet handling alone
    read = Framer().feed(encode(0xFE, Inst.SYNC_READ, bytes([READ_ADDR, 0, READ_LEN, 0, *IDS])))[0]
    write = Framer().feed(encode(0xFE, Inst.SYNC_WRITE, bytes([116, 0, 4, 0]) + b"".join(
        bytes([i]) + (2048).to_bytes(4, "little") for i in IDS)))[0]
    out = {"sdk_crc": crc * 1e3}
    for name, pkt in (("chain_sync_read", read), ("chain_sync_write", write)):
        t0 = time.perf_counter()
        for _ in range(reps):
            bus.out.clear()
            bus.serve(pkt, time.monotonic(), 1_000_000)
        out[name] = (time.perf_counter() - t0) / reps * 1e3
    return out


def _failures(results: Counter) -> str:
    return ", ".join(f"{n} × {what}" for what, n in results.items()) or "0"


def _ms(p: dict) -> dict:
    return {k: (v * 1e3 if k != "n" else v) for k, v in p.items()}


if __name__ == "__main__":
    main()
