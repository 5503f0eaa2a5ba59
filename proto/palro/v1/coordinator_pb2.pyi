from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Reward(_message.Message):
    __slots__ = ("stamp_ns", "value", "source", "utterance", "confidence", "task", "trial", "step")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    VALUE_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    UTTERANCE_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    TRIAL_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    value: float
    source: str
    utterance: str
    confidence: float
    task: str
    trial: int
    step: int
    def __init__(self, stamp_ns: _Optional[int] = ..., value: _Optional[float] = ..., source: _Optional[str] = ..., utterance: _Optional[str] = ..., confidence: _Optional[float] = ..., task: _Optional[str] = ..., trial: _Optional[int] = ..., step: _Optional[int] = ...) -> None: ...

class StepStatus(_message.Message):
    __slots__ = ("stamp_ns", "phase", "task", "model_id", "trial", "step", "length", "state", "action", "primitive", "explored", "actions", "q", "deadline_ns", "played", "last_reward", "trials_done", "successes", "success_streak", "counters", "mode", "state_design", "on_bad", "message")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    PHASE_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    TRIAL_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    LENGTH_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    PRIMITIVE_FIELD_NUMBER: _ClassVar[int]
    EXPLORED_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_NS_FIELD_NUMBER: _ClassVar[int]
    PLAYED_FIELD_NUMBER: _ClassVar[int]
    LAST_REWARD_FIELD_NUMBER: _ClassVar[int]
    TRIALS_DONE_FIELD_NUMBER: _ClassVar[int]
    SUCCESSES_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_STREAK_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    STATE_DESIGN_FIELD_NUMBER: _ClassVar[int]
    ON_BAD_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    phase: str
    task: str
    model_id: str
    trial: int
    step: int
    length: int
    state: str
    action: int
    primitive: str
    explored: bool
    actions: _containers.RepeatedScalarFieldContainer[str]
    q: _containers.RepeatedScalarFieldContainer[float]
    deadline_ns: int
    played: _containers.RepeatedScalarFieldContainer[str]
    last_reward: float
    trials_done: int
    successes: int
    success_streak: int
    counters: RewardCounters
    mode: str
    state_design: str
    on_bad: str
    message: str
    def __init__(self, stamp_ns: _Optional[int] = ..., phase: _Optional[str] = ..., task: _Optional[str] = ..., model_id: _Optional[str] = ..., trial: _Optional[int] = ..., step: _Optional[int] = ..., length: _Optional[int] = ..., state: _Optional[str] = ..., action: _Optional[int] = ..., primitive: _Optional[str] = ..., explored: _Optional[bool] = ..., actions: _Optional[_Iterable[str]] = ..., q: _Optional[_Iterable[float]] = ..., deadline_ns: _Optional[int] = ..., played: _Optional[_Iterable[str]] = ..., last_reward: _Optional[float] = ..., trials_done: _Optional[int] = ..., successes: _Optional[int] = ..., success_streak: _Optional[int] = ..., counters: _Optional[_Union[RewardCounters, _Mapping]] = ..., mode: _Optional[str] = ..., state_design: _Optional[str] = ..., on_bad: _Optional[str] = ..., message: _Optional[str] = ...) -> None: ...

class RewardCounters(_message.Message):
    __slots__ = ("applied", "stale", "duplicate", "no_active_step", "refused", "timeouts")
    APPLIED_FIELD_NUMBER: _ClassVar[int]
    STALE_FIELD_NUMBER: _ClassVar[int]
    DUPLICATE_FIELD_NUMBER: _ClassVar[int]
    NO_ACTIVE_STEP_FIELD_NUMBER: _ClassVar[int]
    REFUSED_FIELD_NUMBER: _ClassVar[int]
    TIMEOUTS_FIELD_NUMBER: _ClassVar[int]
    applied: int
    stale: int
    duplicate: int
    no_active_step: int
    refused: int
    timeouts: int
    def __init__(self, applied: _Optional[int] = ..., stale: _Optional[int] = ..., duplicate: _Optional[int] = ..., no_active_step: _Optional[int] = ..., refused: _Optional[int] = ..., timeouts: _Optional[int] = ...) -> None: ...

class TrialResult(_message.Message):
    __slots__ = ("task", "model_id", "trial", "played", "rewards", "success", "restarted", "duration_s")
    TASK_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    TRIAL_FIELD_NUMBER: _ClassVar[int]
    PLAYED_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    RESTARTED_FIELD_NUMBER: _ClassVar[int]
    DURATION_S_FIELD_NUMBER: _ClassVar[int]
    task: str
    model_id: str
    trial: int
    played: _containers.RepeatedScalarFieldContainer[str]
    rewards: _containers.RepeatedScalarFieldContainer[float]
    success: bool
    restarted: bool
    duration_s: float
    def __init__(self, task: _Optional[str] = ..., model_id: _Optional[str] = ..., trial: _Optional[int] = ..., played: _Optional[_Iterable[str]] = ..., rewards: _Optional[_Iterable[float]] = ..., success: _Optional[bool] = ..., restarted: _Optional[bool] = ..., duration_s: _Optional[float] = ...) -> None: ...

