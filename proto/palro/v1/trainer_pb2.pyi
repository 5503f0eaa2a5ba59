from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class TrainRequest(_message.Message):
    __slots__ = ("takes", "robot", "preset", "optimizer", "iterations", "seed", "device", "primitive_names", "joints", "name", "target_rmse", "overrides_json", "from_model")
    TAKES_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    PRESET_FIELD_NUMBER: _ClassVar[int]
    OPTIMIZER_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    DEVICE_FIELD_NUMBER: _ClassVar[int]
    PRIMITIVE_NAMES_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    TARGET_RMSE_FIELD_NUMBER: _ClassVar[int]
    OVERRIDES_JSON_FIELD_NUMBER: _ClassVar[int]
    FROM_MODEL_FIELD_NUMBER: _ClassVar[int]
    takes: _containers.RepeatedScalarFieldContainer[str]
    robot: str
    preset: str
    optimizer: str
    iterations: int
    seed: int
    device: str
    primitive_names: _containers.RepeatedScalarFieldContainer[str]
    joints: _containers.RepeatedScalarFieldContainer[str]
    name: str
    target_rmse: float
    overrides_json: str
    from_model: str
    def __init__(self, takes: _Optional[_Iterable[str]] = ..., robot: _Optional[str] = ..., preset: _Optional[str] = ..., optimizer: _Optional[str] = ..., iterations: _Optional[int] = ..., seed: _Optional[int] = ..., device: _Optional[str] = ..., primitive_names: _Optional[_Iterable[str]] = ..., joints: _Optional[_Iterable[str]] = ..., name: _Optional[str] = ..., target_rmse: _Optional[float] = ..., overrides_json: _Optional[str] = ..., from_model: _Optional[str] = ...) -> None: ...

class JobStatus(_message.Message):
    __slots__ = ("job_id", "state", "iteration", "iterations", "rmse", "eta_s", "elapsed_s", "model_id", "error", "takes", "preset", "optimizer", "resumed_from", "expected_s", "warnings", "from_model")
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    ITERATION_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    RMSE_FIELD_NUMBER: _ClassVar[int]
    ETA_S_FIELD_NUMBER: _ClassVar[int]
    ELAPSED_S_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    TAKES_FIELD_NUMBER: _ClassVar[int]
    PRESET_FIELD_NUMBER: _ClassVar[int]
    OPTIMIZER_FIELD_NUMBER: _ClassVar[int]
    RESUMED_FROM_FIELD_NUMBER: _ClassVar[int]
    EXPECTED_S_FIELD_NUMBER: _ClassVar[int]
    WARNINGS_FIELD_NUMBER: _ClassVar[int]
    FROM_MODEL_FIELD_NUMBER: _ClassVar[int]
    job_id: str
    state: str
    iteration: int
    iterations: int
    rmse: float
    eta_s: float
    elapsed_s: float
    model_id: str
    error: str
    takes: _containers.RepeatedScalarFieldContainer[str]
    preset: str
    optimizer: str
    resumed_from: int
    expected_s: float
    warnings: _containers.RepeatedScalarFieldContainer[str]
    from_model: str
    def __init__(self, job_id: _Optional[str] = ..., state: _Optional[str] = ..., iteration: _Optional[int] = ..., iterations: _Optional[int] = ..., rmse: _Optional[float] = ..., eta_s: _Optional[float] = ..., elapsed_s: _Optional[float] = ..., model_id: _Optional[str] = ..., error: _Optional[str] = ..., takes: _Optional[_Iterable[str]] = ..., preset: _Optional[str] = ..., optimizer: _Optional[str] = ..., resumed_from: _Optional[int] = ..., expected_s: _Optional[float] = ..., warnings: _Optional[_Iterable[str]] = ..., from_model: _Optional[str] = ...) -> None: ...

class JobRef(_message.Message):
    __slots__ = ("job_id",)
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    job_id: str
    def __init__(self, job_id: _Optional[str] = ...) -> None: ...

