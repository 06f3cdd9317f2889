"""The servo-bus emulator against dynamixel-sdk itself, over a pseudo-terminal, and the XM540 table."""

import termios
import threading
import time

import numpy as np
import pytest
import serial
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from tdcr.plants.hardware import protocol2 as p2
from tdcr.plants.hardware import xm540
from tdcr.plants.hardware.emulators.servo_bus import KinematicServos, ServoBusEmulator

IDS = (10, 11, 12, 13)
ACCESS, RANGE, LIMIT, LENGTH = p2.ERROR_ACCESS, p2.ERROR_DATA_RANGE, p2.ERROR_DATA_LIMIT, p2.ERROR_DATA_LENGTH


def _open(emulator):
    port = PortHandler(emulator.port)
    assert port.openPort() and port.setBaudRate(57600)
    return port


@pytest.fixture
def bus():
    """A started emulator with four servos, an open SDK port on it and the SDK's packet handler."""
    emulator = ServoBusEmulator(ids=IDS, baud=57600).start()
    port = _open(emulator)
    yield emulator, port, PacketHandler(2.0)
    port.closePort()
    emulator.close()


def _u32(value):
    return value & 0xFFFFFFFF


def _s32(value):
    return value - (1 << 32) if value >> 31 else value


def _torque_on(ph, port, servo_id, limit=200):
    assert ph.write1ByteTxRx(port, servo_id, xm540.OPERATING_MODE.address, xm540.VELOCITY_MODE) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, servo_id, xm540.VELOCITY_LIMIT.address, limit) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, servo_id, xm540.TORQUE_ENABLE.address, 1) == (COMM_SUCCESS, 0)


# ---- the control table ---------------------------------------------------------------------------


def test_control_table_addresses_and_units():
    """The items the drive uses, at the e-manual's addresses and sizes, with SI units."""
    table = {r.name: (r.address, r.size, r.signed) for r in xm540.REGISTERS}
    assert table["Model Number"] == (0, 2, False) and xm540.MODEL_NUMBER == 1120
    assert table["Firmware Version"] == (6, 1, False) and table["ID"] == (7, 1, False)
    assert table["Baud Rate"] == (8, 1, False) and table["Return Delay Time"] == (9, 1, False)
    assert table["Operating Mode"] == (11, 1, False) and table["Temperature Limit"] == (31, 1, False)
    assert table["Current Limit"] == (38, 2, False) and table["Velocity Limit"] == (44, 4, False)
    assert table["Shutdown"] == (63, 1, False) and table["Torque Enable"] == (64, 1, False)
    assert table["Hardware Error Status"] == (70, 1, False) and table["Bus Watchdog"] == (98, 1, False)
    assert table["Goal Velocity"] == (104, 4, True) and table["Present Current"] == (126, 2, True)
    assert table["Present Velocity"] == (128, 4, True) and table["Present Position"] == (132, 4, True)
    assert table["Present Input Voltage"] == (144, 2, False) and table["Present Temperature"] == (146, 1, False)
    assert xm540.BAUD_RATES[1] == 57600 and xm540.BAUD_RATES[7] == 4_500_000 and xm540.baud_code(1_000_000) == 3
    assert xm540.GOAL_VELOCITY.to_si(1) == pytest.approx(0.229 * 2 * np.pi / 60)
    assert xm540.PRESENT_CURRENT.to_si(1000) == pytest.approx(2.69)
    assert xm540.BUS_WATCHDOG.to_si(5) == pytest.approx(0.1) and xm540.RETURN_DELAY_TIME.to_si(1) == pytest.approx(2e-6)
    assert xm540.PRESENT_INPUT_VOLTAGE.to_si(120) == pytest.approx(12.0)
    assert xm540.GOAL_VELOCITY.decode(xm540.GOAL_VELOCITY.encode(-5)) == -5
    assert xm540.GOAL_VELOCITY.encode(-5) == b"\xfb\xff\xff\xff"
    # no two items overlap
    ends = [(r.address, r.end) for r in xm540.REGISTERS]
    assert all(e0 <= a1 for (_, e0), (a1, _) in zip(ends, ends[1:]))


def test_error_bits_text():
    assert xm540.error_bits_text(0x20) == "overload"
    assert xm540.error_bits_text(0x00) == ""
    assert xm540.error_bits_text(0x35) == "input voltage, overheating, electrical shock, overload"
    assert xm540.error_bits_text(0x08) == "motor encoder"
    with pytest.raises(ValueError, match="status: expected a byte"):
        xm540.error_bits_text(256)


