"""The emulated Dynamixel chain, spoken to by ROBOTIS' own dynamixel_sdk
through pyserial on a pseudo-terminal, as it would speak to a USB adapter.

So the SDK is under test as much as the emulator: every behaviour here is what
a palro backend sees on the wire. Timing is asserted only from below (the
machine is shared; the emulator can be late, never early).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import termios
import time

import pytest

from palro_sim.dynamixel_bus import ServoBus
from palro_sim.dynamixel_chain import EmulatedChain, ServoSpec, parse_ids
from palro_sim.dynamixel_protocol import ALERT, Err, Framer, Inst, crc16, encode, status, stuff, unstuff
from palro_sim.dynamixel_servo import TABLE, TICKS_PER_S_PER_UNIT, EmulatedServo

OP3_IDS = list(range(1, 21))


# --- the codec against the e-Manual's packets -------------------------------------
def test_the_documented_ping_packet_and_its_crc():
    # e-Manual, Protocol 2.0, Ping example: ID 1.
    assert encode(1, Inst.PING) == bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")
    assert crc16(bytes.fromhex("FF FF FD 00 01 03 00 01")) == 0x4E19


def test_the_documented_ping_status_packet():
    # e-Manual: the answer of an XM-series servo (model 1030, firmware 0x26) to that ping.
    assert status(1, 0, bytes([0x06, 0x04, 0x26])) == bytes.fromhex("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")


def test_the_documented_read_of_present_position():
    # e-Manual, Read example: ID 1, address 132, 4 bytes.
    assert encode(1, Inst.READ, bytes.fromhex("84000400")) == bytes.fromhex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")


def test_the_documented_sync_read():
    # e-Manual, Sync Read example: present position (132, 4 bytes) of IDs 1 and 2.
    assert encode(0xFE, Inst.SYNC_READ, bytes.fromhex("84 00 04 00 01 02")) == bytes.fromhex(
        "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA")


def test_byte_stuffing_inserts_fd_after_ff_ff_fd_and_round_trips():
    assert stuff(b"\x03\xff\xff\xfd\x01") == b"\x03\xff\xff\xfd\xfd\x01"
    assert stuff(b"\xff\xff\xfd\xfd") == b"\xff\xff\xfd\xfd\xfd"
    for raw in (b"\xff\xff\xfd", b"\xff\xff\xfd\xff\xff\xfd", b"\xfd\xff\xff\xfd\xfd", b"\x01\x02"):
        assert unstuff(stuff(raw)) == raw
    pkt = encode(1, Inst.WRITE, b"\x14\x00\xff\xff\xfd\xff")
    assert b"\xff\xff\xfd\xfd" in pkt[7:]
    assert pkt[5] == 10  # LEN counts the stuffed byte: inst + 7 params + CRC
    (got,) = Framer().feed(pkt)
    assert got.crc_ok and got.params == b"\x14\x00\xff\xff\xfd\xff"


def test_the_framer_skips_noise_and_drops_an_impossible_length():
    ping = encode(3, Inst.PING)
    f = Framer()
    assert [p.id for p in f.feed(b"\x00\x12" + b"\xff\xff\xfd\x00\x01\xff\xff" + ping)] == [3]
    assert f.garbage == 9
    # A packet that arrives in pieces is cut once it is whole.
    f = Framer()
    assert f.feed(ping[:5]) == [] and f.pending()
    assert [p.id for p in f.feed(ping[5:])] == [3]


def test_parse_ids():
    assert parse_ids("1-20") == OP3_IDS
    assert parse_ids("1,3,5-7") == [1, 3, 5, 6, 7]


# --- the servo model, in exact time -----------------------------------------------
def _servo(**kw) -> EmulatedServo:
    return EmulatedServo(ServoSpec(id=1, **kw), t0=0.0, time_constant_s=0.05)


def test_first_order_response_is_capped_by_the_velocity_limit():
    s = _servo(start_ticks=0, velocity_limit=100)  # 100 units = 1563 ticks/s
    vmax = 100 * TICKS_PER_S_PER_UNIT
    s.write(64, b"\x01")
    s.write(116, (4000).to_bytes(4, "little"))
    # Euler integration of dx/dt = clip((goal - x) / tau, -vmax, vmax) as the reference.
    x, dt, ref = 0.0, 1e-5, {}
    for k in range(1, 400_001):
        x += max(-vmax, min(vmax, (4000 - x) / 0.05)) * dt
        if k % 20_000 == 0:
            ref[round(k * dt, 6)] = x
    for t, xr in ref.items():
        s.advance(t)
        assert s.x == pytest.approx(xr, abs=0.5), t
    assert s.x == pytest.approx(4000, abs=1e-3)
    # One long step lands exactly where many short ones do: time is evaluated lazily.
    one = _servo(start_ticks=0, velocity_limit=100)
    one.write(64, b"\x01")
    one.write(116, (4000).to_bytes(4, "little"))
    one.advance(1.0)
    assert one.x == pytest.approx(vmax * 1.0, rel=1e-9)  # still on the capped ramp
    assert one.v == pytest.approx(vmax)


def test_small_steps_are_a_pure_exponential():
    s = _servo(start_ticks=2000)
    s.write(64, b"\x01")
    s.write(116, (2100).to_bytes(4, "little"))  # 100 ticks < vmax * tau: never saturates
    s.advance(0.05)
    assert s.x == pytest.approx(2100 - 100 * math.exp(-1), abs=1e-6)
    s.refresh()
    assert s.get("Present_Current") > 0  # pushing toward the goal


def test_the_table_is_data_every_item_fits_and_none_overlap():
    seen = {}
    for name, it in TABLE.items():
        for a in range(it.address, it.address + it.size):
            assert a not in seen, (name, seen.get(a))
            seen[a] = name
    assert TABLE["Present_Current"].address == 126 and TABLE["Present_Position"].address == 132
    assert TABLE["Goal_Position"].address == 116 and TABLE["Torque_Enable"].address == 64


# --- the bus's schedule, in exact time ------------------------------------------------
def _sync_read_packet(ids, address=126, length=10):
    (p,) = Framer().feed(encode(0xFE, Inst.SYNC_READ, bytes([address, 0, length, 0, *ids])))
    return p


def test_each_status_is_due_after_the_one_before_plus_its_return_delay_and_bytes():
    bus = ServoBus([ServoSpec(id=i, return_delay_us=100) for i in (1, 2, 3)], t0=0.0, time_constant_s=0.05)
    t_free = bus.serve(_sync_read_packet([3, 1, 2]), 1.0, 2_000_000)
    per = 100e-6 + (11 + 10) * 10 / 2_000_000
    assert [d for d, _ in bus.out] == pytest.approx([1.0 + per, 1.0 + 2 * per, 1.0 + 3 * per], abs=1e-12)
    assert [pkt[4] for _, pkt in bus.out] == [3, 1, 2]  # in the order the sync read lists them
    assert t_free == pytest.approx(1.0 + 3 * per)


def test_a_silent_servo_breaks_the_rest_of_a_sync_read():
    bus = ServoBus([ServoSpec(id=i) for i in (1, 2, 3)], t0=0.0, time_constant_s=0.05)
    bus.silent.add(bus.by_id(2).index)
    bus.serve(_sync_read_packet([1, 2, 3]), 1.0, 1_000_000)
    assert [pkt[4] for _, pkt in bus.out] == [1]


def test_broadcast_writes_never_answer():
    bus = ServoBus([ServoSpec(id=i) for i in (1, 2)], t0=0.0, time_constant_s=0.05)
    (p,) = Framer().feed(encode(0xFE, Inst.WRITE, bytes([65, 0, 1])))
    bus.serve(p, 1.0, 1_000_000)
    assert bus.out == [] and bus.by_id(1).get("LED") == 1 and bus.by_id(2).get("LED") == 1


# --- through the real SDK ----------------------------------------------------------
@pytest.fixture
def sdk(monkeypatch):
    sdk = pytest.importorskip("dynamixel_sdk")
    # The SDK gives up on a status packet after 2 x LATENCY_TIMER (16 ms) + 2 ms
    # plus the bytes' time. A loaded 2-core CI machine can keep the emulator's
    # thread off a core that long; 100 makes it 202 ms. Nothing else changes,
    # and the tests that expect a timeout still get one, later.
    monkeypatch.setattr(sdk.port_handler, "LATENCY_TIMER", 100)
    return sdk


@pytest.fixture(autouse=True)
def quick_thread_switches():
    # The SDK polls the port in a busy loop; in one process the device thread
    # would wait up to the 5 ms switch interval for the GIL at each wake-up.
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)
    yield
    sys.setswitchinterval(old)


class Host:
    """The host's side: an open SDK port on a chain."""

    def __init__(self, sdk, chain: EmulatedChain, baud: int = 1_000_000):
        self.sdk, self.chain = sdk, chain
        self.port = sdk.PortHandler(chain.path)
        assert self.port.openPort() and self.port.setBaudRate(baud)
        self.ph = sdk.PacketHandler(2.0)

    def raw(self, packet: bytes, wait_ms: float = 200.0):
        """Send bytes as they are; the status packet the SDK cuts, and its result."""
        self.port.clearPort()
        self.port.writePort(packet)
        self.port.setPacketTimeoutMillis(wait_ms)
        return self.ph.rxPacket(self.port, False)

    def sync_read(self, ids, address=126, length=10):
        g = self.sdk.GroupSyncRead(self.port, self.ph, address, length)
        for i in ids:
            assert g.addParam(i)
        return g, g.txRxPacket()

    def sync_write_goals(self, goals: dict[int, int]):
        g = self.sdk.GroupSyncWrite(self.port, self.ph, 116, 4)
        for i, v in goals.items():
            assert g.addParam(i, v.to_bytes(4, "little", signed=True))
        return g.txPacket()

    def close(self):
        import serial  # pyserial comes with dynamixel_sdk

        try:
            self.port.closePort()
        except (OSError, termios.error, serial.SerialException):  # gone with an unplugged adapter
            pass


