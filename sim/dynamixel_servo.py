"""One emulated X-series Dynamixel: its control table (as data) and its motion.

The servo model of the emulated chain (`palro_sim.dynamixel_chain`); the wire
codec is `palro_sim.dynamixel_protocol`. Addresses, sizes, access and ranges are
the X series' under Protocol 2.0 (XM430-W350 by default), taken from the
ROBOTIS e-Manual; the table is data, so the read/write code has no address in it.

Units, as the e-Manual gives them for the XM430: position 1 tick = 360/4096 deg,
velocity 1 unit = 0.229 rev/min, current 1 unit = 2.69 mA, voltage 0.1 V,
temperature 1 deg C, Return Delay Time 2 us.

Motion (Operating Mode 3 or 4, position control): with torque on, the position
follows the goal as a first-order lag (time constant `tau`) whose speed is capped
by the Velocity Limit (44) and, when non-zero, the Profile Velocity (112). That
response is solved in closed form between two packets, so time is evaluated
lazily and exactly. Present Current is proportional to the tracking error (a
position P controller's output) saturated at the Current Limit (38). With torque
off the horn is free: it stays wherever `move_by_hand` puts it. Other operating
modes are stored but the servo then holds still; gains, Profile Acceleration,
Goal PWM, Drive Mode, Baud Rate and the Bus Watchdog are stored and not
modelled. The position limits bound Goal Position in every mode (a real servo
ignores them in extended position mode, 4).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import partial

from palro_sim.dynamixel_protocol import Err

TICKS_PER_REV = 4096
VELOCITY_UNIT_RPM = 0.229
# Ticks/s per velocity unit: 0.229 rev/min * 4096 ticks/rev / 60 s.
TICKS_PER_S_PER_UNIT = VELOCITY_UNIT_RPM * TICKS_PER_REV / 60.0
# Present Current per tick of tracking error: about 1 A for 100 ticks (8.8 deg).
CURRENT_PER_TICK = 3.7


@dataclass(frozen=True)
class Item:
    """One control-table entry. `lo`/`hi` bound a write; a name there means the
    bound is another item's present value (Goal Position within the position
    limits). `signed` items are two's complement."""

    address: int
    size: int
    access: str  # "R" or "RW"
    area: str  # "EEPROM" (locked while Torque Enable is 1) or "RAM"
    default: int = 0
    lo: int | str = 0
    hi: int | str = 0
    signed: bool = False


