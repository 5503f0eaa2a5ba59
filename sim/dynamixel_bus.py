"""The servos on one Protocol 2.0 bus: who answers which instruction, when, and with which error.

The instruction semantics of the emulated chain (`palro_sim.dynamixel_chain`
owns the pty, the clock and the fault API; `palro_sim.dynamixel_servo` one
servo's table and motion; `palro_sim.dynamixel_protocol` the bytes). Pure
logic: `ServoBus.serve(packet, t, baud)` appends each status packet to `out`
with the time it finishes on the wire, and returns when the bus is free.

As on a real bus: a unicast instruction is answered by its servo after its
Return Delay Time; broadcast ping by every servo in id order, each after the
one before it; sync and bulk read by the listed servos in list order (a
silent one breaks the rest: the next waits for a packet that never comes);
fast sync read likewise, all in one status packet;
other broadcasts, sync write and bulk write never answer. A bad CRC gets the
CRC error from the addressed servo, an unknown instruction the instruction
error. Status Return Level 0 answers only ping, 1 also reads.
"""

from __future__ import annotations

import bisect
import random
from collections import Counter
from dataclasses import dataclass, field
from typing import Sequence

from palro_sim.dynamixel_protocol import ALERT, BROADCAST_ID, HEADER, Err, Inst, Packet, crc16, status
from palro_sim.dynamixel_servo import EmulatedServo, ServoSpec

# How long a rebooted servo is deaf before it answers again.
REBOOT_S = 0.05


@dataclass
class ChainStats:
    """Counters since start. `refused` counts by kind: crc, length, access,
    range, instruction, header (garbage bytes dropped before a header),
    partial (a packet that never completed)."""

    packets: int = 0  # whole instruction packets cut from the stream
    served: int = 0  # packets at least one servo acted on
    status_sent: int = 0
    corrupted_sent: int = 0
    refused: Counter = field(default_factory=Counter)
    # How late status packets left against their wire-time schedule (the
    # emulator's own error: a busy machine or the GIL).
    late_max_s: float = 0.0
    late_sum_s: float = 0.0
    late_over_100us: int = 0
    late_over_1ms: int = 0

    def as_dict(self) -> dict:
        d = {k: v for k, v in vars(self).items() if k != "refused"}
        d["refused"] = dict(self.refused)
        d["late_mean_s"] = self.late_sum_s / self.status_sent if self.status_sent else 0.0
        return d


