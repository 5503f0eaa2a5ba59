"""One serial port with Protocol 2.0 servos on it, through ROBOTIS' dynamixel-sdk.

The SDK is imported when a port is opened, never before, so palro runs
without it until a Dynamixel robot is chosen (`pip install palro[dynamixel]`).
Registers are named (control_table.X_SERIES), never addressed.

Two things differ from the SDK's own helpers, each for a fault a real bus has:
- `sync_read` sends one Sync Read and then collects every status packet
  that comes back, by id. The SDK's GroupSyncRead stops at the first servo
  that does not answer (the ones after it are lost with it) and drops the
  error byte, which carries the hardware-error alert.
- The port is opened exclusively (flock): two processes on one bus would
  interleave packets; the second opener is told who has it.
"""

from __future__ import annotations

import select

from dataclasses import dataclass

from palro_svc.errors import Busy, PalroError
from palro_svc.robot.dynamixel.control_table import X_SERIES, decode, encode, span

BROADCAST_ID = 0xFE
# The USB adapter's latency timer (an FTDI's default is 16 ms; 1 ms once set,
# docs/hardware.md): how long a packet may sit in the adapter before the host
# sees it. Every receive waits at most the bytes' wire time plus twice this.
DEFAULT_LATENCY_MS = 16.0


class PortError(PalroError):
    """The serial port cannot be opened, or went away."""

    code = "unreachable"


class PortBusy(Busy):
    """Another process has the serial port."""


@dataclass
class Reply:
    error: int       # the status packet's error byte (bit 7: hardware error alert)
    data: bytes      # the registers read


@dataclass
class SyncResult:
    replies: dict[int, Reply]
    corrupt: set[int]     # ids whose status packet failed its CRC
    missing: set[int]     # ids that sent nothing in time (or a packet no id could be read from)


def _sdk():
    try:
        import dynamixel_sdk
    except ImportError:
        raise PalroError("the dynamixel backend needs ROBOTIS' dynamixel-sdk: pip install 'palro[dynamixel]'") from None
    return dynamixel_sdk


_PORT_CLASS = None


def _port_class():
    """dynamixel_sdk.PortHandler, opened exclusively and with our latency."""
    global _PORT_CLASS
    if _PORT_CLASS is None:
        import serial

        sdk = _sdk()

        class ExclusivePort(sdk.PortHandler):
            latency_ms = DEFAULT_LATENCY_MS

            def setupPort(self, cflag_baud):  # noqa: N802 (the SDK's name)
                if self.is_open:
                    self.closePort()
                self.ser = serial.Serial(port=self.port_name, baudrate=self.baudrate, bytesize=serial.EIGHTBITS,
                                         timeout=0, exclusive=True)
                self.is_open = True
                self.ser.reset_input_buffer()
                self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
                return True

            def setPacketTimeout(self, packet_length):  # noqa: N802
                # The SDK's rule (wire time + 2 latency timers + 2 ms) with our latency.
                self.packet_start_time = self.getCurrentTime()
                self.packet_timeout = self.tx_time_per_byte * packet_length + self.latency_ms * 2.0 + 2.0

            def readPort(self, length):  # noqa: N802
                # The SDK polls this non-blocking port in a loop until its packet
                # timeout. The robot node runs at a real-time priority, where
                # that loop would own a core for every bus exchange (measured:
                # ~90 % of a core at 100 Hz under load). So when nothing has
                # arrived yet, sleep in select until a byte comes or the
                # packet's time is up; the SDK's loop then sees one or the other.
                remaining_ms = self.packet_timeout - self.getTimeSinceStart() if self.packet_timeout else 0.0
                if remaining_ms > 0 and not self.ser.in_waiting:
                    select.select([self.ser.fileno()], [], [], min(remaining_ms, 100.0) / 1000.0)
                return self.ser.read(length)

        _PORT_CLASS = ExclusivePort
    return _PORT_CLASS