def _table() -> dict[str, Item]:
    E, R = "EEPROM", "RAM"
    return {
        "Model_Number": Item(0, 2, "R", E, 1020),
        "Model_Information": Item(2, 4, "R", E, 0),
        "Firmware_Version": Item(6, 1, "R", E, 48),
        "ID": Item(7, 1, "RW", E, 1, 0, 252),
        "Baud_Rate": Item(8, 1, "RW", E, 3, 0, 7),
        "Return_Delay_Time": Item(9, 1, "RW", E, 250, 0, 254),
        "Drive_Mode": Item(10, 1, "RW", E, 0, 0, 13),
        "Operating_Mode": Item(11, 1, "RW", E, 3, 0, 16),
        "Secondary_ID": Item(12, 1, "RW", E, 255, 0, 255),
        "Protocol_Type": Item(13, 1, "RW", E, 2, 1, 2),
        "Homing_Offset": Item(20, 4, "RW", E, 0, -1044479, 1044479, True),
        "Moving_Threshold": Item(24, 4, "RW", E, 10, 0, 1023),
        "Temperature_Limit": Item(31, 1, "RW", E, 80, 0, 100),
        "Max_Voltage_Limit": Item(32, 2, "RW", E, 140, 60, 140),
        "Min_Voltage_Limit": Item(34, 2, "RW", E, 60, 60, 140),
        "PWM_Limit": Item(36, 2, "RW", E, 885, 0, 885),
        "Current_Limit": Item(38, 2, "RW", E, 1193, 0, 1193),
        "Velocity_Limit": Item(44, 4, "RW", E, 200, 0, 1023),
        "Max_Position_Limit": Item(48, 4, "RW", E, 4095, 0, 4095),
        "Min_Position_Limit": Item(52, 4, "RW", E, 0, 0, 4095),
        "Shutdown": Item(63, 1, "RW", E, 0x34, 0, 0x3F),
        "Torque_Enable": Item(64, 1, "RW", R, 0, 0, 1),
        "LED": Item(65, 1, "RW", R, 0, 0, 1),
        "Status_Return_Level": Item(68, 1, "RW", R, 2, 0, 2),
        "Registered_Instruction": Item(69, 1, "R", R, 0),
        "Hardware_Error_Status": Item(70, 1, "R", R, 0),
        "Velocity_I_Gain": Item(76, 2, "RW", R, 1920, 0, 16383),
        "Velocity_P_Gain": Item(78, 2, "RW", R, 100, 0, 16383),
        "Position_D_Gain": Item(80, 2, "RW", R, 0, 0, 16383),
        "Position_I_Gain": Item(82, 2, "RW", R, 0, 0, 16383),
        "Position_P_Gain": Item(84, 2, "RW", R, 800, 0, 16383),
        "Feedforward_2nd_Gain": Item(88, 2, "RW", R, 0, 0, 16383),
        "Feedforward_1st_Gain": Item(90, 2, "RW", R, 0, 0, 16383),
        "Bus_Watchdog": Item(98, 1, "RW", R, 0, 0, 127),
        "Goal_PWM": Item(100, 2, "RW", R, 0, "-PWM_Limit", "PWM_Limit", True),
        "Goal_Current": Item(102, 2, "RW", R, 0, "-Current_Limit", "Current_Limit", True),
        "Goal_Velocity": Item(104, 4, "RW", R, 0, "-Velocity_Limit", "Velocity_Limit", True),
        "Profile_Acceleration": Item(108, 4, "RW", R, 0, 0, 32767),
        "Profile_Velocity": Item(112, 4, "RW", R, 0, 0, 32767),
        "Goal_Position": Item(116, 4, "RW", R, 2048, "Min_Position_Limit", "Max_Position_Limit", True),
        "Realtime_Tick": Item(120, 2, "R", R, 0),
        "Moving": Item(122, 1, "R", R, 0),
        "Moving_Status": Item(123, 1, "R", R, 0),
        "Present_PWM": Item(124, 2, "R", R, 0, signed=True),
        "Present_Current": Item(126, 2, "R", R, 0, signed=True),
        "Present_Velocity": Item(128, 4, "R", R, 0, signed=True),
        "Present_Position": Item(132, 4, "R", R, 0, signed=True),
        "Velocity_Trajectory": Item(136, 4, "R", R, 0, signed=True),
        "Position_Trajectory": Item(140, 4, "R", R, 0, signed=True),
        "Present_Input_Voltage": Item(144, 2, "R", R, 120),
        "Present_Temperature": Item(146, 1, "R", R, 35),
    }


TABLE = _table()
TABLE_SIZE = max(it.address + it.size for it in TABLE.values())
# Which item each byte belongs to; None marks a reserved gap.
BYTE_OWNER: list[str | None] = [None] * TABLE_SIZE
for _name, _it in TABLE.items():
    for _a in range(_it.address, _it.address + _it.size):
        BYTE_OWNER[_a] = _name

# A struct per item (the hot path reads and writes items by name many times a packet).
_FORMATS = {(1, False): "B", (2, False): "H", (4, False): "I", (1, True): "b", (2, True): "h", (4, True): "i"}
_CODEC = {name: (struct.Struct("<" + _FORMATS[it.size, it.signed]), it.address, (1 << (8 * it.size)) - 1)
          for name, it in TABLE.items()}
# name -> a reader of the item from the table's bytes (one call, no lookups).
_READ = {name: partial(st.unpack_from, offset=address) for name, (st, address, _) in _CODEC.items()}
# The items `refresh` computes, packed at once: they must be contiguous in the table.
PRESENT_BLOCK = ("Realtime_Tick", "Moving", "Moving_Status", "Present_PWM", "Present_Current", "Present_Velocity",
                 "Present_Position", "Velocity_Trajectory", "Position_Trajectory")
_PRESENT = struct.Struct("<" + "".join(_FORMATS[TABLE[n].size, TABLE[n].signed] for n in PRESENT_BLOCK))
assert all(TABLE[a].address + TABLE[a].size == TABLE[b].address for a, b in zip(PRESENT_BLOCK, PRESENT_BLOCK[1:]))

