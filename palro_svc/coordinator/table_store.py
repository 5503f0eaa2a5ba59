"""The coordinator's crash-safe store: one file per task and model.

    <data dir>/<robot>/coordinator/<task>/<model id>.json   the task on that model
    <data dir>/<robot>/coordinator/<task>/current.json      which model the task is on
    <data dir>/<robot>/coordinator/active.json              the run to resume after a crash

Every write is atomic (store_io: temporary file, fsync, rename), so a kill -9
at any moment leaves the previous or the new record, never a torn one. The
service saves after each Q update and only then acknowledges the reward.

A table belongs to its model: the PB vectors that are its states and actions
change when the model is retrained, so a task is moved to another model only
on request (`new_model`), and the old model's table stays on disk.

A file that cannot be read (truncated, random bytes) is damaged: loading it
is `not_found` with the reason, never an internal error, and it hides no
other task. A write that fails (a full disk) is `busy` and leaves the
previous record as it was.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

from palro_svc.coordinator.qlearning import DEFAULT_STATE_DESIGN, ON_BAD, STATE_DESIGNS, QConfig, QTable
from palro_svc.errors import BadRequest, Busy, NotFound, PalroError
from palro_svc.store_io import atomic_write_text, fsync_dir

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")
FORMAT = 1
ON_TIMEOUT = ("skip", "bad")

log = logging.getLogger("palro.coordinator")


def check_task_name(name: str) -> str:
    if not _NAME.match(name or ""):
        raise BadRequest(f"invalid task name {name!r}: use 1-64 letters, digits, '_' or '-', starting with a "
                         "letter or digit")
    return name


@dataclass
class TaskParams:
    length: int
    state_design: str = DEFAULT_STATE_DESIGN
    on_bad: str = "continue"
    q: QConfig = field(default_factory=QConfig)
    reward_timeout_s: float = 30.0
    on_timeout: str = "skip"
    teacher_ratio: float = 0.0

    def validate(self) -> "TaskParams":
        if not 1 <= self.length <= 100:
            raise BadRequest(f"length must be within 1..100, not {self.length}")
        if self.state_design not in STATE_DESIGNS:
            raise BadRequest(f"state design must be one of {', '.join(STATE_DESIGNS)}, not {self.state_design!r}")
        if self.on_bad not in ON_BAD:
            raise BadRequest(f"on-bad must be one of {', '.join(ON_BAD)}, not {self.on_bad!r}")
        if self.on_timeout not in ON_TIMEOUT:
            raise BadRequest(f"on-timeout must be one of {', '.join(ON_TIMEOUT)}, not {self.on_timeout!r}")
        if not (0.5 <= self.reward_timeout_s <= 3600):
            raise BadRequest(f"reward timeout must be within 0.5..3600 s, not {self.reward_timeout_s:g}")
        if not (0.0 <= self.teacher_ratio <= 1.0):
            raise BadRequest(f"teacher ratio must be within [0, 1], not {self.teacher_ratio:g}")
        self.q.validate()
        return self


@dataclass
class TaskRecord:
    """Everything the coordinator knows about a task on one model."""

    task: str
    model_id: str
    params: TaskParams
    table: QTable
    pb: list[list[float]]                           # (A, P) the actions' PB vectors
    counters: dict[str, int] = field(default_factory=dict)
    # The trial in progress: its number and what it has played and been
    # rewarded so far; a restarted coordinator goes on from its next step.
    current_trial: int = 0
    played: list[int] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    rng_state: dict | None = None
    updated_ns: int = 0

    def to_json(self) -> str:
        d = {
            "format": FORMAT, "task": self.task, "model_id": self.model_id,
            "params": {**asdict(self.params), "q": asdict(self.params.q)},
            "table": self.table.to_dict(), "pb": self.pb, "counters": self.counters,
            "current_trial": self.current_trial, "played": self.played, "rewards": self.rewards,
            "rng_state": self.rng_state, "updated_ns": self.updated_ns,
        }
        return json.dumps(d, indent=1)

    @classmethod
    def from_json(cls, text: str) -> "TaskRecord":
        d = json.loads(text)
        if d.get("format") != FORMAT:
            raise BadRequest(f"unknown coordinator table format {d.get('format')!r}")
        p = dict(d["params"])
        p["q"] = QConfig(**p["q"])
        return cls(d["task"], d["model_id"], TaskParams(**p), QTable.from_dict(d["table"]), d["pb"],
                   dict(d.get("counters", {})), int(d.get("current_trial", 0)), list(d.get("played", [])),
                   list(d.get("rewards", [])), d.get("rng_state"), int(d.get("updated_ns", 0)))


class TableStore:
    def __init__(self, root: Path):
        self.root = Path(root)

    def _dir(self, task: str) -> Path:
        return self.root / check_task_name(task)

    def path(self, task: str, model_id: str) -> Path:
        if not _NAME.match(model_id or ""):
            raise BadRequest(f"invalid model id {model_id!r}")
        return self._dir(task) / f"{model_id}.json"

    def current_model(self, task: str) -> str | None:
        p = self._dir(task) / "current.json"
        if not p.exists():
            return None
        try:
            model_id = json.loads(p.read_text())["model_id"]
            if not isinstance(model_id, str) or not _NAME.match(model_id):
                raise ValueError(f"model id {model_id!r}")
        except Exception as exc:
            raise NotFound(f"task {task!r} is damaged: its current.json cannot be read ({_why(exc)}): "
                           f"remove {p.parent} to start the task afresh") from None
        return model_id

    def exists(self, task: str, model_id: str | None = None) -> bool:
        model_id = model_id or self.current_model(task)
        return model_id is not None and self.path(task, model_id).exists()

    def load(self, task: str, model_id: str | None = None) -> TaskRecord:
        mid = model_id or self.current_model(task)
        if mid is None or not self.path(task, mid).exists():
            known = ", ".join(self.tasks()) or "none"
            on = f" on model {model_id}" if model_id else ""
            raise NotFound(f"no task {task!r}{on}; known tasks: {known}")
        path = self.path(task, mid)
        try:
            return TaskRecord.from_json(path.read_text())
        except PalroError as exc:
            why = str(exc)
        except Exception as exc:  # truncated, random bytes, a field of the wrong type
            why = _why(exc)
        raise NotFound(f"task {task!r} on model {mid} is damaged: {path.name} cannot be read ({why}): "
                       f"remove it or learn the task again with --reset")

    def save(self, rec: TaskRecord, make_current: bool = True) -> None:
        """The record first, then the pointer: a crash between the two
        leaves the task on its old model, whose record is untouched."""
        try:
            atomic_write_text(self.path(rec.task, rec.model_id), rec.to_json())
            if make_current and self._pointer(rec.task) != rec.model_id:
                atomic_write_text(self._dir(rec.task) / "current.json", json.dumps({"model_id": rec.model_id}))
        except OSError as exc:
            raise _write_failed(f"task {rec.task!r}", self.root, exc) from None

    def _pointer(self, task: str) -> str | None:
        """The current model, or None when there is none or it is damaged
        (a save then writes a good pointer over it)."""
        try:
            return self.current_model(task)
        except NotFound:
            return None

    def delete(self, task: str, model_id: str) -> None:
        self.path(task, model_id).unlink(missing_ok=True)

    def tasks(self) -> list[str]:
        if not self.root.exists():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and (p / "current.json").exists())

    # -- the run to resume -------------------------------------------------
    def save_active(self, active: dict | None) -> None:
        p = self.root / "active.json"
        try:
            if active is None:  # removed, not rewritten: ending a run needs no free space
                if p.exists():
                    p.unlink()
                    fsync_dir(self.root)
                return
            self.root.mkdir(parents=True, exist_ok=True)
            atomic_write_text(p, json.dumps(active))
        except OSError as exc:
            raise _write_failed("the run to resume", self.root, exc) from None

    def load_active(self) -> dict | None:
        p = self.root / "active.json"
        if not p.exists():
            return None
        try:
            active = json.loads(p.read_text())
            if active is not None and not isinstance(active, dict):
                raise ValueError(f"not an object: {type(active).__name__}")
            return active
        except Exception as exc:  # damaged: nothing to resume, and it must not stop the service
            log.error("active.json is damaged (%s): no run to resume", _why(exc))
            return None


def _why(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _write_failed(what: str, root: Path, exc: OSError) -> Busy:
    return Busy(f"cannot save {what}: {exc.strerror or exc} in {root}: free some space and try again")
