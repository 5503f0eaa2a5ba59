"""An emulated chain of X-series Dynamixel servos on a pseudo-terminal.

A host opens `chain.path` as it would a USB serial adapter (ROBOTIS'
`dynamixel_sdk.PortHandler` through pyserial) and speaks Protocol 2.0 to it.
One daemon thread owns the pty master: it cuts the byte stream into packets
(`palro_sim.dynamixel_protocol`), lets each addressed servo
(`palro_sim.dynamixel_servo`) answer, and delivers every status packet when it
would have finished arriving on a real half-duplex bus:

    t_status_end = t_instruction_end + sum over the servos answering so far of
                   (Return Delay Time + status bytes * 10 / baud)
    t_instruction_end = t_first_byte_seen + instruction bytes * 10 / baud

10 bits a byte: start, 8 data, stop. The baud rate is the constructor's
`baudrate` if given, else whatever the host set on the port: the pty's termios
speed (pyserial sets B1000000 .. B4000000 there), read again for every packet.
Time is the monotonic clock; the servos' motion is evaluated when a packet is
served, so nothing runs between packets.

How a servo refuses a bad packet: a bad CRC gets a status with the CRC error
from the addressed servo; a garbled header, or a packet that never completes
(no byte for `PARTIAL_PACKET_S`), gets silence. Wrong parameter counts get the
Data Length error; see `EmulatedServo.check_write` for access and range errors.
Broadcast instructions (other than ping, sync read and bulk read) never answer.

The servo model is `palro_sim.dynamixel_servo` (the control table, motion,
units); which servo answers what, in which order, is `palro_sim.dynamixel_bus`.
As on a real servo, torque on drives the horn to the Goal Position in the
table, so a host that moved a limp servo by hand writes the goal = present
position before it turns the torque back on. The servos hear whatever baud
the port is set to; Baud Rate (8) is stored, not enforced.

Faults are injected from the owning process (`silence`, `corrupt`,
`hardware_error`, `force_present`, `unplug`/`replug`), or from another one
through the standalone entry's stdin (see `main`).

    with EmulatedChain(range(1, 21), link=tmp / "ttyDXL") as chain:  # ServoSpecs for more control
        port = dynamixel_sdk.PortHandler(chain.path)                  # any standard baud rate
        ...
        chain.move_by_hand(5, 3000)      # only while servo 5's torque is off
        chain.silence(7)                 # servo 7 stops answering; silence(7, False) heals
        chain.servo(5).present_ticks, chain.stats.packets

    python -m palro_sim.dynamixel_chain --link ./ttyDXL --ids 1-20   # prints the path; SIGINT/SIGTERM stop it

In one process with a host that busy-polls (the SDK does), the device thread
waits for the GIL up to the switch interval (5 ms) at each wake-up; tests lower
it (`sys.setswitchinterval(1e-4)`), and timing measurements run the chain as
its own process.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import pty
import queue
import select
import signal
import sys
import termios
import threading
import time
import tty
from pathlib import Path
from typing import Callable, Sequence

from palro_sim.dynamixel_bus import ChainStats, ServoBus
from palro_sim.dynamixel_protocol import Framer
from palro_sim.dynamixel_servo import BAUD_RATES, EmulatedServo, ServoSpec

__all__ = ["EmulatedChain", "EmulatedServo", "ServoSpec", "ChainStats", "parse_ids", "main"]

# A packet whose bytes stop coming for this long is dropped, as a servo's
# receive timeout does (the SDK writes a packet in one go, so a real pause
# means a truncated packet).
PARTIAL_PACKET_S = 0.02
_TERMIOS_SPEEDS = {getattr(termios, n): int(n[1:]) for n in dir(termios) if n[:1] == "B" and n[1:].isdigit()}


def _tight_timers():
    """Ask Linux for 1 ns timer slack on this thread: the default 50 us would
    let every select() wake-up overshoot a 4 Mbaud status packet's 52 us."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


# The chain stands in for servos, which never wait for the host's CPU. The
# robot node runs at SCHED_FIFO 20-21 and the generator at 10 (palro up, the
# tests' stacks); an emulated servo at normal priority starved behind them on
# two cores and missed 3 Sync Reads and a ping in a row (the Dynamixel demo
# test at load ~6: "servo 19 (head_pan): not answering"). So its device
# loop asks for a priority above the robot's.
CHAIN_RT_PRIORITY = 30


