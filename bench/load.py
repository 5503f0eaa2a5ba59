"""Many clients: 0, 10 and 50 clients querying while the robot streams.

    python bench/load.py                       # 3 rounds of each level, 5 queries/s per client
    python bench/load.py --rate 0 --out bench/results/load-unpaced.md   # each client as fast as answered

One local stack (router, sim, recorder, trainer, generator, coordinator) in a
fresh data dir: a small model trained, the generator streaming targets at
100 Hz (primitives back to back), the recorder recording takes of 60 s back
to back. Then rounds of 0, 10 and 50 clients, interleaved in one run (each
level once in each position: 0 10 50, 10 50 0, 50 0 10) so that the load
other processes put on the machine falls on every level alike.

A client is what a user's script is: its own zenoh session, querying in a
loop the takes (`takes/list`), the models (`models/list`), the coordinator's
state, the robot's mode (`mode/get`) and its description, one after the
other, through the palro clients. Clients run in separate OS processes,
started before the first round (importing Python is not what is measured);
a client opens its session when its round begins and closes it when the
round ends, so a round of 0 clients has no client session on the bus.
`--sessions K` puts K clients (K sessions, K threads) in each process.

Per round: the robot's state rate (from its own stamps) and states lost, the
target→motor latency p50/p99 the robot reported at the end of the round (its
window is its last 2000 targets, 20 s at 100 Hz, inside the round), every
query answered, refused busy, failed or timed out with the clients'
latency p50/p99, the clients' own CPU, each service's CPU, the machine's CPU
use and load average. Goals: no query lost (every one answered or refused
busy), the state rate and latency within 5 % of the 0-client rounds.
Results: bench/results/load.md and load.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from palro.v1 import common_pb2, generator_pb2, robot_pb2  # noqa: E402
from palro_svc import bus  # noqa: E402
from palro_svc.errors import BusError, PalroError  # noqa: E402

RESULTS = ROOT / "bench" / "results"
ROBOT = "r1"
KINDS = ("takes", "models", "coordinator", "mode", "description")
SERVICES = ["sim", "recorder", "trainer", "generator", "coordinator"]
GOAL_CHANGE = 0.05


# -- the clients ---------------------------------------------------------------

def query_functions(session, robot: str, timeout: float) -> dict:
    """One call per kind of query, through the palro clients."""
    from palro_svc.bus.keys import RobotKeys
    from palro_svc.coordinator.client import CoordinatorClient
    from palro_svc.recorder.client import TakesClient
    from palro_svc.robot.client import RobotClient
    from palro_svc.trainer.models import list_models

    keys = RobotKeys(robot)
    takes = TakesClient(session, robot, timeout=timeout)
    coordinator = CoordinatorClient(session, robot, timeout=timeout)
    robot_client = RobotClient(session, robot)
    return {
        "takes": takes.list,
        "models": lambda: list_models(session),
        "coordinator": coordinator.state,
        "mode": lambda: robot_client.mode(timeout=timeout),
        # RobotClient.model() asks once and caches: a script asking again asks the bus.
        "description": lambda: bus.call(session, keys.description, common_pb2.Empty(),
                                        robot_pb2.RobotDescription, timeout),
    }


class ClientLoop(threading.Thread):
    """One client: its own session, the five queries in turn until stopped,
    at `rate` queries/s (0: each as soon as the last is answered)."""

    def __init__(self, cfg: bus.BusConfig, robot: str, rate: float, timeout: float, stop: threading.Event):
        super().__init__(name="client", daemon=True)
        self.cfg, self.robot, self.rate, self.timeout, self.stop = cfg, robot, rate, timeout, stop
        self.counts = {k: {"sent": 0, "answered": 0, "busy": 0, "errors": 0, "timeouts": 0} for k in KINDS}
        self.latency_ms: list[float] = []
        self.problems: list[str] = []

    def run(self) -> None:
        try:
            with bus.open_session(self.cfg) as s:
                calls = query_functions(s, self.robot, self.timeout)
                i, t_next = 0, time.monotonic()
                while not self.stop.is_set():
                    kind = KINDS[i % len(KINDS)]
                    i += 1
                    c = self.counts[kind]
                    c["sent"] += 1
                    t0 = time.monotonic()
                    try:
                        calls[kind]()
                        c["answered"] += 1
                        self.latency_ms.append((time.monotonic() - t0) * 1e3)
                    except BusError as exc:  # nobody answered within the timeout
                        c["timeouts"] += 1
                        self._problem(f"{kind}: {exc}")
                    except PalroError as exc:
                        c["busy" if exc.code == "busy" else "errors"] += 1
                        if exc.code != "busy":
                            self._problem(f"{kind}: {exc.code}: {exc}")
                    if self.rate > 0:
                        t_next += 1.0 / self.rate
                        self.stop.wait(max(0.0, t_next - time.monotonic()))
        except PalroError as exc:  # the session itself could not open
            self._problem(f"session: {exc}")

    def _problem(self, text: str) -> None:
        if len(self.problems) < 5:
            self.problems.append(text)


def client_main(endpoint: str, sessions: int, rate: float, timeout: float, robot: str) -> int:
    """A client process: `go` starts its clients (each opening its session),
    `stop` ends them and prints what they counted as one JSON line."""
    cfg = bus.BusConfig(mode="client", connect=[endpoint])
    print("ready", flush=True)
    loops: list[ClientLoop] = []
    stop = threading.Event()
    cpu0 = wall0 = 0.0
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "go":
            stop = threading.Event()
            cpu0, wall0 = time.process_time(), time.monotonic()
            loops = [ClientLoop(cfg, robot, rate, timeout, stop) for _ in range(sessions)]
            for c in loops:
                c.start()
        elif cmd == "stop":
            stop.set()
            for c in loops:
                c.join(timeout + 10)
            print(json.dumps({
                "cpu_s": time.process_time() - cpu0, "wall_s": time.monotonic() - wall0,
                "hung": sum(c.is_alive() for c in loops),
                "clients": [{"counts": c.counts, "latency_ms": [round(x, 2) for x in c.latency_ms],
                             "problems": c.problems} for c in loops],
            }), flush=True)
        elif cmd == "quit":
            break
    return 0


class Clients:
    """`n` clients in processes of `sessions` clients each, started once and
    told to query round by round."""

    def __init__(self, endpoint: str, n: int, sessions: int = 1, rate: float = 5.0, timeout: float = 10.0,
                 robot: str = ROBOT, env: dict | None = None):
        self.n, self.sessions, self.rate, self.timeout = n, sessions, rate, timeout
        self.procs: list[subprocess.Popen] = []
        try:
            for _ in range(-(-n // sessions)):
                self.procs.append(subprocess.Popen(
                    [sys.executable, str(Path(__file__).resolve()), "--client", endpoint, "--sessions", str(sessions),
                     "--rate", str(rate), "--timeout", str(timeout), "--robot", robot],
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT))
            for p in self.procs:
                if p.stdout.readline().strip() != "ready":
                    raise RuntimeError(f"client process {p.pid} did not start (exit code {p.poll()})")
        except BaseException:
            self.close()
            raise

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    def go(self, n: int) -> list[subprocess.Popen]:
        """Start the first `n` clients (whole processes); returns their processes."""
        if n % self.sessions:
            raise ValueError(f"{n} clients are not whole processes of {self.sessions}")
        active = self.procs[:n // self.sessions]
        for p in active:
            p.stdin.write("go\n")
            p.stdin.flush()
        return active

    def stop(self, active: list[subprocess.Popen]) -> dict:
        """Stop them; their counts summed, their latencies pooled."""
        for p in active:
            p.stdin.write("stop\n")
            p.stdin.flush()
        reports = [json.loads(p.stdout.readline()) for p in active]
        return summarise(reports)

    def close(self) -> None:
        for p in self.procs:
            try:
                p.stdin.write("quit\n")
                p.stdin.close()
            except (BrokenPipeError, ValueError):
                pass
        for p in self.procs:
            try:
                p.wait(self.timeout + 15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        self.procs = []

    def __enter__(self) -> "Clients":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def summarise(reports: list[dict]) -> dict:
    clients = [c for r in reports for c in r["clients"]]
    kinds = {k: {f: sum(c["counts"][k][f] for c in clients) for f in ("sent", "answered", "busy", "errors",
                                                                       "timeouts")} for k in KINDS}
    total = {f: sum(v[f] for v in kinds.values()) for f in ("sent", "answered", "busy", "errors", "timeouts")}
    lat = [x for c in clients for x in c["latency_ms"]]
    wall = max((r["wall_s"] for r in reports), default=0.0)
    return {
        "clients": len(clients), "processes": len(reports), **total, "kinds": kinds,
        "lost": total["sent"] - total["answered"] - total["busy"],
        "queries_per_s": total["answered"] / wall if wall else 0.0,
        "latency_p50_ms": float(np.percentile(lat, 50)) if lat else 0.0,
        "latency_p99_ms": float(np.percentile(lat, 99)) if lat else 0.0,
        "client_cpu_s": sum(r["cpu_s"] for r in reports), "wall_s": wall,
        "hung": sum(r["hung"] for r in reports),
        "problems": [p for c in clients for p in c["problems"]][:10],
    }


# -- the stack and its measures -----------------------------------------------------

def cpu_seconds(pid: int) -> float:
    """utime + stime of one process, from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError):
        return float("nan")


