from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class Utterance(_message.Message):
    __slots__ = ("stamp_ns", "start_ns", "end_ns", "text", "confidence", "accepted", "kind", "source", "heard", "reason", "threshold", "seq")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    START_NS_FIELD_NUMBER: _ClassVar[int]
    END_NS_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    HEARD_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    start_ns: int
    end_ns: int
    text: str
    confidence: float
    accepted: bool
    kind: str
    source: str
    heard: str
    reason: str
    threshold: float
    seq: int
    def __init__(self, stamp_ns: _Optional[int] = ..., start_ns: _Optional[int] = ..., end_ns: _Optional[int] = ..., text: _Optional[str] = ..., confidence: _Optional[float] = ..., accepted: _Optional[bool] = ..., kind: _Optional[str] = ..., source: _Optional[str] = ..., heard: _Optional[str] = ..., reason: _Optional[str] = ..., threshold: _Optional[float] = ..., seq: _Optional[int] = ...) -> None: ...

class Instruction(_message.Message):
    __slots__ = ("stamp_ns", "text", "heard", "confidence", "source", "end_ns", "task")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    HEARD_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    END_NS_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    text: str
    heard: str
    confidence: float
    source: str
    end_ns: int
    task: str
    def __init__(self, stamp_ns: _Optional[int] = ..., text: _Optional[str] = ..., heard: _Optional[str] = ..., confidence: _Optional[float] = ..., source: _Optional[str] = ..., end_ns: _Optional[int] = ..., task: _Optional[str] = ...) -> None: ...

class VocabularyRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class VocabularyReply(_message.Message):
    __slots__ = ("rewards_good", "rewards_bad", "instructions", "synonyms", "threshold", "recognizer")
    REWARDS_GOOD_FIELD_NUMBER: _ClassVar[int]
    REWARDS_BAD_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTIONS_FIELD_NUMBER: _ClassVar[int]
    SYNONYMS_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    RECOGNIZER_FIELD_NUMBER: _ClassVar[int]
    rewards_good: _containers.RepeatedScalarFieldContainer[str]
    rewards_bad: _containers.RepeatedScalarFieldContainer[str]
    instructions: _containers.RepeatedScalarFieldContainer[str]
    synonyms: _containers.RepeatedScalarFieldContainer[str]
    threshold: float
    recognizer: str
    def __init__(self, rewards_good: _Optional[_Iterable[str]] = ..., rewards_bad: _Optional[_Iterable[str]] = ..., instructions: _Optional[_Iterable[str]] = ..., synonyms: _Optional[_Iterable[str]] = ..., threshold: _Optional[float] = ..., recognizer: _Optional[str] = ...) -> None: ...