class LearnRequest(_message.Message):
    __slots__ = ("task", "length", "model_id", "state_design", "on_bad", "trials", "alpha", "gamma", "epsilon", "reward_good", "reward_bad", "seed", "reward_timeout_s", "on_timeout", "teacher_ratio", "new_model", "reset", "stop_after_successes")
    TASK_FIELD_NUMBER: _ClassVar[int]
    LENGTH_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    STATE_DESIGN_FIELD_NUMBER: _ClassVar[int]
    ON_BAD_FIELD_NUMBER: _ClassVar[int]
    TRIALS_FIELD_NUMBER: _ClassVar[int]
    ALPHA_FIELD_NUMBER: _ClassVar[int]
    GAMMA_FIELD_NUMBER: _ClassVar[int]
    EPSILON_FIELD_NUMBER: _ClassVar[int]
    REWARD_GOOD_FIELD_NUMBER: _ClassVar[int]
    REWARD_BAD_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    REWARD_TIMEOUT_S_FIELD_NUMBER: _ClassVar[int]
    ON_TIMEOUT_FIELD_NUMBER: _ClassVar[int]
    TEACHER_RATIO_FIELD_NUMBER: _ClassVar[int]
    NEW_MODEL_FIELD_NUMBER: _ClassVar[int]
    RESET_FIELD_NUMBER: _ClassVar[int]
    STOP_AFTER_SUCCESSES_FIELD_NUMBER: _ClassVar[int]
    task: str
    length: int
    model_id: str
    state_design: str
    on_bad: str
    trials: int
    alpha: float
    gamma: float
    epsilon: float
    reward_good: float
    reward_bad: float
    seed: int
    reward_timeout_s: float
    on_timeout: str
    teacher_ratio: float
    new_model: bool
    reset: bool
    stop_after_successes: int
    def __init__(self, task: _Optional[str] = ..., length: _Optional[int] = ..., model_id: _Optional[str] = ..., state_design: _Optional[str] = ..., on_bad: _Optional[str] = ..., trials: _Optional[int] = ..., alpha: _Optional[float] = ..., gamma: _Optional[float] = ..., epsilon: _Optional[float] = ..., reward_good: _Optional[float] = ..., reward_bad: _Optional[float] = ..., seed: _Optional[int] = ..., reward_timeout_s: _Optional[float] = ..., on_timeout: _Optional[str] = ..., teacher_ratio: _Optional[float] = ..., new_model: _Optional[bool] = ..., reset: _Optional[bool] = ..., stop_after_successes: _Optional[int] = ...) -> None: ...

class ComposePlayRequest(_message.Message):
    __slots__ = ("task", "teacher_ratio")
    TASK_FIELD_NUMBER: _ClassVar[int]
    TEACHER_RATIO_FIELD_NUMBER: _ClassVar[int]
    task: str
    teacher_ratio: float
    def __init__(self, task: _Optional[str] = ..., teacher_ratio: _Optional[float] = ...) -> None: ...

class ComposeStopRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class TaskRef(_message.Message):
    __slots__ = ("task", "model_id")
    TASK_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    task: str
    model_id: str
    def __init__(self, task: _Optional[str] = ..., model_id: _Optional[str] = ...) -> None: ...

class TaskInfo(_message.Message):
    __slots__ = ("task", "model_id", "length", "state_design", "on_bad", "alpha", "gamma", "epsilon", "reward_good", "reward_bad", "states", "actions", "q", "trials", "trial_success", "greedy", "counters", "updates", "updated_ns", "pb")
    TASK_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    LENGTH_FIELD_NUMBER: _ClassVar[int]
    STATE_DESIGN_FIELD_NUMBER: _ClassVar[int]
    ON_BAD_FIELD_NUMBER: _ClassVar[int]
    ALPHA_FIELD_NUMBER: _ClassVar[int]
    GAMMA_FIELD_NUMBER: _ClassVar[int]
    EPSILON_FIELD_NUMBER: _ClassVar[int]
    REWARD_GOOD_FIELD_NUMBER: _ClassVar[int]
    REWARD_BAD_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    TRIALS_FIELD_NUMBER: _ClassVar[int]
    TRIAL_SUCCESS_FIELD_NUMBER: _ClassVar[int]
    GREEDY_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    UPDATES_FIELD_NUMBER: _ClassVar[int]
    UPDATED_NS_FIELD_NUMBER: _ClassVar[int]
    PB_FIELD_NUMBER: _ClassVar[int]
    task: str
    model_id: str
    length: int
    state_design: str
    on_bad: str
    alpha: float
    gamma: float
    epsilon: float
    reward_good: float
    reward_bad: float
    states: _containers.RepeatedScalarFieldContainer[str]
    actions: _containers.RepeatedScalarFieldContainer[str]
    q: _containers.RepeatedScalarFieldContainer[float]
    trials: int
    trial_success: _containers.RepeatedScalarFieldContainer[bool]
    greedy: _containers.RepeatedScalarFieldContainer[str]
    counters: RewardCounters
    updates: int
    updated_ns: int
    pb: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, task: _Optional[str] = ..., model_id: _Optional[str] = ..., length: _Optional[int] = ..., state_design: _Optional[str] = ..., on_bad: _Optional[str] = ..., alpha: _Optional[float] = ..., gamma: _Optional[float] = ..., epsilon: _Optional[float] = ..., reward_good: _Optional[float] = ..., reward_bad: _Optional[float] = ..., states: _Optional[_Iterable[str]] = ..., actions: _Optional[_Iterable[str]] = ..., q: _Optional[_Iterable[float]] = ..., trials: _Optional[int] = ..., trial_success: _Optional[_Iterable[bool]] = ..., greedy: _Optional[_Iterable[str]] = ..., counters: _Optional[_Union[RewardCounters, _Mapping]] = ..., updates: _Optional[int] = ..., updated_ns: _Optional[int] = ..., pb: _Optional[_Iterable[float]] = ...) -> None: ...

class TaskList(_message.Message):
    __slots__ = ("tasks",)
    TASKS_FIELD_NUMBER: _ClassVar[int]
    tasks: _containers.RepeatedCompositeFieldContainer[TaskInfo]
    def __init__(self, tasks: _Optional[_Iterable[_Union[TaskInfo, _Mapping]]] = ...) -> None: ...
