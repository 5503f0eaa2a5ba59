from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class TeachMethod(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    TEACH_METHOD_UNSPECIFIED: _ClassVar[TeachMethod]
    TEACH_METHOD_KINESTHETIC: _ClassVar[TeachMethod]
    TEACH_METHOD_KEYFRAMES: _ClassVar[TeachMethod]
    TEACH_METHOD_IMPORT: _ClassVar[TeachMethod]
TEACH_METHOD_UNSPECIFIED: TeachMethod
TEACH_METHOD_KINESTHETIC: TeachMethod
TEACH_METHOD_KEYFRAMES: TeachMethod
TEACH_METHOD_IMPORT: TeachMethod

class TakeMeta(_message.Message):
    __slots__ = ("name", "robot_id", "joint_names", "rate_hz", "duration_s", "created_ns", "notes", "tags", "method", "samples", "complete", "flags", "source")
    NAME_FIELD_NUMBER: _ClassVar[int]
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    DURATION_S_FIELD_NUMBER: _ClassVar[int]
    CREATED_NS_FIELD_NUMBER: _ClassVar[int]
    NOTES_FIELD_NUMBER: _ClassVar[int]
    TAGS_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    COMPLETE_FIELD_NUMBER: _ClassVar[int]
    FLAGS_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    name: str
    robot_id: str
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    rate_hz: float
    duration_s: float
    created_ns: int
    notes: str
    tags: _containers.RepeatedScalarFieldContainer[str]
    method: TeachMethod
    samples: int
    complete: bool
    flags: _containers.RepeatedScalarFieldContainer[str]
    source: str
    def __init__(self, name: _Optional[str] = ..., robot_id: _Optional[str] = ..., joint_names: _Optional[_Iterable[str]] = ..., rate_hz: _Optional[float] = ..., duration_s: _Optional[float] = ..., created_ns: _Optional[int] = ..., notes: _Optional[str] = ..., tags: _Optional[_Iterable[str]] = ..., method: _Optional[_Union[TeachMethod, str]] = ..., samples: _Optional[int] = ..., complete: _Optional[bool] = ..., flags: _Optional[_Iterable[str]] = ..., source: _Optional[str] = ...) -> None: ...

class Take(_message.Message):
    __slots__ = ("meta", "stamp_ns", "position")
    META_FIELD_NUMBER: _ClassVar[int]
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    meta: TakeMeta
    stamp_ns: _containers.RepeatedScalarFieldContainer[int]
    position: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, meta: _Optional[_Union[TakeMeta, _Mapping]] = ..., stamp_ns: _Optional[_Iterable[int]] = ..., position: _Optional[_Iterable[float]] = ...) -> None: ...

class StartRecording(_message.Message):
    __slots__ = ("name", "notes", "tags", "method", "overwrite", "source", "max_duration_s")
    NAME_FIELD_NUMBER: _ClassVar[int]
    NOTES_FIELD_NUMBER: _ClassVar[int]
    TAGS_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    OVERWRITE_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    MAX_DURATION_S_FIELD_NUMBER: _ClassVar[int]
    name: str
    notes: str
    tags: _containers.RepeatedScalarFieldContainer[str]
    method: TeachMethod
    overwrite: bool
    source: str
    max_duration_s: float
    def __init__(self, name: _Optional[str] = ..., notes: _Optional[str] = ..., tags: _Optional[_Iterable[str]] = ..., method: _Optional[_Union[TeachMethod, str]] = ..., overwrite: _Optional[bool] = ..., source: _Optional[str] = ..., max_duration_s: _Optional[float] = ...) -> None: ...

class StopRecording(_message.Message):
    __slots__ = ("discard",)
    DISCARD_FIELD_NUMBER: _ClassVar[int]
    discard: bool
    def __init__(self, discard: _Optional[bool] = ...) -> None: ...

class RecorderStatus(_message.Message):
    __slots__ = ("recording", "name", "samples", "elapsed_s", "last", "position")
    RECORDING_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    ELAPSED_S_FIELD_NUMBER: _ClassVar[int]
    LAST_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    recording: bool
    name: str
    samples: int
    elapsed_s: float
    last: TakeMeta
    position: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, recording: _Optional[bool] = ..., name: _Optional[str] = ..., samples: _Optional[int] = ..., elapsed_s: _Optional[float] = ..., last: _Optional[_Union[TakeMeta, _Mapping]] = ..., position: _Optional[_Iterable[float]] = ...) -> None: ...

class DamagedTake(_message.Message):
    __slots__ = ("name", "reason")
    NAME_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    name: str
    reason: str
    def __init__(self, name: _Optional[str] = ..., reason: _Optional[str] = ...) -> None: ...

class TakeList(_message.Message):
    __slots__ = ("takes", "damaged")
    TAKES_FIELD_NUMBER: _ClassVar[int]
    DAMAGED_FIELD_NUMBER: _ClassVar[int]
    takes: _containers.RepeatedCompositeFieldContainer[TakeMeta]
    damaged: _containers.RepeatedCompositeFieldContainer[DamagedTake]
    def __init__(self, takes: _Optional[_Iterable[_Union[TakeMeta, _Mapping]]] = ..., damaged: _Optional[_Iterable[_Union[DamagedTake, _Mapping]]] = ...) -> None: ...

class TakeRef(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class RenameTake(_message.Message):
    __slots__ = ("name", "new_name", "overwrite")
    NAME_FIELD_NUMBER: _ClassVar[int]
    NEW_NAME_FIELD_NUMBER: _ClassVar[int]
    OVERWRITE_FIELD_NUMBER: _ClassVar[int]
    name: str
    new_name: str
    overwrite: bool
    def __init__(self, name: _Optional[str] = ..., new_name: _Optional[str] = ..., overwrite: _Optional[bool] = ...) -> None: ...

class PutTake(_message.Message):
    __slots__ = ("take", "overwrite")
    TAKE_FIELD_NUMBER: _ClassVar[int]
    OVERWRITE_FIELD_NUMBER: _ClassVar[int]
    take: Take
    overwrite: bool
    def __init__(self, take: _Optional[_Union[Take, _Mapping]] = ..., overwrite: _Optional[bool] = ...) -> None: ...
