"""What `palro demo` hands each of its stages: one signature for all of them.

A stage (jobs/compose_stage.py: the dance learned on the robot; jobs/voice_stage.py:
Experiment II by voice) is `run_stage(run: DemoRun) -> dict`. It works over
the bus with what `run` holds, starts the processes only it needs on
`run.stack`, writes its section of the report (its own .md in `run.out`),
and keeps its facts in `run.report.facts` under its name as well as
returning them. The demo's config and report live here so that a stage can
name them without importing the job that starts it (jobs/demo.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from palro.v1 import trainer_pb2
from palro_svc.bus.keys import DEFAULT_ROBOT
from palro_svc.jobs.stack import LocalStack
from palro_svc.recorder import choreo
from palro_svc.robot.client import RobotClient
from palro_svc.trainer.models import LoadedModel

# The notes of every take the demo writes: it only ever overwrites its own.
DEMO_NOTES = "recorded by palro demo"


@dataclass
class DemoConfig:
    out: Path = Path("demo-report")
    # Join this running stack instead of starting one (its endpoints).
    connect: list[str] | None = None
    # Or join the stack a zenoh config names (e.g. the secure profile's operator.json5).
    zenoh_config: Path | None = None
    robot: str = DEFAULT_ROBOT
    iterations: int = 0          # 0: the trainer's default for the preset
    optimizer: str = "adam"
    seed: int = 0
    # The shipped Experiment I choreographies (package data: NotFound, naming
    # what is missing, from a broken install).
    choreographies: list[str] = field(default_factory=lambda: [p.stem for p in choreo.shipped("exp1_*.toml")])
    gif: bool = True
    # Reduced budget for CI: record only the first `seconds_per_take` s of each
    # choreography and skip nothing else.
    seconds_per_take: float = 0.0
    data_dir: Path | None = None
    # Also run Experiment II by voice (jobs/voice_stage.py); its training iterations (0: the preset's).
    voice: bool = False
    voice_iterations: int = 0
    # Also serve the live 3D view (`palro view`) on these ports, for a browser.
    view: bool = False
    view_port: int = 9090
    view_grpc_port: int = 9876


class Report:
    """Progress lines for the person watching, and the numbers for the summary."""

    def __init__(self, say: Callable[[str], None]):
        self.say = say
        self.rows: dict[str, dict] = {}
        self.facts: dict[str, object] = {}


@dataclass
class DemoRun:
    session: object               # the demo's bus session
    stack: LocalStack             # the local stack, or the one the demo joined
    config: DemoConfig
    robot: RobotClient
    report: Report
    out: Path                     # the report folder
    model: LoadedModel            # the Experiment I model the demo trained
    # The demo's own steps: record shipped choreographies (names, seconds per
    # take, 0 for all) and return the takes; train takes with a preset for
    # some iterations (0: the preset's) and return the finished job.
    record: Callable[[list[str], float], list[str]]
    train: Callable[[list[str], str, int], trainer_pb2.JobStatus]
