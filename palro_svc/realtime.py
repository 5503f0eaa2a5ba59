"""Process priorities, CPU pinning and torch's thread pools: who gets the cores first.

A robot that follows 100 Hz targets shares a small machine with a model
training, a renderer, a viewer and clients. Linux gives every process the
cores on equal terms unless told otherwise, so a training run could stall
the control loop for tens of milliseconds (bench/results/soak.md). This
module is the one place that tells it:

- `request_realtime`: the robot asks for a real-time policy (SCHED_FIFO)
  for itself and every thread it starts afterwards, and says so when the OS
  refuses (no CAP_SYS_NICE, e.g. a container without `cap_add: SYS_NICE`),
  falling back to a better nice value, and to nothing when that is refused
  too. A real-time thread that sleeps between deadlines takes the core from
  any normal process the moment it wakes.
- `lower_priority`: the trainer, the renderer and the viewer are made
  nicer, so that what the robot leaves idle is theirs but a deadline is not.
- `pin`: the robot on chosen cores (`os.sched_setaffinity`).
- `cap_torch_threads`: torch's intra-op and inter-op pools to a few threads,
  so one job cannot put a thread on every core.
- `apply_env`: what a launcher (`palro up`, the demo, compose) asks of a
  process in its environment (PALRO_NICE, PALRO_CPUS, PALRO_TORCH_THREADS,
  PALRO_TORCH_INTEROP_THREADS), applied by the process itself at start, so
  every thread it later creates inherits it.

Linux keeps the policy, nice value and affinity per thread, and a new
thread inherits its creator's: the process must apply them before it starts
its threads (before its zenoh session opens), which is why the launcher
passes environment variables instead of changing a running process.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

log = logging.getLogger("palro.realtime")

NICE_ENV = "PALRO_NICE"
CPUS_ENV = "PALRO_CPUS"
RT_ENV = "PALRO_RT_PRIORITY"
TORCH_THREADS_ENV = "PALRO_TORCH_THREADS"
TORCH_INTEROP_ENV = "PALRO_TORCH_INTEROP_THREADS"

# The robot's real-time priority (1..99): above the kernel's default for
# threaded interrupts' neighbours in user space (1..10 are common for
# helpers), far below the kernel's own (50 for irq threads, 99 watchdog),
# so a robot bug cannot starve interrupt handling.
ROBOT_RT_PRIORITY = 20
# Without the right to a real-time policy, the nice value the robot asks
# for instead (a negative nice also needs CAP_SYS_NICE; unprivileged it is
# refused too, and the robot runs at the default).
ROBOT_FALLBACK_NICE = -10
# The nice value of work that can wait: at 10 the kernel's weights give a
# nice-0 thread ~10x its CPU share, at 19 ~70x.
BACKGROUND_NICE = 10

# The nice value of the processes on the targets' way to the robot: the
# router relays every target, the generator makes them at 100 Hz; late,
# the robot's watchdog holds. Better than the default, below the robot.
PATH_NICE = -5

# What `palro up` and the demo ask of each service (by `palro` command):
# the robot takes a real-time policy itself (NodeConfig.rt_priority); the
# targets' path a better nice value; the work that can wait a nicer one.
# Those not named run at the default.
STACK_NICE = {"router": PATH_NICE, "generator": PATH_NICE, "trainer": BACKGROUND_NICE, "view": BACKGROUND_NICE}
# What they ask for instead where the OS allows: the router relays every
# target and the generator makes them, so a normal process that has the
# core for its time slice (a few ms) must not delay them either. Below the
# robot's, so the robot's loop still comes first.
PATH_RT_PRIORITY = 10
STACK_RT = {"router": PATH_RT_PRIORITY, "generator": PATH_RT_PRIORITY}
# Services that load torch and the threads they may use (intra-op,
# inter-op): the RNNPB's matrices are tiny, one thread is fastest
# (palro_svc/rnnpb/config.py), and a second would only take a core the robot
# or another service needs.
TORCH_THREADS = 1
TORCH_INTEROP_THREADS = 1


@dataclass(frozen=True)
class Scheduling:
    """What this thread got: `policy` "fifo", "rr" or "other", its `nice`,
    and how it came about (`detail`, for the log and RobotStatus)."""

    policy: str
    priority: int
    nice: int
    detail: str

    def __str__(self) -> str:
        return self.detail


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: the calling thread only
        return []


def _current_nice() -> int:
    return os.getpriority(os.PRIO_PROCESS, 0)


def current() -> Scheduling:
    """The calling thread's policy and nice value."""
    pol = os.sched_getscheduler(0)
    name = {os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr"}.get(pol & ~getattr(os, "SCHED_RESET_ON_FORK", 0), "other")
    prio = os.sched_getparam(0).sched_priority
    nice = _current_nice()
    text = f"SCHED_{name.upper()} {prio}" if name != "other" else f"SCHED_OTHER nice {nice}"
    return Scheduling(name, prio, nice, text)


def request_realtime(priority: int = ROBOT_RT_PRIORITY, fallback_nice: int = ROBOT_FALLBACK_NICE,
                     policy: str = "fifo") -> Scheduling:
    """Ask for a real-time policy for the calling thread (and the threads it
    starts afterwards); on refusal a better nice value; report what came of it.

    `priority` 0 asks for nothing (returns the current scheduling)."""
    if priority <= 0:
        return current()
    if not 1 <= priority <= 99:
        raise ValueError(f"real-time priority {priority} is not in 1..99")
    pol = {"fifo": os.SCHED_FIFO, "rr": os.SCHED_RR}[policy]
    try:
        os.sched_setscheduler(0, pol, os.sched_param(priority))
        # The threads the process already has too (Python's parent watch,
        # numpy's pool): one of them holding the GIL at a normal priority
        # would make the loop wait behind whatever preempted it.
        for tid in _threads():
            try:
                os.sched_setscheduler(tid, pol, os.sched_param(priority))
            except OSError:  # gone meanwhile
                pass
        got = current()
        log.info("scheduling: %s", got)
        return got
    except (PermissionError, OSError) as exc:
        refused = f"SCHED_{policy.upper()} {priority} refused ({exc.strerror or exc})"
    try:
        if fallback_nice < _current_nice():
            os.setpriority(os.PRIO_PROCESS, 0, fallback_nice)
        got = current()
        detail = f"{got.detail}; {refused}"
    except (PermissionError, OSError) as exc:
        got = current()
        detail = f"{got.detail}; {refused}, nice {fallback_nice} refused too ({exc.strerror or exc})"
    log.warning("scheduling: %s — give the process CAP_SYS_NICE (compose: cap_add: [SYS_NICE]) "
                "for real-time timing", detail)
    return Scheduling(got.policy, got.priority, got.nice, detail)


def drop_realtime(nice: int) -> Scheduling:
    """Every thread of the process back to the normal policy, at `nice` (or
    the default when that is refused): for a process that asked for a
    real-time policy and then used more of a core than a loop that sleeps
    between its deadlines would."""
    for tid in _threads() or [0]:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:  # gone meanwhile, or the nice value refused: the default then
            pass
    return current()


def lower_priority(nice: int) -> int:
    """Make the calling thread (and those it starts afterwards) at least
    this nice, and back to the normal policy if it inherited a real-time
    one. Never refused: lowering one's own priority needs no privilege.
    Returns the nice value now."""
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    now = _current_nice()
    if nice > now:
        # Every thread the process has already (Python's parent watch): Linux
        # keeps the nice value per thread.
        for tid in _threads() or [0]:
            try:
                os.setpriority(os.PRIO_PROCESS, tid, min(nice, 19))
            except OSError:  # gone meanwhile
                pass
    return _current_nice()


def parse_cpus(text: str) -> set[int]:
    """"1" or "0,1" or "0-1" -> the set of CPU numbers."""
    cpus: set[int] = set()
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        lo, _, hi = part.partition("-")
        cpus.update(range(int(lo), int(hi or lo) + 1))
    return cpus


def pin(cpus: set[int]) -> set[int]:
    """Run the calling thread (and those it starts afterwards) on `cpus` only."""
    if cpus:
        available = os.sched_getaffinity(0)
        if not cpus <= available:
            raise ValueError(f"cpu(s) {sorted(cpus - available)} not available (this process may use "
                             f"{sorted(available)})")
        os.sched_setaffinity(0, cpus)
        log.info("pinned to cpu(s) %s", ",".join(map(str, sorted(cpus))))
    return os.sched_getaffinity(0)


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name, "").strip()
    if not raw:
        return default
    try:
        return int(raw)
    except ValueError:
        log.warning("ignoring %s=%r: not a whole number", name, raw)
        return default


