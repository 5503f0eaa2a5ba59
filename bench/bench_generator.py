"""Generator target-stream benchmark (issue 5): jitter and loss at 50, 100, 1000 Hz.

    python bench/bench_generator.py [--seconds 60] [--short-seconds 30] [--rounds 3]

A private stack (router, emulator, recorder, trainer) gets the Experiment I
choreographies as takes (tests.learn_helpers.put_choreo_takes, no real-time
recording) and a small model (`palro train ... --iterations 300`). Then, per
rate, two streams at the same time (so both see the same background load on
a shared machine), the emulator running:

- raw: a bare zenoh-python publisher in another process, same QoS as the
  joint targets (REAL_TIME, DROP, express), same payload size and the same
  absolute schedule as the generator's loop (sleep until t0 + k·period);
- palro: `palro generator --rate R` (restarted per rate) playing a sequence of
  primitives long enough for the window, stopped at its end.

Each is seen by its own instance of the same subscriber script, in another
process (`python bench/bench_generator.py --subscriber ...`), which stamps arrivals
with time.monotonic_ns() and keeps the sequence numbers. Jitter is
|inter-arrival − period|; loss is gaps in the sequence numbers, and for the
generator also received vs its status `targets_sent`.

1 kHz runs for --seconds (default 60, the goal's window); 50 and 100 Hz for
--short-seconds.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

RAW_KEY = "bench/gen_raw"
SELF = str(Path(__file__).resolve())


# -- helper processes (no palro imports: they must start fast and stay lean) --------
def _zenoh_session(endpoint: str):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def subscriber_main(endpoint: str, key: str, kind: str, out: str) -> None:
    """Record (arrival ns, seq) until stdin closes, then save them to `out` (.npy)."""
    if kind == "joint":
        from palro.v1 import robot_pb2

        msg = robot_pb2.JointTarget()

        def seq_of(payload: bytes) -> int:
            msg.ParseFromString(payload)
            return msg.seq
    else:
        def seq_of(payload: bytes) -> int:
            return struct.unpack_from("<Q", payload)[0]

    arrivals: list[int] = []
    seqs: list[int] = []

    def cb(sample):
        arrivals.append(time.monotonic_ns())
        seqs.append(seq_of(sample.payload.to_bytes()))

    with _zenoh_session(endpoint) as session:
        sub = session.declare_subscriber(key, cb)
        print("ready", flush=True)
        sys.stdin.read()  # the bench closes our stdin when the window is over
        sub.undeclare()
    np.save(out, np.array([arrivals, seqs], dtype=np.int64))


def raw_publisher_main(endpoint: str, rate: float, seconds: float) -> None:
    """A bare zenoh publisher with the generator's schedule and payload size."""
    import zenoh

    with _zenoh_session(endpoint) as session:
        pub = session.declare_publisher(RAW_KEY, priority=zenoh.Priority.REAL_TIME,
                                        congestion_control=zenoh.CongestionControl.DROP, express=True)
        pad = bytes(184)  # ~ a 20-joint JointTarget
        time.sleep(0.5)  # let the route to the subscriber settle
        period = 1.0 / rate
        n = int(seconds * rate)
        t0 = time.monotonic()
        for tick in range(1, n + 1):
            pub.put(struct.pack("<Q", tick) + pad)
            delay = t0 + tick * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:  # same re-anchoring as the generator
                t0 = time.monotonic() - tick * period
        time.sleep(0.3)
    print(n, flush=True)


# -- the bench ----------------------------------------------------------------------
def analyse(path: Path, rate: float) -> dict:
    arrivals, seqs = np.load(path)
    period_ms = 1000.0 / rate
    gaps_ms = np.diff(arrivals) / 1e6
    err = np.abs(gaps_ms - period_ms)
    uniq = np.unique(seqs)
    span = int(uniq[-1] - uniq[0] + 1) if uniq.size else 0
    return {
        "received": int(seqs.size),
        "first_seq": int(uniq[0]) if uniq.size else 0,
        "last_seq": int(uniq[-1]) if uniq.size else 0,
        "seq_missing": span - int(uniq.size),  # gaps inside the received range
        "duplicates": int(seqs.size - uniq.size),
        "out_of_order": int(np.sum(np.diff(seqs) < 0)),
        # Losses come in bursts when a process stalls: how many, how long the longest.
        "gap_events": int(np.sum(np.diff(uniq) > 1)),
        "longest_gap": int(np.max(np.diff(uniq)) - 1) if uniq.size > 1 else 0,
        "jitter_ms": {"p50": float(np.percentile(err, 50)), "p99": float(np.percentile(err, 99)),
                      "max": float(err.max()), "n": int(err.size)},
        "late_over_1ms": int(np.sum(err > 1.0)),
        "mean_rate_hz": float((seqs.size - 1) / ((arrivals[-1] - arrivals[0]) / 1e9)) if seqs.size > 1 else 0.0,
    }


