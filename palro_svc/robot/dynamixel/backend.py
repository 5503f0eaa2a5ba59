"""`palro sim --backend dynamixel`: a robot of ROBOTIS X-series servos on one serial bus.

Each control step is one Sync Read (present current, velocity and position
of every servo: address 126, 10 bytes; `advance`) and at most one Sync Write
(the goal positions; `command`, skipped when no goal changed). Teach mode
turns the torque off on the teach joints and on nothing else. The node
(palro_svc.robot.node) does the modes, safety, watchdog and status; this
class adds what a real bus needs:

- goals in ticks clamped again to the map's limits (`ServoJoint.to_ticks`):
  no goal past a limit is ever sent, whatever the node asks;
- faults (`faults`): a servo that stops answering, corrupted packets, a
  hardware error, a present position outside its limits, the serial device
  gone. A faulted servo gets no goals; the node holds the others. A servo
  that answers again, a position back inside its limits and a port that
  comes back recover by themselves. A hardware error does not: the servo
  has switched its own torque off (overload, overheating, input voltage)
  and only a reboot clears it, and re-energising a motor that just
  overheated or stalled against something is a person's decision — the
  operator's next `mode/set` reboots it (`clear_faults`);
- `estop`: one broadcast Write of Torque_Enable = 0, every servo at once.

Settings (`--backend-option KEY=VALUE`, or the environment variable
PALRO_DXL_<KEY>): port (required), baud (default: the map's), joint-map
(default: this robot's calibrated map, else the shipped op3.toml),
latency-ms (the USB adapter's latency timer, default 16).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from palro_svc.errors import PalroError
from palro_svc.robot.backend import BackendOptions, Measured, RobotBackend, ServoFault, typed_settings
from palro_svc.robot.dynamixel import joint_map as jm
from palro_svc.robot.dynamixel.control_table import (
    ALERT, POSITION_CONTROL, VELOCITY_UNIT_RAD_S, decode, hardware_error_text, model_name)
from palro_svc.robot.dynamixel.faults import MIN_BAD_S, MISSES as _ROW, FaultBook, log
from palro_svc.robot.dynamixel.servo_bus import DEFAULT_LATENCY_MS, BusFault, PortError, ServoBus
from palro_svc.robot.model import RobotModel
from palro_svc.robot.palro import UPPER_BODY, load_model

# A present position this far past a limit is a fault (rad, ~13 ticks): a
# servo holding a goal at its limit reads a tick or two beyond it.
OUT_OF_LIMIT_TOL_RAD = 0.02
# How often a servo that stopped answering is pinged, and a lost port reopened, s.
PROBE_S = 0.5
# A rebooted servo answers again within this (its boot takes ~0.2 s).
REBOOT_WAIT_S = 2.0
# Pings and reads at opening before a servo counts as missing.
OPEN_TRIES = 5
# No servo at all answering for this long is the bus's fault (power, cable), not one servo's, s.
BUS_SILENT_S = 1.0


@dataclass
class DynamixelSettings:
    port: str = ""
    baud: int = 0                   # 0: the joint map's baudrate
    joint_map: Path | None = None
    latency_ms: float = DEFAULT_LATENCY_MS


class DynamixelBackend(RobotBackend):
    """X-series servos driven in position control, one per joint of the map."""

    # Hardware: the node paces the control loop against the wall clock.
    simulated = False

    @classmethod
    def from_options(cls, options: BackendOptions) -> "DynamixelBackend":
        s = typed_settings(DynamixelSettings, options.settings, env_prefix="PALRO_DXL_")
        if not s.port:
            raise ValueError("needs a serial port: --backend-option port=/dev/ttyUSB0 (or PALRO_DXL_PORT)")
        if s.baud < 0 or not 0 < s.latency_ms <= 1000:
            raise ValueError("baud must be > 0 and latency-ms in (0, 1000]")
        model = load_model(options.robot_id, backend=options.backend)
        jmap = jm.load(jm.resolve(s.joint_map, options.robot_id), model)
        teach = options.teach_joints
        if teach is None:  # as the emulator: all on a stand, else head and arms (the legs keep it standing)
            teach = model.names if options.fixed_base else UPPER_BODY
        return cls(model, jmap, s.port, s.baud or jmap.baudrate, teach_joints=teach,
                   control_hz=options.rate_hz, latency_ms=s.latency_ms)

    def __init__(self, model: RobotModel, joint_map: jm.JointMap, port: str, baudrate: int, *,
                 teach_joints: Sequence[str] = UPPER_BODY, control_hz: float = 100.0,
                 latency_ms: float = DEFAULT_LATENCY_MS):
        unknown = [j for j in teach_joints if j not in model.names]
        if unknown:
            raise ValueError(f"unknown teach joint {unknown[0]!r}; joints are: {', '.join(model.names)}")
        if not control_hz > 0:
            raise ValueError("the control rate must be > 0")
        self.map = joint_map
        self.model = joint_map.model_with_limits(model)
        # The control period: hardware has no physics step; the node paces this one.
        self.physics_dt = 1.0 / float(control_hz)
        self._joints = joint_map.joints                      # model order
        self._ids = [j.id for j in self._joints]
        self._index = {j.id: i for i, j in enumerate(self._joints)}
        self._teach_ids = {j.id for j in self._joints if j.joint in set(teach_joints)}
        self.book = FaultBook({j.id: j.joint for j in self._joints})
        self.bus = ServoBus(port, baudrate, latency_ms)
        n = model.n
        self._q = np.zeros(n)
        self._v = np.zeros(n)
        self._effort = np.zeros(n)
        self._ticks: dict[int, int] = {}           # present, per servo
        self._written: dict[int, int] = {}         # the last goal sent, per servo
        self._compliant = False
        self._estopped = False
        self._lost_port = False
        self._next_probe = 0.0
        self._probe_turn = 0
        self._recovering: set[int] = set()         # stopped answering, answered a ping: back in the read
        self._silent_since: float | None = None    # since when no servo answers a read
        self._bus_silent = False
        self._open()

    # -- opening -------------------------------------------------------------
    def _open(self) -> None:
        bus = self.bus.open()
        try:
            where = f"on {bus.port_name} at {bus.baudrate} baud"
            silent, wrong = [], []
            for j in self._joints:
                # A few tries: one lost reply at start-up is no missing servo.
                found = next((f for f in (bus.ping(j.id) for _ in range(OPEN_TRIES)) if f is not None), None)
                if found is None:
                    silent.append(f"{j.id} ({j.joint})")
                elif found[0] != j.model.number:
                    wrong.append(f"servo {j.id} ({j.joint}) is a {model_name(found[0])}, the map says {j.model.name}")
            if silent:
                raise PalroError(f"servo{'s' if len(silent) > 1 else ''} {', '.join(silent)} did not answer {where} "
                                 f"(power, cabling and baud rate; `palro robot scan --port {bus.port_name}` "
                                 "lists what answers)")
            if wrong:
                raise PalroError(f"{wrong[0]} ({self.map.path})")
            for j in self._joints:
                mode = _retry(lambda: bus.read(j.id, "Operating_Mode"))
                if mode != POSITION_CONTROL:
                    raise PalroError(f"servo {j.id} ({j.joint}) is in operating mode {mode}; palro drives position "
                                     f"control ({POSITION_CONTROL}): set it with the torque off (Dynamixel Wizard)")
            for _ in range(OPEN_TRIES):
                res = bus.sync_read(self._ids, "Present_Current", "Present_Position")
                if not res.missing and not res.corrupt:
                    break
            else:
                raise PalroError(f"the servos answer a ping but not a Sync Read {where}: "
                                 f"{sorted(res.missing | res.corrupt)}")
            self._take(res)
            self._stiffen(self._ids)
        except BaseException:
            bus.close()
            raise

    # -- the required part of the contract -------------------------------------
    def read(self) -> Measured:
        """The last Sync Read (at most one control step old): never a bus transaction."""
        return Measured(position=self._q.copy(), velocity=self._v.copy(), effort=self._effort.copy(),
                        torso_tilt=math.nan)  # no IMU on the servo bus

    def command(self, position: np.ndarray) -> None:
        target = np.asarray(position, dtype=float)
        if target.shape != (self.model.n,):
            raise ValueError(f"command has {target.shape} values, the robot has {self.model.n} joints")
        if self._estopped or self._lost_port:
            return
        goals = {}
        for j, rad in zip(self._joints, target):
            if self.book.kind(j.id) is not None or (self._compliant and j.id in self._teach_ids):
                continue  # a faulted servo keeps its last goal; a compliant one gets none
            ticks = j.to_ticks(rad)  # clamped to the map's limits, in ticks: the last line of defence
            if self._written.get(j.id) != ticks:
                goals[j.id] = ticks
        if goals:
            self._send(lambda: self.bus.sync_write("Goal_Position", goals))
            self._written.update(goals)

    def set_compliant(self, compliant: bool) -> None:
        """Torque off on the teach joints only (True); torque on again on every
        servo that should hold, at its present position (False) — which also
        ends an estop."""
        if compliant:
            self._compliant = True
            off = {sid: 0 for sid in self._ids if sid in self._teach_ids}
            self._send(lambda: self.bus.sync_write("Torque_Enable", off))
        else:
            self._compliant = False
            self._estopped = False
            self._stiffen(self._ids)

    def advance(self, dt: float) -> None:
        """One Sync Read of every servo that answers; probes the ones that do not."""
        now = time.monotonic()
        if self._lost_port:
            if now >= self._next_probe:
                self._next_probe = now + PROBE_S
                self._reconnect()
            return
        active = [sid for sid in self._ids if self.book.kind(sid) != "no_answer" or sid in self._recovering]
        res = self._send(lambda: self.bus.sync_read(active, "Present_Current", "Present_Position"))
        if res is None:
            return
        self._take(res)
        if now >= self._next_probe:
            self._next_probe = now + PROBE_S
            self._probe()

    # -- optional parts ------------------------------------------------------------
    def faults(self) -> list[ServoFault]:
        return self.book.faults

    def estop(self) -> None:
        """Torque off on every servo on the bus at once: one broadcast Write."""
        self._estopped = True
        self._send(lambda: self.bus.broadcast_write("Torque_Enable", 0))
        log.warning("estop: torque off on every servo (latched until a mode is set)")

    def clear_faults(self) -> None:
        """Reboot the servos with a hardware error (the operator set a mode)."""
        hurt = [f.servo for f in self.book.faults if f.kind == "hardware_error"]
        for sid in hurt:
            if self._send(lambda: self.bus.reboot(sid), servo=sid) is False:
                continue
            deadline = time.monotonic() + REBOOT_WAIT_S
            while time.monotonic() < deadline:
                if self._send(lambda: self.bus.ping(sid)):
                    break
                time.sleep(0.05)
        for sid in hurt:
            try:
                bits = self.bus.read(sid, "Hardware_Error_Status")
            except (BusFault, PortError):
                continue
            if bits == 0:
                self.book.clear(sid, "rebooted by the operator")
                self._stiffen([sid])

    def close(self) -> None:
        """The servos keep holding their last goals (a humanoid whose torque
        went off would fall); `palro robot estop` is how they go limp."""
        self.bus.close()

    # -- the bus ---------------------------------------------------------------------
    def _send(self, fn, servo: int | None = None):
        """Run one transaction; a lost port is a fault of every servo, never an exception."""
        try:
            return fn()
        except PortError as exc:
            self._port_lost(str(exc))
            return None
        except BusFault as exc:
            if servo is None:
                raise
            self.book.bad(exc.servo, exc.kind if exc.kind in ("crc", "no_answer") else "no_answer", str(exc))
            return False

    def _take(self, res) -> None:
        """A Sync Read's replies into positions, velocities, efforts and faults."""
        for sid, reply in res.replies.items():
            j = self._joints[self._index[sid]]
            i = self._index[sid]
            current = decode("Present_Current", reply.data, 0)
            velocity = decode("Present_Velocity", reply.data, 2)
            ticks = decode("Present_Position", reply.data, 6)
            self._ticks[sid] = ticks
            self._q[i] = float(j.to_rad(ticks))
            self._v[i] = j.velocity_to_rad_s(velocity, VELOCITY_UNIT_RAD_S)
            self._effort[i] = j.direction * current * j.model.current_unit_a * j.model.torque_per_a
            was = self.book.kind(sid)
            self.book.good(sid)
            if was in ("no_answer", "crc") and self.book.kind(sid) is None:
                self._recovering.discard(sid)
                self._stiffen([sid])
            self._check_hardware(sid, reply.error)
            self._check_limits(sid, j, self._q[i])
        for sid in res.corrupt:
            self.book.bad(sid, "crc", f"corrupted packets (CRC), {_ROW} in a row over {MIN_BAD_S:g} s")
            self._v[self._index[sid]] = 0.0
        # A servo that does not answer a Sync Read silences every one after it
        # (each waits for the status before its own): only the first is to blame.
        order = [sid for sid in self._ids if sid in res.missing]
        if order and not res.replies and not res.corrupt:
            # Nothing answered: the first servo is dead only if the next one
            # answers a ping; if neither does, the bus itself is silent.
            after = next((sid for sid in self._ids if sid != order[0] and self.book.kind(sid) is None), None)
            self.book.bad(order[0], "no_answer", f"not answering ({_ROW} Sync Reads in a row, {MIN_BAD_S:g} s, "
                          "and a ping)",
                          confirm=lambda: self._answers(order[0]) or after is None or not self._answers(after))
            self._silent_bus(time.monotonic())
        elif order:
            self.book.bad(order[0], "no_answer", f"not answering ({_ROW} Sync Reads in a row, {MIN_BAD_S:g} s, "
                          "and a ping)", confirm=lambda: self._answers(order[0]))
        if res.replies and self._silent_since is not None:
            self._silent_since = None
            if self._bus_silent:
                self._bus_silent = False
                self.book.port_back(f"the servos on {self.bus.port_name} answer again")
                self._stiffen(self._ids)
        first = order[0] if order else None
        if first is not None:
            self._recovering.discard(first)
        for sid in res.missing:
            self._v[self._index[sid]] = 0.0

    def _silent_bus(self, now: float) -> None:
        """No servo answered this read: after BUS_SILENT_S of that, every servo is faulted at once."""
        if self._silent_since is None:
            self._silent_since = now
        elif not self._bus_silent and now - self._silent_since >= BUS_SILENT_S:
            self._bus_silent = True
            self.book.port_lost(self._ids, f"no servo answers on {self.bus.port_name} for {BUS_SILENT_S:g} s "
                                "(servo power off? a cable out? the baud rate?)")

    def _check_hardware(self, sid: int, error: int) -> None:
        kind = self.book.kind(sid)
        if error & ALERT:
            if kind == "hardware_error":
                return
            try:
                bits = self.bus.read(sid, "Hardware_Error_Status")
            except BusFault:
                return  # read it again on the next alert
            self.book.raise_(sid, "hardware_error",
                             f"{hardware_error_text(bits)} (hardware error 0x{bits:02x}, cleared only by a reboot: "
                             "set a mode, e.g. `palro robot mode hold`, to reboot it)")
            self._written.pop(sid, None)
        elif kind == "hardware_error":
            self.book.clear(sid, "its hardware error is gone")
            self._stiffen([sid])

    def _check_limits(self, sid: int, j: jm.ServoJoint, q: float) -> None:
        kind = self.book.kind(sid)
        if kind == "hardware_error":
            return
        if q < j.lower - OUT_OF_LIMIT_TOL_RAD or q > j.upper + OUT_OF_LIMIT_TOL_RAD:
            if kind != "out_of_limit":
                self.book.raise_(sid, "out_of_limit", f"present position {q:+.3f} rad is outside its limits "
                                 f"[{j.lower:+.3f}, {j.upper:+.3f}] (ticks {self._ticks[sid]}); no goal is sent "
                                 "to it until it is back inside")
        elif kind == "out_of_limit" and j.lower <= q <= j.upper:
            self.book.clear(sid, "back inside its limits")
            self._stiffen([sid])

    def _should_hold(self, sid: int) -> bool:
        return not self._estopped and self.book.kind(sid) is None and not (self._compliant and sid in self._teach_ids)

    def _stiffen(self, sids) -> None:
        """Torque on where the servo is now (goal = present first: no jump)."""
        sids = [s for s in sids if self._should_hold(s) and s in self._ticks]
        if not sids:
            return
        goals = {s: self._joints[self._index[s]].to_ticks(float(self._joints[self._index[s]].to_rad(self._ticks[s])))
                 for s in sids}
        if self._send(lambda: self.bus.sync_write("Goal_Position", goals)) is None and self._lost_port:
            return
        self._written.update(goals)
        self._send(lambda: self.bus.sync_write("Torque_Enable", {s: 1 for s in sids}))

    def _answers(self, sid: int) -> bool:
        """Whether `sid` answers a ping (a few tries: it is asked only when a fault is about to be raised)."""
        return any(self._send(lambda: self.bus.ping(sid)) for _ in range(2))

    def _probe(self) -> None:
        """Ping one servo that stopped answering (one a probe period: each
        silent ping costs a receive timeout); it rejoins the Sync Read when it answers."""
        silent = [f.servo for f in self.book.faults if f.kind == "no_answer" and f.servo not in self._recovering]
        if not silent:
            return
        sid = silent[self._probe_turn % len(silent)]
        self._probe_turn += 1
        if self._send(lambda: self.bus.ping(sid)):
            self._recovering.add(sid)

    def _port_lost(self, why: str) -> None:
        if self._lost_port:
            return
        self._lost_port = True
        self._v[:] = 0.0
        self._next_probe = time.monotonic() + PROBE_S
        self.book.port_lost(self._ids, f"{why}; reopening it every {PROBE_S:g} s")

    def _reconnect(self) -> None:
        try:
            self.bus.open()
            res = self.bus.sync_read(self._ids, "Present_Current", "Present_Position")
        except PortError:
            self.bus.close()
            return
        if not res.replies:
            self.bus.close()
            return
        self._lost_port = False
        self.book.port_back(f"{self.bus.port_name} is back")
        self._written.clear()
        self._take(res)
        self._stiffen(self._ids)


def _retry(fn, tries: int = OPEN_TRIES):
    """`fn()`, tried again on a lost or corrupted reply (opening only)."""
    for k in range(tries):
        try:
            return fn()
        except BusFault:
            if k == tries - 1:
                raise