def cap_torch_threads(intra: int | None = None, interop: int | None = None) -> tuple[int, int]:
    """Torch's intra-op threads (`set_num_threads`) and inter-op threads
    (`set_num_interop_threads`) to `intra` / `interop`, by default from
    PALRO_TORCH_THREADS / PALRO_TORCH_INTEROP_THREADS, else 1 and 1.

    The inter-op pool can be sized only before torch first uses it; a
    second call leaves it as it is."""
    import torch

    intra = _env_int(TORCH_THREADS_ENV, TORCH_THREADS) if intra is None else intra
    interop = _env_int(TORCH_INTEROP_ENV, TORCH_INTEROP_THREADS) if interop is None else interop
    if intra > 0:
        torch.set_num_threads(intra)
    if interop > 0:
        try:
            torch.set_num_interop_threads(interop)
        except RuntimeError:  # already started (or set) in this process: it stays
            pass
    return torch.get_num_threads(), torch.get_num_interop_threads()


def better_priority(nice: int) -> int:
    """Ask for a better (negative) nice value for the calling thread; a
    refusal (no CAP_SYS_NICE) is logged, not raised. Returns the nice now."""
    try:
        if nice < _current_nice():
            os.setpriority(os.PRIO_PROCESS, 0, max(nice, -20))
    except OSError as exc:
        log.warning("nice %d refused (%s): running at nice %d; give the process CAP_SYS_NICE", nice,
                    exc.strerror or exc, _current_nice())
    return _current_nice()


