"""Dynamixel Protocol 2.0 packets: CRC-16, byte stuffing, building and incremental parsing.

Pure functions and one small stateful parser, no I/O. The emulator (``emulators/servo_bus.py``)
and the tests use them; the tendon drive talks through dynamixel-sdk, which implements the same
protocol on the host side.

Wire format (ROBOTIS e-manual, "Protocol 2.0")::

    instruction  FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM ... | CRC_L CRC_H
    status       FF FF FD 00 | ID | LEN_L LEN_H | 0x55 | ERR | PARAM ... | CRC_L CRC_H

``LEN`` counts the bytes after it (instruction, error, parameters, CRC) as sent, i.e. after
stuffing. Stuffing covers the instruction..parameters region: every ``FF FF FD`` there is sent
as ``FF FF FD FD``. The CRC is CRC-16 (polynomial 0x8005, initial value 0, not reflected, no final
XOR) over everything from the first header byte to the last parameter, stuffing included.

The one exception is the reply to FAST_SYNC_READ: one status packet from the broadcast ID in
which every servo appends ``[error, id, data..., crc_l, crc_h]``, each CRC the running CRC of the
whole packet up to that block (so the last is the packet's CRC), and which is *not* stuffed
(dynamixel-sdk does not unstuff it). :func:`fast_sync_read_status` builds it,
:func:`split_fast_sync_read` takes it apart, and :class:`PacketParser` leaves status packets from
the broadcast ID unstuffed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

# Instructions (e-manual, Protocol 2.0 "Instruction")
PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
FACTORY_RESET = 0x06
REBOOT = 0x08
CLEAR = 0x10
STATUS = 0x55
SYNC_READ = 0x82
SYNC_WRITE = 0x83
FAST_SYNC_READ = 0x8A
BULK_READ = 0x92
BULK_WRITE = 0x93
FAST_BULK_READ = 0x9A

# The status packet's error field: bit 7 the alert (see Hardware Error Status), bits 0..6 a result code.
ERROR_ALERT = 0x80
ERROR_RESULT_FAIL = 1
ERROR_INSTRUCTION = 2
ERROR_CRC = 3
ERROR_DATA_RANGE = 4
ERROR_DATA_LENGTH = 5
ERROR_DATA_LIMIT = 6
ERROR_ACCESS = 7
ERROR_TEXT = {
    ERROR_RESULT_FAIL: "result fail",
    ERROR_INSTRUCTION: "instruction error",
    ERROR_CRC: "CRC error",
    ERROR_DATA_RANGE: "data range error",
    ERROR_DATA_LENGTH: "data length error",
    ERROR_DATA_LIMIT: "data limit error",
    ERROR_ACCESS: "access error",
}

MAX_LENGTH = 1024
"""The largest LEN the parser accepts (dynamixel-sdk's packet buffers are 1 KiB)."""


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x8005) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray | Iterable[int], crc: int = 0) -> int:
    """CRC-16 of Protocol 2.0 (polynomial 0x8005, MSB first, no reflection, no final XOR).

    Parameters
    ----------
    data : the bytes, from the first header byte on
    crc : the running value to continue from (0 starts a packet)

    Returns
    -------
    int in [0, 0xFFFF]; it goes on the wire low byte first.
    """
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def stuff(region: bytes | bytearray) -> bytes:
    """Byte stuffing of the instruction..parameters region: after every ``FF FF FD`` an extra ``FD``."""
    out = bytearray()
    for i, b in enumerate(region):
        out.append(b)
        if b == 0xFD and i >= 2 and region[i - 1] == 0xFF and region[i - 2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(region: bytes | bytearray) -> bytes:
    """Undo :func:`stuff`: the ``FD`` that follows each ``FF FF FD`` is dropped.

    A ``FF FF FD`` followed by anything else (which :func:`stuff` never produces) is kept as it is.
    """
    out = bytearray()
    skip = False
    for b in region:
        if skip:
            skip = False
            if b == 0xFD:
                continue
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF:
            skip = True
    return bytes(out)


def _check_byte(name: str, value: int, high: int = 0xFF) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= high:
        raise ValueError(f"{name}: expected an integer in [0, {high}], got {value!r}")


def _bytes(name: str, data) -> bytes:
    try:
        return bytes(data)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected bytes or integers in [0, 255], got {data!r}") from None


def _packet(packet_id: int, region: bytes, *, stuffed: bool = True) -> bytes:
    body = stuff(region) if stuffed else region
    length = len(body) + 2
    if length > 0xFFFF:
        raise ValueError(f"packet: expected at most {0xFFFF - 3} parameter bytes, got {len(region) - 1}")
    head = HEADER + bytes((packet_id, length & 0xFF, length >> 8)) + body
    crc = crc16(head)
    return head + bytes((crc & 0xFF, crc >> 8))


def instruction_packet(packet_id: int, instruction: int, params: bytes | Sequence[int] = b"") -> bytes:
    """One instruction packet as sent: header, ID, length, instruction, stuffed parameters, CRC.

    Parameters
    ----------
    packet_id : servo ID 0..252, or 254 (broadcast)
    instruction : one of the instruction constants (PING, READ, ...)
    params : the parameter bytes, unstuffed
    """
    if packet_id in (0xFD, 0xFF):
        raise ValueError(f"packet_id: expected 0..252 or 254, got {packet_id!r}")
    _check_byte("packet_id", packet_id)
    _check_byte("instruction", instruction)
    return _packet(packet_id, bytes((instruction,)) + _bytes("params", params))


def status_packet(packet_id: int, error: int, params: bytes | Sequence[int] = b"") -> bytes:
    """One status packet (instruction 0x55) as a servo sends it.

    Parameters
    ----------
    packet_id : the answering servo's ID, 0..252
    error : the error field: ``ERROR_ALERT`` or'd with a result code (0 for success)
    params : the parameter bytes, unstuffed
    """
    _check_byte("packet_id", packet_id, MAX_ID)
    _check_byte("error", error)
    return _packet(packet_id, bytes((STATUS, error)) + _bytes("params", params))


def fast_sync_read_status(blocks: Sequence[tuple[int, int, bytes]]) -> bytes:
    """The one combined, unstuffed status packet answering a FAST_SYNC_READ.

    Parameters
    ----------
    blocks : ``(servo_id, error, data)`` per servo, in the order the instruction listed them, all
        ``data`` of the same length

    Returns
    -------
    ``FF FF FD 00 FE LEN_L LEN_H 55`` then per servo ``error, id, data..., crc_l, crc_h``, each CRC
    the running CRC of the packet up to that block; the last one is the packet's CRC.
    """
    if not blocks:
        raise ValueError("blocks: expected at least one (servo_id, error, data), got none")
    length = 1 + sum(len(data) + 4 for _, _, data in blocks)
    out = bytearray(HEADER + bytes((BROADCAST_ID, length & 0xFF, length >> 8, STATUS)))
    for servo_id, error, data in blocks:
        _check_byte("servo_id", servo_id, MAX_ID)
        _check_byte("error", error)
        out += bytes((error, servo_id)) + _bytes("data", data)
        crc = crc16(out)
        out += bytes((crc & 0xFF, crc >> 8))
    return bytes(out)


def split_fast_sync_read(raw: bytes, data_length: int) -> list[tuple[int, int, bytes]]:
    """Take a FAST_SYNC_READ reply apart, checking every block's running CRC.

    Parameters
    ----------
    raw : the whole packet as received (see :func:`fast_sync_read_status`)
    data_length : bytes of data per servo

    Returns
    -------
    ``[(servo_id, error, data), ...]`` in wire order.

    Raises
    ------
    ValueError if the packet is not such a reply or a CRC does not match.
    """
    block = data_length + 4
    if len(raw) < 8 or raw[:4] != HEADER or raw[4] != BROADCAST_ID or raw[7] != STATUS:
        raise ValueError(f"fast sync read reply: expected a status packet from ID 0xFE, got {bytes(raw[:8]).hex(' ')}")
    length = raw[5] | raw[6] << 8
    if len(raw) != 7 + length or (length - 1) % block:
        raise ValueError(
            f"fast sync read reply: expected 7 + LEN bytes in blocks of {block}, got {len(raw)} with LEN {length}"
        )
    out = []
    for start in range(8, len(raw), block):
        end = start + block
        want = crc16(raw[: end - 2])
        got = raw[end - 2] | raw[end - 1] << 8
        if want != got:
            raise ValueError(f"fast sync read reply: expected block CRC 0x{want:04x}, got 0x{got:04x}")
        out.append((raw[start + 1], raw[start], bytes(raw[start + 2 : end - 2])))
    return out


@dataclass(frozen=True)
class Packet:
    """One whole packet off the wire, CRC checked.

    Attributes
    ----------
    id : packet ID (254 = broadcast)
    instruction : instruction byte (0x55 for a status packet)
    params : parameters, unstuffed (for a status packet: those after the error byte)
    error : the error field of a status packet, None for an instruction packet
    raw : the packet's bytes as received
    """

    id: int
    instruction: int
    params: bytes
    error: int | None
    raw: bytes


@dataclass(frozen=True)
class CrcFailure:
    """A framed packet whose CRC did not match (what its ID and instruction bytes claimed)."""

    id: int
    instruction: int
    raw: bytes


class PacketParser:
    """Incremental parser: feed bytes as they come, get whole CRC-checked packets.

    It resynchronises on garbage (bytes before a header are dropped), drops a header whose ID or
    length is impossible, and after a CRC failure rescans from the byte after the failed header,
    so that a corrupted length never swallows the packets behind it. Its buffer is bounded.

    Parameters
    ----------
    max_buffer : bytes kept while waiting for the rest of a packet; beyond it the oldest go
    on_crc_error : called with a :class:`CrcFailure` for each CRC failure (the emulator answers those)

    Attributes
    ----------
    packets, crc_errors, discarded_bytes, overflows : counters
    """

    def __init__(self, max_buffer: int = 4096, on_crc_error: Callable[[CrcFailure], None] | None = None) -> None:
        if not isinstance(max_buffer, int) or max_buffer < MAX_LENGTH + 7:
            raise ValueError(f"max_buffer: expected an integer >= {MAX_LENGTH + 7}, got {max_buffer!r}")
        self.max_buffer = max_buffer
        self.on_crc_error = on_crc_error
        self._buf = bytearray()
        self.packets = 0
        self.crc_errors = 0
        self.discarded_bytes = 0
        self.overflows = 0

    @property
    def buffered(self) -> int:
        """Bytes held while waiting for the rest of a packet (at most ``max_buffer``)."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget any partial packet."""
        self.discarded_bytes += len(self._buf)
        self._buf.clear()

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self.discarded_bytes += n

    def feed(self, data: bytes | bytearray) -> list[Packet]:
        """Take ``data``, return the packets it completed (in order)."""
        self._buf += data
        if len(self._buf) > self.max_buffer:
            self.overflows += 1
            self._drop(len(self._buf) - self.max_buffer)
        out: list[Packet] = []
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a tail that may be the start of a header
                keep = next((k for k in (3, 2, 1) if buf.endswith(HEADER[:k])), 0)
                self._drop(len(buf) - keep)
                return out
            if start:
                self._drop(start)
            if len(buf) < 7:
                return out
            packet_id, length = buf[4], buf[5] | buf[6] << 8
            if packet_id in (0xFD, 0xFF) or not 3 <= length <= MAX_LENGTH:
                self._drop(1)
                continue
            total = 7 + length
            if len(buf) < total:
                return out
            raw = bytes(buf[:total])
            if crc16(raw[:-2]) != (raw[-2] | raw[-1] << 8):
                self.crc_errors += 1
                if self.on_crc_error is not None:
                    self.on_crc_error(CrcFailure(packet_id, raw[7], raw))
                self._drop(1)
                continue
            del buf[:total]
            self.packets += 1
            out.append(self._decode(raw))

    @staticmethod
    def _decode(raw: bytes) -> Packet:
        packet_id, instruction = raw[4], raw[7]
        region = raw[8:-2]
        if instruction == STATUS:
            if packet_id != BROADCAST_ID:  # the fast sync read's combined reply is sent unstuffed
                region = unstuff(raw[7:-2])[1:]
            if not region:
                return Packet(packet_id, instruction, b"", 0, raw)
            return Packet(packet_id, instruction, bytes(region[1:]), region[0], raw)
        return Packet(packet_id, instruction, unstuff(raw[7:-2])[1:], None, raw)