# ---- dynamixel-sdk over the pty ------------------------------------------------------------------


def test_ping(bus):
    emulator, port, ph = bus
    for i in IDS:
        assert ph.ping(port, i) == (1120, COMM_SUCCESS, 0)
    assert ph.ping(port, 14)[1] == COMM_RX_TIMEOUT  # nobody there
    assert emulator.packets_seen == 5 and emulator.replies_sent == 4


def test_read_and_write_one_two_four_bytes(bus):
    _, port, ph = bus
    assert ph.read1ByteTxRx(port, 12, xm540.ID.address) == (12, COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 12, xm540.BAUD_RATE.address) == (1, COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 12, 0) == (1120, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 12, xm540.RETURN_DELAY_TIME.address, 0) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 12, xm540.RETURN_DELAY_TIME.address) == (0, COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 12, xm540.CURRENT_LIMIT.address, 1500) == (COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 12, xm540.CURRENT_LIMIT.address) == (1500, COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 12, xm540.VELOCITY_LIMIT.address, 300) == (COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 12, xm540.VELOCITY_LIMIT.address) == (300, COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 12, xm540.GOAL_VELOCITY.address, _u32(-250)) == (COMM_SUCCESS, 0)
    value, result, _ = ph.read4ByteTxRx(port, 12, xm540.GOAL_VELOCITY.address)
    assert (_s32(value), result) == (-250, COMM_SUCCESS)
    # the access rules
    assert ph.write2ByteTxRx(port, 12, 0, 7) == (COMM_SUCCESS, ACCESS)  # Model Number is read-only
    assert ph.write2ByteTxRx(port, 12, xm540.GOAL_VELOCITY.address, 5) == (COMM_SUCCESS, LENGTH)  # half an item
    assert ph.write1ByteTxRx(port, 12, xm540.TORQUE_ENABLE.address, 2) == (COMM_SUCCESS, RANGE)
    assert ph.write4ByteTxRx(port, 12, xm540.GOAL_VELOCITY.address, 301) == (COMM_SUCCESS, LIMIT)
    assert ph.write4ByteTxRx(port, 12, xm540.GOAL_VELOCITY.address, _u32(-301)) == (COMM_SUCCESS, LIMIT)
    assert ph.write1ByteTxRx(port, 12, xm540.TORQUE_ENABLE.address, 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 12, xm540.OPERATING_MODE.address, 1) == (COMM_SUCCESS, ACCESS)  # EEPROM, torque on
    assert ph.write4ByteTxRx(port, 12, xm540.VELOCITY_LIMIT.address, 100) == (COMM_SUCCESS, ACCESS)
    assert ph.read4ByteTxRx(port, 12, xm540.VELOCITY_LIMIT.address) == (300, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 12, xm540.LED.address, 1) == (COMM_SUCCESS, 0)  # RAM is still writable


def _sync_write_velocities(port, ph, velocities):
    write = GroupSyncWrite(port, ph, xm540.GOAL_VELOCITY.address, 4)
    for i, v in velocities.items():
        assert write.addParam(i, list(xm540.GOAL_VELOCITY.encode(v)))
    assert write.txPacket() == COMM_SUCCESS