@pytest.fixture
def chain(tmp_path):
    with EmulatedChain(OP3_IDS, link=tmp_path / "ttyDXL") as c:
        yield c


@pytest.fixture
def host(sdk, chain):
    b = Host(sdk, chain)
    yield b
    b.close()


def test_ping_answers_model_and_firmware(host, sdk):
    model, result, error = host.ph.ping(host.port, 7)
    assert (model, result, error) == (1020, sdk.COMM_SUCCESS, 0)
    _, result, _ = host.ph.ping(host.port, 42)
    assert result == sdk.COMM_RX_TIMEOUT


def test_broadcast_ping_every_servo_answers_in_id_order(sdk):
    # The chain is wired in another order; the answers still come by id (the
    # SDK keeps them in the order they arrived).
    wired = [7, 3, 12, 1, 20, 5]
    with EmulatedChain(wired) as chain:
        host = Host(sdk, chain)
        try:
            found, result = host.ph.broadcastPing(host.port)
        finally:
            host.close()
    assert result == sdk.COMM_SUCCESS
    assert list(found) == sorted(wired)
    assert all(v == [1020, 48] for v in found.values())
    assert chain.stats.status_sent == len(wired)


def test_read_write_and_the_servo_sees_it(host, sdk, chain):
    assert host.ph.write1ByteTxRx(host.port, 5, 65, 1) == (sdk.COMM_SUCCESS, 0)
    assert host.ph.read1ByteTxRx(host.port, 5, 65) == (1, sdk.COMM_SUCCESS, 0)
    assert host.ph.write4ByteTxRx(host.port, 5, 116, 1234) == (sdk.COMM_SUCCESS, 0)
    assert chain.servo(5).goal_ticks == 1234
    assert host.ph.read2ByteTxRx(host.port, 5, 0) == (1020, sdk.COMM_SUCCESS, 0)
    assert host.ph.read4ByteTxRx(host.port, 5, 132) == (2048, sdk.COMM_SUCCESS, 0)