def _hardware_priority():
    """SCHED_FIFO CHAIN_RT_PRIORITY for this thread (Linux: pid 0 is the
    calling thread); without CAP_SYS_NICE it stays as it is. The loop waits
    in select(), so it cannot hold a core."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(CHAIN_RT_PRIORITY))
    except (OSError, AttributeError):
        pass


def parse_ids(text: str) -> list[int]:
    """"1-20" or "1,3,5-7" -> the ids."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


class EmulatedChain:
    """Servos on one bus. `path` is what a host opens: the symlink `link` if
    given (it survives unplug/replug), else the pty slave's name."""

    def __init__(self, servos: Sequence[ServoSpec] | Sequence[int], *, baudrate: int | None = None,
                 link: str | os.PathLike | None = None, time_constant_s: float = 0.05, seed: int = 0):
        specs = [s if isinstance(s, ServoSpec) else ServoSpec(id=int(s)) for s in servos]
        self._bus = ServoBus(specs, time.monotonic(), time_constant_s, seed)
        self.stats = self._bus.stats
        self.baudrate = baudrate
        self.link = Path(link) if link is not None else None
        self._lock = threading.RLock()
        self._cmds: queue.SimpleQueue = queue.SimpleQueue()
        self._wake_r, self._wake_w = os.pipe()
        self._master = self._slave = -1
        self._slave_name = ""
        self._thread: threading.Thread | None = None
        self._running = False
        self._out = self._bus.out
        self._framer = Framer()
        self._last_rx = self._first_seen = 0.0
        # When the wire is next free: the bus is half duplex, so an instruction
        # the host writes while an earlier one (a Sync Write, which nobody
        # answers) is still on the wire starts after it, not when the pty has it.
        self._wire_free = 0.0

    # --- life --------------------------------------------------------------
    @property
    def path(self) -> str:
        return str(self.link) if self.link is not None else self._slave_name

    def start(self) -> "EmulatedChain":
        self._open_pty()
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="dynamixel-chain", daemon=True)
        self._thread.start()
        return self

    def close(self):
        if self._thread is not None:
            self._call(lambda: setattr(self, "_running", False))
            self._thread.join(timeout=5)
            self._thread = None
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> "EmulatedChain":
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def _open_pty(self):
        self._master, self._slave = pty.openpty()
        # Raw before any host opens it: a fresh pty echoes and maps CR to LF,
        # which would mangle binary packets written before pyserial sets it raw.
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self._slave_name = os.ttyname(self._slave)
        self._framer = Framer()
        self._out.clear()
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            tmp.unlink(missing_ok=True)
            os.symlink(self._slave_name, tmp)
            os.replace(tmp, self.link)  # atomic: a host never sees the link missing on replug

    def _close_pty(self):
        if self.link is not None and self.link.is_symlink():
            self.link.unlink(missing_ok=True)
        # The master closing is what the host's open port sees as the adapter vanishing.
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def _call(self, fn: Callable[[], object]):
        """Run fn on the device thread (it owns the fds) and wait for it."""
        if self._thread is None or not self._thread.is_alive():
            return fn()
        done = threading.Event()
        box: list = []
        self._cmds.put((fn, box, done))
        os.write(self._wake_w, b"x")
        if not done.wait(5):
            raise TimeoutError("the dynamixel chain's device thread did not answer")
        return box[0] if box else None

    # --- reading state, injecting faults ------------------------------------
    def servo(self, id: int) -> "ServoView":
        return ServoView(self, self._bus.by_id(id))

    @property
    def ids(self) -> list[int]:
        return [s.get("ID") for s in self._bus.servos]

    def move_by_hand(self, id: int, ticks: int):
        """A person moves the horn so that Present Position reads `ticks`. With
        the torque on the servo holds its goal and the push has no effect."""
        with self._lock:
            s = self._bus.by_id(id)
            s.advance(time.monotonic())
            if not s.torque:
                s.x = float(ticks - s.get("Homing_Offset") - s.slip)
                s.v = 0.0

    def silence(self, id: int, silent: bool = True):
        with self._lock:
            (self._bus.silent.add if silent else self._bus.silent.discard)(self._bus.by_id(id).index)

    def corrupt(self, id: int, fraction: float = 1.0):
        """That fraction of the servo's status packets leave with a bad CRC (0 heals)."""
        with self._lock:
            corrupt = self._bus.corrupt
            corrupt[self._bus.by_id(id).index] = float(fraction)
            if not any(corrupt.values()):
                corrupt.clear()

    def hardware_error(self, id: int, bits: int):
        """Set Hardware Error Status bits. Those in the servo's Shutdown (63)
        turn its torque off; any bit sets the alert bit (0x80) in every status
        packet it sends. Only a reboot clears them."""
        with self._lock:
            s = self._bus.by_id(id)
            s.advance(time.monotonic())
            s.set("Hardware_Error_Status", s.get("Hardware_Error_Status") | (bits & 0x3F))
            if bits & s.get("Shutdown"):
                s.set("Torque_Enable", 0)
                s.v = 0.0

    def force_present(self, id: int, ticks: int | None):
        """Present Position reads `ticks` from now on, whatever the goal (a horn
        slipped on its spline); None heals it."""
        with self._lock:
            s = self._bus.by_id(id)
            s.advance(time.monotonic())
            s.slip = 0 if ticks is None else int(ticks) - (int(round(s.x)) + s.get("Homing_Offset"))

    def unplug(self):
        """The USB adapter vanishes: the pty master closes, the link goes."""
        self._call(self._close_pty)

    def replug(self):
        """It comes back as a new pty, the link pointing at it."""
        self._call(lambda: self._open_pty() if self._master < 0 else None)

    @property
    def plugged(self) -> bool:
        return self._master >= 0

    # --- the device loop ----------------------------------------------------
    def _loop(self):
        _tight_timers()
        _hardware_priority()
        while self._running:
            now = time.monotonic()
            while self._out and self._out[0][0] <= now:
                due, pkt = self._out.pop(0)
                self._send(pkt)
                self._count_late(now - due)
            timeout = None
            if self._out:
                timeout = max(0.0, self._out[0][0] - now)
            elif self._framer.pending():
                timeout = max(0.0, self._last_rx + PARTIAL_PACKET_S - now)
            fds = [self._wake_r] + ([self._master] if self._master >= 0 else [])
            readable, _, _ = select.select(fds, [], [], timeout)
            if self._wake_r in readable:
                os.read(self._wake_r, 512)
                while not self._cmds.empty():
                    fn, box, done = self._cmds.get()
                    try:
                        box.append(fn())
                    finally:
                        done.set()
            if self._master >= 0 and self._master in readable:
                self._receive()
            if self._framer.pending() and time.monotonic() - self._last_rx > PARTIAL_PACKET_S and not self._out:
                self.stats.refused["partial"] += 1
                self._framer.drop_pending()

    def _count_late(self, late: float):
        st = self.stats
        st.late_sum_s += late
        st.late_max_s = max(st.late_max_s, late)
        st.late_over_100us += late > 1e-4
        st.late_over_1ms += late > 1e-3

    def _send(self, data: bytes):
        if self._master < 0:
            return
        try:
            # The host drains the pty far faster than the emulated wire; a
            # full buffer means nobody reads, and a real bus drops it too.
            os.write(self._master, data)
        except OSError as e:
            if e.errno not in (errno.EAGAIN, errno.EIO):
                raise

    def _receive(self):
        try:
            data = os.read(self._master, 65536)
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EIO):
                return
            raise
        t_seen = time.monotonic()
        if not self._framer.pending():
            self._first_seen = t_seen
        self._last_rx = t_seen
        garbage = self._framer.garbage
        packets = self._framer.feed(data)
        if self._framer.garbage > garbage:
            self.stats.refused["header"] += self._framer.garbage - garbage
        baud = self.current_baudrate()
        t = max(self._first_seen, self._wire_free)
        for p in packets:
            t += p.size * 10.0 / baud
            self.stats.packets += 1
            with self._lock:
                t = self._bus.serve(p, t, baud)
        if packets:
            self._wire_free = t
        self._first_seen = t_seen

    def current_baudrate(self) -> int:
        if self.baudrate:
            return self.baudrate
        try:
            return _TERMIOS_SPEEDS.get(termios.tcgetattr(self._slave)[5], 1_000_000) or 1_000_000
        except termios.error:
            return 1_000_000


