"""`palro coordinator`: learns a complex behaviour from good/bad (section 2.2).

Read top to bottom:

1. `palro/<robot>/coordinator/learn` (worker thread) checks the request,
   gets the model's info over the bus (its primitives' PB vectors are the
   states' and actions' meaning), loads or creates the task's table for that
   model, and starts the run thread. A task's table belongs to its model:
   moving a task to another model is explicit (`new_model`).
2. The run thread plays trials. Per step: the state from the state design,
   an ε-greedy action (Step 3), the primitive played through the generator
   (`palro/<robot>/generator/play`), then a wait for the step's reward
   (`palro/<robot>/reward`). The step waiting is published on
   `palro/<robot>/coordinator/step`.
3. A reward is matched to the active step in the subscriber callback: one
   for an older step, for no active step or for a step already rewarded is
   ignored and counted, never applied elsewhere; a non-finite or zero value
   is refused. The sign decides good/bad; the task's R (Table 2) is applied.
4. Eq. (6) updates Q, the record is saved crash-safe, and only then is the
   step status published with the reward applied (the acknowledgement).
   A coordinator killed at any moment resumes the run, its trial count, the
   trial in progress and its table, when started again.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from palro.v1 import common_pb2, coordinator_pb2, generator_pb2, trainer_pb2
from palro_svc import bus, realtime
from palro_svc.coordinator.qlearning import DEFAULT_STATE_DESIGN, QTable, StateDesign, TrialStepper, greedy_sequence
from palro_svc.coordinator.table_store import TableStore, TaskParams, TaskRecord, check_task_name
from palro_svc.errors import BadRequest, Busy, BusError, Conflict, PalroError
from palro_svc.paths import data_dir

log = logging.getLogger("palro.coordinator")

COUNTERS = ("applied", "stale", "duplicate", "no_active_step", "refused", "timeouts")
# After this many steps in a row without a reward nobody is judging: the run
# pauses instead of playing trials forever (see docs/coordinator.md).
MAX_SILENT_STEPS = 3
# How long `stop` waits for the run to end before it answers. The run sees
# its stop within a fraction of a second in every phase (the play and the
# reward wait both watch it), so this only bounds the answer; a run still
# finishing then is reported as phase "stopping".
STOP_ANSWER_S = 2.0


@dataclass
class CoordinatorConfig:
    data_dir: Path | None = None
    status_hz: float = 2.0
    # How long a resumed run waits for the generator to be on the bus.
    resume_wait_s: float = 60.0


@dataclass
class _Active:
    """The step that may be rewarded now."""

    task: str
    trial: int
    step: int
    reward: coordinator_pb2.Reward | None = None


def _counters_msg(c: dict) -> coordinator_pb2.RewardCounters:
    return coordinator_pb2.RewardCounters(**{k: int(c.get(k, 0)) for k in COUNTERS})


class CoordinatorService:
    def __init__(self, ctx: bus.ServiceContext, config: CoordinatorConfig):
        self.session = ctx.session
        self.config = config
        self.keys = ctx.keys
        self.store = TableStore(data_dir(config.data_dir) / ctx.robot / "coordinator")
        self.refusals = ctx.refusals
        self._cond = threading.Condition()
        self._active: _Active | None = None
        self._rewarded: dict[tuple[str, int, int], bool] = {}  # recent steps already answered
        self._idle_counters = {k: 0 for k in COUNTERS}        # rewards while no task runs
        self._rec: TaskRecord | None = None
        self._design: StateDesign | None = None
        self._status = coordinator_pb2.StepStatus(phase="idle")
        self._run_thread: threading.Thread | None = None
        # Each run (or resume waiting to become one) has its own stop event:
        # a stop can never be undone by the next run starting.
        self._run_stop = threading.Event()
        self._run_stop.set()
        self._resuming: str | None = None  # the task a restart is about to resume
        self._streak = 0
        self._last_ignored_pub = 0.0
        self._status_pub = ctx.publisher(self.keys.coordinator("step"), coordinator_pb2.StepStatus, bus.EVENT)
        self._trial_pub = ctx.publisher(self.keys.coordinator("trial"), coordinator_pb2.TrialResult, bus.EVENT)

    # -- rewards (zenoh's thread: short) -------------------------------------
    def on_reward(self, msg: coordinator_pb2.Reward) -> None:
        with self._cond:
            counters = self._rec.counters if self._rec is not None else self._idle_counters
            act = self._active
            if not math.isfinite(msg.value) or msg.value == 0.0:
                counters["refused"] = counters.get("refused", 0) + 1
                self.refusals.refuse("reward", f"value {msg.value!r} is neither good (> 0) nor bad (< 0)")
                return
            task = msg.task or (act.task if act is not None else "")
            if msg.HasField("trial") and msg.HasField("step") and (task, msg.trial, msg.step) in self._rewarded:
                why = "duplicate"
            elif act is None or (msg.task and msg.task != act.task):
                why = "no_active_step"
            else:
                trial = msg.trial if msg.HasField("trial") else act.trial
                step = msg.step if msg.HasField("step") else act.step
                if (trial, step) != (act.trial, act.step):
                    why = "duplicate" if (act.task, trial, step) in self._rewarded else "stale"
                elif act.reward is not None:
                    why = "duplicate"
                else:
                    act.reward = msg
                    self._cond.notify_all()
                    return
            counters[why] = counters.get(why, 0) + 1
        log.info("reward %+g from %s ignored: %s", msg.value, msg.source or "?", why.replace("_", " "))
        # The counters reach the sender in the next status; a flood of bad
        # rewards must not become a flood of statuses.
        now = time.monotonic()
        if now - self._last_ignored_pub > 0.1:
            self._last_ignored_pub = now
            self._publish()

    # -- queries -------------------------------------------------------------
    def handle_learn(self, req: coordinator_pb2.LearnRequest) -> coordinator_pb2.TaskInfo:
        task = check_task_name(req.task)
        if self._running():
            if self._run_stop.is_set():
                raise Busy(f"task {self._rec.task!r} is stopping: try again in a moment")
            raise Busy(f"the coordinator is running task {self._rec.task!r}: `palro compose stop` first")
        if self._resuming is not None:
            raise Busy(f"the coordinator is resuming task {self._resuming!r}: `palro compose stop` first")
        info = self._model_info(req.model_id or self.store.current_model(task) or "latest")
        current = self.store.current_model(task)
        if current is not None and current != info.model_id and not req.new_model:
            raise Conflict(f"task {task!r} was learned on model {current}; its table does not fit model "
                           f"{info.model_id}'s PB vectors: pass --new-model to start the task on it "
                           f"(the old table is kept)")
        rec = self._load_or_create(task, info, req)
        self._check_generator()
        self.store.save(rec)
        until = rec.table.trials + req.trials if req.trials else 0
        active = {"task": task, "model_id": rec.model_id, "until_trial": until,
                  "stop_after_successes": int(req.stop_after_successes)}
        self.store.save_active(active)
        run_stop = threading.Event()
        with self._cond:
            self._run_stop = run_stop
        self._start_run(rec, active, run_stop)
        return self._task_info(rec)

    def handle_stop(self, _req) -> coordinator_pb2.StepStatus:
        """Stop the run in any phase; answers within STOP_ANSWER_S.

        The step in progress is not rewarded: a resumed run plays it again.
        A resume still waiting for the generator is called off too.
        """
        with self._cond:
            self._run_stop.set()
            self._cond.notify_all()
        self.store.save_active(None)
        thread = self._run_thread
        if thread is not None:
            thread.join(STOP_ANSWER_S)
        if self._running():
            self._set(phase="stopping", message="stopping after the step in progress")
        return self.status()

    def stop_all(self) -> None:
        """The service is going down: end the run, keep active.json so the
        next start resumes it."""
        with self._cond:
            self._run_stop.set()
            self._cond.notify_all()
        if self._run_thread is not None:
            self._run_thread.join(10)

    def handle_state(self, _req) -> coordinator_pb2.StepStatus:
        return self.status()

    def handle_show(self, req: coordinator_pb2.TaskRef) -> coordinator_pb2.TaskInfo:
        task = check_task_name(req.task)
        with self._cond:
            if self._rec is not None and self._rec.task == task and req.model_id in ("", self._rec.model_id):
                return self._task_info(self._rec)
        return self._task_info(self.store.load(task, req.model_id or None))

    def handle_tasks(self, _req) -> coordinator_pb2.TaskList:
        out = coordinator_pb2.TaskList()
        for task in self.store.tasks():
            try:
                info = self._task_info(self.store.load(task))
            except (PalroError, ValueError, KeyError) as exc:
                log.warning("task %s unreadable: %s", task, exc)
                continue
            del info.q[:]
            del info.trial_success[:]
            out.tasks.append(info)
        return out

    def handle_play(self, req: coordinator_pb2.ComposePlayRequest) -> generator_pb2.PlayReply:
        """The greedy policy, played once as one sequence on the robot."""
        task = check_task_name(req.task)
        if self._running() or self._resuming is not None:
            task_now = self._resuming or self._rec.task
            raise Busy(f"the coordinator is learning task {task_now!r}: `palro compose stop` first")
        rec = self.store.load(task)
        if not 0.0 <= req.teacher_ratio <= 1.0:
            raise BadRequest(f"teacher ratio must be within [0, 1], not {req.teacher_ratio:g}")
        design = StateDesign(rec.params.state_design, rec.params.length, rec.table.actions)
        names = [rec.table.actions[a] for a in greedy_sequence(rec.table, design)]
        self._check_generator()
        play = generator_pb2.PlayRequest(model_id=rec.model_id, primitives=names,
                                         teacher_ratio=req.teacher_ratio or rec.params.teacher_ratio,
                                         tag=f"compose {task}")
        return bus.call(self.session, self.keys.generator("play"), play, generator_pb2.PlayReply, 60.0,
                        service="generator")

    # -- helpers -------------------------------------------------------------
    def _running(self) -> bool:
        return self._run_thread is not None and self._run_thread.is_alive()

    def _model_info(self, model_id: str) -> trainer_pb2.ModelInfo:
        from palro_svc.trainer.models import model_info

        return model_info(self.session, model_id)

    def _check_generator(self) -> None:
        if not bus.alive_keys(self.session, self.keys.alive("generator"), timeout=1.0):
            raise BusError(f"no generator on the bus for robot {self.keys.robot!r}: {bus.running_hint('generator')}")

    def _load_or_create(self, task: str, info: trainer_pb2.ModelInfo, req) -> TaskRecord:
        names = [p.name for p in info.primitives]
        if len(names) < 2:
            raise BadRequest(f"model {info.model_id} has {len(names)} primitive(s): composing needs at least 2")
        # --reset: a fresh table, written only once the request is valid.
        if self.store.exists(task, info.model_id) and not req.reset:
            rec = self.store.load(task, info.model_id)
            p = rec.params
            if req.length and req.length != p.length:
                raise Conflict(f"task {task!r} has length {p.length}, not {req.length}: use another task name "
                               "or --reset")
            if req.state_design and req.state_design != p.state_design:
                raise Conflict(f"task {task!r} uses state design {p.state_design!r}: its table has no "
                               f"{req.state_design!r} states; use another task name or --reset")
            if rec.table.actions != names:
                raise Conflict(f"model {info.model_id}'s primitives changed since task {task!r} was made")
        else:
            if not req.length:
                raise BadRequest(f"task {task!r} is new: give its --length")
            p = TaskParams(length=req.length, state_design=req.state_design or DEFAULT_STATE_DESIGN)
            design = StateDesign(p.state_design, p.length, names)
            rec = TaskRecord(task, info.model_id, p, QTable.zeros(design.states, names),
                             [list(x.pb) for x in info.primitives], {k: 0 for k in COUNTERS})
        # Settings that do not change the table's shape may change between runs.
        q = p.q
        for name in ("alpha", "gamma", "epsilon", "reward_good", "reward_bad", "seed"):
            if req.HasField(name):
                setattr(q, name, getattr(req, name))
        if req.on_bad:
            p.on_bad = req.on_bad
        if req.on_timeout:
            p.on_timeout = req.on_timeout
        if req.reward_timeout_s:
            p.reward_timeout_s = req.reward_timeout_s
        if req.teacher_ratio:
            p.teacher_ratio = req.teacher_ratio
        for name in ("alpha", "gamma", "epsilon", "reward_good", "reward_bad"):
            if not math.isfinite(getattr(q, name)):
                raise BadRequest(f"{name} must be finite")
        p.validate()
        return rec

    def _task_info(self, rec: TaskRecord) -> coordinator_pb2.TaskInfo:
        p, t = rec.params, rec.table
        design = StateDesign(p.state_design, p.length, t.actions)
        return coordinator_pb2.TaskInfo(
            task=rec.task, model_id=rec.model_id, length=p.length, state_design=p.state_design, on_bad=p.on_bad,
            alpha=p.q.alpha, gamma=p.q.gamma, epsilon=p.q.epsilon, reward_good=p.q.reward_good,
            reward_bad=p.q.reward_bad, states=t.states, actions=t.actions, q=t.q.ravel().tolist(),
            trials=t.trials, trial_success=t.trial_success,
            greedy=[t.actions[a] for a in greedy_sequence(t, design)], counters=_counters_msg(rec.counters),
            updates=t.updates, updated_ns=rec.updated_ns, pb=[v for row in rec.pb for v in row])

    # -- status --------------------------------------------------------------
    def status(self) -> coordinator_pb2.StepStatus:
        with self._cond:
            st = coordinator_pb2.StepStatus()
            st.CopyFrom(self._status)
            rec = self._rec
            st.counters.CopyFrom(_counters_msg(rec.counters if rec is not None else self._idle_counters))
            if rec is not None:
                st.trials_done = rec.table.trials
                st.successes = sum(rec.table.trial_success)
                st.success_streak = self._streak
        st.stamp_ns = time.time_ns()
        return st

    def _set(self, **fields) -> None:
        with self._cond:
            for k, v in fields.items():
                if isinstance(v, list):
                    getattr(self._status, k)[:] = v
                else:
                    setattr(self._status, k, v)
        self._publish()

    def _publish(self) -> None:
        self._status_pub.put(self.status())

    def run_status(self, stop: threading.Event) -> None:
        while not stop.wait(1.0 / self.config.status_hz):
            self._publish()

    # -- the run -------------------------------------------------------------
    def pending_resume(self) -> tuple[TaskRecord, dict, threading.Event] | None:
        """After a crash or a restart: the run active.json names, if any.

        Read before the queries are served, so that a `learn` arriving while
        the resume waits for the generator is refused, not run beside it.
        """
        active = self.store.load_active()
        if not active:
            return None
        try:
            rec = self.store.load(active["task"], active["model_id"])
        except (PalroError, ValueError, KeyError) as exc:
            log.error("cannot resume task %s: %s", active.get("task"), exc)
            return None
        run_stop = threading.Event()
        with self._cond:
            self._run_stop, self._resuming = run_stop, rec.task
        return rec, active, run_stop

    def resume(self, pending: tuple[TaskRecord, dict, threading.Event], stop: threading.Event) -> None:
        """Go on with a pending run once the generator is there. Runs on its
        own thread, so the queries are answered meanwhile: a `stop` while it
        waits calls the resume off."""
        try:
            self._resume(*pending, stop)
        finally:
            with self._cond:
                self._resuming = None

    def _resume(self, rec: TaskRecord, active: dict, run_stop: threading.Event, stop: threading.Event) -> None:
        self._set(phase="resuming", task=rec.task, model_id=rec.model_id, message="waiting for the generator")
        deadline = time.monotonic() + self.config.resume_wait_s
        while True:
            if stop.is_set() or run_stop.is_set():
                log.info("resume of task %s called off", rec.task)
                self._set(phase="idle", message="resume called off")
                return
            try:
                self._check_generator()
                break
            except BusError as exc:
                if time.monotonic() > deadline:
                    log.error("not resuming task %s: %s", rec.task, exc)
                    self._set(phase="idle", message=f"not resumed: {exc}")
                    return
                run_stop.wait(0.5)
        log.info("resuming task %s on model %s at trial %d (step %d)", rec.task, rec.model_id,
                 rec.table.trials + 1, len(rec.played))
        with self._cond:
            if run_stop.is_set():  # a stop between the check and here
                self._status.phase = "idle"
                return
            self._start_run(rec, active, run_stop)

    def _start_run(self, rec: TaskRecord, active: dict, run_stop: threading.Event) -> None:
        design = StateDesign(rec.params.state_design, rec.params.length, rec.table.actions)
        with self._cond:
            self._rec, self._design = rec, design
            self._streak = 0
            for ok in reversed(rec.table.trial_success):
                if not ok:
                    break
                self._streak += 1
        # The trial and step the run starts at are in the status from the
        # moment it says "playing" (a resumed run goes on from its file).
        trial = rec.table.trials + 1
        step = len(rec.played) if rec.current_trial == trial else 0
        self._set(phase="playing", task=rec.task, model_id=rec.model_id, length=rec.params.length,
                  actions=rec.table.actions, mode="learn", state_design=rec.params.state_design,
                  on_bad=rec.params.on_bad, message="", trial=trial, step=step)
        self._run_thread = threading.Thread(target=self._run, args=(rec, design, active, run_stop), name="run",
                                            daemon=True)
        self._run_thread.start()

    def _run(self, rec: TaskRecord, design: StateDesign, active: dict, run_stop: threading.Event) -> None:
        p = rec.params
        rng = np.random.default_rng(p.q.seed)
        if rec.rng_state:
            rng.bit_generator.state = rec.rng_state
        message, silent = "", 0
        try:
            while not run_stop.is_set():
                until, enough = active.get("until_trial", 0), active.get("stop_after_successes", 0)
                if until and rec.table.trials >= until:
                    message = f"ran to trial {until}"
                    break
                if enough and self._streak >= enough:
                    message = f"{self._streak} successful trials in a row"
                    break
                if rec.current_trial != rec.table.trials + 1:
                    rec.current_trial, rec.played, rec.rewards = rec.table.trials + 1, [], []
                result = self._trial(rec, design, rng, run_stop)
                if result is None:
                    break  # stopped mid-trial: it goes on from its next step when resumed
                silent = silent + result[1] if result[1] else 0
                if silent >= MAX_SILENT_STEPS:
                    message = f"no reward for {silent} steps in a row: paused (is anyone judging?)"
                    break
        except PalroError as exc:
            message = f"stopped: {exc}"
            log.error("task %s: %s", rec.task, exc)
        finally:
            with self._cond:
                self._active = None
            if not run_stop.is_set():
                self.store.save_active(None)
            self._set(phase="done" if message else "idle", message=message, deadline_ns=0)
            log.info("task %s: run ended (%s)", rec.task, message or "stopped")

    def _trial(self, rec: TaskRecord, design: StateDesign, rng,
               run_stop: threading.Event) -> tuple[bool, int] | None:
        """Play the current trial from its next step; None if stopped.
        Returns (success, steps that timed out)."""
        p, t, trial = rec.params, rec.table, rec.current_trial
        stepper = TrialStepper(t, design, p.q, p.on_bad, rec.played, rec.rewards)
        timeouts = 0
        t0 = time.monotonic()
        while not stepper.over:
            step = stepper.choose(rng)
            k, name = step.position, t.actions[step.action]
            with self._cond:
                self._active = _Active(rec.task, trial, k)
            self._set(phase="playing", trial=trial, step=k, state=t.states[step.state], action=step.action,
                      primitive=name, explored=step.explored, q=step.q_before,
                      played=[t.actions[i] for i in stepper.played], deadline_ns=0)
            if not self._play(rec, name, run_stop):
                with self._cond:
                    self._active = None
                return None  # stopped while it played: the step is played again when resumed
            deadline = time.time() + p.reward_timeout_s
            self._set(phase="waiting", deadline_ns=int(deadline * 1e9))
            with self._cond:
                while self._active.reward is None and not run_stop.is_set() and time.time() < deadline:
                    self._cond.wait(min(0.5, max(deadline - time.time(), 0.01)))
                reward = self._active.reward
                if reward is not None:
                    self._rewarded[(rec.task, trial, k)] = True
                if len(self._rewarded) > 1000:
                    self._rewarded.pop(next(iter(self._rewarded)))
                self._active = None
                if reward is None and run_stop.is_set():
                    return None
            if reward is None:
                timeouts += 1
                with self._cond:
                    rec.counters["timeouts"] = rec.counters.get("timeouts", 0) + 1
                good = False if p.on_timeout == "bad" else None
            else:
                good = reward.value > 0
            r = stepper.judged(step, good)  # Step 5, eq. (6)
            rec.played, rec.rewards = stepper.played, stepper.rewards
            if stepper.over:
                success, played, rewards = stepper.success, list(stepper.played), list(stepper.rewards)
                rec.current_trial, rec.played, rec.rewards = 0, [], []
            rec.rng_state = rng.bit_generator.state
            rec.updated_ns = time.time_ns()
            with self._cond:
                # Counted and saved under the lock: no status can show the
                # reward applied before it is on disk.
                if good is not None:
                    rec.counters["applied"] = rec.counters.get("applied", 0) + 1
                self.store.save(rec)
                if stepper.over:
                    self._streak = self._streak + 1 if success else 0
            self._set(phase="playing" if stepper.over else "waiting", last_reward=r,
                      q=t.q[step.state].tolist(), deadline_ns=0)
            if stepper.over:
                self._trial_pub.put(coordinator_pb2.TrialResult(
                    task=rec.task, model_id=rec.model_id, trial=trial, played=[t.actions[i] for i in played],
                    rewards=rewards, success=success, restarted=len(played) < p.length,
                    duration_s=time.monotonic() - t0))
                log.info("trial %d: %s %s", trial, "-".join(t.actions[i] for i in played),
                         "success" if success else "failed")
                return success, timeouts
            if run_stop.is_set():
                return None
        return False, timeouts

    def _play(self, rec: TaskRecord, name: str, run_stop: threading.Event) -> bool:
        """Play one step; False if the run was stopped before it ended (the
        motion on the robot finishes by itself: the generator keeps it safe)."""
        from palro_svc.generator.client import PlayCancelled, play

        req = generator_pb2.PlayRequest(model_id=rec.model_id, primitives=[name],
                                        teacher_ratio=rec.params.teacher_ratio, tag=f"compose {rec.task}")
        try:
            play(self.session, self.keys.robot, req, cancel=run_stop)
        except PlayCancelled:
            return False
        return True


def setup(ctx: bus.ServiceContext, config: CoordinatorConfig) -> None:
    svc = CoordinatorService(ctx, config)
    k = ctx.keys
    # Read before anything is served: a `learn` while the resume waits is refused.
    pending = svc.pending_resume()
    ctx.subscribe(k.reward, coordinator_pb2.Reward, svc.on_reward)
    ctx.serve(k.coordinator("learn"), coordinator_pb2.LearnRequest, svc.handle_learn, worker=True)
    ctx.serve(k.coordinator("stop"), coordinator_pb2.ComposeStopRequest, svc.handle_stop, worker=True)
    ctx.serve(k.coordinator("play"), coordinator_pb2.ComposePlayRequest, svc.handle_play, worker=True)
    ctx.serve(k.coordinator("state"), common_pb2.Empty, svc.handle_state)
    ctx.serve(k.coordinator("show"), coordinator_pb2.TaskRef, svc.handle_show)
    ctx.serve(k.coordinator("tasks"), common_pb2.Empty, svc.handle_tasks)
    # On the way out, before the queries close: the run ends, active.json
    # kept so that the next start resumes it.
    ctx.on_close(svc.stop_all)
    ctx.thread(svc.run_status, ctx.stop, name="status")
    if pending is not None:
        ctx.thread(svc.resume, pending, ctx.stop, name="resume", join_s=5.0)
    log.info("tables in %s", svc.store.root)


def run(bus_config: bus.BusConfig, config: CoordinatorConfig, stop: threading.Event) -> None:
    # Torch's pools capped (and a launcher's priority) before any thread starts: docs/realtime.md.
    realtime.apply_env(torch_threads=True)
    bus.run_service("coordinator", bus_config, lambda ctx: setup(ctx, config), stop)
