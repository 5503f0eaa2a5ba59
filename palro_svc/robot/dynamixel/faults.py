"""Which servo is faulted and why: one book, one log line per change.

A fault is raised when a servo has been wrong for `MISSES` control cycles in
a row (one lost packet on a busy bus is no fault), and cleared after
`RECOVERY` good cycles in a row (a servo whose packets are half corrupted
stays faulted instead of flapping). Each change is one log line naming the
servo, its joint and why — never one line per cycle.
"""

from __future__ import annotations

import logging
import time

from palro_svc.robot.backend import ServoFault

log = logging.getLogger("palro.robot.dynamixel")

MISSES = 3
# ... over at least this long (s): a host or an emulator that stalls for a
# moment loses a few reads of every servo, a servo that is gone stays gone.
MIN_BAD_S = 0.2
RECOVERY = 10

# kind -> what a person reads after "servo 5 (r_elbow): "
WHY = {
    "no_answer": "not answering",
    "crc": "corrupted packets (CRC)",
    "hardware_error": "hardware error",
    "out_of_limit": "present position outside its limits",
    "port": "serial port lost",
}


class FaultBook:
    def __init__(self, names: dict[int, str]):
        self._names = names                      # servo id -> joint
        self._faults: dict[int, ServoFault] = {}
        self._bad: dict[int, int] = {}           # consecutive bad cycles
        self._bad_since: dict[int, float] = {}   # monotonic time of the first of them
        self._good: dict[int, int] = {}          # consecutive good cycles while faulted
        self._list: list[ServoFault] = []
        self.total = 0                           # faults raised since start
        self.last = ""                           # the last fault's line (kept after it clears)
        self.bus_errors = 0                      # status packets lost or corrupted since start

    def label(self, sid: int) -> str:
        return f"servo {sid} ({self._names.get(sid, '?')})"

    @property
    def faults(self) -> list[ServoFault]:
        return self._list

    def kind(self, sid: int) -> str | None:
        f = self._faults.get(sid)
        return f.kind if f else None

    def raise_(self, sid: int, kind: str, detail: str = "") -> None:
        """Fault `sid` now (one log line unless it already had this fault)."""
        message = f"{self.label(sid)}: {detail or WHY[kind]}"
        old = self._faults.get(sid)
        self._good[sid] = 0
        if old is not None and old.kind == kind and old.message == message:
            return
        self._faults[sid] = ServoFault(self._names.get(sid, ""), sid, kind, message, time.time_ns())
        self._list = sorted(self._faults.values(), key=lambda f: f.servo)
        self.total += 1
        self.last = message
        log.warning("%s; holding the servos that answer", message)

    def clear(self, sid: int, why: str) -> None:
        old = self._faults.pop(sid, None)
        self._bad[sid] = 0
        if old is not None:
            self._list = sorted(self._faults.values(), key=lambda f: f.servo)
            log.info("%s: %s (was: %s)", self.label(sid), why, WHY.get(old.kind, old.kind))

    def bad(self, sid: int, kind: str, detail: str = "", confirm=None) -> None:
        """One cycle in which `sid` sent nothing usable. `confirm()`, asked
        before a fault is raised, is True when the servo answers after all
        (a ping): a Sync Read that a stalled host or bus cut short blames
        the first servo it missed, and a ping tells a stall from a dead servo."""
        self.bus_errors += 1
        self._good[sid] = 0
        n = self._bad[sid] = self._bad.get(sid, 0) + 1
        now = time.monotonic()
        if n == 1:
            self._bad_since[sid] = now
        if n >= MISSES and now - self._bad_since[sid] >= MIN_BAD_S and self.kind(sid) in (None, "no_answer", "crc"):
            if confirm is not None and self.kind(sid) is None and confirm():
                self._bad[sid] = 0
                return
            self.raise_(sid, kind, detail)

    def good(self, sid: int) -> None:
        """One cycle with a good reply from `sid`: clears a communication fault
        after RECOVERY of them in a row."""
        self._bad[sid] = 0
        if self.kind(sid) in ("no_answer", "crc"):
            n = self._good[sid] = self._good.get(sid, 0) + 1
            if n >= RECOVERY:
                self.clear(sid, "answering again")

    def port_lost(self, sids, why: str) -> None:
        """Every servo faulted at once, for one reason: one log line."""
        now = time.time_ns()
        for sid in sids:
            self._faults[sid] = ServoFault(self._names.get(sid, ""), sid, "port", f"{self.label(sid)}: {why}", now)
        self._list = sorted(self._faults.values(), key=lambda f: f.servo)
        self.total += 1
        self.last = why
        log.warning("%s; no servo can be read or commanded", why)

    def port_back(self, why: str) -> None:
        gone = [sid for sid, f in self._faults.items() if f.kind == "port"]
        for sid in gone:
            del self._faults[sid]
            self._bad[sid] = 0
        self._list = sorted(self._faults.values(), key=lambda f: f.servo)
        log.info("%s: reading the servos again", why)