# Hardware Error Status bits (address 70).
HW_INPUT_VOLTAGE, HW_OVERHEATING, HW_ENCODER, HW_ELECTRICAL_SHOCK, HW_OVERLOAD = 0x01, 0x04, 0x08, 0x10, 0x20
# Baud Rate (address 8) value -> bits per second.
BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}
POSITION_MODES = (3, 4)


@dataclass
class ServoSpec:
    """One servo of the chain. `velocity_limit` is the Velocity Limit register
    (44) in its own unit, 0.229 rev/min (200 = 45.8 rev/min = 3126 ticks/s, the
    XM430-W350's factory value); `return_delay_us` is written to Return Delay
    Time (9) in 2 us steps (500 us is the factory value, 250)."""

    id: int
    model_number: int = 1020
    firmware: int = 48
    min_ticks: int = 0
    max_ticks: int = 4095
    start_ticks: int = 2048
    velocity_limit: int = 200
    return_delay_us: int = 500
    temperature_c: int = 35
    voltage_dv: int = 120


class EmulatedServo:
    """The control table of one servo and its horn. `x` is where the horn is
    (ticks, before the Homing Offset); the chain calls `advance(t)` before it
    serves a packet and `refresh()` before it reads the table."""

    def __init__(self, spec: ServoSpec, t0: float, time_constant_s: float):
        self.spec = spec
        self.index = 0  # its place in the chain: faults follow the servo, not its (writable) ID
        self.tau = time_constant_s
        self.t0 = self.t = t0
        self.mem = bytearray(TABLE_SIZE)
        self.factory_reset(keep=())
        self.x = float(spec.start_ticks)
        self.v = 0.0  # ticks/s
        self.slip = 0  # force_present: a horn slipped on its spline
        self.registered: tuple[int, bytes] | None = None  # REG_WRITE waiting for ACTION
        self.booting_until = 0.0
        self.refresh()

    # --- the table -------------------------------------------------------
    def get(self, name: str) -> int:
        return _READ[name](self.mem)[0]

    def set(self, name: str, value: int):
        st, address, mask = _CODEC[name]
        if st.format[-1].isupper():
            value &= mask  # an unsigned item keeps the low bytes, as the wire does
        st.pack_into(self.mem, address, value)

    def factory_reset(self, keep: tuple[str, ...]):
        """Every item to its default, the spec's values over the factory ones."""
        kept = {name: self.get(name) for name in keep}
        for name, it in TABLE.items():
            self.set(name, it.default)
        s = self.spec
        for name, value in (("ID", s.id), ("Model_Number", s.model_number), ("Firmware_Version", s.firmware),
                            ("Max_Position_Limit", s.max_ticks), ("Min_Position_Limit", s.min_ticks),
                            ("Velocity_Limit", s.velocity_limit), ("Return_Delay_Time", s.return_delay_us // 2),
                            ("Present_Temperature", s.temperature_c), ("Present_Input_Voltage", s.voltage_dv),
                            ("Goal_Position", s.start_ticks), *kept.items()):
            self.set(name, value)

    def reboot(self):
        """RAM back to its defaults, the hardware error cleared; EEPROM and the
        horn stay. The goal becomes the present position so torque-on holds."""
        eeprom = {n: self.get(n) for n, it in TABLE.items() if it.area == "EEPROM"}
        for name, it in TABLE.items():
            if it.area == "RAM" and it.access == "RW":
                self.set(name, it.default)
        for name, value in eeprom.items():
            self.set(name, value)
        self.set("Hardware_Error_Status", 0)
        self.set("Goal_Position", int(round(self.x)) + self.get("Homing_Offset"))
        self.registered = None
        self.v = 0.0

    @property
    def torque(self) -> bool:
        return self.mem[TABLE["Torque_Enable"].address] == 1

    def vmax(self) -> float:
        """ticks/s: the Velocity Limit, or the Profile Velocity when lower and set."""
        units = self.get("Velocity_Limit")
        profile = self.get("Profile_Velocity")
        if profile:
            units = min(units, profile) if units else profile
        return units * TICKS_PER_S_PER_UNIT

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        if length < 1 or address + length > TABLE_SIZE:
            return Err.ACCESS, b""
        self.refresh()
        return Err.NONE, bytes(self.mem[address:address + length])

    def check_write(self, address: int, data: bytes) -> int:
        """The error a write would get, Err.NONE if it is allowed. Every byte
        must fall in a writable item and cover it whole; the values must be in
        range; EEPROM is locked while the torque is on."""
        end = address + len(data)
        if not data or end > TABLE_SIZE or BYTE_OWNER[address] is None:
            return Err.ACCESS
        a = address
        while a < end:
            name = BYTE_OWNER[a]
            if name is None:
                return Err.ACCESS
            it = TABLE[name]
            if it.access != "RW" or (it.area == "EEPROM" and self.torque):
                return Err.ACCESS
            if it.address != a or a + it.size > end:
                return Err.DATA_LENGTH
            value = int.from_bytes(data[a - address:a - address + it.size], "little", signed=it.signed)
            lo, hi = (self._bound(b) for b in (it.lo, it.hi))
            if not lo <= value <= hi:
                return Err.DATA_RANGE
            a += it.size
        return Err.NONE

    def _bound(self, b: int | str) -> int:
        if isinstance(b, int):
            return b
        return -self.get(b[1:]) if b.startswith("-") else self.get(b)

    def write(self, address: int, data: bytes) -> int:
        err = self.check_write(address, data)
        if err:
            return err
        torque_before = self.torque
        self.mem[address:address + len(data)] = data
        if self.torque and not torque_before:
            if self.get("Hardware_Error_Status") & self.get("Shutdown"):
                # A shutdown is latched until reboot: the torque cannot come on.
                self.set("Torque_Enable", 0)
                return Err.RESULT_FAIL
        if not self.torque:
            self.v = 0.0
        return Err.NONE

    # --- motion ------------------------------------------------------------
    def goal_x(self) -> float:
        return float(self.get("Goal_Position") - self.get("Homing_Offset"))

    def advance(self, t: float):
        """Move the horn from self.t to t: the first-order response toward the
        goal, with its speed capped at vmax, solved in closed form."""
        dt = t - self.t
        if dt <= 0:
            return
        self.t = t
        if not (self.torque and self.get("Operating_Mode") in POSITION_MODES):
            self.v = 0.0
            return
        goal, tau, vmax = self.goal_x(), self.tau, self.vmax()
        e = goal - self.x
        sign = 1.0 if e >= 0 else -1.0
        if vmax > 0 and abs(e) > vmax * tau:
            # Saturated: constant speed until the error is vmax * tau ...
            t_sat = (abs(e) - vmax * tau) / vmax
            if dt <= t_sat:
                self.x += sign * vmax * dt
                self.v = sign * vmax
                return
            dt -= t_sat
            e = sign * vmax * tau
        # ... then the exponential approach, e(t) = e0 exp(-t / tau).
        e *= math.exp(-dt / tau)
        self.x = goal - e
        self.v = e / tau

    def refresh(self):
        """Write the horn's state into the Present_* items."""
        get = self.get
        offset = get("Homing_Offset")
        goal_x = self.goal_x()
        vel_units = int(round(self.v / TICKS_PER_S_PER_UNIT))
        limit = get("Current_Limit")
        current = max(-limit, min(limit, int(round(CURRENT_PER_TICK * (goal_x - self.x))))) if self.torque else 0
        threshold = get("Moving_Threshold")
        moving = abs(vel_units) > threshold
        in_position = abs(goal_x - self.x) <= threshold
        _PRESENT.pack_into(
            self.mem, TABLE[PRESENT_BLOCK[0]].address,
            int((self.t - self.t0) * 1000) % 32768,  # Realtime_Tick, ms
            int(moving),
            int(in_position) | (int(moving) << 1),  # Moving_Status: in position, profile ongoing
            max(-885, min(885, current * 885 // max(limit, 1))),  # Present_PWM
            current,
            vel_units,
            int(round(self.x)) + offset + self.slip,  # Present_Position
            vel_units,  # Velocity_Trajectory: the lag has no separate profile
            int(round(goal_x)) + offset)  # Position_Trajectory
        self.mem[TABLE["Registered_Instruction"].address] = int(self.registered is not None)
