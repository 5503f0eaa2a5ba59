"""`palro robot scan` and `palro robot calibrate`: the serial port opened directly.

Both refuse a port another process has (the robot node opens it
exclusively): scanning while `palro sim --backend dynamixel` drives the bus
would interleave packets with its control loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from palro_svc.errors import BadRequest, PalroError
from palro_svc.robot.dynamixel import joint_map as jm
from palro_svc.robot.dynamixel.control_table import CENTRE_TICK, hardware_error_text, model_name
from palro_svc.robot.dynamixel.servo_bus import DEFAULT_LATENCY_MS, BusFault, ServoBus
from palro_svc.robot.palro import load_model

# Present positions averaged for a zero offset (a hand holding a limb trembles a tick or two).
CALIBRATION_READS = 10


@dataclass
class ScanRow:
    id: int
    joint: str            # the map's joint on this id ("" when the map has none)
    answered: bool
    model: str = ""
    firmware: int = -1
    model_ok: bool = True  # the map's model, or no map entry
    return_delay_us: int = -1
    torque: bool | None = None
    hardware_error: str = ""


def parse_ids(text: str) -> list[int]:
    """"1-20" or "1,3,5-7" -> ids; BadRequest in one line otherwise."""
    out: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi or lo)
            if not (0 <= a <= b <= 252):
                raise ValueError
            out.extend(range(a, b + 1))
    except ValueError:
        raise BadRequest(f"ids {text!r}: use e.g. 1-20 or 1,3,5-7 (each 0..252)") from None
    return sorted(set(out))


def load_map(path: Path | str | None, robot_id: str) -> jm.JointMap:
    try:
        return jm.load(jm.resolve(path, robot_id), load_model(robot_id))
    except jm.JointMapError as exc:
        raise BadRequest(str(exc)) from None


def scan(port: str, baudrate: int, ids: Sequence[int], jmap: jm.JointMap | None,
         latency_ms: float = DEFAULT_LATENCY_MS) -> list[ScanRow]:
    """Ping each id: what answered (model, firmware, return delay, torque,
    hardware error) and what did not, beside the map's joint on that id."""
    joints = {j.id: j for j in jmap.joints} if jmap else {}
    rows = []
    with ServoBus(port, baudrate, latency_ms) as bus:
        for sid in ids:
            j = joints.get(sid)
            found = bus.ping(sid)
            row = ScanRow(sid, j.joint if j else "", found is not None)
            if found is not None:
                row.model, row.firmware = model_name(found[0]), found[1]
                row.model_ok = j is None or j.model.number == found[0]
                try:
                    row.return_delay_us = 2 * bus.read(sid, "Return_Delay_Time")
                    row.torque = bool(bus.read(sid, "Torque_Enable"))
                    bits = bus.read(sid, "Hardware_Error_Status")
                    row.hardware_error = hardware_error_text(bits) if bits else ""
                except BusFault as exc:  # it answered the ping: show it, with what went wrong
                    row.hardware_error = str(exc)
            rows.append(row)
    return rows


def calibrate(port: str, baudrate: int, jmap: jm.JointMap, out: Path,
              ready: Callable[[], None], latency_ms: float = DEFAULT_LATENCY_MS) -> tuple[jm.JointMap, dict[str, int]]:
    """Torque off on every servo of the map; once `ready()` returns (the
    person holds the robot in its zero pose), each servo's zero offset is
    its present position minus the centre tick, averaged over a few reads;
    the map with those offsets is written to `out` atomically."""
    with ServoBus(port, baudrate, latency_ms) as bus:
        silent = [f"{j.id} ({j.joint})" for j in jmap.joints if bus.ping(j.id) is None]
        if silent:
            raise PalroError(f"servo{'s' if len(silent) > 1 else ''} {', '.join(silent)} did not answer on {port} "
                             f"at {baudrate} baud: calibration needs every servo of the map")
        bus.sync_write("Torque_Enable", {j.id: 0 for j in jmap.joints})
        ready()
        samples: dict[int, list[int]] = {j.id: [] for j in jmap.joints}
        deadline = time.monotonic() + 5.0
        while min(len(v) for v in samples.values()) < CALIBRATION_READS:
            if time.monotonic() > deadline:
                short = [sid for sid, v in samples.items() if len(v) < CALIBRATION_READS]
                raise PalroError(f"servos {short} did not answer enough reads of their position; nothing written")
            res = bus.sync_read([j.id for j in jmap.joints], "Present_Position", "Present_Position")
            for sid, reply in res.replies.items():
                samples[sid].append(int.from_bytes(reply.data[:4], "little", signed=True))
    offsets = {j.joint: int(round(float(np.median(samples[j.id])))) - CENTRE_TICK for j in jmap.joints}
    try:
        calibrated = jmap.with_offsets(offsets)
    except jm.JointMapError as exc:
        raise PalroError(f"{exc}; nothing written (is the robot in its zero pose?)") from None
    try:
        calibrated.save(out)
    except OSError as exc:
        raise PalroError(f"cannot write {out}: {exc.strerror or exc}; the old map is untouched") from None
    return calibrated, offsets