class ServoBus:
    """Servos sharing one wire, and the faults injected into them (kept by
    place in the chain, so a servo keeps its fault when its ID is rewritten)."""

    def __init__(self, specs: Sequence[ServoSpec], t0: float, time_constant_s: float, seed: int = 0):
        if len({s.id for s in specs}) != len(specs):
            raise ValueError("servo ids must be unique")
        self.servos = [EmulatedServo(s, t0, time_constant_s) for s in specs]
        for k, s in enumerate(self.servos):
            s.index = k
        self.stats = ChainStats()
        self.rng = random.Random(seed)
        self.silent: set[int] = set()
        self.corrupt: dict[int, float] = {}
        self.out: list[tuple[float, bytes]] = []  # (due, status packet), due ascending

    def by_id(self, dxl_id: int) -> EmulatedServo:
        for s in self.servos:
            if s.get("ID") == dxl_id:
                return s
        raise KeyError(f"no servo with id {dxl_id}")

    def _listening(self, t: float) -> list[EmulatedServo]:
        return [s for s in self.servos if s.index not in self.silent and t >= s.booting_until]

    def _reply(self, s: EmulatedServo, t: float, err: int, params: bytes, baud: int, inst: int) -> float:
        """Queue s's status to finish at t + its return delay + its bytes; return that time.
        Status Return Level 0 answers only ping, 1 also reads, 2 everything."""
        level = s.get("Status_Return_Level")
        if inst != Inst.PING and (level == 0 or (level == 1 and inst not in (Inst.READ, Inst.SYNC_READ,
                                                                                Inst.BULK_READ))):
            return t
        if s.get("Hardware_Error_Status"):
            err |= ALERT
        pkt = status(s.get("ID"), err, params)
        fraction = self.corrupt.get(s.index, 0.0) if self.corrupt else 0.0
        if fraction and self.rng.random() < fraction:
            pkt = pkt[:-2] + bytes([pkt[-2] ^ 0xFF, pkt[-1]])
            self.stats.corrupted_sent += 1
        t += s.get("Return_Delay_Time") * 2e-6 + len(pkt) * 10.0 / baud
        bisect.insort(self.out, (t, pkt))
        self.stats.status_sent += 1
        return t

    def serve(self, p: Packet, t: float, baud: int) -> float:
        """Act on one instruction packet that ended on the wire at t; return
        when the bus is free again."""
        listening = self._listening(t)
        if p.id == BROADCAST_ID:
            targets = listening
        else:
            targets = [s for s in listening if s.get("ID") == p.id]
        if not targets:
            return t
        for s in targets:
            s.advance(t)
        if not p.crc_ok:
            self.stats.refused["crc"] += 1
            if p.id != BROADCAST_ID:
                t = self._reply(targets[0], t, Err.CRC, b"", baud, Inst.PING)
            return t
        self.stats.served += 1
        handler = _HANDLERS.get(p.inst)
        if handler is None:
            self.stats.refused["instruction"] += 1
            if p.id != BROADCAST_ID:
                t = self._reply(targets[0], t, Err.INSTRUCTION, b"", baud, Inst.PING)
            return t
        return handler(self, p, targets, t, baud)

    def _refuse(self, kind: str, err: int) -> int:
        if err:
            self.stats.refused[{Err.DATA_LENGTH: "length", Err.ACCESS: "access", Err.DATA_RANGE: "range"}
                               .get(err, kind)] += 1
        return err

    def _ping(self, p, targets, t, baud):
        if p.params:
            return self._answer_each(p, targets, t, baud, lambda s: (self._refuse("length", Err.DATA_LENGTH), b""))
        return self._answer_each(p, targets, t, baud, lambda s: (
            Err.NONE, s.get("Model_Number").to_bytes(2, "little") + bytes([s.get("Firmware_Version")])))

    def _answer_each(self, p, targets, t, baud, answer):
        # Broadcast ping: every servo in id order, each after the one before it.
        for s in sorted(targets, key=lambda s: s.get("ID")):
            err, data = answer(s)
            t = self._reply(s, t, err, data, baud, p.inst)
        return t

    def _read(self, p, targets, t, baud):
        if p.id == BROADCAST_ID:
            return t
        s = targets[0]
        if len(p.params) != 4:
            return self._reply(s, t, self._refuse("length", Err.DATA_LENGTH), b"", baud, p.inst)
        addr, length = int.from_bytes(p.params[:2], "little"), int.from_bytes(p.params[2:], "little")
        err, data = s.read(addr, length)
        return self._reply(s, t, self._refuse("access", err), data, baud, p.inst)

    def _write(self, p, targets, t, baud):
        if len(p.params) < 3:
            err = self._refuse("length", Err.DATA_LENGTH)
            return t if p.id == BROADCAST_ID else self._reply(targets[0], t, err, b"", baud, p.inst)
        addr, data = int.from_bytes(p.params[:2], "little"), p.params[2:]
        for s in targets:
            err = self._refuse("write", s.write(addr, data))
            if p.id != BROADCAST_ID:
                t = self._reply(s, t, err, b"", baud, p.inst)
        return t

    def _reg_write(self, p, targets, t, baud):
        if len(p.params) < 3:
            err = self._refuse("length", Err.DATA_LENGTH)
            return t if p.id == BROADCAST_ID else self._reply(targets[0], t, err, b"", baud, p.inst)
        addr, data = int.from_bytes(p.params[:2], "little"), p.params[2:]
        for s in targets:
            err = self._refuse("write", s.check_write(addr, data))
            if not err:
                s.registered = (addr, data)
            if p.id != BROADCAST_ID:
                t = self._reply(s, t, err, b"", baud, p.inst)
        return t

    def _action(self, p, targets, t, baud):
        for s in targets:
            err = Err.NONE
            if s.registered is not None:
                err = self._refuse("write", s.write(*s.registered))
                s.registered = None
            if p.id != BROADCAST_ID:
                t = self._reply(s, t, err, b"", baud, p.inst)
        return t

    def _reboot(self, p, targets, t, baud):
        for s in targets:
            if p.id != BROADCAST_ID:
                t = self._reply(s, t, Err.NONE, b"", baud, p.inst)
            s.reboot()
            s.booting_until = t + REBOOT_S
        return t

    def _factory_reset(self, p, targets, t, baud):
        # Option 0xFF resets everything, 0x01 all but the ID, 0x02 all but ID and baud rate.
        keep = {b"\xff": (), b"\x01": ("ID",), b"\x02": ("ID", "Baud_Rate")}.get(bytes(p.params))
        for s in targets:
            if keep is None:
                err = self._refuse("range", Err.DATA_RANGE)
            else:
                err = Err.NONE
            if p.id != BROADCAST_ID:
                t = self._reply(s, t, err, b"", baud, p.inst)
            if keep is not None:
                s.factory_reset(keep)
        return t

    def _sync_read(self, p, targets, t, baud):
        # START_L START_H LEN_L LEN_H ID1 ID2 ...; each listed servo answers in
        # list order once the status before it has ended.
        if p.id != BROADCAST_ID or len(p.params) < 5:
            self.stats.refused["length"] += 1
            return t
        addr, length = int.from_bytes(p.params[:2], "little"), int.from_bytes(p.params[2:4], "little")
        return self._read_list(p, [(i, addr, length) for i in p.params[4:]], t, baud)

    def _bulk_read(self, p, targets, t, baud):
        # (ID, START_L, START_H, LEN_L, LEN_H) per servo.
        if p.id != BROADCAST_ID or not p.params or len(p.params) % 5:
            self.stats.refused["length"] += 1
            return t
        q = p.params
        return self._read_list(p, [(q[k], int.from_bytes(q[k + 1:k + 3], "little"),
                                    int.from_bytes(q[k + 3:k + 5], "little")) for k in range(0, len(q), 5)], t, baud)

    def _read_list(self, p, wanted, t, baud):
        listening = {s.get("ID"): s for s in self._listening(t)}
        for dxl_id, addr, length in wanted:
            s = listening.get(dxl_id)
            if s is None:
                # The next servo waits for this one's status, which never comes:
                # a silent servo breaks the rest of the read, as on a real bus.
                break
            err, data = s.read(addr, length)
            t = self._reply(s, t, self._refuse("access", err), data, baud, p.inst)
        return t

    def _fast_sync_read(self, p, targets, t, baud):
        # One status packet for all the listed servos, ID 0xFE: each appends its
        # ERR, ID, DATA and the CRC of the packet so far, one after the other;
        # the last servo's CRC closes the packet. A silent servo leaves the
        # packet unfinished. Not stuffed: the SDK reads this packet raw.
        if p.id != BROADCAST_ID or len(p.params) < 5:
            self.stats.refused["length"] += 1
            return t
        addr, length = int.from_bytes(p.params[:2], "little"), int.from_bytes(p.params[2:4], "little")
        ids = p.params[4:]
        listening = {s.get("ID"): s for s in self._listening(t)}
        n = 1 + len(ids) * (length + 4)  # LEN: the instruction and every servo's part
        pkt = bytearray(HEADER + bytes([BROADCAST_ID, n & 0xFF, n >> 8, Inst.STATUS]))
        for dxl_id in ids:
            s = listening.get(dxl_id)
            if s is None or s.get("Status_Return_Level") == 0:
                break
            start = len(pkt) if len(pkt) > 8 else 0  # the first servo sends the header too
            err, data = s.read(addr, length)
            err = self._refuse("access", err) | (ALERT if s.get("Hardware_Error_Status") else 0)
            pkt += bytes([err, dxl_id]) + (data or bytes(length))
            crc = crc16(pkt)
            if self.corrupt.get(s.index, 0.0) and self.rng.random() < self.corrupt[s.index]:
                crc ^= 0x00FF
                self.stats.corrupted_sent += 1
            pkt += bytes([crc & 0xFF, crc >> 8])
            t += s.get("Return_Delay_Time") * 2e-6 + (len(pkt) - start) * 10.0 / baud
        if len(pkt) > 8:
            bisect.insort(self.out, (t, bytes(pkt)))
            self.stats.status_sent += 1
        return t

    def _sync_write(self, p, targets, t, baud):
        # START_L START_H LEN_L LEN_H then (ID, DATA[LEN]) per servo; no status.
        if p.id != BROADCAST_ID or len(p.params) < 4:
            self.stats.refused["length"] += 1
            return t
        addr, length = int.from_bytes(p.params[:2], "little"), int.from_bytes(p.params[2:4], "little")
        body = p.params[4:]
        if length < 1 or len(body) % (length + 1):
            self.stats.refused["length"] += 1
            return t
        self._write_list([(body[k], addr, body[k + 1:k + 1 + length]) for k in range(0, len(body), length + 1)], t)
        return t

    def _bulk_write(self, p, targets, t, baud):
        # (ID, START_L, START_H, LEN_L, LEN_H, DATA[LEN]) per servo; no status.
        q, k, items = p.params, 0, []
        while k + 5 <= len(q):
            length = int.from_bytes(q[k + 3:k + 5], "little")
            items.append((q[k], int.from_bytes(q[k + 1:k + 3], "little"), q[k + 5:k + 5 + length]))
            k += 5 + length
        if p.id != BROADCAST_ID or k != len(q) or not items:
            self.stats.refused["length"] += 1
            return t
        self._write_list(items, t)
        return t

    def _write_list(self, items, t):
        listening = {s.get("ID"): s for s in self._listening(t)}
        for dxl_id, addr, data in items:
            s = listening.get(dxl_id)
            if s is not None:
                self._refuse("write", s.write(addr, bytes(data)))


_HANDLERS = {Inst.PING: ServoBus._ping, Inst.READ: ServoBus._read, Inst.WRITE: ServoBus._write,
             Inst.REG_WRITE: ServoBus._reg_write, Inst.ACTION: ServoBus._action,
             Inst.REBOOT: ServoBus._reboot, Inst.FACTORY_RESET: ServoBus._factory_reset,
             Inst.SYNC_READ: ServoBus._sync_read, Inst.FAST_SYNC_READ: ServoBus._fast_sync_read,
             Inst.SYNC_WRITE: ServoBus._sync_write, Inst.BULK_READ: ServoBus._bulk_read,
             Inst.BULK_WRITE: ServoBus._bulk_write}
