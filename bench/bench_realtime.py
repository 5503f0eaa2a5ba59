"""The robot's timing while training, clients and the viewer run beside it (issue 27).

    python bench/bench_realtime.py                     # priorities as `palro up` sets them
    python bench/bench_realtime.py --no-priorities --out bench/results/realtime-nopriorities.md

One local stack started the way `palro up` starts it (palro_svc/jobs/stack.py,
so with the priorities of palro_svc/realtime.py unless `--no-priorities`):
router, sim, recorder, trainer, coordinator. A probe process written from
proto/ alone (zenoh and bindings protoc generated from the .proto files into
a folder of its own, nothing of this repository; like
tests/independent_client.py) puts the robot in follow, streams 100 Hz arm
targets at it and reads the robot's own state stamps and status.

Cases, in rounds interleaved in one run (each case once per pass, the order
rotated from pass to pass) so that the load other processes put on the
machine falls on every case alike:

- alone: the robot and the probe;
- training: a K = 16 model training at full speed (16 takes, 20 joints);
- clients: 50 clients querying takes, models, the coordinator's state, the
  robot's mode and description, 5 queries/s each, each its own session and
  process (bench/load.py's clients);
- viewer: `palro view` following the robot, and renders of 640x480 asked
  back to back (as a page showing the camera would);
- all: the three at once;
- training alone: the same training with the robot stopped (it is started
  again after the round), for the trainer's pace without the robot.

Per round (after `--settle` s, `--seconds` s measured): from the probe, the
state rate and jitter (|interval − 10 ms| between consecutive states, from
the robot's own stamps), the worst gap, states lost; from the robot's status
at the round's end, the target → motor latency p50/p99 (its last 2000
targets, 20 s: inside the round), the control loop's overruns and watchdog
holds during the round, its lateness p99/worst; the trainer's iterations per
second (from its progress); queries answered / busy / lost; the 1-minute load
average and the machine's CPU use. Goals: latency p99 ≤ 2 ms and jitter
p99 ≤ 1 ms in every case, no watchdog hold, training pace within 25 % of
training alone, every query answered. Results: bench/results/realtime.md/.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
ROBOT = "r1"
CASES = ("alone", "training", "clients", "viewer", "all", "training alone")
LOADS = {"alone": (), "training": ("training",), "clients": ("clients",), "viewer": ("viewer",),
         "all": ("training", "clients", "viewer"), "training alone": ("training", "no robot")}
GOALS = {"latency_p99_us": 2000.0, "jitter_p99_us": 1000.0, "training_slowdown": 0.25}
N_CLIENTS = 50
K_TAKES = 16


# -- the probe: zenoh and the .proto files' bindings, nothing else -------------------

def probe_main(endpoint: str, bindings: str, robot: str) -> int:
    """Streams targets and measures; told `mark` / `end` / `quit` on stdin,
    it answers each `end` with one JSON line about the time since `mark`."""
    import importlib.util
    import math

    import zenoh

    spec = importlib.util.spec_from_file_location("robot_pb2", f"{bindings}/palro/v1/robot_pb2.py")
    pb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pb)
    enc = "application/protobuf;palro.v1."
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    lock = threading.Lock()
    states: list[tuple[int, int]] = []  # (seq, stamp_ns)
    statuses: list = []
    stop = threading.Event()
    send_late_us: list[float] = []

    def on_state(sample):
        m = pb.JointState()
        m.ParseFromString(sample.payload.to_bytes())
        with lock:
            states.append((m.seq, m.stamp_ns))

    def on_status(sample):
        m = pb.RobotStatus()
        m.ParseFromString(sample.payload.to_bytes())
        with lock:
            statuses.append(m)

    with zenoh.open(conf) as session:
        desc = None
        for _ in range(60):
            replies = list(session.get(f"palro/{robot}/description", timeout=5))
            if replies and replies[0].ok is not None:
                desc = pb.RobotDescription()
                desc.ParseFromString(replies[0].ok.payload.to_bytes())
                break
            time.sleep(0.5)
        if desc is None:
            print(json.dumps({"error": "no description"}), flush=True)
            return 1
        names = [j.name for j in desc.joints]
        home = [j.home for j in desc.joints]
        arms = [names.index(n) for n in ("l_shoulder_pitch", "r_shoulder_pitch", "head_pan") if n in names]
        rep = list(session.get(f"palro/{robot}/mode/set", timeout=5, encoding=enc + "ModeRequest",
                               payload=pb.ModeRequest(mode=pb.MODE_FOLLOW).SerializeToString()))
        if not rep or rep[0].ok is None:
            print(json.dumps({"error": "mode/set refused"}), flush=True)
            return 1
        subs = [session.declare_subscriber(f"palro/{robot}/joints/state", on_state),
                session.declare_subscriber(f"palro/{robot}/status", on_status)]
        pub = session.declare_publisher(f"palro/{robot}/joints/target", encoding=enc + "JointTarget",
                                        priority=zenoh.Priority.REAL_TIME,
                                        congestion_control=zenoh.CongestionControl.DROP, express=True)

        def send() -> None:
            t0 = time.monotonic()
            i = 0
            while not stop.is_set():
                due = t0 + i / 100.0
                while (left := due - time.monotonic()) > 0:
                    time.sleep(left - 0.0005 if left > 0.002 else 0.0002)
                late = time.monotonic() - due
                ph = i / 100.0
                goal = list(home)
                for k, j in enumerate(arms):
                    goal[j] = home[j] + 0.4 * math.sin(2 * math.pi * 0.5 * ph + k)
                i += 1
                pub.put(pb.JointTarget(stamp_ns=time.time_ns(), seq=i, position=goal,
                                       source="realtime-probe").SerializeToString())
                with lock:
                    send_late_us.append(late * 1e6)
                if late > 0.5:  # a stall: restart the schedule rather than burst
                    t0, i = time.monotonic(), 0

        sender = threading.Thread(target=send, daemon=True)
        sender.start()
        print("ready", flush=True)
        first = None
        for line in sys.stdin:
            cmd = line.strip()
            if cmd == "follow":  # the robot was restarted: it starts in hold
                rep = list(session.get(f"palro/{robot}/mode/set", timeout=5, encoding=enc + "ModeRequest",
                                       payload=pb.ModeRequest(mode=pb.MODE_FOLLOW).SerializeToString()))
                print("ok" if rep and rep[0].ok is not None else "refused", flush=True)
            elif cmd == "mark":
                with lock:
                    states.clear()
                    send_late_us.clear()
                    first = statuses[-1] if statuses else None
                    statuses.clear()
            elif cmd == "end":
                with lock:
                    st, sts, sl = list(states), list(statuses), sorted(send_late_us)
                print(json.dumps(_probe_stats(st, sts, first, sl)), flush=True)
            elif cmd == "quit":
                break
        stop.set()
        sender.join(2)
        for s in subs:
            s.undeclare()
        pub.undeclare()
    return 0


def _pct(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return 0.0
    return float(sorted_values[min(len(sorted_values) - 1, int(len(sorted_values) * q))])


def _probe_stats(states, statuses, first, send_late) -> dict:
    intervals, lost = [], 0
    for (s0, t0), (s1, t1) in zip(states, states[1:]):
        if s1 == s0 + 1:
            intervals.append((t1 - t0) / 1e3)  # µs
        elif s1 > s0 + 1:
            lost += s1 - s0 - 1
    jitter = sorted(abs(x - 10_000.0) for x in intervals)
    span = (states[-1][1] - states[0][1]) / 1e9 if len(states) > 1 else 0.0
    last = statuses[-1] if statuses else None

    def delta(field):
        if last is None:
            return -1
        return int(getattr(last, field) - (getattr(first, field) if first is not None else 0))

    return {
        "states": len(states), "state_rate_hz": (len(states) - 1) / span if span else 0.0, "states_lost": lost,
        "jitter_p50_us": _pct(jitter, 0.5), "jitter_p99_us": _pct(jitter, 0.99),
        "worst_gap_ms": max(intervals) / 1e3 if intervals else 0.0,
        "latency_p50_us": last.target_latency_p50_us if last else 0.0,
        "latency_p99_us": last.target_latency_p99_us if last else 0.0,
        "mode_follow": bool(last and last.mode == 2),
        "overruns": delta("loop_overruns"), "watchdog_holds": delta("watchdog_holds"),
        "loop_late_p99_us": max((s.loop_late_p99_us for s in statuses), default=0.0),
        "loop_late_max_us": max((s.loop_late_max_us for s in statuses), default=0.0),
        "scheduling": last.scheduling if last else "",
        "holding_seen": sum(1 for s in statuses if s.watchdog_holding),
        "send_late_p99_us": _pct(send_late, 0.99), "send_late_max_us": send_late[-1] if send_late else 0.0,
    }


# -- the loads ----------------------------------------------------------------------------

def cpu_seconds(pid: int) -> float:
    """utime + stime of one process, from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError):
        return float("nan")