def test_sync_read_of_current_velocity_position_for_20_servos(host, sdk, chain):
    for i in OP3_IDS:
        chain.move_by_hand(i, 1000 + 10 * i)
    g, result = host.sync_read(OP3_IDS)
    assert result == sdk.COMM_SUCCESS
    for i in OP3_IDS:
        assert g.isAvailable(i, 126, 10)
        assert g.getData(i, 132, 4) == 1000 + 10 * i
        assert g.getData(i, 128, 4) == 0 and g.getData(i, 126, 2) == 0  # torque off: still, no current


def test_fast_sync_read_answers_all_20_in_one_packet(host, sdk, chain):
    for i in OP3_IDS:
        chain.move_by_hand(i, 900 + 7 * i)
    g = sdk.GroupSyncRead(host.port, host.ph, 126, 10)
    for i in OP3_IDS:
        assert g.addParam(i)
    before = chain.stats.status_sent
    assert g.fastSyncRead() == sdk.COMM_SUCCESS
    assert chain.stats.status_sent - before == 1
    assert [g.getData(i, 132, 4) for i in OP3_IDS] == [900 + 7 * i for i in OP3_IDS]
    # A silent servo leaves the packet unfinished; corrupting the last servo's part breaks the packet's CRC.
    chain.silence(9)
    assert g.fastSyncRead() in (sdk.COMM_RX_CORRUPT, sdk.COMM_RX_TIMEOUT)
    chain.silence(9, False)
    chain.corrupt(20)
    assert g.fastSyncRead() == sdk.COMM_RX_CORRUPT
    chain.corrupt(20, 0.0)
    assert g.fastSyncRead() == sdk.COMM_SUCCESS