class JobList(_message.Message):
    __slots__ = ("jobs",)
    JOBS_FIELD_NUMBER: _ClassVar[int]
    jobs: _containers.RepeatedCompositeFieldContainer[JobStatus]
    def __init__(self, jobs: _Optional[_Iterable[_Union[JobStatus, _Mapping]]] = ...) -> None: ...

class Primitive(_message.Message):
    __slots__ = ("name", "pb", "take", "steps", "start", "train_rmse")
    NAME_FIELD_NUMBER: _ClassVar[int]
    PB_FIELD_NUMBER: _ClassVar[int]
    TAKE_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    TRAIN_RMSE_FIELD_NUMBER: _ClassVar[int]
    name: str
    pb: _containers.RepeatedScalarFieldContainer[float]
    take: str
    steps: int
    start: _containers.RepeatedScalarFieldContainer[float]
    train_rmse: float
    def __init__(self, name: _Optional[str] = ..., pb: _Optional[_Iterable[float]] = ..., take: _Optional[str] = ..., steps: _Optional[int] = ..., start: _Optional[_Iterable[float]] = ..., train_rmse: _Optional[float] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("model_id", "name", "created_ns", "preset", "optimizer", "joint_names", "primitives", "iterations", "final_rmse", "take_fingerprint", "takes", "robot", "step_s", "curve_iteration", "curve_rmse", "seed", "config_json")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    CREATED_NS_FIELD_NUMBER: _ClassVar[int]
    PRESET_FIELD_NUMBER: _ClassVar[int]
    OPTIMIZER_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    PRIMITIVES_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    FINAL_RMSE_FIELD_NUMBER: _ClassVar[int]
    TAKE_FINGERPRINT_FIELD_NUMBER: _ClassVar[int]
    TAKES_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    STEP_S_FIELD_NUMBER: _ClassVar[int]
    CURVE_ITERATION_FIELD_NUMBER: _ClassVar[int]
    CURVE_RMSE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    name: str
    created_ns: int
    preset: str
    optimizer: str
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    primitives: _containers.RepeatedCompositeFieldContainer[Primitive]
    iterations: int
    final_rmse: float
    take_fingerprint: str
    takes: _containers.RepeatedScalarFieldContainer[str]
    robot: str
    step_s: float
    curve_iteration: _containers.RepeatedScalarFieldContainer[float]
    curve_rmse: _containers.RepeatedScalarFieldContainer[float]
    seed: int
    config_json: str
    def __init__(self, model_id: _Optional[str] = ..., name: _Optional[str] = ..., created_ns: _Optional[int] = ..., preset: _Optional[str] = ..., optimizer: _Optional[str] = ..., joint_names: _Optional[_Iterable[str]] = ..., primitives: _Optional[_Iterable[_Union[Primitive, _Mapping]]] = ..., iterations: _Optional[int] = ..., final_rmse: _Optional[float] = ..., take_fingerprint: _Optional[str] = ..., takes: _Optional[_Iterable[str]] = ..., robot: _Optional[str] = ..., step_s: _Optional[float] = ..., curve_iteration: _Optional[_Iterable[float]] = ..., curve_rmse: _Optional[_Iterable[float]] = ..., seed: _Optional[int] = ..., config_json: _Optional[str] = ...) -> None: ...

class ModelRef(_message.Message):
    __slots__ = ("model_id",)
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    def __init__(self, model_id: _Optional[str] = ...) -> None: ...

class ModelList(_message.Message):
    __slots__ = ("models",)
    MODELS_FIELD_NUMBER: _ClassVar[int]
    models: _containers.RepeatedCompositeFieldContainer[ModelInfo]
    def __init__(self, models: _Optional[_Iterable[_Union[ModelInfo, _Mapping]]] = ...) -> None: ...

class ModelBlob(_message.Message):
    __slots__ = ("info", "data")
    INFO_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    info: ModelInfo
    data: bytes
    def __init__(self, info: _Optional[_Union[ModelInfo, _Mapping]] = ..., data: _Optional[bytes] = ...) -> None: ...
