"""Soak: the whole stack running for a long time, sampled as it goes.

    python bench/soak.py                 # 30 minutes, sampled every minute
    python bench/soak.py --quick         # 2 minutes, sampled every 10 s (soak-quick.md)

One local stack (router, sim, recorder, trainer, generator, coordinator,
listener, instructor) in a fresh data dir, and all of it busy at once:

- the coordinator learning a task on the robot with the simulated
  instructor judging (so the generator plays primitives back to back);
- the recorder recording takes of `--take-s` back to back, deleting all but
  the newest three;
- the trainer training a model for the whole run (cancelled at the end);
- the listener fed a spoken "good" every 15 s (when espeak-ng is there);
- five clients, each its own session, watching every status stream.

Every interval: RSS, threads and open descriptors of every service, the
joint-state rate, the worst target→motor latency p99 the robot reported,
takes on disk. At the end every committed take still on disk is read back
with the standard MCAP reader. Goals (after a warm-up of the first third):
no service's RSS grows by more than 10 %, threads and descriptors constant
(± `--slack`), the state rate ≥ 95 Hz and latency p99 ≤ 5 ms throughout, no
take lost or unreadable. Results: bench/results/soak.md and soak.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from palro.v1 import common_pb2, coordinator_pb2, recorder_pb2, robot_pb2, trainer_pb2  # noqa: E402
from palro_svc import bus  # noqa: E402
from palro_svc.bus.keys import TRAINER_CANCEL, TRAINER_TRAIN, RobotKeys  # noqa: E402
from palro_svc.errors import PalroError  # noqa: E402
from palro_svc.jobs.stack import LocalStack  # noqa: E402

RESULTS = ROOT / "bench" / "results"
ROBOT = "r1"
KEYS = RobotKeys(ROBOT)
TAKES = ["exp1_a_turn_left_shake_hands", "exp1_d_raise_left_hand_pose", "exp1_c_bounce_spread_arms"]
SERVICES = ["sim", "recorder", "trainer", "generator", "coordinator", "listener"]
GOALS = {"rss_growth": 0.10, "state_rate_hz": 95.0, "latency_p99_us": 5000.0}


def proc_stats(pid: int) -> dict:
    """RSS (MB), threads and open descriptors of one process, from /proc."""
    out = {"rss_mb": float("nan"), "threads": -1, "fds": -1}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                out["rss_mb"] = int(line.split()[1]) / 1024
            elif line.startswith("Threads:"):
                out["threads"] = int(line.split()[1])
        out["fds"] = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        pass
    return out


class Watch:
    """What the bench itself measures on the bus between two samples."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.stamps: list[int] = []
        self.lost = 0
        self._last_seq = 0
        self.p50_max = self.p99_max = 0.0
        self.subs = [
            bus.subscribe(session, KEYS.state, robot_pb2.JointState, self._on_state),
            bus.subscribe(session, KEYS.status, robot_pb2.RobotStatus, self._on_status),
        ]

    def _on_state(self, msg) -> None:
        with self.lock:
            self.stamps.append(msg.stamp_ns)
            if self._last_seq and msg.seq > self._last_seq + 1:
                self.lost += msg.seq - self._last_seq - 1
            self._last_seq = msg.seq

    def _on_status(self, msg) -> None:
        with self.lock:
            if msg.mode == robot_pb2.MODE_FOLLOW and msg.target_latency_p99_us:
                self.p50_max = max(self.p50_max, msg.target_latency_p50_us)
                self.p99_max = max(self.p99_max, msg.target_latency_p99_us)

    def take(self) -> dict:
        """Since the last call: the robot's state rate (from the states'
        own stamps, so a late delivery to this bench does not count), states
        lost (seq gaps), the worst latency p50 and p99 the robot reported."""
        with self.lock:
            st, lost, p50, p99 = self.stamps, self.lost, self.p50_max, self.p99_max
            self.stamps, self.lost, self.p50_max, self.p99_max = [], 0, 0.0, 0.0
        span = (st[-1] - st[0]) / 1e9 if len(st) > 1 else 0.0
        return {"state_rate_hz": (len(st) - 1) / span if span else 0.0, "states_lost": lost,
                "latency_p50_us": p50, "latency_p99_us": p99}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


