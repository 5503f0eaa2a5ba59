"""ROBOTIS Dynamixel Protocol 2.0 on the wire: packets, byte stuffing, CRC-16.

The packet codec of the emulated chain (`palro_sim.dynamixel_chain`), apart from
the servo model (`palro_sim.dynamixel_servo`) so that both read top to bottom.
Written from the e-Manual's description of Protocol 2.0:

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM ... | CRC_L CRC_H

- LEN counts the bytes after it: instruction, parameters (after stuffing) and
  the two CRC bytes. A status packet's instruction is 0x55, its first
  parameter the error byte.
- Byte stuffing: wherever FF FF FD occurs in the instruction and parameters, an
  extra FD follows (FF FF FD FD), so a header never appears inside a packet.
  LEN and the CRC are computed on the stuffed bytes.
- CRC-16, polynomial 0x8005 (x^16 + x^15 + x^2 + 1), initial value 0, not
  reflected, over everything from the first header byte to the last parameter;
  sent low byte first.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC
# The longest packet a servo accepts; a LEN above it means a garbled header.
MAX_LEN = 1024


class Inst(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93


class Err(IntEnum):
    """The error number in the low 7 bits of a status packet's error byte."""

    NONE = 0x00
    RESULT_FAIL = 0x01
    INSTRUCTION = 0x02
    CRC = 0x03
    DATA_RANGE = 0x04
    DATA_LENGTH = 0x05
    DATA_LIMIT = 0x06
    ACCESS = 0x07


# Bit 7 of the error byte: the servo has a hardware error (read address 70).
ALERT = 0x80


def _crc_table() -> list[int]:
    # The table ROBOTIS prints, generated from the polynomial rather than typed in.
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    for b in data:
        crc = ((crc << 8) ^ CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """FF FF FD -> FF FF FD FD in the instruction and parameters."""
    if b"\xff\xff\xfd" not in body:
        return bytes(body)
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and out[-3:] == b"\xff\xff\xfd" and len(out) >= 3:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """FF FF FD FD -> FF FF FD: the FD that follows FF FF FD is dropped."""
    if b"\xff\xff\xfd\xfd" not in body:
        return bytes(body)
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if body[i] == 0xFD and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # the stuffed FD
        i += 1
    return bytes(out)


def encode(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    """A whole packet (instruction or status), stuffed, with its CRC."""
    body = stuff(bytes([inst]) + bytes(params))
    n = len(body) + 2
    head = HEADER + bytes([dxl_id, n & 0xFF, n >> 8])
    crc = crc16(head + body)
    return head + body + bytes([crc & 0xFF, crc >> 8])


def status(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    return encode(dxl_id, Inst.STATUS, bytes([error]) + bytes(params))


@dataclass
class Packet:
    """One packet as it came off the wire. `params` are unstuffed; `crc_ok`
    says whether the CRC matched; `size` is its length on the wire."""

    id: int
    inst: int
    params: bytes
    crc_ok: bool
    size: int


class Framer:
    """Cuts a byte stream into packets, as a servo's receiver does: it hunts for
    the header, reads LEN, waits for that many bytes. Bytes before a header are
    noise; a header with an impossible LEN is dropped (a servo cannot know it
    was addressed). `garbage` counts the bytes thrown away."""

    def __init__(self):
        self.buf = bytearray()
        self.garbage = 0

    def feed(self, data: bytes) -> list[Packet]:
        self.buf += data
        out = []
        while True:
            i = self.buf.find(HEADER)
            if i < 0:
                # Keep a possible header prefix at the end for the next read.
                keep = next((k for k in (3, 2, 1) if HEADER.startswith(self.buf[-k:])), 0) if self.buf else 0
                self.garbage += len(self.buf) - keep
                del self.buf[:len(self.buf) - keep]
                return out
            if i:
                self.garbage += i
                del self.buf[:i]
            if len(self.buf) < 7:
                return out
            n = self.buf[5] | (self.buf[6] << 8)
            if n < 3 or n > MAX_LEN:
                self.garbage += 1
                del self.buf[:1]
                continue
            if len(self.buf) < 7 + n:
                return out
            raw = bytes(self.buf[:7 + n])
            del self.buf[:7 + n]
            crc_ok = crc16(raw[:-2]) == (raw[-2] | (raw[-1] << 8))
            body = unstuff(raw[7:-2])
            out.append(Packet(id=raw[4], inst=body[0], params=body[1:], crc_ok=crc_ok, size=len(raw)))

    def pending(self) -> bool:
        """A packet has started but not ended."""
        return bool(self.buf)

    def drop_pending(self):
        self.garbage += len(self.buf)
        self.buf.clear()