def machine_cpu() -> tuple[int, int]:
    v = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return sum(v) - v[3] - v[4], sum(v)


def put_takes(session) -> list[str]:
    """K synthetic demonstrations of 4 s: each moves both arms and the head
    in its own rhythm around the home pose (well inside the limits)."""
    import numpy as np

    from palro_svc.recorder.client import TakesClient
    from palro_svc.robot.model import JOINT_NAMES
    from palro_sim.humanoid import load_model

    model = load_model()
    client = TakesClient(session, ROBOT, timeout=30)
    t = np.arange(0.0, 4.0, 0.01)
    names = []
    for k in range(K_TAKES):
        q = np.tile(model.home, (t.size, 1))
        for j, name in enumerate(("l_shoulder_pitch", "r_shoulder_pitch", "l_elbow", "r_elbow", "head_pan")):
            i = JOINT_NAMES.index(name)
            q[:, i] += 0.3 * np.sin(2 * np.pi * (0.25 + 0.05 * k) * t + 0.7 * j * (k % 4))
        name = f"rt_{k:02d}"
        client.put_arrays(name, t, np.clip(q, model.lower, model.upper), JOINT_NAMES, overwrite=True)
        names.append(name)
    return names


class Training:
    """A K = 16 job of 1 000 000 iterations, started and cancelled per round;
    its pace from the trainer's progress."""

    def __init__(self, session, takes: list[str]):
        from palro.v1 import trainer_pb2
        from palro_svc import bus
        from palro_svc.bus.keys import TRAINER_PROGRESS

        self.session, self.takes, self.pb, self.bus = session, takes, trainer_pb2, bus
        self.lock = threading.Lock()
        self.progress: list[tuple[float, int]] = []
        self.job = None
        self.sub = bus.subscribe(session, TRAINER_PROGRESS, trainer_pb2.JobStatus, self._on)

    def _on(self, m) -> None:
        if self.job is not None and m.job_id == self.job and m.state == "running":
            with self.lock:
                self.progress.append((time.monotonic(), m.iteration))

    def start(self) -> None:
        from palro_svc.bus.keys import TRAINER_TRAIN

        st = self.bus.call(self.session, TRAINER_TRAIN, self.pb.TrainRequest(
            takes=self.takes, iterations=1_000_000, seed=3), self.pb.JobStatus, 60)
        self.job = st.job_id
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            with self.lock:
                if self.progress:
                    return
            time.sleep(0.2)
        raise RuntimeError("the training job did not start running")

    def mark(self) -> None:
        with self.lock:
            self.progress.clear()

    def pace(self) -> float:
        """Iterations per second since `mark`."""
        with self.lock:
            p = list(self.progress)
        if len(p) < 2 or p[-1][0] <= p[0][0]:
            return 0.0
        return (p[-1][1] - p[0][1]) / (p[-1][0] - p[0][0])

    def stop(self) -> None:
        from palro_svc.bus.keys import TRAINER_CANCEL

        if self.job is not None:
            self.bus.call(self.session, TRAINER_CANCEL, self.pb.JobRef(job_id=self.job), self.pb.JobStatus, 30)
            self.job = None
        with self.lock:
            self.progress.clear()

    def close(self) -> None:
        self.sub.undeclare()


