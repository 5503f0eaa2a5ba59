"""`palro trainer`: RNNPB training jobs on the bus, and the model store.

Read top to bottom:

1. `palro/trainer/train` validates a `TrainRequest`, fetches its takes from
   the recorder (`palro/<robot>/takes/get`) and the joint limits from the
   robot (`palro/<robot>/description`) — never from files — resamples them to
   the network's 0.1 s step, scales them by the limits, and writes the job
   (request + prepared sequences) to disk before it answers: from then on a
   crash loses nothing but progress.
2. One job runs at a time on the trainer's own thread; progress
   (`JobStatus`) is published on `palro/trainer/progress`; every
   `checkpoint_s` seconds the exact training state is written atomically. A
   restarted trainer resumes unfinished jobs from their last checkpoint.
3. A finished job becomes a versioned model (`ModelStore`), served on
   `palro/models/{list,get,info}` by id or `latest`.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import queue
import re
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from palro.v1 import common_pb2, recorder_pb2, robot_pb2, trainer_pb2
from palro_svc import bus, realtime
from palro_svc.bus.keys import DEFAULT_ROBOT
from palro_svc.recorder.client import TakesClient
from palro_svc.errors import BadRequest, Busy, BusError, NotFound, PalroError
from palro_svc.bus.keys import (
    MODELS_GET, MODELS_INFO, MODELS_LIST, TRAINER_CANCEL, TRAINER_JOB, TRAINER_JOBS,
    TRAINER_PROGRESS, TRAINER_TRAIN, RobotKeys,
)
from palro_svc.trainer.model_store import ModelStore
from palro_svc.rnnpb.data import EXP2_JOINTS
from palro_svc.robot.model import RobotModel
from palro_svc.store_io import atomic_write_bytes

log = logging.getLogger("palro.trainer")

# Joints each preset models (Experiment II: the neck and both arms, Table 3).
PRESET_JOINTS = {
    "exp1": None,  # all of the robot's joints
    "exp2": list(EXP2_JOINTS),
}
OPTIMIZERS = ("paper", "adam")
MAX_ITERATIONS = 1_000_000
_JOB_ID = re.compile(r"^j\d{4,}$")


@dataclass
class TrainerConfig:
    data_dir: Path
    robot: str = DEFAULT_ROBOT           # default robot whose recorder holds the takes
    checkpoint_s: float = 2.0   # at most this much progress is lost on a crash
    progress_hz: float = 5.0


# ---------------------------------------------------------------------------
# Preparing data (bus → arrays)
# ---------------------------------------------------------------------------


def fetch_robot(session, robot: str) -> RobotModel:
    try:
        desc = bus.call(session, RobotKeys(robot).description, common_pb2.Empty(), robot_pb2.RobotDescription, 10.0,
                        service="sim")
    except BusError as exc:
        raise BusError(f"the trainer scales joints by the robot's limits: {exc}") from None
    return RobotModel.from_description(desc)


def take_fingerprint(takes: list[recorder_pb2.Take]) -> str:
    h = hashlib.sha256()
    for d in takes:
        h.update(d.meta.name.encode())
        h.update(np.asarray(d.stamp_ns, dtype=np.uint64).tobytes())
        h.update(np.asarray(d.position, dtype=np.float64).tobytes())
    return h.hexdigest()


def prepare(takes: list[recorder_pb2.Take], robot: RobotModel, joints: list[str], step_s: float):
    """Takes (raw, ~100 Hz) → scaled sequences at the network step, one per take."""
    from palro_svc.rnnpb.data import JointScaling, resample

    idx = robot.indices(joints)
    scaling = JointScaling(joints, robot.lower[idx], robot.upper[idx])
    sequences, starts = [], []
    for d in takes:
        names = list(d.meta.joint_names) or list(robot.names)
        n = len(names)
        if n == 0 or len(d.position) % n:
            raise BadRequest(f"take {d.meta.name!r} is malformed ({len(d.position)} values for {n} joints)")
        pos = np.asarray(d.position, dtype=np.float64).reshape(-1, n)
        cols = [names.index(j) if j in names else -1 for j in joints]
        if -1 in cols:
            missing = [j for j, c in zip(joints, cols) if c < 0]
            raise BadRequest(f"take {d.meta.name!r} lacks joints {', '.join(missing)}")
        series = resample(np.asarray(d.stamp_ns, dtype=np.int64), pos[:, cols], step_s)
        if len(series) < 5:
            raise BadRequest(f"take {d.meta.name!r} is {len(series)} steps long at {step_s}s: too short to learn")
        starts.append(series[0])
        sequences.append(scaling.to_net(series))
    return sequences, starts, scaling


# ---------------------------------------------------------------------------
# Jobs on disk
# ---------------------------------------------------------------------------


class JobDir:
    """<data>/trainer/jobs/<job_id>/: request.pb, data.pt, status.pb, checkpoint.pt."""

    def __init__(self, root: Path, job_id: str):
        self.path = root / job_id
        self.job_id = job_id

    def write_request(self, req: trainer_pb2.TrainRequest, data: dict) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        torch.save(data, buf)
        atomic_write_bytes(self.path / "data.pt", buf.getvalue())
        atomic_write_bytes(self.path / "request.pb", req.SerializeToString())

    def request(self) -> trainer_pb2.TrainRequest:
        return _parse(trainer_pb2.TrainRequest, (self.path / "request.pb").read_bytes())

    def data(self) -> dict:
        return torch.load(io.BytesIO((self.path / "data.pt").read_bytes()), weights_only=True)

    def write_status(self, st: trainer_pb2.JobStatus) -> None:
        atomic_write_bytes(self.path / "status.pb", st.SerializeToString())

    def status(self) -> trainer_pb2.JobStatus | None:
        p = self.path / "status.pb"
        return _parse(trainer_pb2.JobStatus, p.read_bytes()) if p.exists() else None

    def write_checkpoint(self, state: dict) -> None:
        buf = io.BytesIO()
        torch.save(state, buf)
        atomic_write_bytes(self.path / "checkpoint.pt", buf.getvalue())

    def checkpoint(self) -> dict | None:
        p = self.path / "checkpoint.pt"
        if not p.exists():
            return None
        return torch.load(io.BytesIO(p.read_bytes()), weights_only=True)


def _parse(msg_type, raw: bytes):
    msg = msg_type()
    msg.ParseFromString(raw)
    return msg


# ---------------------------------------------------------------------------
# The service
# ---------------------------------------------------------------------------


class TrainerService:
    def __init__(self, ctx: bus.ServiceContext, config: TrainerConfig):
        self.session = ctx.session
        self.config = config
        root = Path(config.data_dir)
        self.jobs_root = root / "trainer" / "jobs"
        self.jobs_root.mkdir(parents=True, exist_ok=True)
        self.models = ModelStore(root / "models")
        self.refusals = ctx.refusals
        self._lock = threading.Lock()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._status: dict[str, trainer_pb2.JobStatus] = {}
        self._cancel: set[str] = set()
        self._progress = ctx.publisher(TRAINER_PROGRESS, trainer_pb2.JobStatus, bus.STATUS)
        self._recover()

    # -- job bookkeeping ---------------------------------------------------
    def _job_ids(self) -> list[str]:
        ids = [p.name for p in self.jobs_root.iterdir() if _JOB_ID.match(p.name) and (p / "request.pb").exists()]
        return sorted(ids, key=lambda i: int(i[1:]))

    def _recover(self) -> None:
        """Requeue jobs a crash interrupted; they resume from their checkpoint."""
        for job_id in self._job_ids():
            jd = JobDir(self.jobs_root, job_id)
            st = jd.status() or trainer_pb2.JobStatus(job_id=job_id, state="queued")
            self._status[job_id] = st
            if st.state in ("queued", "running"):
                st.state = "queued"
                log.info("resuming job %s (at iteration %d)", job_id, st.iteration)
                self._queue.put(job_id)

    def _set(self, st: trainer_pb2.JobStatus, persist: bool = True) -> None:
        with self._lock:
            self._status[st.job_id] = st
        if persist:
            JobDir(self.jobs_root, st.job_id).write_status(st)
        self._progress.put(st)

    # -- queries -----------------------------------------------------------
    def handle_train(self, req: trainer_pb2.TrainRequest) -> trainer_pb2.JobStatus:
        from palro_svc.rnnpb.config import config_from_preset

        base = self._base_model(req.from_model) if req.from_model else None
        if base is not None:  # the model fixes what the new takes are learned as
            req.preset, req.optimizer = base.info.preset or "exp1", base.info.optimizer or "adam"
            req.joints[:] = list(base.info.joint_names)
        preset = req.preset or "exp1"
        if preset not in PRESET_JOINTS:
            raise BadRequest(f"unknown preset {preset!r}: use exp1 or exp2")
        optimizer = req.optimizer or "adam"
        if optimizer not in OPTIMIZERS:
            raise BadRequest(f"unknown optimizer {optimizer!r}: use {' or '.join(OPTIMIZERS)}")
        if not req.takes:
            raise BadRequest("name at least one take to train on")
        if len(set(req.takes)) != len(req.takes):
            raise BadRequest("a take is named twice")
        if req.primitive_names and len(req.primitive_names) != len(req.takes):
            raise BadRequest("give one primitive name per take, or none")
        if not 1 <= (req.iterations or 1) <= MAX_ITERATIONS:
            raise BadRequest(f"iterations must be within 1..{MAX_ITERATIONS}")
        device = req.device or "cpu"
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise BadRequest("no CUDA device on the trainer's machine: use --device cpu")
        if not (device == "cpu" or device.startswith("cuda")):
            raise BadRequest(f"unknown device {device!r}: use cpu or cuda[:N]")
        try:
            overrides = json.loads(req.overrides_json) if req.overrides_json else {}
        except json.JSONDecodeError as exc:
            raise BadRequest(f"overrides are not JSON: {exc}") from None
        if not isinstance(overrides, dict):
            raise BadRequest("overrides must be a JSON object")
        k_all = len(req.takes) + (len(base.info.primitives) if base is not None else 0)
        gru = base is not None or overrides.get("cell", "elman" if optimizer == "paper" else "gru") == "gru"
        iterations = req.iterations or self._default_iterations(preset, k_all, len(req.takes) if base else 0, gru)
        robot_id = req.robot or self.config.robot
        robot = fetch_robot(self.session, robot_id)
        joints = list(req.joints) or PRESET_JOINTS[preset] or list(robot.names)
        robot.indices(joints)  # unknown joint names are refused here
        if base is not None:  # the base's network and recipe, trained for the incremental length
            cfg = _extension_config(base.net.cfg, iterations, overrides)
        else:  # checked here, before the takes are fetched; sized again below with their fast ones
            cfg = config_from_preset(
                preset, optimizer=optimizer, max_iters=iterations, seed=int(req.seed),
                n_in=len(joints), primitives=len(req.takes), **overrides,
            )
        takes = []
        for name in req.takes:
            try:
                takes.append(TakesClient(self.session, robot_id, timeout=15.0).get_message(name))
            except NotFound as exc:
                raise NotFound(f"take {name!r}: {exc}") from None
        sequences, starts, scaling = prepare(takes, robot, joints, step_s=0.1)
        if base is None:  # the sizes from K and the takes' fast ones (config.sized_for, fast_takes)
            cfg = config_from_preset(
                preset, optimizer=optimizer, max_iters=iterations, seed=int(req.seed),
                n_in=len(joints), primitives=len(req.takes), takes=sequences, **overrides,
            )
        names = list(req.primitive_names) or list(req.takes)
        fingerprint = take_fingerprint(takes)
        all_names, all_seqs = names, sequences
        if base is not None:
            base_names = [p.name for p in base.info.primitives]
            clash = sorted(set(names) & set(base_names))
            if clash:
                raise BadRequest(f"model {base.info.model_id} already has a primitive {', '.join(clash)}: "
                                 "name the new one with --primitive")
            if base.net.scaling is not None and base.net.scaling.to_dict() != scaling.to_dict():
                raise BadRequest(f"the joint limits of robot {robot_id!r} differ from those model "
                                 f"{base.info.model_id} was trained with")
            all_names = base_names + names
            all_seqs = [t.double().numpy() for t in base.net.takes] + list(sequences)
            fingerprint = hashlib.sha256((base.info.take_fingerprint + fingerprint).encode()).hexdigest()
        from palro_svc.rnnpb.recognize import alike_takes

        warnings = [f"takes {a} and {b} are alike (distance {d:.2f} < 0.25): their PBs may not tell them apart"
                    for a, b, d in alike_takes(all_seqs, all_names)]
        for w in warnings:
            log.warning("%s", w)
        # The job on disk carries everything it needs: no refetch on resume.
        stored = trainer_pb2.TrainRequest()
        stored.CopyFrom(req)
        stored.preset, stored.optimizer, stored.iterations = preset, optimizer, iterations
        stored.robot, stored.device = robot_id, device
        stored.joints[:] = joints
        stored.primitive_names[:] = all_names
        data = {
            "config": __import__("dataclasses").asdict(cfg),
            "sequences": [torch.tensor(x) for x in sequences],
            "starts": [torch.tensor(x) for x in starts],
            "scaling": scaling.to_dict(),
            "fingerprint": fingerprint,
            "warnings": warnings,
        }
        if base is not None:  # the job carries the model it extends: a resume needs nothing else
            stored.from_model = base.info.model_id
            stored.takes[:] = [p.take for p in base.info.primitives] + list(req.takes)
            stored.name = req.name or base.info.name
            data["base_model"] = torch.frombuffer(bytearray(base.blob), dtype=torch.uint8)
            data["starts"] = [torch.tensor(list(p.start)) for p in base.info.primitives] + data["starts"]
        with self._lock:
            ids = self._job_ids()
            job_id = f"j{(int(ids[-1][1:]) + 1) if ids else 1:04d}"
            try:
                JobDir(self.jobs_root, job_id).write_request(stored, data)
            except OSError as exc:  # a full disk: refuse the job, keep serving
                shutil.rmtree(self.jobs_root / job_id, ignore_errors=True)
                raise Busy(f"cannot queue the job: {exc.strerror or exc} in {self.jobs_root}: "
                           "free some space and try again") from None
        st = trainer_pb2.JobStatus(job_id=job_id, state="queued", iterations=iterations,
                                   takes=list(req.takes), preset=preset, optimizer=optimizer, warnings=warnings,
                                   from_model=stored.from_model)
        self._set(st)
        self._queue.put(job_id)
        log.info("job %s queued: %s on %s, %d iterations%s", job_id, preset, ", ".join(req.takes), iterations,
                 f", adding to {stored.from_model}" if stored.from_model else "")
        return st

    def _base_model(self, model_id: str) -> "_Base":
        from palro_svc.rnnpb.errors import RNNPBError
        from palro_svc.rnnpb.store_format import TrainedRNNPB

        blob = self.models.get(model_id)  # NotFound names the models there are
        try:
            net = TrainedRNNPB.from_bytes(blob.data)
        except RNNPBError as exc:
            raise BadRequest(f"model {blob.info.model_id}: {exc}") from None
        if net.cfg.cell != "gru":
            raise BadRequest(f"model {blob.info.model_id} is an Elman network: only GRU models learn more "
                             "primitives; train all the takes together instead")
        if net.takes is None:
            raise BadRequest(f"model {blob.info.model_id} does not carry its takes (trained before models stored "
                             "them): train all the takes together instead")
        return _Base(blob.info, net, blob.data)

    @staticmethod
    def _default_iterations(preset: str, k: int, k_new: int, gru: bool) -> int:
        """k primitives in all; k_new > 0: of them, the new ones taught to a stored model."""
        from palro_svc.rnnpb.config import config_from_preset, incremental_iters, sized_for

        if gru and k_new:  # teaching a model more primitives (docs/rnnpb.md, "Teach to play")
            return incremental_iters(k, k_new)
        if gru and preset == "exp1":  # the sizing rule (docs/rnnpb.md); exp2 keeps its length
            return sized_for(k)["max_iters"]
        return config_from_preset(preset).max_iters

    def _find(self, job_id: str) -> trainer_pb2.JobStatus:
        with self._lock:
            if not job_id:
                if not self._status:
                    raise NotFound("no training job yet")
                job_id = max(self._status, key=lambda i: int(i[1:]))
            if job_id not in self._status:
                raise NotFound(f"no job {job_id!r}")
            return self._status[job_id]

    def handle_cancel(self, ref: trainer_pb2.JobRef) -> trainer_pb2.JobStatus:
        st = self._find(ref.job_id)
        if st.state in ("queued", "running"):
            with self._lock:
                self._cancel.add(st.job_id)
        return st

    def handle_job(self, ref: trainer_pb2.JobRef) -> trainer_pb2.JobStatus:
        return self._find(ref.job_id)

    def handle_jobs(self, _req) -> trainer_pb2.JobList:
        with self._lock:
            return trainer_pb2.JobList(jobs=[self._status[k] for k in sorted(self._status, key=lambda i: int(i[1:]))])

    def handle_models_list(self, _req) -> trainer_pb2.ModelList:
        return self.models.list()

    def handle_models_get(self, ref: trainer_pb2.ModelRef) -> trainer_pb2.ModelBlob:
        return self.models.get(ref.model_id)

    def handle_models_info(self, ref: trainer_pb2.ModelRef) -> trainer_pb2.ModelInfo:
        return self.models.info(ref.model_id)

    # -- the training thread -----------------------------------------------
    def run_jobs(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                job_id = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self._train(job_id, stop)
            except PalroError as exc:
                self._fail(job_id, str(exc))
            except OSError as exc:  # a checkpoint on a full disk
                self._fail(job_id, f"cannot write to {self.jobs_root}: {exc.strerror or exc}: free some space "
                                   "and train again")
            except Exception as exc:  # a bug must fail the job, not the service
                log.exception("job %s failed", job_id)
                self._fail(job_id, f"internal error: {exc}")

    def _fail(self, job_id: str, message: str) -> None:
        st = trainer_pb2.JobStatus()
        st.CopyFrom(self._find(job_id))
        st.state, st.error = "failed", message
        try:
            self._set(st)
        except OSError as exc:  # a full disk: the job thread goes on, the failure is known in memory
            log.error("job %s: cannot record its failure on disk (%s)", job_id, exc.strerror or exc)
            self._set(st, persist=False)

    def _train(self, job_id: str, stop: threading.Event) -> None:
        from palro_svc.rnnpb.config import stored_config
        from palro_svc.rnnpb.data import JointScaling
        from palro_svc.rnnpb.train import Trainer

        jd = JobDir(self.jobs_root, job_id)
        req, data = jd.request(), jd.data()
        cfg = stored_config(data["config"])  # a job queued before the GRU cell existed trains as it was asked
        sequences = [t.numpy() for t in data["sequences"]]
        if "base_model" in data:  # teaching a trained model more primitives
            from palro_svc.rnnpb.store_format import TrainedRNNPB
            from palro_svc.rnnpb.train import extend

            base = TrainedRNNPB.from_bytes(data["base_model"].numpy().tobytes())
            trainer = extend(base, sequences, list(req.primitive_names)[len(base.names):], cfg=cfg)
        else:
            trainer = Trainer(cfg, sequences, names=list(req.primitive_names), device=req.device or "cpu")
        st = trainer_pb2.JobStatus()
        st.CopyFrom(self._find(job_id))
        ckpt = jd.checkpoint()
        if ckpt is not None:
            trainer.load_state_dict(ckpt)
            st.resumed_from = trainer.iteration
            log.info("job %s resumes at iteration %d", job_id, trainer.iteration)
        st.state = "running"
        st.warnings[:] = list(data.get("warnings", []))
        self._set(st)
        t0 = time.monotonic()
        start_iter = trainer.iteration
        last_ckpt = last_pub = t0
        export_s = _export_estimate(trainer)
        rmse = float("nan")
        while trainer.iteration < req.iterations + trainer.extra_iters:  # + what the finishing check grants
            if stop.is_set():
                jd.write_checkpoint(trainer.state_dict())
                st.state = "queued"  # resumed at the next start
                self._set(st)
                return
            with self._lock:
                cancelled = job_id in self._cancel
            if cancelled:
                st.state = "cancelled"
                self._set(st)
                log.info("job %s cancelled at iteration %d", job_id, trainer.iteration)
                return
            it, rmse = trainer.step()
            now = time.monotonic()
            if req.target_rmse and rmse <= req.target_rmse:
                break
            if now - last_pub >= 1.0 / self.config.progress_hz:
                done = it - start_iter
                st.iteration, st.rmse, st.elapsed_s = it, rmse, now - t0
                st.eta_s = (now - t0) / max(done, 1) * (req.iterations + trainer.extra_iters - it) + export_s
                if not st.expected_s and done >= 20 and now - t0 >= 0.5:  # the pace of the first iterations
                    st.expected_s = (now - t0) / done * (req.iterations - start_iter) + export_s
                self._set(st, persist=False)
                last_pub = now
            if now - last_ckpt >= self.config.checkpoint_s:
                jd.write_checkpoint(trainer.state_dict())
                st.iteration = it
                self._set(st)
                last_ckpt = now
        st.iteration, st.rmse, st.elapsed_s = trainer.iteration, rmse, time.monotonic() - t0
        self._set(st, persist=False)  # the iterations are done: a waiting person sees the export start
        scaling = JointScaling.from_dict(data["scaling"])
        model_id = self._store_model(req, data, trainer, scaling, rmse)
        st.iteration, st.rmse, st.eta_s = trainer.iteration, rmse, 0.0
        st.elapsed_s = time.monotonic() - t0
        st.state, st.model_id = "done", model_id
        self._set(st)
        log.info("job %s done: model %s, rmse %.4f", job_id, model_id, rmse)

    def _store_model(self, req, data, trainer, scaling, rmse) -> str:
        from palro_svc.rnnpb.generate import rollout_rmse

        tm = trainer.export(scaling=scaling)
        seqs = trainer.sequences()
        from palro_svc.rnnpb.recognize import close_pbs

        for a, b, d in close_pbs(tm):
            log.warning("model for %s: %s and %s have close PB vectors (%.3f): recognition may confuse them",
                        ", ".join(tm.names), a, b, d)
        if tm.calibration.get("cal_confusions", 0) > 0:
            log.warning("model for %s: %d calibration variants named as another primitive", ", ".join(tm.names),
                        int(tm.calibration["cal_confusions"]))
        prims = []
        for k, name in enumerate(tm.names):
            prims.append(trainer_pb2.Primitive(
                name=name, pb=tm.pb[k].tolist(), take=req.takes[k], steps=len(seqs[k]),
                start=[float(v) for v in data["starts"][k]],
                train_rmse=rollout_rmse(tm.model, tm.pb[k].numpy(), seqs[k], r=1.0),
            ))
        model_id = self.models.next_id(req.name or req.preset)
        info = trainer_pb2.ModelInfo(
            model_id=model_id, name=req.name or req.preset, created_ns=time.time_ns(),
            preset=req.preset, optimizer=req.optimizer, joint_names=list(req.joints),
            primitives=prims, iterations=trainer.iteration, final_rmse=rmse,
            take_fingerprint=data["fingerprint"], takes=list(req.takes), robot=req.robot, step_s=0.1,
            curve_iteration=[float(i) for i, _ in trainer.curve], curve_rmse=[float(r) for _, r in trainer.curve],
            seed=req.seed, config_json=json.dumps(data["config"], sort_keys=True),
        )
        return self.models.put(info, tm.to_bytes())


@dataclass
class _Base:
    """A stored model that a job teaches more primitives."""
    info: trainer_pb2.ModelInfo
    net: object  # TrainedRNNPB
    blob: bytes


def _extension_config(base_cfg, iterations: int, overrides: dict):
    from palro_svc.rnnpb.config import make_config
    from palro_svc.rnnpb.errors import RNNPBError

    try:
        return make_config(__import__("dataclasses").asdict(base_cfg), **{"max_iters": iterations, **overrides})
    except RNNPBError as exc:
        raise BadRequest(str(exc)) from None


def _export_estimate(trainer) -> float:
    """Seconds the end of a job takes (calibration runs recognition on about 6 variants of
    every take): timed on one batched recognition pass, three passes per variant."""
    from palro_svc.rnnpb import gru

    if not trainer.gru:
        return 0.0
    K = trainer.X.shape[0]
    t0 = time.perf_counter()
    with torch.no_grad():
        pbo = torch.rand(81 + K, trainer.cfg.n_pb, dtype=trainer.dtype, device=trainer.device)
        gru.one_step_sse(trainer.model, trainer.X[0], pbo)
    return 3 * 6 * K * (time.perf_counter() - t0)


def _warm_up() -> None:
    """What the first job would otherwise wait for: torch.optim.Adam imports torch._dynamo on its first
    construction in a process (measured: 2.3 s of CPU, 40 s wall at load 40 on the 2 cores; issue 28's
    teach-to-play wait). Done on a thread of its own when the trainer starts; a job that comes first
    just imports it itself."""
    try:
        torch.optim.Adam([torch.zeros(1, requires_grad=True)], foreach=True)
    except Exception:  # a warm-up only: the job reports any real problem
        log.debug("warm-up failed", exc_info=True)


def setup(ctx: bus.ServiceContext, config: TrainerConfig):
    """Serve jobs and models; the body runs the jobs one at a time."""
    threading.Thread(target=_warm_up, name="trainer-warm-up", daemon=True).start()
    svc = TrainerService(ctx, config)
    ctx.serve(TRAINER_TRAIN, trainer_pb2.TrainRequest, svc.handle_train, worker=True)
    ctx.serve(TRAINER_CANCEL, trainer_pb2.JobRef, svc.handle_cancel)
    ctx.serve(TRAINER_JOB, trainer_pb2.JobRef, svc.handle_job)
    ctx.serve(TRAINER_JOBS, common_pb2.Empty, svc.handle_jobs)
    ctx.serve(MODELS_LIST, common_pb2.Empty, svc.handle_models_list)
    ctx.serve(MODELS_GET, trainer_pb2.ModelRef, svc.handle_models_get, worker=True)
    ctx.serve(MODELS_INFO, trainer_pb2.ModelRef, svc.handle_models_info)
    log.info("data in %s", config.data_dir)
    return svc.run_jobs


def run(bus_config: bus.BusConfig, config: TrainerConfig, stop: threading.Event) -> None:
    # Torch's pools capped and the launcher's nicer priority taken before
    # any thread starts, so a job never holds every core: docs/realtime.md.
    realtime.apply_env(torch_threads=True)
    bus.run_service("trainer", bus_config, lambda ctx: setup(ctx, config), stop)