def test_sync_write_sets_every_goal(host, sdk, chain):
    goals = {i: 1500 + i for i in OP3_IDS}
    assert host.sync_write_goals(goals) == sdk.COMM_SUCCESS
    _, result = host.sync_read([20], 116, 4)  # the chain still answers after a write that has no status
    assert result == sdk.COMM_SUCCESS
    assert {i: chain.servo(i).goal_ticks for i in OP3_IDS} == goals


def test_byte_stuffing_both_ways_through_the_sdk(host, sdk, chain):
    # Homing Offset 0xFFFDFFFF = -131073: its bytes are FF FF FD FF, stuffed in the
    # write and again in the status packet of the read.
    value = int.from_bytes(b"\xff\xff\xfd\xff", "little", signed=True)
    assert host.ph.write4ByteTxRx(host.port, 2, 20, value & 0xFFFFFFFF) == (sdk.COMM_SUCCESS, 0)
    assert chain.servo(2).get("Homing_Offset") == value
    data, result, error = host.ph.readTxRx(host.port, 2, 20, 4)
    assert (bytes(data), result, error) == (b"\xff\xff\xfd\xff", sdk.COMM_SUCCESS, 0)
    assert chain.servo(2).present_ticks == 2048 + value


def test_a_bad_crc_is_answered_with_the_crc_error(host, sdk, chain):
    pkt = bytearray(encode(4, Inst.WRITE, bytes([65, 0, 1])))
    pkt[-1] ^= 0x55
    rx, result = host.raw(bytes(pkt))
    assert result == sdk.COMM_SUCCESS and rx[4] == 4 and rx[8] == Err.CRC
    assert chain.servo(4).get("LED") == 0  # not applied
    assert chain.stats.refused["crc"] == 1


def test_a_corrupted_header_gets_silence(host, sdk, chain):
    pkt = bytearray(encode(4, Inst.PING))
    pkt[2] = 0xFE  # FF FF FE: no servo sees a packet start
    _, result = host.raw(bytes(pkt), wait_ms=40)
    assert result == sdk.COMM_RX_TIMEOUT
    # ... and the next good packet is served.
    assert host.ph.ping(host.port, 4)[1] == sdk.COMM_SUCCESS


def test_a_truncated_packet_is_dropped_and_the_bus_recovers(host, sdk, chain):
    _, result = host.raw(encode(4, Inst.PING)[:8], wait_ms=40)
    assert result == sdk.COMM_RX_TIMEOUT
    time.sleep(0.05)
    assert host.ph.ping(host.port, 4)[1] == sdk.COMM_SUCCESS
    assert chain.stats.refused["partial"] == 1