class Watchers:
    """Five clients, each its own session, subscribed to every status stream."""

    KEYS = ("palro/**/status", "palro/**/progress", "palro/**/coordinator/step")

    def __init__(self, cfg, n: int = 5):
        self._stack = []
        self.counts = [0] * n
        self._sessions = []
        for i in range(n):
            cm = bus.open_session(cfg)
            s = cm.__enter__()
            self._stack.append(cm)
            for key in self.KEYS:
                self._sessions.append(s.declare_subscriber(key, lambda _s, i=i: self._count(i)))

    def _count(self, i: int) -> None:
        self.counts[i] += 1

    def close(self) -> None:
        for sub in self._sessions:
            sub.undeclare()
        for cm in reversed(self._stack):
            cm.__exit__(None, None, None)


def put_takes(session, seconds: float) -> None:
    from palro_sim.humanoid import load_model
    from palro_svc.recorder import choreo
    from palro_svc.recorder.client import TakesClient
    from palro_svc.robot.model import JOINT_NAMES

    model = load_model()
    client = TakesClient(session, ROBOT)
    for name in TAKES:
        ch = choreo.load(ROOT / "choreo" / f"{name}.toml", home=model.home)
        t = np.arange(0.0, min(ch.duration, seconds), 0.01)
        client.put_arrays(name, t, ch.sample_times(t), JOINT_NAMES, overwrite=True)


def bench_model(session, what: str) -> str:
    """The takes put and a small model trained on them (150 iterations): the
    model a bench plays and learns with. Its id."""
    from palro_svc.trainer.client import start_training

    put_takes(session, seconds=2.0)
    job = start_training(session, trainer_pb2.TrainRequest(takes=TAKES, iterations=150, seed=1))
    if job.state != "done":
        raise SystemExit(f"training the {what}'s model failed: {job.error or job.state}")
    return job.model_id


class RecorderLoop(threading.Thread):
    """Takes of `take_s` back to back; all but the newest `keep` deleted."""

    def __init__(self, session, take_s: float, stop: threading.Event, keep: int = 3):
        super().__init__(name="recorder loop", daemon=True)
        from palro_svc.recorder.client import TakesClient

        self.session, self.take_s, self.stop, self.keep = session, take_s, stop, keep
        self.takes = TakesClient(session, ROBOT, timeout=15.0)
        self.committed: dict[str, int] = {}  # name -> samples, of takes still kept
        self.deleted: list[str] = []
        self.errors: list[str] = []

    def run(self) -> None:
        k = 0
        while not self.stop.is_set():
            k += 1
            name = f"soak-{k:04d}"
            try:
                bus.call(self.session, KEYS.recorder_start,
                         recorder_pb2.StartRecording(name=name, max_duration_s=self.take_s),
                         recorder_pb2.RecorderStatus, 15)
                while not self.stop.wait(0.5):
                    st = bus.call(self.session, KEYS.recorder_status, common_pb2.Empty(),
                                  recorder_pb2.RecorderStatus, 15)
                    if not st.recording:
                        break
                else:  # the run ends: commit the take in progress
                    st = bus.call(self.session, KEYS.recorder_stop, recorder_pb2.StopRecording(),
                                  recorder_pb2.RecorderStatus, 15)
                self.committed[st.last.name] = st.last.samples
                for old in sorted(self.committed)[:-self.keep]:
                    self.takes.delete(old)
                    self.committed.pop(old)
                    self.deleted.append(old)
            except PalroError as exc:
                self.errors.append(f"{name}: {exc}")
                self.stop.wait(1.0)


def speaker(spool: Path, stop: threading.Event, every_s: float = 15.0) -> threading.Thread | None:
    from palro_svc.voice.audio import write_wav
    from palro_svc.voice.synth import espeak_available, pad, speak

    if not espeak_available():
        return None

    def _run() -> None:
        k = 0
        while not stop.wait(every_s):
            k += 1
            tmp = spool / f".say{k}.part"
            write_wav(tmp, pad(speak("yes that is good")))
            os.replace(tmp, spool / f"say{k:04d}.wav")

    t = threading.Thread(target=_run, name="speaker", daemon=True)
    t.start()
    return t


def verify_takes(store: Path, committed: dict[str, int]) -> list[str]:
    """Every kept take read back with the standard MCAP reader: its message
    count must equal the samples the recorder reported at commit."""
    from mcap.reader import make_reader

    problems = []
    for name, samples in committed.items():
        path = store / f"{name}.mcap"
        try:
            with open(path, "rb") as f:
                n = sum(1 for _ in make_reader(f).iter_messages())
        except Exception as exc:  # any reader failure is a corrupt take
            problems.append(f"{name}: unreadable ({type(exc).__name__}: {exc})")
            continue
        if n != samples:
            problems.append(f"{name}: {n} messages, {samples} committed")
    return problems