def start_subscriber(stack, key: str, kind: str, out: Path) -> subprocess.Popen:
    p = stack.python(SELF, "--subscriber", stack.endpoint, key, kind, str(out),
                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    line = p.stdout.readline().strip()
    if line != "ready":
        raise RuntimeError(f"subscriber did not start: {line!r}")
    time.sleep(0.5)
    return p


def finish_subscriber(p: subprocess.Popen) -> None:
    p.stdin.close()
    p.wait(30)


def measure_rate(stack, model_id: str, rate: float, seconds: float, tmp: Path) -> dict:
    """The generator and the raw publisher at `rate`, at the same time, for `seconds`.

    Run together so that both see the same background load (the machine is
    shared); each has its own subscriber process."""
    import os

    from palro.v1 import generator_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys

    keys = RobotKeys("r1")
    gen = stack.start("generator", "--rate", f"{rate:g}")
    wait_alive(stack, "generator")
    out_gen, out_raw = tmp / f"gen_{rate:g}.npy", tmp / f"raw_{rate:g}.npy"
    load_before = os.getloadavg()[0]
    with bus.open_session(stack.bus_config()) as s:
        def state():
            return bus.call(s, keys.generator("state"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus)

        # Enough primitives for the window (each 6-7 s plus a short transition).
        n = math.ceil((seconds + 10) / 6.0)
        prims = [str(1 + i % 4) for i in range(n)]
        sub_gen = start_subscriber(stack, keys.target, "joint", out_gen)
        sub_raw = start_subscriber(stack, RAW_KEY, "raw", out_raw)
        before = state()
        rep = bus.call(s, keys.generator("play"), generator_pb2.PlayRequest(model_id=model_id, primitives=prims,
                       teacher_ratio=0.0, tag="bench"), generator_pb2.PlayReply, 60)
        assert rep.duration_s > seconds, (rep.duration_s, seconds)
        t_play = time.monotonic()
        # The raw publisher waits 0.5 s after it connects: both streams start together.
        pub = stack.python(SELF, "--raw-publisher", stack.endpoint, str(rate), str(seconds),
                           stdout=subprocess.PIPE, text=True)
        rates = []
        while time.monotonic() - t_play < seconds + 0.5:
            time.sleep(1.0)
            st = state()
            if st.stream_rate_hz:
                rates.append(st.stream_rate_hz)
        stopped = bus.call(s, keys.generator("stop"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus)
        raw_sent = int(pub.communicate(timeout=seconds + 60)[0].split()[-1])
        time.sleep(0.5)
        after = state()
        finish_subscriber(sub_gen)
        finish_subscriber(sub_raw)
    gen.send_signal(2)
    try:
        gen.wait(10)
    except subprocess.TimeoutExpired:
        gen.kill()
    g, r = analyse(out_gen, rate), analyse(out_raw, rate)
    g["sent"] = int(after.targets_sent - before.targets_sent)
    g["lost"] = g["sent"] - (g["received"] - g["duplicates"])
    g["status_rate_hz_median"] = float(np.median(rates)) if rates else 0.0
    g["play_stopped"] = bool(stopped.last_stopped_id >= rep.play_id)
    r["sent"] = raw_sent
    r["lost"] = raw_sent - (r["received"] - r["duplicates"])
    return {"generator": g, "raw": r, "loadavg_1min": [load_before, os.getloadavg()[0]], "seconds": seconds}


RATES = (50.0, 100.0, 1000.0)


def _combine(rounds: list[dict]) -> dict:
    """Per stream: medians of the jitter percentiles over the rounds (with the
    p99's spread), sums of the counts; the per-round p99 ratio gen/raw."""
    out = {}
    for name in ("generator", "raw"):
        ms = [m[name] for m in rounds]
        p99s = [m["jitter_ms"]["p99"] for m in ms]
        c = {k: int(sum(m[k] for m in ms)) for k in ("received", "sent", "lost", "seq_missing", "gap_events",
                                                      "duplicates")}
        c["longest_gap"] = max(m["longest_gap"] for m in ms)
        c["jitter_ms"] = {k: float(np.median([m["jitter_ms"][k] for m in ms])) for k in ("p50", "p99", "max")}
        c["p99_spread"] = [float(min(p99s)), float(max(p99s))]
        c["rounds"] = ms
        out[name] = c
    ratios = [m["generator"]["jitter_ms"]["p99"] / m["raw"]["jitter_ms"]["p99"]
              if m["raw"]["jitter_ms"]["p99"] > 0 else float("nan") for m in rounds]
    out["ratio_vs_raw"] = {"p99": float(np.median(ratios)), "p99_min": float(min(ratios)),
                           "p99_max": float(max(ratios)), "rounds": ratios}
    out["loadavg_1min"] = [rounds[0]["loadavg_1min"][0], rounds[-1]["loadavg_1min"][1]]
    return out


def wait_alive(stack, *services: str, timeout: float = 60.0) -> None:
    from palro_svc import bus

    with bus.open_session(stack.bus_config()) as s:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            keys = bus.alive_keys(s)
            if all(any(k.endswith(f"/alive/{svc}") for k in keys) for svc in services):
                return
            time.sleep(0.2)
    raise TimeoutError(f"{services} not alive after {timeout}s")


def train(stack, takes: list[str], *extra: str) -> str:
    """`palro train TAKES ...` through the trainer service; returns the model id."""
    from bench.common import PALRO, ROOT

    r = subprocess.run([*PALRO, "train", *takes, *extra], env=stack.env, cwd=ROOT, capture_output=True,
                       text=True, timeout=900)
    if r.returncode != 0:
        raise RuntimeError(r.stdout + r.stderr)
    return r.stdout.split("model ")[1].split(":")[0].strip()


def main() -> None:
    from bench.common import Stack, write_results
    from tests.learn_helpers import put_choreo_takes

    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0, help="window at 1 kHz")
    ap.add_argument("--short-seconds", type=float, default=30.0, help="window at 50 and 100 Hz")
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=3,
                    help="each window is split into this many rounds, interleaved across the rates; "
                         "the median and the spread (min–max) over the rounds are reported")
    args = ap.parse_args()
    takes = sorted(p.stem for p in (Path(__file__).resolve().parent.parent / "choreo").glob("exp1_*.toml"))
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="palro-bench-gen-") as tmpd, Stack() as stack:
        tmp = Path(tmpd)
        stack.env["PALRO_DATA"] = str(tmp / "data")
        for k in ("PALRO_LISTEN", "PALRO_ZENOH_CONFIG", "PALRO_ROBOT", "PALRO_MULTICAST"):
            stack.env.pop(k, None)
        for svc in ("sim", "recorder", "trainer"):
            stack.start(svc, "--robot", "r1")
        wait_alive(stack, "sim", "recorder", "trainer")
        put_choreo_takes(stack, takes)
        t0 = time.monotonic()
        model_id = train(stack, takes, "--iterations", str(args.iterations))
        train_s = time.monotonic() - t0
        print(f"trained {model_id} in {train_s:.1f} s", flush=True)
        per_rate: dict[str, list[dict]] = {f"{r:g}": [] for r in RATES}
        # Rounds interleave the rates, so that a disturbed stretch of the run
        # spreads over all of them instead of deciding one.
        for k in range(args.rounds):
            for rate in RATES:
                seconds = (args.seconds if rate >= 1000 else args.short_seconds) / args.rounds
                m = measure_rate(stack, model_id, rate, seconds, tmp)
                for name in ("raw", "generator"):
                    print(f"round {k + 1} {rate:g} Hz {name}: {json.dumps(m[name]['jitter_ms'])} "
                          f"lost {m[name]['lost']}", flush=True)
                per_rate[f"{rate:g}"].append(m)
        rows = {key: {"rate_hz": float(key), "seconds": sum(m["seconds"] for m in ms), **_combine(ms)}
                for key, ms in per_rate.items()}
    wall = time.monotonic() - t_start
    r1k, r100 = rows["1000"], rows["100"]
    goals = {
        "no_loss_1khz": r1k["generator"]["lost"] == 0 and r1k["generator"]["seq_missing"] == 0,
        "p99_jitter_100hz_le_2ms": r100["generator"]["jitter_ms"]["p99"] <= 2.0,
    }
    import zenoh

    queue = json.loads(zenoh.Config().get_json("transport/link/tx/queue"))
    data = {"zenoh_tx_queue_defaults": queue, "model": model_id, "train_iterations": args.iterations, "train_s": train_s, "wall_s": wall,
            "rates": rows, "goals": goals}
    lines = [
        "# Generator target stream (issue 5)",
        "",
        "Subscriber in another process, arrivals stamped with `time.monotonic_ns()`; jitter = |inter-arrival − period|.",
        "raw = a bare zenoh-python publisher in another process, same QoS (REAL_TIME, DROP, express), "
        "payload size and absolute sleep schedule as the generator's loop, through the same router, "
        "streaming at the same time as the generator (each stream has its own subscriber process), "
        "the emulator running.",
        f"`palro generator --rate R` restarted per rate, playing a sequence of Experiment I primitives "
        f"(model {model_id}, {args.iterations} iterations), stopped at the end of the window. "
        f"{r1k['seconds']:g} s at 1 kHz, {r100['seconds']:g} s at 50 and 100 Hz. "
        "Shared 2-core machine: absolute figures move with the load, the ratios are the comparison.",
        "",
        f"Each window is {args.rounds} rounds, interleaved across the rates: jitter p50 / p99 / max are the "
        "medians over the rounds, with the p99's spread (min–max) in brackets; the p99 ratio is taken per "
        "round (both streams ran at the same time) and given as median (min–max); counts are summed.",
        "",
        "| rate | window | stream | jitter p50 / p99 (spread) / max (ms) | p99 ratio gen/raw | received / sent | "
        "lost (sent − received) | seq gaps (bursts, longest) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, row in rows.items():
        for name in ("raw", "generator"):
            m = row[name]
            j = m["jitter_ms"]
            sp = m["p99_spread"]
            rr = row["ratio_vs_raw"]
            rat = f"{rr['p99']:.2f} ({rr['p99_min']:.2f}–{rr['p99_max']:.2f})" if name == "generator" else "—"
            lines.append(f"| {key} Hz | {row['seconds']:g} s | {'palro generator' if name == 'generator' else 'raw zenoh'} | "
                         f"{j['p50']:.3f} / {j['p99']:.3f} ({sp[0]:.3f}–{sp[1]:.3f}) / {j['max']:.2f} | {rat} | "
                         f"{m['received']} / {m['sent']} | "
                         f"{m['lost']} | {m['seq_missing']} ({m['gap_events']}, {m['longest_gap']}) |")
    lines += [
        "",
        "| goal | measured | met |",
        "|---|---|---|",
        f"| no loss at 1 kHz over {r1k['seconds']:g} s | lost {r1k['generator']['lost']}, "
        f"seq gaps {r1k['generator']['seq_missing']} of {r1k['generator']['sent']} | "
        f"{'yes' if goals['no_loss_1khz'] else 'NO'} |",
        f"| p99 jitter ≤ 2 ms at 100 Hz | {r100['generator']['jitter_ms']['p99']:.3f} ms "
        f"(raw {r100['raw']['jitter_ms']['p99']:.3f} ms) | {'yes' if goals['p99_jitter_100hz_le_2ms'] else 'NO'} |",
        "",
        f"Loss context: the joint targets are published with CongestionControl.DROP, and zenoh's default tx "
        f"queue holds {queue['size']['real_time']} batches at REAL_TIME priority (express: one message per batch) "
        f"with wait_before_drop = {queue['congestion_control']['drop']['wait_before_drop']} µs, in the publisher's "
        "session and again in the router: a process starved of CPU for a few periods drops samples by design, "
        "the raw stream as well as the generator's.",
        "",
        "1-min load average during the runs: "
        + ", ".join(f"{k} Hz {v['loadavg_1min'][0]:.1f}→{v['loadavg_1min'][1]:.1f}" for k, v in rows.items())
        + f" (2 cores). Wall time {wall:.0f} s (training {train_s:.0f} s).",
    ]
    write_results("generator", data, "\n".join(lines))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--subscriber":
        subscriber_main(*sys.argv[2:6])
    elif len(sys.argv) > 1 and sys.argv[1] == "--raw-publisher":
        raw_publisher_main(sys.argv[2], float(sys.argv[3]), float(sys.argv[4]))
    else:
        main()