@pytest.mark.parametrize("what, params, inst, err", [
    ("read with 3 parameters", bytes([132, 0, 4]), Inst.READ, Err.DATA_LENGTH),
    ("ping with a parameter", b"\x00", Inst.PING, Err.DATA_LENGTH),
    ("2 bytes into the 4-byte goal", bytes([116, 0, 0x10, 0x00]), Inst.WRITE, Err.DATA_LENGTH),
    ("write a read-only item", bytes([132, 0, 0, 0, 0, 0]), Inst.WRITE, Err.ACCESS),
    ("write into a reserved gap", bytes([14, 0, 1]), Inst.WRITE, Err.ACCESS),
    ("read past the table", bytes([146, 0, 8, 0]), Inst.READ, Err.ACCESS),
    ("write past the table", bytes([0x2C, 0x01, 1]), Inst.WRITE, Err.ACCESS),
    ("write with no data", bytes([65, 0]), Inst.WRITE, Err.DATA_LENGTH),
    ("LED = 2", bytes([65, 0, 2]), Inst.WRITE, Err.DATA_RANGE),
    ("Return Delay Time 255", bytes([9, 0, 255]), Inst.WRITE, Err.DATA_RANGE),
    ("an unknown instruction", b"", 0x77, Err.INSTRUCTION),
])
def test_each_malformed_packet_gets_its_error(host, sdk, chain, what, params, inst, err):
    rx, result = host.raw(encode(9, inst, params))
    assert result == sdk.COMM_SUCCESS, what
    assert rx[8] == err, what
    assert len(rx) == 11, what  # no data with an error


def test_a_goal_outside_the_position_limits_is_refused_and_not_applied(host, sdk, chain):
    assert host.ph.write1ByteTxRx(host.port, 3, 64, 0) == (sdk.COMM_SUCCESS, 0)
    assert host.ph.write4ByteTxRx(host.port, 3, 48, 3000) == (sdk.COMM_SUCCESS, 0)  # Max Position Limit
    assert host.ph.write4ByteTxRx(host.port, 3, 116, 3001) == (sdk.COMM_SUCCESS, Err.DATA_RANGE)
    assert chain.servo(3).goal_ticks == 2048
    assert host.ph.write4ByteTxRx(host.port, 3, 116, 3000) == (sdk.COMM_SUCCESS, 0)
    assert chain.stats.refused["range"] == 1


def test_eeprom_is_locked_while_the_torque_is_on(host, sdk, chain):
    assert host.ph.write1ByteTxRx(host.port, 6, 64, 1) == (sdk.COMM_SUCCESS, 0)
    assert host.ph.write4ByteTxRx(host.port, 6, 48, 3000) == (sdk.COMM_SUCCESS, Err.ACCESS)
    assert host.ph.write1ByteTxRx(host.port, 6, 64, 0) == (sdk.COMM_SUCCESS, 0)
    assert host.ph.write4ByteTxRx(host.port, 6, 48, 3000) == (sdk.COMM_SUCCESS, 0)
    assert chain.servo(6).get("Max_Position_Limit") == 3000


def test_the_return_delay_is_honoured(sdk, tmp_path):
    # 254 * 2 us = 508 us per servo; at 4 Mbaud the wire adds little. Lower bounds only.
    specs = [ServoSpec(id=i, return_delay_us=508) for i in range(1, 11)]
    with EmulatedChain(specs) as chain:
        host = Host(sdk, chain, 4_000_000)
        try:
            times = []
            for _ in range(20):
                t0 = time.perf_counter()
                _, result = host.sync_read(range(1, 11), 132, 4)
                times.append(time.perf_counter() - t0)
                assert result == sdk.COMM_SUCCESS
            assert min(times) >= 10 * 508e-6
            assert host.ph.write1ByteTxRx(host.port, 1, 9, 0) == (sdk.COMM_SUCCESS, 0)
            assert chain.servo(1).get("Return_Delay_Time") == 0
        finally:
            host.close()