def test_sync_write_then_sync_read_and_fast_sync_read(bus):
    """The drive's cycle: one GroupSyncWrite of Goal Velocity, one read of 70..135 (the SDK's GroupSyncRead
    takes one contiguous span: Hardware Error Status and the present values together are 70..135,
    66 bytes), as a sync read and as a fast sync read."""
    emulator, port, ph = bus
    for i in IDS:
        _torque_on(ph, port, i)
    velocities = {10: 100, 11: -100, 12: 0, 13: 37}
    _sync_write_velocities(port, ph, velocities)
    for i, v in velocities.items():
        value, result, error = ph.read4ByteTxRx(port, i, xm540.GOAL_VELOCITY.address)
        assert (_s32(value), result, error) == (v, COMM_SUCCESS, 0)
    emulator.inject_hardware_error(13, xm540.OVERLOAD_BIT)
    time.sleep(0.05)
    read = GroupSyncRead(port, ph, xm540.HARDWARE_ERROR_STATUS.address, 135 - 70 + 1)
    for i in IDS:
        assert read.addParam(i)
    seen = {}
    for how in ("sync", "fast"):
        time.sleep(0.02)  # ~30 ticks at 100 units
        assert (read.txRxPacket() if how == "sync" else read.fastSyncRead()) == COMM_SUCCESS
        for i in IDS:
            position = _s32(read.getData(i, xm540.PRESENT_POSITION.address, 4))
            velocity = _s32(read.getData(i, xm540.PRESENT_VELOCITY.address, 4))
            current = read.getData(i, xm540.PRESENT_CURRENT.address, 2)
            error = read.getData(i, xm540.HARDWARE_ERROR_STATUS.address, 1)
            seen.setdefault(i, []).append(position)
            if i == 13:  # the overload switched it off
                assert (velocity, error) == (0, 0x20)
            else:
                assert (velocity, current, error) == (velocities[i], 0, 0)
                assert np.sign(position) == np.sign(velocities[i])
    # the positions moved on between the two reads as the velocities say
    assert seen[10][1] > seen[10][0] and seen[11][1] < seen[11][0] and seen[12] == [0, 0]
    # two GroupSyncReads work as well (126..135, then 70)
    present = GroupSyncRead(port, ph, xm540.PRESENT_CURRENT.address, 10)
    errors = GroupSyncRead(port, ph, xm540.HARDWARE_ERROR_STATUS.address, 1)
    for i in IDS:
        present.addParam(i)
        errors.addParam(i)
    assert present.txRxPacket() == COMM_SUCCESS and errors.fastSyncRead() == COMM_SUCCESS
    assert _s32(present.getData(11, xm540.PRESENT_VELOCITY.address, 4)) == -100
    assert [errors.getData(i, 70, 1) for i in IDS] == [0, 0, 0, 0x20]


def test_fast_sync_read_wire_layout(bus):
    """The raw reply: one packet from 0xFE, per servo [error, id, data, crc] in the listed order, each CRC
    the running one (split_fast_sync_read checks them all), the alert bit on the faulted servo."""
    emulator, port, _ = bus
    port.closePort()
    emulator.inject_hardware_error(11, xm540.OVERLOAD_BIT)
    with serial.Serial(emulator.port, 57600, timeout=0.5) as line:
        line.write(p2.instruction_packet(0xFE, p2.FAST_SYNC_READ, bytes([7, 0, 2, 0, 12, 11, 10])))
        raw = line.read(8 + 3 * 6)
    assert p2.split_fast_sync_read(raw, 2) == [(12, 0, bytes([12, 1])), (11, 0x80, bytes([11, 1])), (10, 0, bytes([10, 1]))]


def test_reboot_clears_the_error_and_re_references_the_position():
    backend = KinematicServos(initial_ticks={10: 3 * 4096 + 1000, 11: -2 * 4096 - 5})
    with ServoBusEmulator(ids=(10, 11), backend=backend) as emulator:
        port = _open(emulator)
        ph = PacketHandler(2.0)
        assert _s32(ph.read4ByteTxRx(port, 10, 132)[0]) == 3 * 4096 + 1000
        _torque_on(ph, port, 10)
        emulator.inject_hardware_error(10, xm540.OVERLOAD_BIT)
        value, result, error = ph.read1ByteTxRx(port, 10, xm540.HARDWARE_ERROR_STATUS.address)
        assert (value, result, error) == (0x20, COMM_SUCCESS, p2.ERROR_ALERT)
        assert ph.ping(port, 10) == (1120, COMM_SUCCESS, p2.ERROR_ALERT)
        assert ph.ping(port, 11) == (1120, COMM_SUCCESS, 0)  # only the faulted servo raises the alert
        assert ph.read1ByteTxRx(port, 10, xm540.TORQUE_ENABLE.address) == (0, COMM_SUCCESS, p2.ERROR_ALERT)
        assert ph.write1ByteTxRx(port, 10, xm540.TORQUE_ENABLE.address, 1) == (COMM_SUCCESS, p2.ERROR_ALERT)
        assert ph.read1ByteTxRx(port, 10, xm540.TORQUE_ENABLE.address)[0] == 0  # only a reboot brings it back
        assert emulator.register_value(10, "Goal Velocity") == 0
        assert ph.reboot(port, 10) == (COMM_SUCCESS, p2.ERROR_ALERT)  # the reply leaves before the reboot
        assert ph.read1ByteTxRx(port, 10, xm540.HARDWARE_ERROR_STATUS.address) == (0, COMM_SUCCESS, 0)
        assert ph.read4ByteTxRx(port, 10, 132) == (1000, COMM_SUCCESS, 0)
        assert ph.reboot(port, 11) == (COMM_SUCCESS, 0)
        assert ph.read4ByteTxRx(port, 11, 132) == (4096 - 5, COMM_SUCCESS, 0)
        assert ph.read1ByteTxRx(port, 10, xm540.OPERATING_MODE.address)[0] == 1  # EEPROM survives a reboot
        _torque_on(ph, port, 10)
        port.closePort()