class ServoBus:
    def __init__(self, port: str, baudrate: int, latency_ms: float = DEFAULT_LATENCY_MS):
        self.port_name = str(port)
        self.baudrate = int(baudrate)
        self.latency_ms = float(latency_ms)
        self._port = None
        self._ph = None
        self._sdk = None

    # -- opening -------------------------------------------------------------
    def open(self) -> "ServoBus":
        import serial

        sdk = self._sdk = _sdk()
        port = _port_class()(self.port_name)
        port.latency_ms = self.latency_ms
        if port.getCFlagBaud(self.baudrate) <= 0:
            raise PalroError(f"baud rate {self.baudrate} is not one the Dynamixel SDK can set "
                             "(57600, 115200, 1000000, 2000000, 3000000, 4000000, ...)")
        port.baudrate = self.baudrate
        try:
            port.setupPort(self.baudrate)
        except serial.SerialException as exc:
            text = str(exc)
            if "lock" in text.lower():
                raise PortBusy(f"{self.port_name} is in use by another process (a running `palro sim --backend "
                               "dynamixel`? stop it, or use `palro robot estop` through the bus)") from None
            if "No such file" in text or "FileNotFound" in text:
                raise PortError(f"{self.port_name}: no such serial device (is the adapter plugged in?)") from None
            raise PortError(f"{self.port_name}: cannot open: {text}") from None
        self._port = port
        self._ph = sdk.PacketHandler(2.0)
        return self

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.closePort()
            except OSError:
                pass
            self._port = None

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def __enter__(self) -> "ServoBus":
        return self.open() if not self.is_open else self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- transactions ----------------------------------------------------------
    def _guard(self, fn):
        """Run one transaction; a vanished device (unplugged) becomes PortError."""
        import termios

        import serial

        if self._port is None:
            raise PortError(f"{self.port_name} is not open")
        try:
            return fn()
        except (OSError, serial.SerialException, termios.error) as exc:  # termios: a flush on a vanished tty
            self.close()
            raise PortError(f"{self.port_name}: the serial device went away ({exc})") from None
        finally:
            if self._port is not None:
                self._port.is_using = False

    def _result(self, what: str, sid: int, result: int, error: int) -> None:
        sdk = self._sdk
        if result != sdk.COMM_SUCCESS:
            raise BusFault(sid, "crc" if result == sdk.COMM_RX_CORRUPT else "no_answer",
                           f"servo {sid}: {what}: {self._ph.getTxRxResult(result)}")
        if error & 0x7F:
            raise BusFault(sid, "packet_error", f"servo {sid}: {what}: {self._ph.getRxPacketError(error)}")

    def ping(self, sid: int) -> tuple[int, int] | None:
        """(model number, firmware version) of servo `sid`, or None when it does not answer."""
        def go():
            model, result, error = self._ph.ping(self._port, sid)
            if result != self._sdk.COMM_SUCCESS:
                return None
            fw, result, error = self._ph.read1ByteTxRx(self._port, sid, X_SERIES["Firmware_Version"].address)
            return model, (fw if result == self._sdk.COMM_SUCCESS else -1)
        return self._guard(go)

    def read(self, sid: int, name: str) -> int:
        reg = X_SERIES[name]

        def go():
            data, result, error = self._ph.readTxRx(self._port, sid, reg.address, reg.size)
            self._result(f"read {name}", sid, result, error)
            return decode(name, bytes(data))
        return self._guard(go)

    def write(self, sid: int, name: str, value: int) -> None:
        reg = X_SERIES[name]

        def go():
            result, error = self._ph.writeTxRx(self._port, sid, reg.address, reg.size, encode(name, value))
            self._result(f"write {name}", sid, result, error & 0x7F)
        self._guard(go)

    def broadcast_write(self, name: str, value: int) -> None:
        """One Write to every servo on the bus (id 254): none answers, all act at once."""
        reg = X_SERIES[name]

        def go():
            result = self._ph.writeTxOnly(self._port, BROADCAST_ID, reg.address, reg.size, encode(name, value))
            if result != self._sdk.COMM_SUCCESS:
                raise PortError(f"{self.port_name}: broadcast {name}: {self._ph.getTxRxResult(result)}")
        self._guard(go)

    def reboot(self, sid: int) -> None:
        def go():
            result, error = self._ph.reboot(self._port, sid)
            self._result("reboot", sid, result, error & 0x7F)
        self._guard(go)

    def sync_write(self, name: str, values: dict[int, int]) -> None:
        """One Sync Write of register `name`: {id: value}. No servo answers it."""
        if not values:
            return
        reg = X_SERIES[name]

        def go():
            group = self._sdk.GroupSyncWrite(self._port, self._ph, reg.address, reg.size)
            for sid, value in values.items():
                group.addParam(sid, encode(name, value))
            result = group.txPacket()
            if result != self._sdk.COMM_SUCCESS:
                raise PortError(f"{self.port_name}: sync write {name}: {self._ph.getTxRxResult(result)}")
        self._guard(go)

    def sync_read(self, ids, first: str, last: str) -> SyncResult:
        """One Sync Read of the registers `first`..`last` from `ids`; every
        status packet that comes back in time is kept, whatever came before."""
        address, length = span(first, last)
        ids = list(ids)
        out = SyncResult({}, set(), set())
        if not ids:
            return out

        def go():
            sdk = self._sdk
            group = sdk.GroupSyncRead(self._port, self._ph, address, length)
            for sid in ids:
                group.addParam(sid)
            result = group.txPacket()
            if result != sdk.COMM_SUCCESS:
                raise PortError(f"{self.port_name}: sync read: {self._ph.getTxRxResult(result)}")
            pending = set(ids)
            while pending:
                packet, result = self._ph.rxPacket(self._port, False)
                if result == sdk.COMM_SUCCESS:
                    sid = packet[4]
                    # 11 bytes around the data: a packet of another length is a
                    # late answer to an earlier instruction (a ping), not this read's.
                    if sid in pending and len(packet) == 11 + length:
                        pending.discard(sid)
                        out.replies[sid] = Reply(packet[8], bytes(packet[9:9 + length]))
                    continue
                if result == sdk.COMM_RX_CORRUPT:
                    # The id byte of a packet that failed its CRC may itself be
                    # wrong; it is believed only when it is one still awaited.
                    sid = packet[4] if len(packet) > 4 else None
                    if sid in pending:
                        pending.discard(sid)
                        out.corrupt.add(sid)
                    if self._port.getTimeSinceStart() <= self._port.packet_timeout:
                        continue
                break  # the time for this read is up
            out.missing = pending
        self._guard(go)
        return out


class BusFault(PalroError):
    """One servo's transaction failed: `kind` is no_answer, crc or packet_error."""

    code = "unreachable"

    def __init__(self, servo: int, kind: str, message: str):
        super().__init__(message)
        self.servo = servo
        self.kind = kind
