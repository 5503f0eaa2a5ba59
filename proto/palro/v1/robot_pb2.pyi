from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Mode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MODE_UNSPECIFIED: _ClassVar[Mode]
    MODE_HOLD: _ClassVar[Mode]
    MODE_FOLLOW: _ClassVar[Mode]
    MODE_TEACH: _ClassVar[Mode]
MODE_UNSPECIFIED: Mode
MODE_HOLD: Mode
MODE_FOLLOW: Mode
MODE_TEACH: Mode

class Joint(_message.Message):
    __slots__ = ("name", "lower", "upper", "max_velocity", "max_effort", "home")
    NAME_FIELD_NUMBER: _ClassVar[int]
    LOWER_FIELD_NUMBER: _ClassVar[int]
    UPPER_FIELD_NUMBER: _ClassVar[int]
    MAX_VELOCITY_FIELD_NUMBER: _ClassVar[int]
    MAX_EFFORT_FIELD_NUMBER: _ClassVar[int]
    HOME_FIELD_NUMBER: _ClassVar[int]
    name: str
    lower: float
    upper: float
    max_velocity: float
    max_effort: float
    home: float
    def __init__(self, name: _Optional[str] = ..., lower: _Optional[float] = ..., upper: _Optional[float] = ..., max_velocity: _Optional[float] = ..., max_effort: _Optional[float] = ..., home: _Optional[float] = ...) -> None: ...

class RobotDescription(_message.Message):
    __slots__ = ("robot_id", "joints", "urdf", "state_rate_hz", "backend")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    URDF_FIELD_NUMBER: _ClassVar[int]
    STATE_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    joints: _containers.RepeatedCompositeFieldContainer[Joint]
    urdf: str
    state_rate_hz: float
    backend: str
    def __init__(self, robot_id: _Optional[str] = ..., joints: _Optional[_Iterable[_Union[Joint, _Mapping]]] = ..., urdf: _Optional[str] = ..., state_rate_hz: _Optional[float] = ..., backend: _Optional[str] = ...) -> None: ...

class JointState(_message.Message):
    __slots__ = ("stamp_ns", "seq", "position", "velocity", "effort")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_FIELD_NUMBER: _ClassVar[int]
    EFFORT_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    seq: int
    position: _containers.RepeatedScalarFieldContainer[float]
    velocity: _containers.RepeatedScalarFieldContainer[float]
    effort: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., position: _Optional[_Iterable[float]] = ..., velocity: _Optional[_Iterable[float]] = ..., effort: _Optional[_Iterable[float]] = ...) -> None: ...

class JointTarget(_message.Message):
    __slots__ = ("stamp_ns", "seq", "position", "source")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    seq: int
    position: _containers.RepeatedScalarFieldContainer[float]
    source: str
    def __init__(self, stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., position: _Optional[_Iterable[float]] = ..., source: _Optional[str] = ...) -> None: ...

class ModeRequest(_message.Message):
    __slots__ = ("mode",)
    MODE_FIELD_NUMBER: _ClassVar[int]
    mode: Mode
    def __init__(self, mode: _Optional[_Union[Mode, str]] = ...) -> None: ...

class ModeReply(_message.Message):
    __slots__ = ("mode", "previous")
    MODE_FIELD_NUMBER: _ClassVar[int]
    PREVIOUS_FIELD_NUMBER: _ClassVar[int]
    mode: Mode
    previous: Mode
    def __init__(self, mode: _Optional[_Union[Mode, str]] = ..., previous: _Optional[_Union[Mode, str]] = ...) -> None: ...