def test_bus_watchdog_fires_and_is_reset(bus):
    """98 = 2 (40 ms): kept alive by traffic it does not fire; left alone it stops the servo and reads
    0xFF; Goal Velocity is refused with the range error until 98 is written 0."""
    emulator, port, ph = bus
    _torque_on(ph, port, 10)
    assert ph.write4ByteTxRx(port, 10, xm540.GOAL_VELOCITY.address, 50) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 10, xm540.BUS_WATCHDOG.address, 2) == (COMM_SUCCESS, 0)
    end = time.monotonic() + 0.15
    while time.monotonic() < end:  # traffic every ~10 ms keeps it quiet
        assert ph.read1ByteTxRx(port, 10, xm540.BUS_WATCHDOG.address) == (2, COMM_SUCCESS, 0)
        time.sleep(0.01)
    time.sleep(0.12)
    assert ph.read1ByteTxRx(port, 10, xm540.BUS_WATCHDOG.address) == (0xFF, COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 10, xm540.GOAL_VELOCITY.address) == (0, COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 10, xm540.PRESENT_VELOCITY.address) == (0, COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 10, xm540.TORQUE_ENABLE.address)[0] == 1
    assert ph.write4ByteTxRx(port, 10, xm540.GOAL_VELOCITY.address, 50) == (COMM_SUCCESS, RANGE)
    _sync_write_velocities(port, ph, {10: 50})
    assert ph.ping(port, 11)[1] == COMM_SUCCESS  # a round trip: the sync write has been handled
    assert emulator.register_value(10, "Goal Velocity") == 0
    assert ph.write1ByteTxRx(port, 10, xm540.BUS_WATCHDOG.address, 0) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 10, xm540.GOAL_VELOCITY.address, 50) == (COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 10, xm540.PRESENT_VELOCITY.address) == (50, COMM_SUCCESS, 0)
    # another servo, never armed, kept running all along
    assert emulator.register_value(11, "Bus Watchdog") == 0


def test_dropped_replies_time_out(bus):
    emulator, port, ph = bus
    emulator.drop_replies(2)
    assert ph.ping(port, 10)[1] == COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 11, 7)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 10) == (1120, COMM_SUCCESS, 0)
    assert emulator.replies_dropped == 2


def test_corrupted_replies_are_refused(bus):
    emulator, port, ph = bus
    emulator.corrupt_replies(1.0, np.random.default_rng(3))
    for i in IDS:
        assert ph.read4ByteTxRx(port, i, xm540.PRESENT_POSITION.address)[1] == COMM_RX_CORRUPT
    emulator.corrupt_replies(0.0, None)
    assert ph.ping(port, 10) == (1120, COMM_SUCCESS, 0)
    assert emulator.replies_corrupted == 4


def test_a_corrupted_instruction_gets_the_crc_error(bus):
    emulator, port, _ = bus
    port.closePort()
    bad = bytearray(p2.instruction_packet(12, p2.READ, bytes([7, 0, 1, 0])))
    bad[-1] ^= 1
    with serial.Serial(emulator.port, 57600, timeout=0.5) as line:
        line.write(bytes(bad))
        [reply] = p2.PacketParser().feed(line.read(11))
    assert (reply.id, reply.error) == (12, p2.ERROR_CRC) and emulator.crc_errors == 1