def verdict(samples: list[dict], slack: int) -> list[tuple[str, bool, str]]:
    warm = samples[max(1, len(samples) // 3):] or samples
    out = []
    for svc in SERVICES:
        rss = [s["procs"][svc]["rss_mb"] for s in warm]
        thr = [s["procs"][svc]["threads"] for s in warm]
        fds = [s["procs"][svc]["fds"] for s in warm]
        growth = (max(rss) - rss[0]) / rss[0]
        out.append((f"{svc}: RSS growth after warm-up ≤ {GOALS['rss_growth']:.0%}",
                    growth <= GOALS["rss_growth"], f"{rss[0]:.0f} → max {max(rss):.0f} MB ({growth:+.1%})"))
        out.append((f"{svc}: threads and descriptors constant (±{slack})",
                    max(thr) - min(thr) <= slack and max(fds) - min(fds) <= slack,
                    f"threads {min(thr)}–{max(thr)}, fds {min(fds)}–{max(fds)}"))
    rates = [s["state_rate_hz"] for s in samples]
    lost = sum(s["states_lost"] for s in samples)
    out.append((f"state rate ≥ {GOALS['state_rate_hz']:g} Hz in every interval", min(rates) >= GOALS["state_rate_hz"],
                f"{min(rates):.1f}–{max(rates):.1f} Hz, {lost} states lost"))
    lat = [s["latency_p99_us"] for s in samples if s["latency_p99_us"]]
    out.append((f"target→motor p99 ≤ {GOALS['latency_p99_us'] / 1000:g} ms in every interval",
                bool(lat) and max(lat) <= GOALS["latency_p99_us"],
                f"{min(lat):.0f}–{max(lat):.0f} µs" if lat else "no follow interval seen"))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--interval", type=float, default=60.0, help="s between samples")
    ap.add_argument("--take-s", type=float, default=60.0, help="length of each recorded take, s")
    ap.add_argument("--quick", action="store_true", help="2 minutes, every 10 s, 20 s takes")
    ap.add_argument("--slack", type=int, default=2, help="threads/descriptors allowed to vary by this many")
    ap.add_argument("--out", type=Path, default=None, help="default bench/results/soak.md (--quick: soak-quick.md)")
    a = ap.parse_args()
    if a.quick:
        a.minutes, a.interval, a.take_s = 2.0, 10.0, 20.0
    a.out = a.out or RESULTS / ("soak-quick.md" if a.quick else "soak.md")

    tmp = Path(tempfile.mkdtemp(prefix="palro-soak-"))
    os.environ["PALRO_DATA"] = str(tmp / "data")
    spool = tmp / "spool"
    spool.mkdir()
    stop = threading.Event()
    samples: list[dict] = []
    with LocalStack(tmp / "logs") as stack:
        pids = {}
        for svc in SERVICES:
            args = ["listen", "--watch", str(spool)] if svc == "listener" else [svc]
            pids[svc] = stack.start(*args, "--robot", ROBOT, name=svc).pid
        with bus.open_session(stack.bus_config) as s:
            stack.wait_alive(s, SERVICES)
            model_id = bench_model(s, "soak")
            pids["instructor"] = stack.start("instructor", "--robot", ROBOT, "--target", "1,2,3",
                                             "--model", model_id).pid
            stack.wait_alive(s, ["instructor"])
            bus.call(s, KEYS.coordinator("learn"), coordinator_pb2.LearnRequest(
                task="soak", length=3, model_id=model_id, trials=0, reward_timeout_s=10.0, seed=1),
                coordinator_pb2.TaskInfo, 30)
            long_job = bus.call(s, TRAINER_TRAIN, trainer_pb2.TrainRequest(takes=TAKES, iterations=1_000_000, seed=2),
                                trainer_pb2.JobStatus, 60)
            watch, watchers = Watch(s), Watchers(stack.bus_config)
            recorder = RecorderLoop(s, a.take_s, stop)
            recorder.start()
            speaking = speaker(spool, stop)
            t0 = time.monotonic()
            watch.take()
            store = tmp / "data" / ROBOT / "takes"
            try:
                while time.monotonic() - t0 < a.minutes * 60:
                    time.sleep(a.interval)
                    now = time.monotonic()
                    row = {
                        "t_s": round(now - t0, 1),
                        **watch.take(),
                        "takes_on_disk": len(list(store.glob("*.mcap"))),
                        "procs": {svc: proc_stats(pid) for svc, pid in pids.items()},
                    }
                    samples.append(row)
                    print(f"{row['t_s']:7.0f} s  state {row['state_rate_hz']:5.1f} Hz  p99 {row['latency_p99_us']:6.0f} µs  "
                          f"takes {row['takes_on_disk']}  " + "  ".join(
                              f"{k} {v['rss_mb']:.0f}MB/{v['threads']}t/{v['fds']}fd"
                              for k, v in row["procs"].items()), flush=True)
            finally:
                stop.set()
                recorder.join(30)
                for key, req, rep in ((KEYS.coordinator("stop"), coordinator_pb2.ComposeStopRequest(),
                                       coordinator_pb2.StepStatus),
                                      (TRAINER_CANCEL, trainer_pb2.JobRef(job_id=long_job.job_id),
                                       trainer_pb2.JobStatus)):
                    try:
                        bus.call(s, key, req, rep, 15)
                    except PalroError as exc:
                        print(f"ending the run: {key}: {exc}", file=sys.stderr)
                coordinator = bus.call(s, KEYS.coordinator("state"), common_pb2.Empty(), coordinator_pb2.StepStatus)
                watch.close()
                watchers.close()
            problems = verify_takes(store, recorder.committed)
    checks = verdict(samples, a.slack)
    checks.append(("no take lost or unreadable (standard MCAP reader)", not problems and not recorder.errors,
                   f"{len(recorder.committed)} kept and read back, {len(recorder.deleted)} deleted; "
                   + ("; ".join(problems + recorder.errors) or "no problem")))
    report = {
        "minutes": a.minutes, "interval_s": a.interval, "take_s": a.take_s, "samples": samples,
        "checks": [{"goal": g, "met": ok, "measured": m} for g, ok, m in checks],
        "watchers_messages": watchers.counts, "speech": speaking is not None,
        "coordinator": {"trials_done": coordinator.trials_done, "applied": coordinator.counters.applied,
                        "timeouts": coordinator.counters.timeouts},
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(report, indent=1))
    a.out.write_text(markdown(report))
    print(f"wrote {a.out}")
    return 0 if all(ok for _, ok, _ in checks) else 1


def markdown(r: dict) -> str:
    lines = [
        f"# Soak: {r['minutes']:g} minutes of the whole stack",
        "",
        f"`python bench/soak.py --minutes {r['minutes']:g} --interval {r['interval_s']:g} --take-s {r['take_s']:g}`: "
        f"sampled every {r['interval_s']:g} s; "
        f"takes of {r['take_s']:g} s back to back (the newest three kept), a model training throughout, the "
        f"coordinator learning with the simulated instructor ({r['coordinator']['trials_done']} trials, "
        f"{r['coordinator']['applied']} rewards applied), "
        + ("the listener fed speech every 15 s, " if r["speech"] else "no speech (espeak-ng missing), ")
        + f"five clients watching every status ({', '.join(str(c) for c in r['watchers_messages'])} messages).",
        "",
        "| goal | met | measured |",
        "|---|---|---|",
    ]
    lines += [f"| {c['goal']} | {'yes' if c['met'] else '**no**'} | {c['measured']} |" for c in r["checks"]]
    procs = list(r["samples"][0]["procs"]) if r["samples"] else []
    lines += ["", "Per sample: the robot's state rate (from its stamps) and states lost, the worst target→motor "
              "latency p50 and p99 the robot reported, takes on disk, and per service RSS MB / threads / "
              "descriptors.", "",
              "| t s | state Hz | lost | p50 µs | p99 µs | takes | " + " | ".join(procs) + " |",
              "|---|---|---|---|---|---|" + "---|" * len(procs)]
    for s in r["samples"]:
        lines.append(f"| {s['t_s']:.0f} | {s['state_rate_hz']:.1f} | {s['states_lost']} | {s['latency_p50_us']:.0f} | "
                     f"{s['latency_p99_us']:.0f} | {s['takes_on_disk']} | "
                     + " | ".join(f"{v['rss_mb']:.0f} / {v['threads']} / {v['fds']}" for v in s["procs"].values())
                     + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