def apply_env(torch_threads: bool = False) -> None:
    """What the launcher asked of this process: PALRO_NICE (a nicer or, with
    the privilege, a better priority), PALRO_CPUS (pinning), and with
    `torch_threads` the torch caps. Call at start, before the process
    starts its threads."""
    nice = _env_int(NICE_ENV, 0)
    rt = _env_int(RT_ENV, 0)
    if rt > 0:
        request_realtime(rt, fallback_nice=min(nice, 0))
    elif nice > 0:
        log.info("priority: nice %d", lower_priority(nice))
    elif nice < 0:
        log.info("priority: nice %d", better_priority(nice))
    cpus = os.environ.get(CPUS_ENV, "").strip()
    if cpus:
        pin(parse_cpus(cpus))
    if torch_threads:
        intra, interop = cap_torch_threads()
        log.info("torch threads: %d intra-op, %d inter-op", intra, interop)


def stack_env(command: str) -> dict[str, str]:
    """The environment `palro up` and the demo give the process of `palro
    COMMAND`: its entry of STACK_NICE. A value the user set in the
    launcher's own environment wins."""
    env = {}
    if command in STACK_NICE and not os.environ.get(NICE_ENV):
        env[NICE_ENV] = str(STACK_NICE[command])
    if command in STACK_RT and not os.environ.get(RT_ENV):
        env[RT_ENV] = str(STACK_RT[command])
    return env
