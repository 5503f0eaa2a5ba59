"""Q-learning over the PB vectors of learned primitives (section 2.2).

Pure: no bus, no files, no clock. The coordinator service, the learning
curve (`palro compose curve`) and the bench all run this same code.

The paper's QL algorithm, step by step:

- Step 1: Q(s, a) = 0 for every state and action (`QTable.zeros`).
- Step 3: ε-greedy selection: the best action with probability 1 − ε + ε/A,
  every other with ε/A (`select_action`).
- Step 5: eq. (6), Q(s,a) ← Q(s,a) + λ[R + γ·max_a' Q(s',a') − Q(s,a)]
  (`q_update`; λ is `alpha` here, γ `gamma`).

Table 2 holds the defaults (`QConfig`).

States (`StateDesign`): the paper defines the states as the PB vectors, i.e.
the state is the primitive played last, plus a start state ("last"). A
sequence that plays one primitive twice with different successors (the dance
3-1-2-3-4: after 3 comes 1, then 4) cannot be learned by that state: "step"
adds the position in the sequence to it, and "position" (the default) keeps
the position alone, so that every position learns from every trial (see
docs/coordinator.md for the measurements behind the default).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import numpy as np

from palro_svc.errors import BadRequest

STATE_DESIGNS = ("step", "last", "position")
DEFAULT_STATE_DESIGN = "position"
"""Within 1.5x of an ideal eliminating learner's trials at 4-16 primitives x
length 5-20; "step" needed 3-6x (bench/results/scale.md)."""
ON_BAD = ("continue", "restart")


@dataclass
class QConfig:
    """Table 2 of the paper, every field settable."""

    alpha: float = 0.1
    """λ, the learning rate of Q in eq. (6)."""
    gamma: float = 0.9
    """γ, the discount rate in eq. (6)."""
    epsilon: float = 0.1
    """ε, the rate of random action (Step 3)."""
    reward_good: float = 0.1
    """R for "good"."""
    reward_bad: float = -0.1
    """R for "bad"."""
    seed: int | None = None
    """Seed of the action selection's generator (None: from the OS)."""

    def validate(self) -> "QConfig":
        for name in ("alpha", "gamma", "epsilon"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise BadRequest(f"{name} must be a number in [0, 1], not {v!r}")
        for name in ("reward_good", "reward_bad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise BadRequest(f"{name} must be a finite number, not {v!r}")
        if self.reward_good <= self.reward_bad:
            raise BadRequest("reward_good must be greater than reward_bad")
        if self.seed is not None and (not isinstance(self.seed, int) or self.seed < 0):
            raise BadRequest(f"seed must be a non-negative integer, not {self.seed!r}")
        return self


def select_action(q_row: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
    """Step 3: ε-greedy. With probability ε any action uniformly, else the
    best one; so the best has 1 − ε + ε/A and each other ε/A. Ties for the
    best (all of Q is 0 at first) are broken uniformly at random: a fixed
    tie-break (the first index) would make every run start the same way."""
    q_row = np.asarray(q_row, dtype=float)
    n = q_row.shape[0]
    if n == 0:
        raise BadRequest("no actions to choose from")
    if rng.random() < epsilon:
        return int(rng.integers(n))
    best = np.flatnonzero(q_row == q_row.max())
    return int(best[0] if best.size == 1 else rng.choice(best))


def is_greedy(q_row: np.ndarray, a: int) -> bool:
    q_row = np.asarray(q_row, dtype=float)
    return bool(q_row[a] == q_row.max())


def q_update(q: np.ndarray, s: int, a: int, r: float, s_next: int | None,
             alpha: float, gamma: float) -> float:
    """Step 5, eq. (6): Q(s,a) ← Q(s,a) + λ[R + γ·max_a' Q(s',a') − Q(s,a)].
    `s_next` None is a terminal step (the end of the sequence, or a trial
    ended by a bad step): max_a' Q(s', a') is 0. Updates `q` in place and
    returns the new Q(s, a)."""
    if not math.isfinite(r):
        raise BadRequest(f"reward must be finite, not {r!r}")
    future = 0.0 if s_next is None else float(np.max(q[s_next]))
    q[s, a] += alpha * (r + gamma * future - q[s, a])
    return float(q[s, a])


class StateDesign:
    """Names the states and maps (position, last action) to a state index.

    - "last":     start, then one state per primitive: the one played last.
    - "step":     start, then (position k, primitive played at k−1) for
                  k = 1..L−1: 1 + (L−1)·A states.
    - "position": the position k alone, k = 0..L−1. The next position is
                  the same state whatever was played, so a step judged bad
                  has no successor (`next_state`).
    """

    def __init__(self, design: str, length: int, actions: Sequence[str]):
        if design not in STATE_DESIGNS:
            raise BadRequest(f"state design must be one of {', '.join(STATE_DESIGNS)}, not {design!r}")
        if length < 1:
            raise BadRequest(f"length must be at least 1, not {length}")
        if len(actions) < 2:
            raise BadRequest(f"need at least 2 primitives to compose, not {len(actions)}")
        self.design, self.length, self.actions = design, int(length), list(actions)
        a = len(self.actions)
        if design == "last":
            self.states = ["start"] + [f"after {n}" for n in self.actions]
        elif design == "position":
            self.states = [f"step {k + 1}" for k in range(self.length)]
        else:
            self.states = ["start"] + [
                f"step {k + 1} after {self.actions[p]}" for k in range(1, self.length) for p in range(a)
            ]

    def state(self, position: int, last: int | None) -> int:
        """The state at `position` (0-based) after playing action `last`
        (None at the start of a trial)."""
        if position == 0 or last is None:
            return 0
        if self.design == "last":
            return 1 + last
        if self.design == "position":
            return position
        return 1 + (position - 1) * len(self.actions) + last

    def next_state(self, position: int, action: int, good: bool = True) -> int | None:
        """The state after playing `action` at `position`, judged `good`; None
        at the end, and in "position" after a bad step. In "step" and "last"
        a wrong primitive leads to a state of its own (the PB played, off the
        behaviour), whose Q it earned; in "position" it would lead to the
        very state the right one leads to, and eq. (6) would credit the wrong
        primitive with γ·max Q of the behaviour's rest: with γ = 0.9 that
        outweighs R = −0.1 once max Q(s') > 0.111, the "bad" step's Q turns
        positive, rises above the untried primitives' 0 and is played again
        and again (measured at 16 primitives × 20 steps: runs stuck on a wrong
        primitive for hundreds of trials). So a bad step is terminal for its
        update, as it is when it ends the trial (on-bad restart)."""
        if position + 1 >= self.length or (self.design == "position" and not good):
            return None
        return self.state(position + 1, action)


@dataclass
class QTable:
    """Q over named states and actions, with the task's learning history."""

    states: list[str]
    actions: list[str]
    q: np.ndarray                       # (S, A)
    trials: int = 0
    trial_success: list[bool] = field(default_factory=list)
    updates: int = 0

    @classmethod
    def zeros(cls, states: Sequence[str], actions: Sequence[str]) -> "QTable":
        """Step 1: Q(s, a) = 0.0 everywhere."""
        return cls(list(states), list(actions), np.zeros((len(states), len(actions))))

    def to_dict(self) -> dict:
        return {"states": self.states, "actions": self.actions, "q": self.q.tolist(),
                "trials": self.trials, "trial_success": self.trial_success, "updates": self.updates}

    @classmethod
    def from_dict(cls, d: dict) -> "QTable":
        q = np.asarray(d["q"], dtype=float).reshape(len(d["states"]), len(d["actions"]))
        return cls(list(d["states"]), list(d["actions"]), q, int(d["trials"]),
                   [bool(x) for x in d["trial_success"]], int(d["updates"]))


def greedy_path(q: np.ndarray, design: StateDesign) -> list[tuple[int, int]]:
    """The policy without exploration, as the (state, action) it visits: at
    each position the best action (ties: the lowest index, so that the
    answer is deterministic)."""
    path: list[tuple[int, int]] = []
    last: int | None = None
    for k in range(design.length):
        s = design.state(k, last)
        a = int(np.argmax(q[s]))
        path.append((s, a))
        last = a
    return path


def greedy_sequence(table: QTable, design: StateDesign) -> list[int]:
    return [a for _, a in greedy_path(table.q, design)]


def parse_target(text: str | Sequence, n_actions: int) -> list[int]:
    """'3,1,2,3,4' (1-based, as the paper numbers its patterns) -> [2,0,1,2,3]."""
    parts = text.replace("-", ",").split(",") if isinstance(text, str) else list(text)
    out = []
    for p in parts:
        p = str(p).strip()
        if not p.isdigit():
            raise BadRequest(f"target must be 1-based primitive numbers like 3,1,2,3,4, not {text!r}")
        i = int(p)
        if not 1 <= i <= n_actions:
            raise BadRequest(f"target index {i} is out of range 1..{n_actions}")
        out.append(i - 1)
    if not out:
        raise BadRequest("target is empty")
    return out


@dataclass
class Step:
    """One step chosen: where the trial is, and what it plays."""

    position: int            # 0-based
    state: int
    action: int
    explored: bool           # ε chose it: not the greedy action
    q_before: list[float]    # the state's row of Q when it was chosen


class TrialStepper:
    """One trial, step by step: Step 3 (choose), then Step 5 (eq. (6)) once
    the step is judged. Every learner runs this one: the offline curve and
    the bench (`run_trial`), the coordinator service over the bus (judged
    by rewards), Experiment II (one step per instruction).

    A trial can start part way (`played`, `rewards`: a run resumed after a
    restart goes on from its next step).
    """

    def __init__(self, table: QTable, design: StateDesign, cfg: QConfig, on_bad: str,
                 played: Sequence[int] = (), rewards: Sequence[float] = ()):
        if on_bad not in ON_BAD:
            raise BadRequest(f"on-bad must be one of {', '.join(ON_BAD)}, not {on_bad!r}")
        self.table, self.design, self.cfg, self.on_bad = table, design, cfg, on_bad
        self.played, self.rewards = list(played), list(rewards)
        # A resumed trial knows its earlier steps by their R; a step rewarded
        # with R > 0 was good (Table 2's R for good is the greater one).
        self._all_good = all(v > 0 for v in self.rewards)
        self.over = False

    def choose(self, rng: np.random.Generator, state: int | None = None) -> Step:
        """Step 3 at the trial's next position, in the design's state, or in
        `state` when the world names it (Experiment II: the instruction heard)."""
        k = len(self.played)
        s = self.design.state(k, self.played[-1] if self.played else None) if state is None else state
        row = self.table.q[s]
        a = select_action(row, self.cfg.epsilon, rng)
        return Step(k, s, a, not is_greedy(row, a), row.tolist())

    def judged(self, step: Step, good: bool | None) -> float:
        """Step 5 for `step`: `good` True/False gives R (Table 2); None is no
        judgement (nobody answered): no update, R 0, and the step counts as
        not good. A bad step that ends the trial (on-bad restart) and the
        last step are terminal. Returns the R recorded for the step; when
        the trial ends, `table.trials` and `table.trial_success` are counted."""
        ends = (good is not True and self.on_bad == "restart") or step.position + 1 == self.design.length
        r = 0.0
        if good is not None:
            r = self.cfg.reward_good if good else self.cfg.reward_bad
            s_next = None if ends else self.design.next_state(step.position, step.action, good)
            q_update(self.table.q, step.state, step.action, r, s_next, self.cfg.alpha, self.cfg.gamma)
            self.table.updates += 1
        self.played.append(step.action)
        self.rewards.append(r)
        self._all_good = self._all_good and good is True
        if ends:
            self.over = True
            self.table.trials += 1
            self.table.trial_success.append(self.success)
        return r

    @property
    def success(self) -> bool:
        """Every step of the whole sequence played was good."""
        return len(self.played) == self.design.length and self._all_good


@dataclass
class TrialLog:
    played: list[int]
    rewards: list[float]
    success: bool            # every step of the played sequence was good
    greedy_success: bool     # the greedy policy after this trial is the target


def run_trial(table: QTable, design: StateDesign, cfg: QConfig, on_bad: str,
              judge: Callable[[int, int], bool], rng: np.random.Generator,
              target: Sequence[int] | None = None) -> TrialLog:
    """One trial with a judge that answers good/bad per step (the curve and
    the bench; the service runs the same stepper over the bus)."""
    trial = TrialStepper(table, design, cfg, on_bad)
    while not trial.over:
        step = trial.choose(rng)
        trial.judged(step, judge(step.position, step.action))
    greedy_ok = target is not None and greedy_sequence(table, design) == list(target)
    return TrialLog(trial.played, trial.rewards, trial.success, greedy_ok)


def learning_curve(target: Sequence[int], n_actions: int, *, runs: int = 10, trials: int = 40,
                   design: str = DEFAULT_STATE_DESIGN, on_bad: str = "continue",
                   cfg: QConfig | None = None) -> dict:
    """Figure 5 (a) with a judge that knows the target: per trial, the
    success rate over `runs` independent runs, of the sequence played
    (ε-greedy, what the instructor judged) and of the greedy policy after
    the trial (what `compose play` would do). `first_all_*` is the first
    trial (1-based) from which every run succeeds on every later trial, None
    if never within `trials`."""
    cfg = (cfg or QConfig()).validate()
    target = list(target)
    actions = [str(i + 1) for i in range(n_actions)]
    played = np.zeros((runs, trials), dtype=bool)
    greedy = np.zeros((runs, trials), dtype=bool)
    seed0 = cfg.seed if cfg.seed is not None else 0
    for run in range(runs):
        rng = np.random.default_rng([seed0, run])
        sd = StateDesign(design, len(target), actions)
        table = QTable.zeros(sd.states, actions)
        for t in range(trials):
            log = run_trial(table, sd, cfg, on_bad, lambda k, a: a == target[k], rng, target)
            played[run, t], greedy[run, t] = log.success, log.greedy_success

    def first_all(m: np.ndarray) -> int | None:
        all_ok = m.all(axis=0)
        for t in range(trials):
            if all_ok[t:].all():
                return t + 1
        return None

    return {
        "target": [i + 1 for i in target], "runs": runs, "trials": trials,
        "state_design": design, "on_bad": on_bad, "config": asdict(cfg),
        "success_rate": played.mean(axis=0).tolist(),
        "greedy_success_rate": greedy.mean(axis=0).tolist(),
        "first_all_played": first_all(played), "first_all_greedy": first_all(greedy),
        "per_run_first_greedy": [first_all(greedy[r:r + 1]) for r in range(runs)],
    }