def test_the_wire_time_follows_the_baud_rate_the_host_set(sdk):
    # 5 servos * (11 + 10) bytes * 10 bits at 57600 baud = 18.2 ms, plus the
    # instruction (19 bytes, 3.3 ms); with no return delay.
    specs = [ServoSpec(id=i, return_delay_us=0) for i in range(1, 6)]
    with EmulatedChain(specs) as chain:
        host = Host(sdk, chain, 57600)
        try:
            assert chain.current_baudrate() == 57600
            t0 = time.perf_counter()
            _, result = host.sync_read(range(1, 6))
            slow = time.perf_counter() - t0
            assert result == sdk.COMM_SUCCESS
            assert slow >= (5 * 21 + 19) * 10 / 57600
            assert host.port.setBaudRate(4_000_000) and chain.current_baudrate() == 4_000_000
        finally:
            host.close()


def test_an_instruction_behind_an_unanswered_sync_write_waits_for_the_wire(sdk):
    # The bus is half duplex: a Sync Write (nobody answers it) of 5 goals, 39
    # bytes, is still on the wire when the host, which does not wait for it,
    # sends the Sync Read; the read's instruction goes out after it. So the
    # answers end no earlier than (39 + 19 + 5 * 21) bytes * 10 bits after the
    # write started: 28.3 ms at 57600 baud (the read alone would be 21.5 ms).
    specs = [ServoSpec(id=i, return_delay_us=0) for i in range(1, 6)]
    with EmulatedChain(specs) as chain:
        host = Host(sdk, chain, 57600)
        try:
            for _ in range(3):
                t0 = time.perf_counter()
                assert host.sync_write_goals({i: 2048 for i in range(1, 6)}) == sdk.COMM_SUCCESS
                _, result = host.sync_read(range(1, 6))
                assert result == sdk.COMM_SUCCESS
                assert time.perf_counter() - t0 >= (39 + 19 + 5 * 21) * 10 / 57600
        finally:
            host.close()


def test_hardware_error_sets_the_alert_bit_turns_torque_off_and_reboot_clears_it(host, sdk, chain):
    assert host.ph.write1ByteTxRx(host.port, 8, 64, 1) == (sdk.COMM_SUCCESS, 0)
    chain.hardware_error(8, 0x20)  # overload: in the default Shutdown 0x34
    assert host.ph.read1ByteTxRx(host.port, 8, 70) == (0x20, sdk.COMM_SUCCESS, ALERT)
    assert host.ph.read1ByteTxRx(host.port, 8, 64) == (0, sdk.COMM_SUCCESS, ALERT)
    assert not chain.servo(8).torque_enabled
    # The shutdown is latched: the torque cannot come back before a reboot.
    assert host.ph.write1ByteTxRx(host.port, 8, 64, 1) == (sdk.COMM_SUCCESS, ALERT | Err.RESULT_FAIL)
    # In a sync read only servo 8's status carries the alert bit.
    assert host.ph.syncReadTx(host.port, 126, 10, [7, 8, 9], 3, False) == sdk.COMM_SUCCESS
    assert [host.ph.readRx(host.port, i, 10)[1:] for i in (7, 8, 9)] == [
        (sdk.COMM_SUCCESS, 0), (sdk.COMM_SUCCESS, ALERT), (sdk.COMM_SUCCESS, 0)]
    assert host.ph.reboot(host.port, 8) == (sdk.COMM_SUCCESS, ALERT)  # the status is sent before the reboot
    time.sleep(0.1)
    assert host.ph.read1ByteTxRx(host.port, 8, 70) == (0, sdk.COMM_SUCCESS, 0)
    assert host.ph.write1ByteTxRx(host.port, 8, 64, 1) == (sdk.COMM_SUCCESS, 0)


def test_a_bit_outside_shutdown_alerts_but_keeps_the_torque(host, sdk, chain):
    assert host.ph.write1ByteTxRx(host.port, 8, 64, 1) == (sdk.COMM_SUCCESS, 0)
    chain.hardware_error(8, 0x01)  # input voltage: not in Shutdown 0x34
    assert host.ph.read1ByteTxRx(host.port, 8, 64) == (1, sdk.COMM_SUCCESS, ALERT)