class RobotStatus(_message.Message):
    __slots__ = ("stamp_ns", "mode", "torso_tilt", "upright", "targets_accepted", "targets_rejected", "targets_clamped", "watchdog_holding", "last_rejection", "sim_time", "realtime_factor", "last_target_source", "target_latency_p50_us", "target_latency_p99_us", "faults", "estopped", "faults_total", "last_fault", "loop_overruns", "loop_late_p99_us", "loop_late_max_us", "watchdog_holds", "scheduling")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    TORSO_TILT_FIELD_NUMBER: _ClassVar[int]
    UPRIGHT_FIELD_NUMBER: _ClassVar[int]
    TARGETS_ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    TARGETS_REJECTED_FIELD_NUMBER: _ClassVar[int]
    TARGETS_CLAMPED_FIELD_NUMBER: _ClassVar[int]
    WATCHDOG_HOLDING_FIELD_NUMBER: _ClassVar[int]
    LAST_REJECTION_FIELD_NUMBER: _ClassVar[int]
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    REALTIME_FACTOR_FIELD_NUMBER: _ClassVar[int]
    LAST_TARGET_SOURCE_FIELD_NUMBER: _ClassVar[int]
    TARGET_LATENCY_P50_US_FIELD_NUMBER: _ClassVar[int]
    TARGET_LATENCY_P99_US_FIELD_NUMBER: _ClassVar[int]
    FAULTS_FIELD_NUMBER: _ClassVar[int]
    ESTOPPED_FIELD_NUMBER: _ClassVar[int]
    FAULTS_TOTAL_FIELD_NUMBER: _ClassVar[int]
    LAST_FAULT_FIELD_NUMBER: _ClassVar[int]
    LOOP_OVERRUNS_FIELD_NUMBER: _ClassVar[int]
    LOOP_LATE_P99_US_FIELD_NUMBER: _ClassVar[int]
    LOOP_LATE_MAX_US_FIELD_NUMBER: _ClassVar[int]
    WATCHDOG_HOLDS_FIELD_NUMBER: _ClassVar[int]
    SCHEDULING_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    mode: Mode
    torso_tilt: float
    upright: bool
    targets_accepted: int
    targets_rejected: int
    targets_clamped: int
    watchdog_holding: bool
    last_rejection: str
    sim_time: float
    realtime_factor: float
    last_target_source: str
    target_latency_p50_us: float
    target_latency_p99_us: float
    faults: _containers.RepeatedCompositeFieldContainer[ServoFault]
    estopped: bool
    faults_total: int
    last_fault: str
    loop_overruns: int
    loop_late_p99_us: float
    loop_late_max_us: float
    watchdog_holds: int
    scheduling: str
    def __init__(self, stamp_ns: _Optional[int] = ..., mode: _Optional[_Union[Mode, str]] = ..., torso_tilt: _Optional[float] = ..., upright: _Optional[bool] = ..., targets_accepted: _Optional[int] = ..., targets_rejected: _Optional[int] = ..., targets_clamped: _Optional[int] = ..., watchdog_holding: _Optional[bool] = ..., last_rejection: _Optional[str] = ..., sim_time: _Optional[float] = ..., realtime_factor: _Optional[float] = ..., last_target_source: _Optional[str] = ..., target_latency_p50_us: _Optional[float] = ..., target_latency_p99_us: _Optional[float] = ..., faults: _Optional[_Iterable[_Union[ServoFault, _Mapping]]] = ..., estopped: _Optional[bool] = ..., faults_total: _Optional[int] = ..., last_fault: _Optional[str] = ..., loop_overruns: _Optional[int] = ..., loop_late_p99_us: _Optional[float] = ..., loop_late_max_us: _Optional[float] = ..., watchdog_holds: _Optional[int] = ..., scheduling: _Optional[str] = ...) -> None: ...

class ServoFault(_message.Message):
    __slots__ = ("joint", "servo", "kind", "message", "since_ns")
    JOINT_FIELD_NUMBER: _ClassVar[int]
    SERVO_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    SINCE_NS_FIELD_NUMBER: _ClassVar[int]
    joint: str
    servo: int
    kind: str
    message: str
    since_ns: int
    def __init__(self, joint: _Optional[str] = ..., servo: _Optional[int] = ..., kind: _Optional[str] = ..., message: _Optional[str] = ..., since_ns: _Optional[int] = ...) -> None: ...

class RenderRequest(_message.Message):
    __slots__ = ("width", "height", "yaw", "pitch", "distance")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    YAW_FIELD_NUMBER: _ClassVar[int]
    PITCH_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    yaw: float
    pitch: float
    distance: float
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., yaw: _Optional[float] = ..., pitch: _Optional[float] = ..., distance: _Optional[float] = ...) -> None: ...

class RenderReply(_message.Message):
    __slots__ = ("png", "width", "height")
    PNG_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    png: bytes
    width: int
    height: int
    def __init__(self, png: _Optional[bytes] = ..., width: _Optional[int] = ..., height: _Optional[int] = ...) -> None: ...