def machine_cpu() -> tuple[float, float]:
    """(busy, total) jiffies of the whole machine, from /proc/stat."""
    v = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = v[3] + v[4]
    return sum(v) - idle, sum(v)


def keep_playing(session, keys, model_id: str) -> None:
    """The generator playing: a long sequence queued again whenever it ends."""
    st = bus.call(session, keys.generator("state"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus)
    if st.state == "idle":
        bus.call(session, keys.generator("play"), generator_pb2.PlayRequest(
            model_id=model_id, primitives=[str(1 + i % 3) for i in range(99)], tag="load"),
            generator_pb2.PlayReply, 60)


def run(a) -> dict:
    from soak import RecorderLoop, Watch, bench_model

    from palro_svc.bus.keys import RobotKeys
    from palro_svc.jobs.stack import LocalStack
    from palro_svc.robot.client import RobotClient

    keys = RobotKeys(ROBOT)
    tmp = Path(tempfile.mkdtemp(prefix="palro-load-"))
    os.environ["PALRO_DATA"] = str(tmp / "data")
    stop = threading.Event()
    rounds: list[dict] = []
    order = [[0, 10, 50], [10, 50, 0], [50, 0, 10]][:a.rounds]
    levels = sorted({n for r in order for n in r})
    with LocalStack(tmp / "logs") as stack:
        pids = {"router": stack.procs[0][1].pid}
        for svc in SERVICES:
            extra = ["--rate", "100"] if svc == "generator" else []
            pids[svc] = stack.start(svc, "--robot", ROBOT, *extra, name=svc).pid
        with bus.open_session(stack.bus_config) as s:
            stack.wait_alive(s, SERVICES)
            model_id = bench_model(s, "bench")
            RobotClient(s, ROBOT).mode("follow")
            keep_playing(s, keys, model_id)
            recorder = RecorderLoop(s, 60.0, stop)
            recorder.start()
            watch = Watch(s)
            status, status_sub = bus.subscribe_latest(s, keys.status, robot_pb2.RobotStatus)
            with Clients(stack.endpoint, max(levels), a.sessions, a.rate, a.timeout) as clients:
                try:
                    for k, n in enumerate(n for r in order for n in r):
                        keep_playing(s, keys, model_id)
                        active = clients.go(n)
                        time.sleep(a.settle)
                        watch.take()
                        before = status.peek()
                        cpu0 = {svc: cpu_seconds(pid) for svc, pid in pids.items()}
                        m0, t0 = machine_cpu(), time.monotonic()
                        time.sleep(a.seconds)
                        m1, span = machine_cpu(), time.monotonic() - t0
                        st, robot_status = watch.take(), status.peek()
                        cpu1 = {svc: cpu_seconds(pid) for svc, pid in pids.items()}
                        q = clients.stop(active)
                        row = {
                            "round": k + 1, "clients": n, **st,
                            "status_latency_p50_us": robot_status.target_latency_p50_us,
                            "status_latency_p99_us": robot_status.target_latency_p99_us,
                            "targets_per_s": (robot_status.targets_accepted - before.targets_accepted) / span,
                            "mode": robot_pb2.Mode.Name(robot_status.mode),
                            "loadavg_1min": os.getloadavg()[0],
                            "machine_cpu": (m1[0] - m0[0]) / max(1, m1[1] - m0[1]),
                            "service_cpu": {svc: (cpu1[svc] - cpu0[svc]) / span for svc in pids},
                            "queries": q,
                        }
                        row["client_cpu_cores"] = q["client_cpu_s"] / q["wall_s"] if q["wall_s"] else 0.0
                        rounds.append(row)
                        print(f"round {k + 1} {n:3d} clients: state {row['state_rate_hz']:6.2f} Hz lost "
                              f"{row['states_lost']}  latency p50 {row['status_latency_p50_us']:7.0f} p99 "
                              f"{row['status_latency_p99_us']:7.0f} µs  queries {q['answered']} ok {q['busy']} busy "
                              f"{q['lost']} lost  p99 {q['latency_p99_ms']:.1f} ms  load {row['loadavg_1min']:.1f}  "
                              f"cpu {row['machine_cpu']:.0%} clients {row['client_cpu_cores']:.2f} cores", flush=True)
                finally:
                    stop.set()
                    recorder.join(30)
                    bus.call(s, keys.generator("stop"), generator_pb2.StopRequest(), generator_pb2.GeneratorStatus)
                    watch.close()
                    status_sub.undeclare()
    return {"rate": a.rate, "sessions": a.sessions, "timeout_s": a.timeout, "settle_s": a.settle,
            "seconds": a.seconds, "order": order, "rounds": rounds,
            "recorder": {"takes": len(recorder.committed) + len(recorder.deleted), "errors": recorder.errors},
            "cpus": os.cpu_count()}


def verdict(r: dict) -> tuple[list[dict], list[tuple[str, bool, str]]]:
    """Per level: medians over its rounds, relative to the 0-client rounds."""
    by = {}
    for row in r["rounds"]:
        by.setdefault(row["clients"], []).append(row)
    base = by[0]

    def med(rows, key):
        return float(np.median([x[key] for x in rows]))

    ref = {k: med(base, k) for k in ("state_rate_hz", "status_latency_p50_us", "status_latency_p99_us")}
    levels = []
    for n, rows in sorted(by.items()):
        lv = {"clients": n, "rounds": len(rows), **{k: med(rows, k) for k in ref},
              **{f"spread_{q}_us": [min(x[f"status_latency_{q}_us"] for x in rows),
                                    max(x[f"status_latency_{q}_us"] for x in rows)] for q in ("p50", "p99")},
              "loadavg": med(rows, "loadavg_1min"), "machine_cpu": med(rows, "machine_cpu"),
              "client_cpu_cores": med(rows, "client_cpu_cores"),
              **{f"{svc}_cpu": float(np.median([x["service_cpu"][svc] for x in rows])) for svc in ("sim", "router")},
              "sent": sum(x["queries"]["sent"] for x in rows), "answered": sum(x["queries"]["answered"] for x in rows),
              "busy": sum(x["queries"]["busy"] for x in rows), "lost": sum(x["queries"]["lost"] for x in rows)}
        for k in ref:
            lv[f"{k}_change"] = lv[k] / ref[k] - 1 if ref[k] else 0.0
        levels.append(lv)
    checks = []
    for lv in levels:
        if lv["clients"] == 0:
            continue
        n = lv["clients"]
        checks.append((f"{n} clients: every query answered or refused busy", lv["lost"] == 0,
                       f"{lv['sent']} sent, {lv['answered']} answered, {lv['busy']} busy, {lv['lost']} lost"))
        checks.append((f"{n} clients: state rate within 5 %", abs(lv["state_rate_hz_change"]) <= GOAL_CHANGE,
                       f"{lv['state_rate_hz']:.2f} Hz ({lv['state_rate_hz_change']:+.1%})"))
        for name in ("p50", "p99"):
            key, lo, hi = f"status_latency_{name}_us", *levels[0][f"spread_{name}_us"]
            # The 0-client rounds' own spread is the noise floor this run can resolve.
            checks.append((f"{n} clients: target→motor latency {name} within +5 %",
                           lv[f"{key}_change"] <= GOAL_CHANGE,
                           f"{lv[key]:.0f} µs ({lv[f'{key}_change']:+.1%}); the 0-client rounds alone span "
                           f"{lo:.0f}–{hi:.0f} µs"))
    return levels, checks


def markdown(r: dict, levels: list[dict], checks: list) -> str:
    pace = f"{r['rate']:g} queries/s each" if r["rate"] else "each query sent as soon as the last is answered"
    per = "one client per process" if r["sessions"] == 1 else f"{r['sessions']} clients (sessions) per process"
    order = ", ".join(" ".join(str(n) for n in o) for o in r["order"])
    lines = [
        f"# Many clients: {', '.join(str(lv['clients']) for lv in levels)} clients while the robot streams",
        "",
        f"`python bench/load.py --rate {r['rate']:g} --sessions {r['sessions']} --seconds {r['seconds']:g}`: "
        f"the robot following the generator's 100 Hz targets, the recorder recording 60 s takes back to back "
        f"({r['recorder']['takes']} takes, {len(r['recorder']['errors'])} errors); clients querying takes, models, "
        f"the coordinator's state, the robot's mode and description in turn, {pace}, {per}, each its own session "
        f"(query timeout {r['timeout_s']:g} s). Rounds of {r['settle_s']:g} s settling + {r['seconds']:g} s "
        f"measured, interleaved in one run ({order}) so that the load of other processes on this shared "
        f"{r['cpus']}-core machine falls on every level alike: the comparison is between rounds of the same run, "
        "never against another run.",
        "",
        "| goal | met | measured |",
        "|---|---|---|",
    ]
    lines += [f"| {g} | {'yes' if ok else '**no**'} | {m} |" for g, ok, m in checks]
    lines += ["", "Per level (medians over its rounds; change against the 0-client rounds):", "",
              "| clients | state Hz | Δ | latency p50 µs | Δ | p50 range µs | p99 µs | Δ | p99 range µs | load avg | "
              "machine CPU | clients' CPU (cores) | sim CPU (cores) | router CPU (cores) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for lv in levels:
        lines.append(
            f"| {lv['clients']} | {lv['state_rate_hz']:.2f} | {lv['state_rate_hz_change']:+.1%} | "
            f"{lv['status_latency_p50_us']:.0f} | {lv['status_latency_p50_us_change']:+.1%} | "
            f"{lv['spread_p50_us'][0]:.0f}–{lv['spread_p50_us'][1]:.0f} | "
            f"{lv['status_latency_p99_us']:.0f} | {lv['status_latency_p99_us_change']:+.1%} | "
            f"{lv['spread_p99_us'][0]:.0f}–{lv['spread_p99_us'][1]:.0f} | {lv['loadavg']:.1f} | "
            f"{lv['machine_cpu']:.0%} | {lv['client_cpu_cores']:.2f} | {lv['sim_cpu']:.2f} | {lv['router_cpu']:.2f} |")
    lines += ["", "Per round, in the order run: the robot's state rate (its own stamps) and states lost, the "
              "latency the robot reported at the round's end, targets it accepted per second; the queries "
              "answered / busy / lost (failed or timed out) with their p50/p99; the clients' own CPU, the "
              "machine's CPU use and 1-minute load average.", "",
              "| round | clients | state Hz | lost | p50 µs | p99 µs | targets/s | answered | busy | lost | q/s | "
              "query p50 ms | query p99 ms | clients' CPU | machine CPU | load |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for x in r["rounds"]:
        q = x["queries"]
        lines.append(
            f"| {x['round']} | {x['clients']} | {x['state_rate_hz']:.2f} | {x['states_lost']} | "
            f"{x['status_latency_p50_us']:.0f} | {x['status_latency_p99_us']:.0f} | {x['targets_per_s']:.0f} | "
            f"{q['answered']} | {q['busy']} | {q['lost']} | {q['queries_per_s']:.0f} | {q['latency_p50_ms']:.1f} | "
            f"{q['latency_p99_ms']:.1f} | {x['client_cpu_cores']:.2f} | {x['machine_cpu']:.0%} | "
            f"{x['loadavg_1min']:.1f} |")
    problems = [p for x in r["rounds"] for p in x["queries"]["problems"]]
    if problems:
        lines += ["", "First failures seen: " + "; ".join(sorted(set(problems))[:5])]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=5.0, help="queries/s per client; 0: as fast as answered")
    ap.add_argument("--sessions", type=int, default=1, help="clients (sessions) per client process")
    ap.add_argument("--timeout", type=float, default=10.0, help="query timeout, s")
    ap.add_argument("--settle", type=float, default=5.0, help="s after the clients start before measuring")
    ap.add_argument("--seconds", type=float, default=30.0, help="s measured per round")
    ap.add_argument("--rounds", type=int, default=3, choices=(1, 2, 3), help="rounds of each level")
    ap.add_argument("--out", type=Path, default=RESULTS / "load.md")
    ap.add_argument("--render", type=Path, metavar="JSON", help="write the .md again from a run's .json")
    ap.add_argument("--client", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--robot", default=ROBOT, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.client:
        return client_main(a.client, a.sessions, a.rate, a.timeout, a.robot)
    r = json.loads(a.render.read_text()) if a.render else run(a)
    levels, checks = verdict(r)
    r["levels"] = levels
    r["checks"] = [{"goal": g, "met": ok, "measured": m} for g, ok, m in checks]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(r, indent=1))
    a.out.write_text(markdown(r, levels, checks))
    print(f"wrote {a.out}")
    return 0 if all(ok for _, ok, _ in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
