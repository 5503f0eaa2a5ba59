"""Starting a training job on the trainer service and following it to its end."""

from __future__ import annotations

import time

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
