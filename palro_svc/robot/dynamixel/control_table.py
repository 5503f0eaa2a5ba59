"""The X series' control table (Protocol 2.0) as data, and what its values mean.

Code names a register (`"Present_Position"`), never an address: the table
below is the only place that knows where a register lives and how wide it
is. The addresses and units are ROBOTIS' e-Manual for the X series (the
XM430-W350 page; the XM430, XM540 and XH430 share this RAM table).
Vendor differences belong here, in tables, never in branches of the backend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Register:
    address: int
    size: int            # bytes, little endian
    signed: bool = False


# name -> register. EEPROM (0..63) is written only with the torque off.
X_SERIES: dict[str, Register] = {
    "Model_Number": Register(0, 2),
    "Firmware_Version": Register(6, 1),
    "ID": Register(7, 1),
    "Baud_Rate": Register(8, 1),
    "Return_Delay_Time": Register(9, 1),      # 2 µs a unit
    "Drive_Mode": Register(10, 1),
    "Operating_Mode": Register(11, 1),
    "Homing_Offset": Register(20, 4, signed=True),
    "Velocity_Limit": Register(44, 4),
    "Max_Position_Limit": Register(48, 4),
    "Min_Position_Limit": Register(52, 4),
    "Shutdown": Register(63, 1),
    "Torque_Enable": Register(64, 1),
    "LED": Register(65, 1),
    "Status_Return_Level": Register(68, 1),
    "Hardware_Error_Status": Register(70, 1),
    "Goal_Position": Register(116, 4, signed=True),
    "Moving": Register(122, 1),
    "Present_Current": Register(126, 2, signed=True),
    "Present_Velocity": Register(128, 4, signed=True),
    "Present_Position": Register(132, 4, signed=True),
    "Present_Input_Voltage": Register(144, 2),
    "Present_Temperature": Register(146, 1),
}

# Operating_Mode 3: position control within one turn, what palro drives.
POSITION_CONTROL = 3

# Hardware_Error_Status bits (and the status packet's error byte, whose bit 7
# is the "alert" that one of these is set). A set bit turns the torque off
# (the Shutdown register's default) until the servo is rebooted.
HARDWARE_ERRORS: dict[int, str] = {
    0x01: "input voltage out of range",
    0x04: "overheating",
    0x08: "motor encoder fault",
    0x10: "electrical shock",
    0x20: "overload",
}
ALERT = 0x80
# The status packet's error byte, bits 0..6: what was wrong with the instruction.
PACKET_ERRORS: dict[int, str] = {
    1: "result fail", 2: "instruction error", 3: "CRC error", 4: "data range error",
    5: "data length error", 6: "data limit error", 7: "access error",
}

# One turn; the centre tick is the servo's 180°, palro's 0 rad before the zero offset.
TICKS_PER_REV = 4096
CENTRE_TICK = 2048
MAX_TICK = TICKS_PER_REV - 1
# Present_Velocity's unit: 0.229 rev/min.
VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class Model:
    """What differs between X-series models, as data."""

    name: str
    number: int                 # Model_Number, what a ping answers
    current_unit_a: float       # Present_Current's unit
    # Torque per ampere, N·m/A: the stall torque over the stall current at
    # 12 V (a linear approximation of the datasheet's torque-current curve),
    # only to report `effort`.
    torque_per_a: float


MODELS: dict[str, Model] = {m.name: m for m in (
    Model("XM430-W350", 1020, 0.00269, 4.1 / 2.3),
    Model("XM430-W210", 1030, 0.00269, 3.0 / 2.3),
    Model("XM540-W270", 1120, 0.00269, 10.6 / 4.4),
)}
MODELS_BY_NUMBER: dict[int, Model] = {m.number: m for m in MODELS.values()}


def model_name(number: int) -> str:
    """A Model_Number as a person reads it ("model 1234" when palro does not know it)."""
    known = MODELS_BY_NUMBER.get(number)
    return known.name if known else f"model {number}"


def hardware_error_text(bits: int) -> str:
    """Hardware_Error_Status as words: "overload, overheating"."""
    words = [text for bit, text in HARDWARE_ERRORS.items() if bits & bit]
    unknown = bits & ~sum(HARDWARE_ERRORS) & 0xFF
    if unknown:
        words.append(f"unknown error bits 0x{unknown:02x}")
    return ", ".join(words) or "no error"


def packet_error_text(error: int) -> str:
    """The status packet's error byte without its alert bit."""
    code = error & 0x7F
    return PACKET_ERRORS.get(code, f"error {code}") if code else ""


def decode(name: str, raw: bytes | bytearray, offset: int = 0) -> int:
    """The value of register `name` from bytes read starting `offset` bytes before it."""
    reg = X_SERIES[name]
    return int.from_bytes(bytes(raw[offset:offset + reg.size]), "little", signed=reg.signed)


def encode(name: str, value: int) -> list[int]:
    reg = X_SERIES[name]
    return list(int(value).to_bytes(reg.size, "little", signed=reg.signed))


def span(first: str, last: str) -> tuple[int, int]:
    """(address, length) of the registers from `first` to `last` inclusive,
    read in one packet: ("Present_Current", "Present_Position") -> (126, 10)."""
    a, b = X_SERIES[first], X_SERIES[last]
    if b.address < a.address:
        raise ValueError(f"{last} comes before {first}")
    return a.address, b.address + b.size - a.address