def test_the_servo_moves_first_order_within_its_velocity_limit(host, sdk, chain):
    # Velocity Limit 50 (781 ticks/s): the 952-tick move spends over a second on
    # its capped ramp, so the reads below land on it even on a loaded machine.
    assert host.ph.write4ByteTxRx(host.port, 1, 44, 50) == (sdk.COMM_SUCCESS, 0)
    assert host.ph.write1ByteTxRx(host.port, 1, 64, 1) == (sdk.COMM_SUCCESS, 0)
    t0 = time.monotonic()
    assert host.ph.write4ByteTxRx(host.port, 1, 116, 3000) == (sdk.COMM_SUCCESS, 0)
    vmax = 50 * TICKS_PER_S_PER_UNIT
    time.sleep(0.1)
    pos, result, _ = host.ph.read4ByteTxRx(host.port, 1, 132)
    elapsed = time.monotonic() - t0
    assert result == sdk.COMM_SUCCESS
    assert 2048 < pos <= 2048 + vmax * elapsed + 1  # never faster than the limit
    assert host.ph.read4ByteTxRx(host.port, 1, 128)[:2] == (50, sdk.COMM_SUCCESS)  # at the limit, 0.229 rpm units
    cur, _, _ = host.ph.read2ByteTxRx(host.port, 1, 126)
    assert 0 < cur <= 1193  # pushing toward the goal
    assert host.ph.read1ByteTxRx(host.port, 1, 122)[0] == 1  # Moving
    time.sleep(max(0.0, t0 + (3000 - 2048) / vmax + 0.4 - time.monotonic()))
    assert abs(host.ph.read4ByteTxRx(host.port, 1, 132)[0] - 3000) <= 2
    assert host.ph.read1ByteTxRx(host.port, 1, 122)[0] == 0


def test_with_the_torque_off_the_servo_stays_where_a_hand_puts_it(host, sdk, chain):
    assert host.ph.write1ByteTxRx(host.port, 12, 64, 0) == (sdk.COMM_SUCCESS, 0)
    chain.move_by_hand(12, 3100)
    time.sleep(0.1)
    assert host.ph.read4ByteTxRx(host.port, 12, 132) == (3100, sdk.COMM_SUCCESS, 0)
    # Torque on: the servo holds its goal and the hand cannot move it.
    assert host.ph.write4ByteTxRx(host.port, 12, 116, 3100) == (sdk.COMM_SUCCESS, 0)
    assert host.ph.write1ByteTxRx(host.port, 12, 64, 1) == (sdk.COMM_SUCCESS, 0)
    chain.move_by_hand(12, 1000)
    assert host.ph.read4ByteTxRx(host.port, 12, 132) == (3100, sdk.COMM_SUCCESS, 0)


def test_a_silent_servo_times_out_and_breaks_the_sync_read(host, sdk, chain):
    chain.silence(5)
    assert host.ph.ping(host.port, 5)[1] == sdk.COMM_RX_TIMEOUT
    g, result = host.sync_read(OP3_IDS)
    assert result == sdk.COMM_RX_TIMEOUT
    assert not g.isAvailable(5, 132, 4)
    # The servos that answer still answer, one by one.
    assert all(host.ph.ping(host.port, i)[1] == sdk.COMM_SUCCESS for i in (4, 6))
    chain.silence(5, False)
    assert host.sync_read(OP3_IDS)[1] == sdk.COMM_SUCCESS


def test_corrupted_status_packets_are_rx_corrupt(host, sdk, chain):
    chain.corrupt(6)
    assert host.ph.ping(host.port, 6)[1] == sdk.COMM_RX_CORRUPT
    assert host.sync_read(OP3_IDS)[1] == sdk.COMM_RX_CORRUPT
    chain.corrupt(6, 0.5)
    results = [host.ph.ping(host.port, 6)[1] for _ in range(40)]
    bad = results.count(sdk.COMM_RX_CORRUPT)
    assert bad + results.count(sdk.COMM_SUCCESS) == 40
    assert 8 <= bad <= 32  # seeded: about half
    chain.corrupt(6, 0.0)
    assert host.ph.ping(host.port, 6)[1] == sdk.COMM_SUCCESS