class Viewer:
    """`palro view` following the robot, and renders asked back to back."""

    def __init__(self, stack, log_dir: Path, session):
        self.stack, self.log_dir, self.session = stack, log_dir, session
        self.proc = None
        self.stop_ev = threading.Event()
        self.thread = None
        self.renders = {"answered": 0, "busy": 0, "failed": 0}
        self.k = 0

    def start(self) -> None:
        from palro_svc.jobs.stack import free_port

        self.k += 1
        log = self.log_dir / f"view-{self.k}.log"
        self.proc = self.stack.start("view", "--robot", ROBOT, "--port", str(free_port()), "--grpc-port",
                                     str(free_port()), "--host", "127.0.0.1", name=f"view-{self.k}")
        deadline = time.monotonic() + 90
        while "following" not in (log.read_text(errors="replace") if log.exists() else ""):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError(f"the viewer did not follow the robot (see {log})")
            time.sleep(0.2)
        self.stop_ev.clear()
        self.thread = threading.Thread(target=self._render_loop, daemon=True)
        self.thread.start()

    def _render_loop(self) -> None:
        from palro.v1 import robot_pb2
        from palro_svc import bus
        from palro_svc.bus.keys import RobotKeys
        from palro_svc.errors import PalroError

        key = RobotKeys(ROBOT).render
        while not self.stop_ev.is_set():
            try:
                bus.call(self.session, key, robot_pb2.RenderRequest(width=640, height=480), robot_pb2.RenderReply, 30)
                self.renders["answered"] += 1
            except PalroError as exc:
                self.renders["busy" if exc.code == "busy" else "failed"] += 1
                self.stop_ev.wait(0.1)

    def stop(self) -> None:
        from palro_svc.jobs.stack import stop_processes

        self.stop_ev.set()
        if self.thread is not None:
            self.thread.join(35)
        if self.proc is not None:
            stop_processes([("view", self.proc)])
            self.stack.procs[:] = [(n, p) for n, p in self.stack.procs if p is not self.proc]
            self.proc = None


