"""Starting a training job on the trainer service and following it to its end."""

from __future__ import annotations

import time
from dataclasses import dataclass

from palro.v1 import trainer_pb2
from palro_svc import bus
from palro_svc.bus.keys import TRAINER_CANCEL, TRAINER_JOB, TRAINER_PROGRESS, TRAINER_TRAIN


def start_training(session, request, on_progress=None, poll_s: float = 0.2):
    """Start a job and follow it to its end; returns the final JobStatus."""
    st = bus.call(session, TRAINER_TRAIN, request, trainer_pb2.JobStatus, timeout=60.0, service="trainer")
    job = st.job_id
    latest = bus.Latest()
    sub = bus.subscribe(session, TRAINER_PROGRESS, trainer_pb2.JobStatus,
                           lambda m: latest.offer(m) if m.job_id == job else None)
    try:
        last_check = time.monotonic()
        while st.state in ("queued", "running"):
            msg = latest.wait(poll_s)
            if msg is not None:
                st = msg
            elif time.monotonic() - last_check > 2.0:
                # A missed publication must not hang us: ask.
                st = bus.call(session, TRAINER_JOB, trainer_pb2.JobRef(job_id=job), trainer_pb2.JobStatus,
                              service="trainer")
                last_check = time.monotonic()
            if on_progress is not None:
                on_progress(st)
    except KeyboardInterrupt:
        # Ctrl-C of the person waiting cancels the job they started.
        bus.call(session, TRAINER_CANCEL, trainer_pb2.JobRef(job_id=job), trainer_pb2.JobStatus, service="trainer")
        raise
    finally:
        sub.undeclare()
    return st


@dataclass
class TeachResult:
    """What `teach_to_play` did, with its times (monotonic seconds after `t_take_end`)."""

    job: trainer_pb2.JobStatus
    model_id: str
    primitive: str
    model_s: float  # the new model stored (the job's end seen here)
    first_target_s: float  # the generator's first target of the new primitive (its segment start)
    played_s: float  # the play ended
    timeline: object = None  # generator.client.Timeline of the play
    running_s: float = float("nan")  # the job's first status as running (the take fetched, the job on disk)
    trained_s: float = float("nan")  # its last iteration (then: selection's weights, calibration, the store)
    play_start_s: float = float("nan")  # the generator's first segment of the play (the transition to the start pose)

    def breakdown(self) -> str:
        """Where the wait went, in one line."""
        return (f"job queued and started {self.running_s:.1f} s, iterations {self.trained_s - self.running_s:.1f} s, "
                f"calibration and store {self.model_s - self.trained_s:.1f} s, generator to its first segment "
                f"{self.play_start_s - self.model_s:.1f} s, transition to the start pose "
                f"{self.first_target_s - self.play_start_s:.1f} s")


def teach_to_play(session, robot: str, take: str, from_model: str = "latest", primitive: str = "",
                  iterations: int = 0, t_take_end: float | None = None, on_training=None,
                  on_play=None) -> TeachResult:
    """Teach the model `from_model` the recorded `take` as one more primitive (a job on the
    trainer: its primitives stay, rehearsed with the new one from its weights, docs/rnnpb.md
    "Teach to play"), then have the generator play the new primitive on its own (r = 0).

    t_take_end: time.monotonic() when the take ended (default: now); the times in the result
    count from it. on_training(JobStatus) and on_play(GeneratorStatus) follow the two waits."""
    from palro.v1 import generator_pb2
    from palro_svc.generator.client import play

    t0 = time.monotonic() if t_take_end is None else t_take_end
    name = primitive or take
    req = trainer_pb2.TrainRequest(takes=[take], robot=robot, from_model=from_model or "latest",
                                   primitive_names=[name], iterations=iterations)
    marks: dict[str, float] = {}

    def training(js) -> None:
        if js.state == "running":
            marks.setdefault("running", time.monotonic() - t0)
            if js.iterations and js.iteration >= js.iterations:
                marks.setdefault("trained", time.monotonic() - t0)
        if on_training is not None:
            on_training(js)

    st = start_training(session, req, training, poll_s=0.05)
    if st.state != "done":
        from palro_svc.errors import PalroError

        raise PalroError(f"job {st.job_id} {st.state}: {st.error or 'no model'}")
    t_model = time.monotonic() - t0
    first: list[float] = []

    def seen(g) -> None:
        if g.model_id == st.model_id and g.segment_start_ns and "play" not in marks:
            marks["play"] = time.monotonic() - (time.time_ns() - g.segment_start_ns) * 1e-9 - t0
        # the generator publishes a status at each segment change: the new primitive's first target
        if not first and g.state == "playing" and g.primitive == name and g.model_id == st.model_id:
            # its own stamp of the segment start, on this clock (same machine or NTP)
            first.append(time.monotonic() - (time.time_ns() - g.segment_start_ns) * 1e-9 - t0)
        if on_play is not None:
            on_play(g)

    _, timeline = play(session, robot, generator_pb2.PlayRequest(model_id=st.model_id, primitives=[name],
                                                                 teacher_ratio=0.0), seen)
    nan = float("nan")
    return TeachResult(st, st.model_id, name, t_model, first[0] if first else nan, time.monotonic() - t0, timeline,
                       marks.get("running", nan), marks.get("trained", t_model), marks.get("play", nan))
