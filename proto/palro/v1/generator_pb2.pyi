from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class PlayRequest(_message.Message):
    __slots__ = ("model_id", "primitives", "pb", "steps", "teacher_ratio", "queue", "tag")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    PRIMITIVES_FIELD_NUMBER: _ClassVar[int]
    PB_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    TEACHER_RATIO_FIELD_NUMBER: _ClassVar[int]
    QUEUE_FIELD_NUMBER: _ClassVar[int]
    TAG_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    primitives: _containers.RepeatedScalarFieldContainer[str]
    pb: _containers.RepeatedScalarFieldContainer[float]
    steps: int
    teacher_ratio: float
    queue: bool
    tag: str
    def __init__(self, model_id: _Optional[str] = ..., primitives: _Optional[_Iterable[str]] = ..., pb: _Optional[_Iterable[float]] = ..., steps: _Optional[int] = ..., teacher_ratio: _Optional[float] = ..., queue: _Optional[bool] = ..., tag: _Optional[str] = ...) -> None: ...

class PlayReply(_message.Message):
    __slots__ = ("play_id", "model_id", "primitives", "duration_s", "queued_behind")
    PLAY_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    PRIMITIVES_FIELD_NUMBER: _ClassVar[int]
    DURATION_S_FIELD_NUMBER: _ClassVar[int]
    QUEUED_BEHIND_FIELD_NUMBER: _ClassVar[int]
    play_id: int
    model_id: str
    primitives: _containers.RepeatedScalarFieldContainer[str]
    duration_s: float
    queued_behind: int
    def __init__(self, play_id: _Optional[int] = ..., model_id: _Optional[str] = ..., primitives: _Optional[_Iterable[str]] = ..., duration_s: _Optional[float] = ..., queued_behind: _Optional[int] = ...) -> None: ...

class StopRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class GeneratorStatus(_message.Message):
    __slots__ = ("state", "play_id", "model_id", "primitive", "index", "count", "step", "steps", "progress", "stream_rate_hz", "queued", "targets_sent", "last_finished_id", "last_stopped_id", "tag", "teacher_ratio", "stamp_ns", "segment_start_ns")
    STATE_FIELD_NUMBER: _ClassVar[int]
    PLAY_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    PRIMITIVE_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    COUNT_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    PROGRESS_FIELD_NUMBER: _ClassVar[int]
    STREAM_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    QUEUED_FIELD_NUMBER: _ClassVar[int]
    TARGETS_SENT_FIELD_NUMBER: _ClassVar[int]
    LAST_FINISHED_ID_FIELD_NUMBER: _ClassVar[int]
    LAST_STOPPED_ID_FIELD_NUMBER: _ClassVar[int]
    TAG_FIELD_NUMBER: _ClassVar[int]
    TEACHER_RATIO_FIELD_NUMBER: _ClassVar[int]
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEGMENT_START_NS_FIELD_NUMBER: _ClassVar[int]
    state: str
    play_id: int
    model_id: str
    primitive: str
    index: int
    count: int
    step: int
    steps: int
    progress: float
    stream_rate_hz: float
    queued: int
    targets_sent: int
    last_finished_id: int
    last_stopped_id: int
    tag: str
    teacher_ratio: float
    stamp_ns: int
    segment_start_ns: int
    def __init__(self, state: _Optional[str] = ..., play_id: _Optional[int] = ..., model_id: _Optional[str] = ..., primitive: _Optional[str] = ..., index: _Optional[int] = ..., count: _Optional[int] = ..., step: _Optional[int] = ..., steps: _Optional[int] = ..., progress: _Optional[float] = ..., stream_rate_hz: _Optional[float] = ..., queued: _Optional[int] = ..., targets_sent: _Optional[int] = ..., last_finished_id: _Optional[int] = ..., last_stopped_id: _Optional[int] = ..., tag: _Optional[str] = ..., teacher_ratio: _Optional[float] = ..., stamp_ns: _Optional[int] = ..., segment_start_ns: _Optional[int] = ...) -> None: ...