def bindings_dir(tmp: Path) -> Path:
    out = tmp / "bindings"
    subprocess.run([sys.executable, str(ROOT / "proto" / "generate.py"), "--out", str(out)], check=True,
                   capture_output=True)
    return out


def run(a) -> dict:
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "bench"))
    import tempfile

    from load import Clients

    from palro.v1 import robot_pb2  # noqa: F401  (the stack's side only; the probe has its own bindings)
    from palro_svc import bus, realtime
    from palro_svc.jobs.stack import LocalStack, stop_processes

    tmp = Path(tempfile.mkdtemp(prefix="palro-rt-"))
    os.environ["PALRO_DATA"] = str(tmp / "data")
    if a.no_priorities:
        # Every process at the default: a value of the launcher's own wins over the stack's table.
        os.environ[realtime.NICE_ENV] = "0"
        os.environ[realtime.RT_ENV] = "0"
    sim_args = ["sim", "--robot", ROBOT] + (["--rt-priority", "0"] if a.no_priorities else [])
    bindings = bindings_dir(tmp)
    rounds: list[dict] = []
    alone: list[float] = []
    cases = tuple(c for c in CASES if c in a.cases.split(",")) if a.cases else CASES
    order = [list(cases[i:] + cases[:i]) for i in range(a.passes)]
    with LocalStack(tmp / "logs") as stack:
        pids = {svc: stack.start(svc, "--robot", ROBOT).pid for svc in ("recorder", "trainer", "coordinator")}
        sim = stack.start(*sim_args, name="sim")
        with bus.open_session(stack.bus_config) as s:
            stack.wait_alive(s, ["sim", "recorder", "trainer", "coordinator"])
            takes = put_takes(s)
            training = Training(s, takes)

            def stop_robot() -> None:
                stop_processes([("sim", sim)])
                stack.procs[:] = [(n, p) for n, p in stack.procs if p is not sim]

            def start_robot():
                p = stack.start(*sim_args, name="sim")
                stack.wait_alive(s, ["sim"])
                return p

            viewer = Viewer(stack, tmp / "logs", s)
            probe = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--probe", stack.endpoint,
                                      "--bindings", str(bindings)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, env=stack.env, cwd=tmp)
            try:
                if probe.stdout.readline().strip() != "ready":
                    raise RuntimeError("the probe did not start")
                if not a.no_priorities:
                    # The probe plays the generator: the priority `palro up` gives it, on
                    # every thread (it knows nothing of palro_svc.realtime).
                    for tid in os.listdir(f"/proc/{probe.pid}/task"):
                        os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(realtime.PATH_RT_PRIORITY))
                with Clients(stack.endpoint, N_CLIENTS, 1, 5.0, 10.0) as clients:
                    for k, case in enumerate(c for o in order for c in o):
                        loads = LOADS[case]
                        if "training" in loads:
                            training.start()  # it needs the robot (its limits) to start
                        if "no robot" in loads:
                            stop_robot()
                            time.sleep(a.settle)
                            training.mark()
                            m0, c0, w0 = machine_cpu(), cpu_seconds(pids["trainer"]), time.monotonic()
                            time.sleep(a.seconds)
                            pace = training.pace()
                            m1, c1, w1 = machine_cpu(), cpu_seconds(pids["trainer"]), time.monotonic()
                            training.stop()
                            sim = start_robot()
                            probe.stdin.write("follow\n")
                            probe.stdin.flush()
                            if probe.stdout.readline().strip() != "ok":
                                raise RuntimeError("the restarted robot refused follow")
                            alone.append(pace)
                            rounds.append({"round": k + 1, "case": case, "training_it_s": pace,
                                           "trainer_cpu_cores": (c1 - c0) / (w1 - w0),
                                           "loadavg_1min": os.getloadavg()[0],
                                           "machine_cpu": (m1[0] - m0[0]) / max(1, m1[1] - m0[1])})
                            print(f"round {k + 1:2d} {case}: train {pace:.1f} it/s  load "
                                  f"{os.getloadavg()[0]:.1f}", flush=True)
                            continue
                        active = clients.go(N_CLIENTS) if "clients" in loads else []
                        if "viewer" in loads:
                            viewer.start()
                        time.sleep(a.settle)
                        renders0 = dict(viewer.renders)
                        training.mark()
                        m0, c0, w0 = machine_cpu(), cpu_seconds(pids["trainer"]), time.monotonic()
                        probe.stdin.write("mark\n")
                        probe.stdin.flush()
                        time.sleep(a.seconds)
                        probe.stdin.write("end\n")
                        probe.stdin.flush()
                        row = {"round": k + 1, "case": case, **json.loads(probe.stdout.readline())}
                        m1, c1, w1 = machine_cpu(), cpu_seconds(pids["trainer"]), time.monotonic()
                        row["training_it_s"] = training.pace() if "training" in loads else None
                        row["trainer_cpu_cores"] = (c1 - c0) / (w1 - w0) if "training" in loads else None
                        row["loadavg_1min"] = os.getloadavg()[0]
                        row["machine_cpu"] = (m1[0] - m0[0]) / max(1, m1[1] - m0[1])
                        row["queries"] = clients.stop(active) if active else None
                        row["renders"] = ({f: viewer.renders[f] - renders0[f] for f in renders0}
                                          if "viewer" in loads else None)
                        if "viewer" in loads:
                            viewer.stop()
                        if "training" in loads:
                            training.stop()
                        rounds.append(row)
                        q = row["queries"]
                        print(f"round {k + 1:2d} {case:8s}: latency p99 {row['latency_p99_us']:7.0f} µs  jitter p99 "
                              f"{row['jitter_p99_us']:6.0f} µs  gap {row['worst_gap_ms']:5.1f} ms  overruns "
                              f"{row['overruns']}  holds {row['watchdog_holds']}  lost {row['states_lost']}"
                              + (f"  train {row['training_it_s']:.1f} it/s" if row["training_it_s"] else "")
                              + (f"  queries {q['answered']}/{q['sent']}" if q else "")
                              + f"  load {row['loadavg_1min']:.1f}", flush=True)
            finally:
                try:
                    probe.stdin.write("quit\n")
                    probe.stdin.flush()
                    probe.wait(10)
                except (BrokenPipeError, subprocess.TimeoutExpired):
                    probe.kill()
                viewer.stop()
            training.close()
    return {"priorities": not a.no_priorities, "cases_arg": a.cases, "settle_s": a.settle, "seconds": a.seconds, "order": order,
            "rounds": rounds, "training_alone_it_s": alone, "cpus": os.cpu_count(),
            "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


# -- the soak: bench/soak.py's whole stack, the robot's holds and overruns counted ----------

def soak(minutes: float, out: Path) -> int:
    """bench/soak.py (the whole stack working: a model training, the
    coordinator learning with the simulated instructor, takes recorded back
    to back, the listener fed speech, five watchers) for `minutes`, with its
    watch also counting, from the robot's status, the watchdog holds and the
    control loop's overruns per interval."""
    sys.path.insert(0, str(ROOT / "bench"))
    import soak as soakmod

    class Watch(soakmod.Watch):
        def __init__(self, session):
            self.first = self.last = None
            self.holding = 0
            super().__init__(session)

        def _on_status(self, msg) -> None:
            super()._on_status(msg)
            with self.lock:
                self.first = self.first or msg
                self.last = msg
                self.holding += bool(msg.watchdog_holding and msg.mode == 2)

        def take(self) -> dict:
            row = super().take()
            with self.lock:
                first, last, holding = self.first, self.last, self.holding
                self.first, self.holding = last, 0
            row["watchdog_holds"] = int(last.watchdog_holds - first.watchdog_holds) if last else -1
            row["loop_overruns"] = int(last.loop_overruns - first.loop_overruns) if last else -1
            row["loop_late_max_us"] = last.loop_late_max_us if last else 0.0
            row["statuses_holding"] = holding
            row["scheduling"] = last.scheduling if last else ""
            row["loadavg_1min"] = os.getloadavg()[0]
            return row

    soakmod.Watch = Watch
    sys.argv = ["soak.py", "--minutes", str(minutes), "--interval", "30", "--take-s", "30", "--out", str(out)]
    code = soakmod.main()
    r = json.loads(out.with_suffix(".json").read_text())
    samples = r["samples"][1:]  # the first interval holds the robot's start and the first follow
    holds = sum(x["watchdog_holds"] for x in samples)
    lines = ["", "## The robot's timing over the soak (bench/bench_realtime.py --soak)", "",
             f"Watchdog holds (RobotStatus.watchdog_holds, each interval after the first): **{holds}**; control "
             f"loop overruns: {sum(x['loop_overruns'] for x in samples)}; the robot's scheduling: "
             f"`{samples[-1]['scheduling'] if samples else '?'}`. The generator puts the robot in hold itself "
             "when a play ends, and entering follow is not counted, so a hold counted here is targets that "
             "stopped mid-play for the watchdog time (0.25 s): the generator or the bus stalled.", "",
             "| t s | holds | overruns | loop late max µs | latency p99 µs | state Hz | lost | load |",
             "|---|---|---|---|---|---|---|---|"]
    for x in r["samples"]:
        lines.append(f"| {x['t_s']:.0f} | {x['watchdog_holds']} | {x['loop_overruns']} | {x['loop_late_max_us']:.0f} | "
                     f"{x['latency_p99_us']:.0f} | {x['state_rate_hz']:.1f} | {x['states_lost']} | "
                     f"{x['loadavg_1min']:.1f} |")
    out.write_text(out.read_text() + "\n".join(lines) + "\n")
    return code


# -- the verdict ------------------------------------------------------------------------

def verdict(r: dict) -> tuple[list[dict], list[tuple[str, bool, str]]]:
    import numpy as np

    by: dict[str, list[dict]] = {}
    for row in r["rounds"]:
        by.setdefault(row["case"], []).append(row)
    alone_pace = float(np.median(r["training_alone_it_s"]))
    cases, checks = [], []
    for case in CASES:
        rows = by.get(case, [])
        if "no robot" in LOADS[case]:
            continue
        if not rows:
            continue
        c = {"case": case, "rounds": len(rows),
             "latency_p50_us": max(x["latency_p50_us"] for x in rows),
             "latency_p99_us": max(x["latency_p99_us"] for x in rows),
             "jitter_p99_us": max(x["jitter_p99_us"] for x in rows),
             "worst_gap_ms": max(x["worst_gap_ms"] for x in rows),
             "states_lost": sum(x["states_lost"] for x in rows),
             "overruns": sum(max(0, x["overruns"]) for x in rows),
             "watchdog_holds": sum(max(0, x["watchdog_holds"]) for x in rows),
             "loop_late_max_us": max(x["loop_late_max_us"] for x in rows),
             "loadavg": [min(x["loadavg_1min"] for x in rows), max(x["loadavg_1min"] for x in rows)],
             "machine_cpu": float(np.median([x["machine_cpu"] for x in rows]))}
        paces = [x["training_it_s"] for x in rows if x["training_it_s"]]
        c["training_it_s"] = float(np.median(paces)) if paces else None
        qs = [x["queries"] for x in rows if x["queries"]]
        c["queries"] = {f: sum(q[f] for q in qs) for f in ("sent", "answered", "busy", "lost")} if qs else None
        rs = [x["renders"] for x in rows if x["renders"]]
        c["renders"] = {f: sum(q[f] for q in rs) for f in ("answered", "busy", "failed")} if rs else None
        cases.append(c)
        checks.append((f"{case}: target → motor latency p99 ≤ 2 ms (worst round)",
                       c["latency_p99_us"] <= GOALS["latency_p99_us"], f"{c['latency_p99_us']:.0f} µs"))
        checks.append((f"{case}: state jitter p99 ≤ 1 ms (worst round)",
                       c["jitter_p99_us"] <= GOALS["jitter_p99_us"], f"{c['jitter_p99_us']:.0f} µs"))
        checks.append((f"{case}: no watchdog hold", c["watchdog_holds"] == 0,
                       f"{c['watchdog_holds']} holds, {c['overruns']} loop overruns"))
        if c["training_it_s"] is not None:
            slow = alone_pace / c["training_it_s"] - 1 if c["training_it_s"] else float("inf")
            c["training_slowdown"] = slow
            checks.append((f"{case}: training time within +25 % of training alone", slow <= GOALS["training_slowdown"],
                           f"{c['training_it_s']:.1f} it/s against {alone_pace:.1f} alone ({slow:+.0%} time)"))
        if c["queries"] is not None:
            q = c["queries"]
            checks.append((f"{case}: every query answered", q["lost"] == 0,
                           f"{q['answered']} of {q['sent']} answered, {q['busy']} busy, {q['lost']} lost"))
    return cases, checks


def _pace(x: dict) -> str:
    """Iterations/s, and the trainer's CPU (cores) where measured."""
    if not x.get("training_it_s"):
        return "—"
    cpu = x.get("trainer_cpu_cores")
    return f"{x['training_it_s']:.1f}" + (f" ({cpu:.2f} cores)" if cpu is not None else "")


def markdown(r: dict, cases: list[dict], checks: list) -> str:
    flag = (" --no-priorities" if not r["priorities"] else "") + (f" --cases '{r['cases_arg']}'"
                                                                   if r.get("cases_arg") else "")
    pri = ("the priorities `palro up` sets (the robot SCHED_FIFO 20, its loop 21; the router and the probe, "
           "which plays the generator, SCHED_FIFO 10; the trainer, the viewer and the render worker nice 10; "
           "torch 1 intra-op + 1 inter-op thread)" if r["priorities"] else
           "every process at the default priority (`--no-priorities`: no real-time policy, no nice values)")
    order = "; ".join(" ".join(o) for o in r["order"])
    lines = [
        "# The robot's timing beside training, clients and the viewer",
        "",
        f"`python bench/bench_realtime.py --passes {len(r['order'])} --seconds {r['seconds']:g}{flag}` "
        f"({r['when']}): {pri}. A probe written from proto/ alone streams 100 Hz targets and reads the robot's "
        f"stamps and status. Rounds of {r['settle_s']:g} s settling + {r['seconds']:g} s measured, interleaved "
        f"({order}), on a {r['cpus']}-core machine: the load average is given beside every result (what other "
        "jobs add to it falls on every case alike).",
        "",
        "| goal | met | measured |",
        "|---|---|---|",
    ]
    lines += [f"| {g} | {'yes' if ok else '**no**'} | {m} |" for g, ok, m in checks]
    lines += ["", "Training alone (the robot stopped), its rounds in the order run: "
              + ", ".join(f"{x:.1f}" for x in r["training_alone_it_s"]) + " iterations/s (load "
              + ", ".join(f"{x['loadavg_1min']:.1f}" for x in r["rounds"] if x["case"] == "training alone")
              + ").", "",
              "Per case (worst round; counts summed over its rounds):", "",
              "| case | rounds | latency p50 µs | latency p99 µs | jitter p99 µs | worst gap ms | lost | overruns | "
              "holds | loop late max µs | training it/s | queries answered/sent | renders | load avg | machine CPU |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in cases:
        q, rd = c["queries"], c["renders"]
        lines.append(
            f"| {c['case']} | {c['rounds']} | {c['latency_p50_us']:.0f} | {c['latency_p99_us']:.0f} | "
            f"{c['jitter_p99_us']:.0f} | {c['worst_gap_ms']:.1f} | {c['states_lost']} | {c['overruns']} | "
            f"{c['watchdog_holds']} | {c['loop_late_max_us']:.0f} | "
            f"{c['training_it_s']:.1f} | " if c["training_it_s"] else
            f"| {c['case']} | {c['rounds']} | {c['latency_p50_us']:.0f} | {c['latency_p99_us']:.0f} | "
            f"{c['jitter_p99_us']:.0f} | {c['worst_gap_ms']:.1f} | {c['states_lost']} | {c['overruns']} | "
            f"{c['watchdog_holds']} | {c['loop_late_max_us']:.0f} | — | ")
        lines[-1] += (f"{q['answered']}/{q['sent']} | " if q else "— | ") + (
            f"{rd['answered']} ({rd['busy']} busy, {rd['failed']} failed) | " if rd else "— | ") + (
            f"{c['loadavg'][0]:.1f}–{c['loadavg'][1]:.1f} | {c['machine_cpu']:.0%} |")
    lines += ["", "Per round, in the order run:", "",
              "| round | case | state Hz | jitter p50 µs | jitter p99 µs | gap ms | lost | latency p50 µs | "
              "latency p99 µs | overruns | holds | loop late p99 µs | probe send late p99 µs | training it/s (trainer CPU) | "
              "load | machine CPU |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for x in r["rounds"]:
        if x["case"] == "training alone":
            lines.append(f"| {x['round']} | {x['case']} | — | — | — | — | — | — | — | — | — | — | — | "
                         f"{_pace(x)} | {x['loadavg_1min']:.1f} | {x['machine_cpu']:.0%} |")
            continue
        lines.append(
            f"| {x['round']} | {x['case']} | {x['state_rate_hz']:.2f} | {x['jitter_p50_us']:.0f} | "
            f"{x['jitter_p99_us']:.0f} | {x['worst_gap_ms']:.1f} | {x['states_lost']} | {x['latency_p50_us']:.0f} | "
            f"{x['latency_p99_us']:.0f} | {x['overruns']} | {x['watchdog_holds']} | {x['loop_late_p99_us']:.0f} | "
            f"{x['send_late_p99_us']:.0f} | " + _pace(x)
            + f" | {x['loadavg_1min']:.1f} | {x['machine_cpu']:.0%} |")
    sched = sorted({x["scheduling"] for x in r["rounds"] if "scheduling" in x})
    lines += ["", "The robot's control loop reported its scheduling as: " + "; ".join(f"`{s}`" for s in sched) + "."]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--passes", type=int, default=2, help="rounds of each case (each pass rotates the order)")
    ap.add_argument("--settle", type=float, default=5.0, help="s after a case's loads start before measuring")
    ap.add_argument("--seconds", type=float, default=25.0, help="s measured per round (≥ 20: the status' window)")
    ap.add_argument("--no-priorities", action="store_true", help="every process at the default priority")
    ap.add_argument("--cases", default="", help="comma separated, of: " + ", ".join(CASES) + " (default: all)")
    ap.add_argument("--out", type=Path, default=RESULTS / "realtime.md")
    ap.add_argument("--render", type=Path, metavar="JSON", help="write the .md again from a run's .json")
    ap.add_argument("--soak", type=float, metavar="MINUTES", help="instead: bench/soak.py's whole stack for MINUTES, "
                    "counting watchdog holds and overruns (bench/results/realtime-soak.md)")
    ap.add_argument("--probe", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--bindings", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.probe:
        return probe_main(a.probe, a.bindings, ROBOT)
    if a.soak:
        return soak(a.soak, RESULTS / "realtime-soak.md" if a.out == RESULTS / "realtime.md" else a.out)
    r = json.loads(a.render.read_text()) if a.render else run(a)
    cases, checks = verdict(r)
    r["cases"] = cases
    r["checks"] = [{"goal": g, "met": ok, "measured": m} for g, ok, m in checks]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(r, indent=1))
    a.out.write_text(markdown(r, cases, checks))
    print(f"wrote {a.out}")
    return 0 if all(ok for _, ok, _ in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