def test_a_present_position_outside_its_limit_reads_as_such(host, sdk, chain):
    chain.force_present(10, 5000)
    assert host.ph.read4ByteTxRx(host.port, 10, 132) == (5000, sdk.COMM_SUCCESS, 0)
    g, _ = host.sync_read([10])
    assert g.getData(10, 132, 4) == 5000
    chain.force_present(10, None)
    assert host.ph.read4ByteTxRx(host.port, 10, 132)[0] == 2048


def test_status_return_level_one_answers_reads_only(host, sdk, chain):
    # The level in force once the write is done decides: that write gets no status either.
    assert host.ph.write1ByteTxRx(host.port, 11, 68, 1)[0] == sdk.COMM_RX_TIMEOUT
    assert chain.servo(11).get("Status_Return_Level") == 1
    assert host.ph.write1ByteTxRx(host.port, 11, 65, 1)[0] == sdk.COMM_RX_TIMEOUT
    assert chain.servo(11).get("LED") == 1  # applied, just not acknowledged
    assert host.ph.read1ByteTxRx(host.port, 11, 65) == (1, sdk.COMM_SUCCESS, 0)


def test_reg_write_waits_for_action(host, sdk, chain):
    assert host.ph.regWriteTxRx(host.port, 13, 65, 1, [1]) == (sdk.COMM_SUCCESS, 0)
    assert chain.servo(13).get("LED") == 0
    assert host.ph.action(host.port, sdk.BROADCAST_ID) == sdk.COMM_SUCCESS
    time.sleep(0.01)
    assert chain.servo(13).get("LED") == 1


def test_unplug_and_replug_the_adapter(host, sdk, chain, tmp_path):
    chain.move_by_hand(1, 1111)
    chain.unplug()
    assert not os.path.exists(chain.path)
    import serial

    # What a host sees when the adapter vanishes: the SDK's flush or read fails.
    with pytest.raises((OSError, termios.error, serial.SerialException)):
        for _ in range(3):
            host.ph.ping(host.port, 1)
    host.close()
    chain.replug()
    assert os.path.islink(chain.path)
    again = Host(sdk, chain)
    try:
        assert again.ph.read4ByteTxRx(again.port, 1, 132) == (1111, sdk.COMM_SUCCESS, 0)  # the servos kept their state
    finally:
        again.close()


def test_the_standalone_chain_serves_until_sigterm(sdk, tmp_path):
    link = tmp_path / "dxl"
    proc = subprocess.Popen([sys.executable, "-m", "palro_sim.dynamixel_chain", "--link", str(link), "--ids", "1-4"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == str(link)
        port = sdk.PortHandler(str(link))
        assert port.openPort()
        ph = sdk.PacketHandler(2.0)
        found, result = ph.broadcastPing(port)
        assert result == sdk.COMM_SUCCESS and sorted(found) == [1, 2, 3, 4]
        proc.stdin.write("silence 2\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "ok"
        assert ph.ping(port, 2)[1] == sdk.COMM_RX_TIMEOUT
        for line in ("hand 3 1000", "hwerror 4 0x20"):
            proc.stdin.write(line + "\n")
            proc.stdin.flush()
            assert proc.stdout.readline().strip() == "ok", line
        assert ph.read4ByteTxRx(port, 3, 132) == (1000, sdk.COMM_SUCCESS, 0)
        assert ph.read1ByteTxRx(port, 4, 70) == (0x20, sdk.COMM_SUCCESS, ALERT)
        proc.stdin.write("bogus 2\n")
        proc.stdin.flush()
        assert proc.stdout.readline().startswith("error:")
        port.closePort()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert not link.exists()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_stats_count_what_was_served(host, sdk, chain):
    for _ in range(3):
        host.ph.ping(host.port, 1)
    assert chain.stats.packets == 3 and chain.stats.served == 3 and chain.stats.status_sent == 3