class ServoView:
    """One servo's state as of now, read from the test's side."""

    def __init__(self, chain: EmulatedChain, servo: EmulatedServo):
        self._chain, self._s = chain, servo

    def _now(self) -> EmulatedServo:
        with self._chain._lock:
            self._s.advance(time.monotonic())
            self._s.refresh()
        return self._s

    @property
    def present_ticks(self) -> int:
        return self._now().get("Present_Position")

    @property
    def goal_ticks(self) -> int:
        return self._now().get("Goal_Position")

    @property
    def torque_enabled(self) -> bool:
        return self._now().torque

    @property
    def hardware_error(self) -> int:
        return self._now().get("Hardware_Error_Status")

    @property
    def temperature(self) -> int:
        return self._now().get("Present_Temperature")

    @property
    def voltage(self) -> int:
        """0.1 V units, as Present Input Voltage (144)."""
        return self._now().get("Present_Input_Voltage")

    @property
    def present_velocity(self) -> int:
        return self._now().get("Present_Velocity")

    @property
    def present_current(self) -> int:
        return self._now().get("Present_Current")

    def get(self, name: str) -> int:
        """Any control-table item by its name (palro_sim.dynamixel_servo.TABLE)."""
        return self._now().get(name)


# --- the standalone entry ------------------------------------------------------
def main(argv: Sequence[str] | None = None) -> int:
    """Serve a chain until SIGINT/SIGTERM. Prints the path to open, one line.

    Faults from another process: one command a line on stdin, e.g.
    `silence 3`, `heal 3` (answers, no corruption), `corrupt 3 0.5`,
    `hwerror 3 0x20`, `present 3 5000`, `present 3 none`, `hand 3 1024`,
    `unplug`, `replug`. Each prints `ok` or `error: ...`; `stats` prints the
    counters as one JSON line (also printed on stderr at exit)."""
    ap = argparse.ArgumentParser(prog="python -m palro_sim.dynamixel_chain", description=main.__doc__)
    ap.add_argument("--link", help="a symlink to the pty that survives unplug/replug")
    ap.add_argument("--ids", default="1-20", help="servo ids, e.g. 1-20 or 1,2,5-7 (default: the OP3's 1-20)")
    ap.add_argument("--baud", type=int, default=None,
                    help="wire-time baud rate; default: what the host sets on the port")
    ap.add_argument("--return-delay-us", type=int, default=ServoSpec.return_delay_us,
                    help="every servo's Return Delay Time, in us (2 us steps)")
    ap.add_argument("--time-constant", type=float, default=0.05, help="first-order response time constant, s")
    ap.add_argument("--seed", type=int, default=0, help="seed for the corrupted-packet draws")
    args = ap.parse_args(argv)
    if args.baud is not None and args.baud not in BAUD_RATES.values():
        ap.error(f"--baud must be one of {sorted(BAUD_RATES.values())}")
    try:
        ids = parse_ids(args.ids)
    except ValueError:
        ap.error(f"--ids: {args.ids!r} is not like 1-20 or 1,2,5-7")
    if not ids or not all(0 <= i <= 252 for i in ids) or len(set(ids)) != len(ids):
        ap.error("--ids: distinct ids from 0 to 252")
    specs = [ServoSpec(id=i, return_delay_us=args.return_delay_us) for i in ids]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    chain = EmulatedChain(specs, baudrate=args.baud, link=args.link, time_constant_s=args.time_constant,
                          seed=args.seed)
    try:
        chain.start()
    except OSError as e:  # e.g. the link's folder does not exist
        print(f"dynamixel_chain: cannot serve at {args.link}: {e.strerror}", file=sys.stderr)
        chain.close()
        return 1
    with chain:
        print(chain.path, flush=True)
        threading.Thread(target=_commands, args=(chain, sys.stdin), daemon=True).start()
        while not stop.wait(0.5):
            pass
    # What the chain served, for a bench or a curious user: one JSON line on stderr.
    print(json.dumps(chain.stats.as_dict()), file=sys.stderr, flush=True)
    return 0


