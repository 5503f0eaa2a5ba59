"""Experiment II: instructions mapped to learned behaviours by Q-learning (section 3.2).

The states are the instructions ("shake a hand", "raise both hands", "clap
your hands"), the actions the model's primitives (their PB vectors); one
instruction is one step: the robot tries a primitive, the instructor says
good or bad, and eq. (6) updates Q(s, a) with no successor state (a
terminal step, max_a' Q(s', a') = 0). Table 2's λ, γ, ε and R are
`QConfig`'s defaults.

The instructions and the rewards come from the bus (the listener, `palro
say`, `palro reward`): this learner only reads the bus, the voice is the
listener's. With nobody there, a simulated instructor (voice/simulated.py)
speaks them into the listener's spool, so the whole loop runs by voice.
One step is coordinator/qlearning.py's TrialStepper, as every learner's.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from palro.v1 import coordinator_pb2, generator_pb2, voice_pb2
from palro_svc import bus
from palro_svc.bus.keys import RobotKeys
from palro_svc.coordinator.qlearning import QConfig, QTable, StateDesign, TrialStepper
from palro_svc.errors import BadRequest, PalroError
from palro_svc.store_io import atomic_write_text

log = logging.getLogger("palro.instruct")

INSTRUCTIONS = ["shake a hand", "raise both hands", "clap your hands"]
# What the instructor means by each instruction: the shipped Experiment II takes.
INTENDED = {"shake a hand": "exp2_a_shake_hand", "raise both hands": "exp2_b_raise_both_hands",
            "clap your hands": "exp2_c_handclap"}


class Instructor(Protocol):
    """Who asks and judges when nobody is there (voice/simulated.py's
    SimulatedInstructor, through the listener)."""

    def ask(self) -> str: ...

    def answer(self, instruction: str, primitive: str) -> bool: ...

    def judge(self, instruction: str, primitive: str) -> bool: ...


@dataclass
class InstructConfig:
    bus: bus.BusConfig
    actions: list[str]
    """The primitives, in action order (the model's)."""
    model_id: str = ""
    instructions: list[str] = field(default_factory=lambda: list(INSTRUCTIONS))
    q: QConfig = field(default_factory=QConfig)
    trials: int = 30
    """Instructions to learn from (0: until stopped)."""
    stop_when_learned: bool = True
    """Stop once the greedy mapping answers every instruction right (simulated instructor only)."""
    play: bool = True
    """Play each tried primitive on the robot (the generator); off: the choice alone is judged."""
    teacher_ratio: float = 0.3
    reward_timeout_s: float = 20.0
    table: Path | None = None
    """Where the learned table is written (JSON), for `palro instruct`."""


@dataclass
class TrialRecord:
    instruction: str
    action: int
    primitive: str
    explored: bool
    reward: float | None
    greedy_right: bool | None = None


class BusInbox:
    """Instructions and rewards arriving on the bus, as queues."""

    def __init__(self, session, robot: str):
        keys = RobotKeys(robot)
        self.instructions: queue.Queue[voice_pb2.Instruction] = queue.Queue()
        self.rewards: queue.Queue[coordinator_pb2.Reward] = queue.Queue()
        self.subs = [
            bus.subscribe(session, keys.voice("instruction"), voice_pb2.Instruction, self.instructions.put),
            bus.subscribe(session, keys.reward, coordinator_pb2.Reward, self.rewards.put),
        ]

    def drain_rewards(self) -> None:
        while not self.rewards.empty():
            self.rewards.get_nowait()

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def greedy_mapping(q: np.ndarray, actions: list[str], instructions: list[str]) -> dict[str, str]:
    return {s: actions[int(np.argmax(q[i]))] for i, s in enumerate(instructions)}


def save_table(path: Path, cfg: InstructConfig, q: np.ndarray, history: list[TrialRecord]) -> None:
    atomic_write_text(Path(path), json.dumps({
        "model_id": cfg.model_id, "states": cfg.instructions, "actions": cfg.actions, "q": q.tolist(),
        "mapping": greedy_mapping(q, cfg.actions, cfg.instructions), "trials": len(history),
        "config": {"alpha": cfg.q.alpha, "gamma": cfg.q.gamma, "epsilon": cfg.q.epsilon,
                   "reward_good": cfg.q.reward_good, "reward_bad": cfg.q.reward_bad},
    }, indent=1))


def load_table(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise BadRequest(f"no learned instruction table at {path}: run `palro instruct learn` first")
    return json.loads(path.read_text())


def _play(session, cfg: InstructConfig, primitive: str) -> None:
    from palro_svc.generator.client import play

    play(session, cfg.bus.robot, generator_pb2.PlayRequest(
        model_id=cfg.model_id, primitives=[primitive], teacher_ratio=cfg.teacher_ratio, tag="instruct"))


def learn(session, cfg: InstructConfig, stop: threading.Event, instructor: Instructor | None = None,
          on_trial=None) -> tuple[np.ndarray, list[TrialRecord]]:
    """The Experiment II loop. Returns Q (instructions × primitives) and the trials."""
    cfg.q.validate()
    if len(cfg.actions) < 2:
        raise BadRequest("need at least 2 primitives to choose from")
    # Step 1: Q = 0 over instructions × primitives. One instruction is a
    # trial of one step, so every step is terminal (a design of length 1).
    table = QTable.zeros(cfg.instructions, cfg.actions)
    q = table.q
    one_step = StateDesign("position", 1, cfg.actions)
    rng = np.random.default_rng(cfg.q.seed)
    inbox = BusInbox(session, cfg.bus.robot)
    history: list[TrialRecord] = []
    try:
        while not stop.is_set() and (cfg.trials == 0 or len(history) < cfg.trials):
            said = None
            if instructor is not None:
                said = instructor.ask()
            try:
                ins = inbox.instructions.get(timeout=cfg.reward_timeout_s if instructor else 1.0)
            except queue.Empty:
                if instructor is not None:
                    log.info("the listener did not catch %r; saying it again", said)
                continue
            heard = ins.text
            if heard not in cfg.instructions:
                log.info("ignored instruction %r: not one of this task's", heard)
                continue
            trial = TrialStepper(table, one_step, cfg.q, "continue")
            # Step 3: ε-greedy over the primitives' PB vectors, in the state heard.
            step = trial.choose(rng, state=cfg.instructions.index(heard))
            a, explored = step.action, step.explored
            primitive = cfg.actions[a]
            if cfg.play:
                _play(session, cfg, primitive)
            inbox.drain_rewards()
            reward, good = None, None
            for attempt in range(3):
                if instructor is not None:
                    # The instructor judges what was asked of it, not what the listener heard.
                    instructor.answer(said, primitive)
                try:
                    r = inbox.rewards.get(timeout=cfg.reward_timeout_s if instructor is None else 8.0)
                    # As the coordinator does: the sign is the judgement, R is Table 2's.
                    if not (r.value > 0 or r.value < 0):
                        continue
                    good = r.value > 0
                    reward = cfg.q.reward_good if good else cfg.q.reward_bad
                    break
                except queue.Empty:
                    if instructor is None:
                        break
                    log.info("the listener did not catch the judgement; saying it again")
            rec = TrialRecord(heard, a, primitive, explored, reward)
            # Step 5, eq. (6) with a terminal successor; no judgement, no update.
            trial.judged(step, good)
            if instructor is not None:
                mapping = greedy_mapping(q, cfg.actions, cfg.instructions)
                rec.greedy_right = all(instructor.judge(k, v) for k, v in mapping.items())
            history.append(rec)
            if cfg.table is not None:
                save_table(cfg.table, cfg, q, history)
            if on_trial is not None:
                on_trial(rec, q)
            if cfg.stop_when_learned and rec.greedy_right:
                break
    finally:
        inbox.close()
    return q, history


def obey(session, table: dict, bus_cfg: bus.BusConfig, stop: threading.Event, play: bool = True,
         teacher_ratio: float = 0.3, on_action=None, limit: int = 0) -> int:
    """`palro instruct`: do what is asked with the learned mapping. Returns the count done."""
    inbox = BusInbox(session, bus_cfg.robot)
    mapping = table["mapping"]
    cfg = InstructConfig(bus=bus_cfg, actions=list(table["actions"]), model_id=table.get("model_id", ""),
                         teacher_ratio=teacher_ratio)
    done = 0
    try:
        while not stop.is_set() and (limit == 0 or done < limit):
            try:
                ins = inbox.instructions.get(timeout=0.5)
            except queue.Empty:
                continue
            primitive = mapping.get(ins.text)
            if primitive is None:
                log.info("no behaviour learned for %r", ins.text)
                continue
            if play:
                try:
                    _play(session, cfg, primitive)
                except PalroError as exc:
                    log.warning("play failed: %s", exc)
            done += 1
            if on_action is not None:
                on_action(ins, primitive)
    finally:
        inbox.close()
    return done