def test_a_closed_line_fails_the_sdk_rather_than_hanging(bus):
    """Unplugged, the SDK's next exchange raises (on a pty: termios.error from the input flush, which is
    not an OSError) or returns a failure, at once."""
    emulator, port, ph = bus
    assert ph.ping(port, 10)[1] == COMM_SUCCESS
    emulator.close()
    outcome = []

    def exchange():
        try:
            outcome.append(ph.read4ByteTxRx(port, 10, xm540.PRESENT_POSITION.address)[1])
        except (OSError, serial.SerialException, termios.error) as e:
            outcome.append(e)

    worker = threading.Thread(target=exchange, daemon=True)
    worker.start()
    worker.join(timeout=2.0)
    assert outcome and outcome[0] != COMM_SUCCESS


def test_the_backend_drives_the_present_registers_and_hears_every_goal():
    class Recorder:
        def __init__(self):
            self.goals = []

        def present(self, ids):
            return {i: (-70000 - i, -12, -345) for i in ids}

        def goal(self, servo_id, goal_velocity_units, torque_enabled):
            self.goals.append((servo_id, goal_velocity_units, torque_enabled))

    backend = Recorder()
    with ServoBusEmulator(ids=(1, 2), backend=backend) as emulator:
        port = _open(emulator)
        ph = PacketHandler(2.0)
        _torque_on(ph, port, 2)
        _sync_write_velocities(port, ph, {1: 5, 2: -7})
        assert _s32(ph.read4ByteTxRx(port, 1, xm540.PRESENT_POSITION.address)[0]) == -70001
        emulator.inject_hardware_error(2, xm540.OVERLOAD_BIT)  # after the round trip: the sync write is done
        assert _s32(ph.read4ByteTxRx(port, 1, xm540.PRESENT_VELOCITY.address)[0]) == -12
        assert ph.read2ByteTxRx(port, 1, xm540.PRESENT_CURRENT.address)[0] == (-345) & 0xFFFF
        port.closePort()
    assert backend.goals == [(2, 0, False), (2, 0, True), (1, 0, False), (2, -7, True), (2, 0, False)]


def test_indirect_addressing_reads_the_mapped_bytes(bus):
    """The firmware's way to read 70 and 126..135 in one 11-byte span: Indirect Address 1..11."""
    _, port, ph = bus
    _torque_on(ph, port, 13)
    ph.write4ByteTxRx(port, 13, xm540.GOAL_VELOCITY.address, _u32(-20))
    for k, address in enumerate([70, *range(126, 136)]):
        assert ph.write2ByteTxRx(port, 13, xm540.INDIRECT_ADDRESS_1 + 2 * k, address) == (COMM_SUCCESS, 0)
    data, result, _ = ph.readTxRx(port, 13, xm540.INDIRECT_DATA_1, 11)
    assert result == COMM_SUCCESS
    assert data[0] == 0 and xm540.PRESENT_VELOCITY.decode(bytes(data[3:7])) == -20


def test_force_register_sets_what_the_servo_reports(bus):
    emulator, port, ph = bus
    emulator.force_register(11, "Present Temperature", 77)
    emulator.force_register(11, xm540.TORQUE_ENABLE, 1)
    assert ph.read1ByteTxRx(port, 11, xm540.PRESENT_TEMPERATURE.address) == (77, COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 11, xm540.TORQUE_ENABLE.address) == (1, COMM_SUCCESS, 0)
    with pytest.raises(ValueError, match="Present Temperature: expected a count"):
        emulator.force_register(11, "Present Temperature", 300)


def test_status_return_level_zero_answers_ping_only(bus):
    _, port, ph = bus
    assert ph.write1ByteTxOnly(port, 10, xm540.STATUS_RETURN_LEVEL.address, 0) == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 10, 7)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 10) == (1120, COMM_SUCCESS, 0)


def test_refuses_bad_arguments():
    with pytest.raises(ValueError, match="ids: expected distinct"):
        ServoBusEmulator(ids=(1, 1))
    with pytest.raises(ValueError, match="baud: expected one of"):
        ServoBusEmulator(baud=12345)
    with ServoBusEmulator(ids=(1,)) as emulator:
        with pytest.raises(ValueError, match="bit: expected a bit number"):
            emulator.inject_hardware_error(1, 8)
        with pytest.raises(ValueError, match="servo_id: expected one of"):
            emulator.inject_hardware_error(2, 5)
        with pytest.raises(ValueError, match="probability: expected"):
            emulator.corrupt_replies(1.5, np.random.default_rng(0))
        with pytest.raises(ValueError, match="count: expected"):
            emulator.drop_replies(-1)