def _commands(chain: EmulatedChain, stream):
    for line in stream:
        words = line.split()
        if not words:
            continue
        try:
            cmd, nums = words[0], words[1:]
            if cmd == "silence":
                chain.silence(int(nums[0]))
            elif cmd == "heal":
                chain.silence(int(nums[0]), False)
                chain.corrupt(int(nums[0]), 0.0)
            elif cmd == "corrupt":
                chain.corrupt(int(nums[0]), float(nums[1]) if len(nums) > 1 else 1.0)
            elif cmd == "hwerror":
                chain.hardware_error(int(nums[0]), int(nums[1], 0))
            elif cmd == "present":
                chain.force_present(int(nums[0]), None if nums[1] == "none" else int(nums[1]))
            elif cmd == "hand":
                chain.move_by_hand(int(nums[0]), int(nums[1]))
            elif cmd == "stats":
                print(json.dumps(chain.stats.as_dict()), flush=True)  # instead of "ok"
                continue
            elif cmd == "unplug":
                chain.unplug()
            elif cmd == "replug":
                chain.replug()
            else:
                raise ValueError(f"unknown command {cmd!r}")
            print("ok", flush=True)
        except (ValueError, IndexError, KeyError) as e:
            print(f"error: {e}", flush=True)
    # stdin closed: keep serving; only a signal stops the chain.


if __name__ == "__main__":
    sys.exit(main())
