"""The sensor bus: the binary stream from the ESP32-S3 bus master to the host (docs/sensor-bus.md).

Each frame on the wire is ``COBS(header + payload + CRC) + 0x00``:

* header (7 bytes, little-endian): packet type ``u8``, sequence number ``u16`` (wraps), master
  timestamp ``u32`` in microseconds of the master clock (wraps after 2**32 us = 71.6 min);
* payload: one of the four types below;
* CRC: CRC-32 (IEEE 802.3, ``zlib.crc32``) of header + payload, ``u32`` little-endian.

Payloads (little-endian, signed 16-bit fixed point where the sensor has it):

* **attitude block** (type 1, 28 bytes): board ``u8``, flags ``u8`` (bit 0: last board of the
  sweep), Game Rotation Vector x, y, z, w ``i16`` Q14, accelerometer ``i16`` x3 Q8 m/s^2,
  gyroscope ``i16`` x3 Q9 rad/s (the BNO08x SH-2 Q points), magnetometer ``i16`` x3 raw LIS3MDL
  counts at +-4 gauss (6842 LSB/gauss, :data:`MAG_LSB_T` = 14.6 nT);
* **magnetometer round** (type 2, 2 + 7 k bytes): active coil ``u8`` (0xFF: none), receiver count
  k ``u8``, then per receiver board ``u8`` and field ``i16`` x3 LIS3MDL counts;
* **coil event** (type 3, 2 bytes): coil ``u8``, on ``u8`` (1 on, 0 off);
* **status** (type 4, 18 bytes): the master's own counters (:class:`MasterStatus`).

The host side: :class:`SensorBusParser` (bytes -> records, counting every fault, never accepting a
packet whose CRC fails) and :class:`SensorBusReader` (a pyserial port that does not reset the
ESP32, with disconnect detection). :class:`SensorBusEncoder` / :func:`encode_records` are the
master's side, for the emulator and the tests.
"""

from __future__ import annotations

import collections
import errno
import math
import struct
import time
import zlib
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from tdcr.plants.hardware import cobs
from tdcr.plants.hardware.clock import ClockOffset
from tdcr.plants.measurements import NO_COIL, AttitudeFrame, MagRound, Record

# --- wire constants -------------------------------------------------------------------------------

TYPE_ATTITUDE = 0x01
TYPE_MAG_ROUND = 0x02
TYPE_COIL_EVENT = 0x03
TYPE_STATUS = 0x04

HEADER = struct.Struct("<BHI")          # type, sequence, master stamp (us)
CRC = struct.Struct("<I")
ATTITUDE = struct.Struct("<BB4h3h3h3h")  # board, flags, quat Q14, accel Q8, gyro Q9, mag counts
MAG_HEAD = struct.Struct("<BB")          # coil (0xFF none), receiver count
MAG_RECEIVER = struct.Struct("<B3h")     # board, field counts
COIL_EVENT = struct.Struct("<BB")        # coil, on
STATUS = struct.Struct("<BBIIII")        # n_boards, flags, sweeps, mag_rounds, bus_errors, tx_dropped

FLAG_LAST_IN_SWEEP = 0x01
NO_COIL_BYTE = 0xFF

#: Game Rotation Vector, Q14 (SH-2 report 0x08): 1 LSB = 2**-14
QUAT_LSB = 2.0 ** -14
#: accelerometer, Q8 m/s^2 (SH-2 report 0x01): 1 LSB = 2**-8 m/s^2, full range +-128 m/s^2
ACCEL_LSB_M_S2 = 2.0 ** -8
#: calibrated gyroscope, Q9 rad/s (SH-2 report 0x02): 1 LSB = 2**-9 rad/s, full range +-64 rad/s
GYRO_LSB_RAD_S = 2.0 ** -9
#: LIS3MDL at +-4 gauss: 6842 LSB/gauss, 1 gauss = 1e-4 T -> 14.6 nT per count, range +-479 uT
MAG_LSB_T = 1e-4 / 6842.0
#: the master clock's tick
STAMP_LSB_S = 1e-6

STAMP_MODULUS = 1 << 32
SEQ_MODULUS = 1 << 16
#: board indices 0..MAX_BOARDS-1 (0xFF is reserved for "no coil")
MAX_BOARDS = 64
#: the longest packet (a round with MAX_BOARDS - 1 receivers) and its longest COBS frame
MAX_PACKET_BYTES = HEADER.size + MAG_HEAD.size + (MAX_BOARDS - 1) * MAG_RECEIVER.size + CRC.size
MAX_FRAME_BYTES = cobs.max_encoded_length(MAX_PACKET_BYTES)

_I16_MIN, _I16_MAX = -32768, 32767

#: the largest round-trip error of each quantity (half an LSB; the stamp: exact on whole microseconds)
QUANTIZATION = {"quat_xyzw": QUAT_LSB / 2, "accel_S": ACCEL_LSB_M_S2 / 2, "gyro_S": GYRO_LSB_RAD_S / 2,
                "mag_S": MAG_LSB_T / 2, "t_s": STAMP_LSB_S / 2}


class SensorBusError(RuntimeError):
    """The sensor bus failed: port missing, unplugged, or silent."""


@dataclass(frozen=True)
class CoilEvent:
    """A coil switched, as the master reports it (``t_s``: master time in s)."""

    t_s: float
    coil: int
    on: bool


@dataclass(frozen=True)
class MasterStatus:
    """The master's heartbeat (type 4): its own view of the bus.

    Attributes
    ----------
    t_s : master time of the heartbeat, s
    n_boards : boards the master found at power-up
    flags : bit 0: a burst is in progress; other bits reserved (0)
    sweeps : attitude sweeps completed since power-up (wraps at 2**32)
    mag_rounds : magnetometer rounds completed since power-up
    bus_errors : failed I2C block reads (the board's block was skipped)
    tx_dropped : packets the master dropped because its transmit buffer was full
    """

    t_s: float
    n_boards: int
    flags: int
    sweeps: int
    mag_rounds: int
    bus_errors: int
    tx_dropped: int


# --- fixed point ------------------------------------------------------------------------------------

def _to_fixed(values: np.ndarray, lsb: float, what: str) -> list[int]:
    """Round to the nearest count, saturating at the i16 range as the sensor does; refuse NaN/inf."""
    a = np.asarray(values, dtype=float).ravel()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"sensor bus encode: expected finite {what}, got {a.tolist()}")
    return np.clip(np.rint(a / lsb), _I16_MIN, _I16_MAX).astype(int).tolist()


def _stamp_us(t_s: float) -> int:
    if not (isinstance(t_s, (int, float, np.floating)) and math.isfinite(t_s) and t_s >= 0):
        raise ValueError(f"sensor bus encode: expected a finite non-negative master time in s, got {t_s!r}")
    return int(round(float(t_s) / STAMP_LSB_S))


def _board(b: int, what: str) -> int:
    b = int(b)
    if not 0 <= b < MAX_BOARDS:
        raise ValueError(f"sensor bus encode: expected {what} in 0..{MAX_BOARDS - 1}, got {b}")
    return b


# --- the master's side: encoding -------------------------------------------------------------------

def frame_packet(packet_type: int, seq: int, stamp_us: int, payload: bytes) -> bytes:
    """One frame on the wire: COBS(header + payload + CRC-32) + 0x00 (``stamp_us`` taken mod 2**32)."""
    body = HEADER.pack(packet_type, seq % SEQ_MODULUS, stamp_us % STAMP_MODULUS) + payload
    return cobs.encode(body + CRC.pack(zlib.crc32(body))) + b"\x00"


def attitude_payload(board: int, last: bool, quat_xyzw, accel_S, gyro_S, mag_S) -> bytes:
    """The 28-byte attitude block of one board (SI in, fixed point out)."""
    return ATTITUDE.pack(_board(board, "a board index"), FLAG_LAST_IN_SWEEP if last else 0,
                         *_to_fixed(quat_xyzw, QUAT_LSB, "quaternion"), *_to_fixed(accel_S, ACCEL_LSB_M_S2, "accel"),
                         *_to_fixed(gyro_S, GYRO_LSB_RAD_S, "gyro"), *_to_fixed(mag_S, MAG_LSB_T, "field"))


def mag_round_payload(coil: int, boards, mag_S) -> bytes:
    """The round payload: coil (0xFF for ``NO_COIL``), k, then k x (board, field counts)."""
    boards = np.asarray(boards).ravel()
    mag = np.asarray(mag_S, dtype=float).reshape(len(boards), 3)
    if len(boards) > MAX_BOARDS - 1:
        raise ValueError(f"sensor bus encode: expected at most {MAX_BOARDS - 1} receivers, got {len(boards)}")
    head = MAG_HEAD.pack(NO_COIL_BYTE if coil == NO_COIL else _board(coil, "a coil index"), len(boards))
    return head + b"".join(MAG_RECEIVER.pack(_board(b, "a receiver index"), *_to_fixed(m, MAG_LSB_T, "field"))
                           for b, m in zip(boards, mag))


class SensorBusEncoder:
    """The master's packetizer: records in, frames out, with a running sequence number.

    Parameters
    ----------
    first_seq : sequence number of the first packet
    stamp_offset_us : added to every stamp before it wraps (a master clock that did not start at the
        records' zero; the host then sees times shifted by ``stamp_offset_us * 1e-6`` s)
    """

    def __init__(self, first_seq: int = 0, stamp_offset_us: int = 0) -> None:
        self.seq = int(first_seq) % SEQ_MODULUS
        self.stamp_offset_us = int(stamp_offset_us)

    def _frame(self, packet_type: int, stamp_us: int, payload: bytes) -> bytes:
        out = frame_packet(packet_type, self.seq, stamp_us + self.stamp_offset_us, payload)
        self.seq = (self.seq + 1) % SEQ_MODULUS
        return out

    def frames(self, records: Iterable[Record | CoilEvent | MasterStatus]) -> list[tuple[float, bytes]]:
        """(master time s, frame) for each packet of ``records``, in order.

        An ``AttitudeFrame`` gives one attitude block per board in board order, each stamped with
        its ``board_t_s``, the last flagged (its ``t_s`` must be the last block's stamp: the wire
        does not carry it apart); a ``MagRound`` one round packet; ``CoilEvent`` and
        ``MasterStatus`` their packets. ``SpoolState`` and ``GroundTruth`` never travel on this bus
        and are skipped.
        """
        out: list[tuple[float, bytes]] = []
        for r in records:
            if isinstance(r, AttitudeFrame):
                n = r.n_boards
                if n == 0 or n > MAX_BOARDS:
                    raise ValueError(f"sensor bus encode: expected an attitude frame of 1..{MAX_BOARDS} boards, got {n}")
                if _stamp_us(r.t_s) != _stamp_us(r.board_t_s[-1]):
                    raise ValueError(f"sensor bus encode: expected the frame stamp to be its last block's stamp "
                                     f"{r.board_t_s[-1]!r} s, got {r.t_s!r} s")
                for b in range(n):
                    payload = attitude_payload(b, b == n - 1, r.quat_xyzw[b], r.accel_S[b], r.gyro_S[b], r.mag_S[b])
                    out.append((float(r.board_t_s[b]), self._frame(TYPE_ATTITUDE, _stamp_us(r.board_t_s[b]), payload)))
            elif isinstance(r, MagRound):
                out.append((float(r.t_s), self._frame(TYPE_MAG_ROUND, _stamp_us(r.t_s),
                                                       mag_round_payload(r.coil, r.boards, r.mag_S))))
            elif isinstance(r, CoilEvent):
                out.append((float(r.t_s), self._frame(TYPE_COIL_EVENT, _stamp_us(r.t_s),
                                                       COIL_EVENT.pack(_board(r.coil, "a coil index"), int(bool(r.on))))))
            elif isinstance(r, MasterStatus):
                payload = STATUS.pack(r.n_boards, r.flags, *(int(v) % STAMP_MODULUS for v in
                                                             (r.sweeps, r.mag_rounds, r.bus_errors, r.tx_dropped)))
                out.append((float(r.t_s), self._frame(TYPE_STATUS, _stamp_us(r.t_s), payload)))
        return out

    def encode_records(self, records: Iterable[Record | CoilEvent | MasterStatus]) -> bytes:
        """The bytes of :meth:`frames`, concatenated."""
        return b"".join(f for _, f in self.frames(records))


def encode_records(records: Iterable[Record | CoilEvent | MasterStatus], first_seq: int = 0) -> bytes:
    """Encode ``records`` as the master would send them (a fresh sequence from ``first_seq``)."""
    return SensorBusEncoder(first_seq).encode_records(records)


# --- the host's side: parsing ------------------------------------------------------------------------

class PacketError(ValueError):
    """A delimited frame that is not an intact packet; ``kind`` names the counter it goes to."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def decode_packet(frame: bytes) -> tuple[int, int, int, bytes]:
    """Unframe one packet: (type, sequence, u32 stamp in us, payload).

    Parameters
    ----------
    frame : one COBS frame, with or without its trailing 0x00

    Raises
    ------
    cobs.COBSDecodeError
        a malformed COBS frame
    PacketError
        too short or too long for a packet (``kind = "length_errors"``), or a CRC-32 that does
        not match (``kind = "crc_errors"``)
    """
    frame = bytes(frame)
    if frame.endswith(b"\x00"):
        frame = frame[:-1]
    body = cobs.decode(frame)
    if not HEADER.size + CRC.size <= len(body) <= MAX_PACKET_BYTES:
        raise PacketError("length_errors", f"sensor bus packet: expected {HEADER.size + CRC.size}.."
                                           f"{MAX_PACKET_BYTES} bytes, got {len(body)}")
    (crc,) = CRC.unpack_from(body, len(body) - CRC.size)
    computed = zlib.crc32(body[:-CRC.size])
    if computed != crc:
        raise PacketError("crc_errors", f"sensor bus packet: expected CRC-32 0x{computed:08x}, got 0x{crc:08x}")
    ptype, seq, stamp = HEADER.unpack_from(body)
    return ptype, seq, stamp, body[HEADER.size:-CRC.size]


# --- the host's side: the parser ---------------------------------------------------------------------

_COUNTERS = ("bytes", "frames", "packets", "cobs_errors", "length_errors", "crc_errors", "format_errors",
             "oversize_runs", "discarded_bytes", "seq_gaps", "dropped_packets", "seq_restarts",
             "stamp_backsteps", "stamp_jumps", "bad_quaternions", "incomplete_sweeps", "attitude_frames",
             "mag_rounds", "coil_events", "heartbeats")
#: a packet stamped this much later than the one before it, with no packet lost between them, is refused: the
#: master's clock cannot have jumped (a valid CRC over a wrong stamp would poison the clock offset and the records)
MAX_STAMP_STEP_S = 5.0
#: a quaternion whose norm is outside these bounds is no attitude (the decoded Game Rotation Vector is ~unit)
QUAT_NORM_BOUNDS = (0.9, 1.1)


class SensorBusParser:
    """Incremental parser: bytes as they arrive -> ``AttitudeFrame`` and ``MagRound`` records.

    Records carry master time (the unwrapped u32 microsecond stamps, in s); the host receive
    times given to :meth:`feed` only feed :attr:`clock_offset_s`.

    Parameters
    ----------
    n_boards : boards per sweep, when known; a flagged sweep of another size counts as incomplete.
        ``None`` accepts any size.
    offset_window_s : the clock-offset estimate is the minimum of host - master time over this
        much host time
    max_coil_events : coil events kept for :meth:`take_coil_events` (older ones are dropped)

    Notes
    -----
    A sweep is accepted only when its blocks arrive as boards 0, 1, ..., n - 1 with no other
    board's block between them and the last one flagged; anything else (a block lost, a board
    missing) drops the whole sweep and counts one ``incomplete_sweeps``: a frame with a stale or
    missing board would look like a valid shape to the observer. A sweep that lost its last
    (flagged) block is counted when the next sweep's board 0 arrives.
    """

    def __init__(self, n_boards: int | None = None, *, offset_window_s: float = 10.0,
                 max_coil_events: int = 10_000) -> None:
        if n_boards is not None and not (isinstance(n_boards, (int, np.integer)) and 1 <= n_boards <= MAX_BOARDS):
            raise ValueError(f"sensor bus parser: expected n_boards in 1..{MAX_BOARDS} or None, got {n_boards!r}")
        if not (math.isfinite(offset_window_s) and offset_window_s > 0):
            raise ValueError(f"sensor bus parser: expected a positive offset_window_s in s, got {offset_window_s!r}")
        self.n_boards = n_boards
        self.offset_window_s = float(offset_window_s)
        self._buf = bytearray()
        self._discarding = False
        self._count = dict.fromkeys(_COUNTERS, 0)
        self._last_seq: int | None = None
        self._last_stamp: int | None = None
        self._jump_to: int | None = None  # a refused stamp jump, accepted if the next packet carries on from it
        self._unwrapped_us = 0
        self._sweep: list[tuple] = []
        self._sweep_broken = False
        self._coil_events: collections.deque[CoilEvent] = collections.deque(maxlen=max_coil_events)
        self._offset = ClockOffset(offset_window_s)
        self.master_status: MasterStatus | None = None
        self.last_host_time_s: float | None = None

    # --- public ---------------------------------------------------------------------------------
    def feed(self, data: bytes, host_time_s: float) -> list[Record]:
        """Parse ``data`` (any split of the stream), received at host time ``host_time_s`` (s).

        Returns
        -------
        the ``AttitudeFrame`` and ``MagRound`` records completed by these bytes, in stream order
        """
        self._count["bytes"] += len(data)
        self.last_host_time_s = float(host_time_s)
        out: list[Record] = []
        start = 0
        while True:
            end = data.find(0, start)
            chunk = data[start:] if end < 0 else data[start:end]
            if not self._discarding:
                self._buf += chunk
                if len(self._buf) > MAX_FRAME_BYTES:  # no delimiter where one had to be: a run of garbage
                    self._count["oversize_runs"] += 1
                    self._count["discarded_bytes"] += len(self._buf)
                    self._buf.clear()
                    self._discarding = True
            else:
                self._count["discarded_bytes"] += len(chunk)
            if end < 0:
                return out
            if self._discarding:
                self._discarding = False
            elif self._buf:
                frame = bytes(self._buf)
                self._buf.clear()
                self._count["frames"] += 1
                self._packet(frame, float(host_time_s), out)
            start = end + 1

    def counters(self) -> dict[str, int]:
        """Every counter, by name (see docs/sensor-bus.md, "What the host counts")."""
        return dict(self._count)

    @property
    def buffered_bytes(self) -> int:
        """Bytes held of a frame not yet delimited (never more than ``MAX_FRAME_BYTES``)."""
        return len(self._buf)

    @property
    def clock_offset_s(self) -> float | None:
        """min(host time - master time) over the last ``offset_window_s`` of host time, s: the clock
        offset plus the smallest transport latency (``None`` before the first packet)."""
        return self._offset.value_s

    def take_coil_events(self) -> list[CoilEvent]:
        """The coil events parsed since the last call (and forget them)."""
        out = list(self._coil_events)
        self._coil_events.clear()
        return out

    # --- packets --------------------------------------------------------------------------------
    def _packet(self, frame: bytes, host_s: float, out: list[Record]) -> None:
        c = self._count
        try:
            ptype, seq, stamp, payload = decode_packet(frame)
        except cobs.COBSDecodeError:
            c["cobs_errors"] += 1
            return
        except PacketError as e:
            c[e.kind] += 1
            return
        c["packets"] += 1
        lost = self._sequence(seq)
        if self._jumps(stamp, lost):
            c["stamp_jumps"] += 1
            return
        t_s = self._unwrap(stamp) * STAMP_LSB_S
        self._offset.update(host_s, t_s)
        try:
            if ptype == TYPE_ATTITUDE:
                self._attitude(payload, t_s, out)
            elif ptype == TYPE_MAG_ROUND:
                r = self._mag_round(payload, t_s)
                n = self.n_boards or MAX_BOARDS
                if r.coil >= n or np.any(r.boards >= n):  # a board the robot does not have
                    raise ValueError("round boards")
                out.append(r)
                c["mag_rounds"] += 1
            elif ptype == TYPE_COIL_EVENT:
                coil, on = self._unpack(COIL_EVENT, payload)
                if on > 1 or coil >= MAX_BOARDS:
                    raise ValueError("coil event")
                self._coil_events.append(CoilEvent(t_s, coil, bool(on)))
                c["coil_events"] += 1
            elif ptype == TYPE_STATUS:
                self.master_status = MasterStatus(t_s, *self._unpack(STATUS, payload))
                c["heartbeats"] += 1
            else:
                raise ValueError("type")
        except ValueError:  # CRC-valid but not a packet of this protocol (a firmware of another version)
            c["format_errors"] += 1

    @staticmethod
    def _unpack(st: struct.Struct, payload: bytes) -> tuple:
        if len(payload) != st.size:
            raise ValueError("length")
        return st.unpack(payload)

    def _sequence(self, seq: int) -> int:
        """Count gaps and restarts; returns how many packets were lost before this one (-1: a restart)."""
        gap = 0
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) % SEQ_MODULUS
            if gap >= SEQ_MODULUS // 2:       # backwards or repeated: the master restarted (or a duplicate)
                self._count["seq_restarts"] += 1
                self._offset.reset()          # its clock began again: the old offset no longer holds
                gap = -1
            elif gap:
                self._count["seq_gaps"] += 1
                self._count["dropped_packets"] += gap
        self._last_seq = seq
        return gap

    def _jumps(self, stamp: int, lost: int) -> bool:
        """A stamp far ahead of the last one with (almost) no packet lost between them: not the master's clock,
        unless the next packet carries on from it (the master was silent that long: its clock did move)."""
        step = MAX_STAMP_STEP_S / STAMP_LSB_S
        if self._last_stamp is None or lost < 0 or lost > 100:
            self._jump_to = None
            return False
        delta = (stamp - self._last_stamp) % STAMP_MODULUS
        if not step < delta < STAMP_MODULUS // 2:
            self._jump_to = None
            return False
        follows = self._jump_to is not None and (stamp - self._jump_to) % STAMP_MODULUS < step
        self._jump_to = None if follows else stamp
        return not follows

    def _unwrap(self, stamp: int) -> int:
        if self._last_stamp is None:
            self._unwrapped_us = stamp
        else:
            delta = (stamp - self._last_stamp) % STAMP_MODULUS
            if delta >= STAMP_MODULUS // 2:   # a step back (a master restart): follow it, count it
                delta -= STAMP_MODULUS
                self._count["stamp_backsteps"] += 1
            self._unwrapped_us += delta
        self._last_stamp = stamp
        return self._unwrapped_us

    def _attitude(self, payload: bytes, t_s: float, out: list[Record]) -> None:
        v = self._unpack(ATTITUDE, payload)
        board, flags = v[0], v[1]
        if board >= MAX_BOARDS or flags & ~FLAG_LAST_IN_SWEEP:
            raise ValueError("attitude block")
        expected = len(self._sweep)
        if board == 0:
            if self._sweep and not self._sweep_broken:  # a new sweep began before the last one finished
                self._count["incomplete_sweeps"] += 1    # (a broken sweep was counted when it broke)
            self._sweep = []
            self._sweep_broken = False
        elif self._sweep_broken or board != expected:
            if not self._sweep_broken:
                self._count["incomplete_sweeps"] += 1
            self._sweep = []
            self._sweep_broken = True
            return
        self._sweep.append((t_s, v[2:]))
        if flags & FLAG_LAST_IN_SWEEP:
            blocks, self._sweep = self._sweep, []
            if self.n_boards is not None and len(blocks) != self.n_boards:
                self._count["incomplete_sweeps"] += 1
                return
            raw = np.array([b[1] for b in blocks], dtype=float)
            quat = raw[:, 0:4] * QUAT_LSB
            norm = np.linalg.norm(quat, axis=1)
            bad = (norm < QUAT_NORM_BOUNDS[0]) | (norm > QUAT_NORM_BOUNDS[1])
            if np.any(bad):  # no attitude (a board not yet reporting, a wrong word): NaN, which observers hold over
                quat[bad] = np.nan
                self._count["bad_quaternions"] += int(bad.sum())
            out.append(AttitudeFrame(blocks[-1][0], np.array([b[0] for b in blocks]), quat,
                                     raw[:, 4:7] * ACCEL_LSB_M_S2, raw[:, 7:10] * GYRO_LSB_RAD_S,
                                     raw[:, 10:13] * MAG_LSB_T))
            self._count["attitude_frames"] += 1

    @staticmethod
    def _mag_round(payload: bytes, t_s: float) -> MagRound:
        if len(payload) < MAG_HEAD.size:
            raise ValueError("length")
        coil, k = MAG_HEAD.unpack_from(payload)
        if len(payload) != MAG_HEAD.size + k * MAG_RECEIVER.size or (coil != NO_COIL_BYTE and coil >= MAX_BOARDS):
            raise ValueError("round")
        rows = [MAG_RECEIVER.unpack_from(payload, MAG_HEAD.size + i * MAG_RECEIVER.size) for i in range(k)]
        boards = np.array([r[0] for r in rows], dtype=np.int64)
        mag = np.array([r[1:] for r in rows], dtype=float).reshape(k, 3) * MAG_LSB_T
        return MagRound(t_s, NO_COIL if coil == NO_COIL_BYTE else coil, boards, mag)  # ValueError if inconsistent


# --- the host's side: the port ---------------------------------------------------------------------

#: the default line rate (a USB CDC port ignores it; a UART bridge needs >= ~230400 for N = 9)
DEFAULT_BAUD = 921_600


def _release_lines(s) -> None:
    """RTS low, then DTR low; a line without modem lines (a pty: ENOTTY, EINVAL) has nothing to release."""
    for name in ("rts", "dtr"):
        try:
            setattr(s, name, False)
        except OSError as e:
            if e.errno not in (errno.EINVAL, errno.ENOTTY):
                raise


def open_serial_no_reset(port: str, baud: int = DEFAULT_BAUD, timeout_s: float = 0.01):
    """Open ``port`` with pyserial without resetting the ESP32.

    The ESP32 boards' auto-reset wiring (and the ESP32-S3's USB-Serial-JTAG, which decodes the same
    line states) resets the chip while RTS is asserted with DTR released, and selects the
    bootloader while DTR is asserted with RTS released. Opening a tty raises both lines together
    (neutral); pyserial then applies its ``dtr`` and ``rts`` settings in that order, so asking it
    for both low at open would pass through "RTS asserted, DTR released": a reset pulse. Here the
    port opens with both requested high (no change from what the kernel raised, no hardware flow
    control: ``dsrdtr=False``, ``rtscts=False``), then RTS is released first and DTR second, so
    the lines go (1, 1) -> (DTR 1, RTS 0) -> (0, 0) and never pass through the reset state.
    Closing releases RTS before DTR for the same reason (they are already low).
    """
    import serial

    s = serial.Serial()
    s.port = port
    s.baudrate = int(baud)
    s.timeout = timeout_s
    s.write_timeout = 0
    s.xonxoff = False
    s.rtscts = False
    s.dsrdtr = False
    s.dtr = True
    s.rts = True
    try:
        s.exclusive = True
    except (ValueError, AttributeError):  # not on this platform
        pass
    try:
        s.open()
        _release_lines(s)
    except (serial.SerialException, OSError) as e:
        try:
            s.close()
        except Exception:  # noqa: BLE001 (closing a port that failed to open)
            pass
        raise SensorBusError(f"sensor bus {port}: expected a serial port to open, got {e}") from e
    return s


class SensorBusReader:
    """The sensor bus on a serial port: reads what arrived, parses it, detects a disconnect.

    Parameters
    ----------
    port : serial device (``/dev/ttyACM0``, a pty's path)
    baud : line rate
    silence_s : no byte for this long means the master is gone (:class:`SensorBusError`)
    n_boards : boards per sweep, if known (see :class:`SensorBusParser`)
    read_timeout_s : the longest a single read waits for the first byte
    clock : host clock, s (monotonic)

    Raises
    ------
    SensorBusError
        when the port cannot be opened, fails (unplugged: pyserial's ``SerialException``), or is
        silent for ``silence_s``; the message names the port and what happened.
    """

    def __init__(self, port: str, baud: int = DEFAULT_BAUD, *, silence_s: float = 1.0, n_boards: int | None = None,
                 read_timeout_s: float = 0.01, clock: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(silence_s) and silence_s > 0):
            raise ValueError(f"sensor bus reader: expected a positive silence_s in s, got {silence_s!r}")
        if not (math.isfinite(read_timeout_s) and 0 < read_timeout_s < silence_s):
            raise ValueError(f"sensor bus reader: expected read_timeout_s in (0, silence_s = {silence_s}) s, "
                             f"got {read_timeout_s!r}")
        self.port = port
        self.silence_s = float(silence_s)
        self.clock = clock
        self.parser = SensorBusParser(n_boards)
        self._serial = open_serial_no_reset(port, baud, read_timeout_s)
        self._last_byte_s = clock()
        self.closed = False

    def poll(self) -> list[Record]:
        """Read whatever is there (waiting at most ``read_timeout_s`` for the first byte) and return the
        records it completed."""
        import serial

        if self.closed:
            raise SensorBusError(f"sensor bus {self.port}: expected an open reader, got one already closed")
        try:
            data = self._serial.read(max(1, self._serial.in_waiting))
            if data and self._serial.in_waiting:
                data += self._serial.read(self._serial.in_waiting)
        except Exception as e:  # noqa: BLE001 (sorted below)
            if self.closed:      # close() from another thread while this one read
                raise SensorBusError(f"sensor bus {self.port}: expected an open reader, got it closed during a "
                                     f"read") from e
            if not isinstance(e, (serial.SerialException, OSError)):
                raise
            self.close()
            raise SensorBusError(f"sensor bus {self.port}: expected the port to stay open, got it disconnected "
                                 f"({e})") from e
        now = self.clock()
        if data:
            self._last_byte_s = now
            return self.parser.feed(data, now)
        if now - self._last_byte_s > self.silence_s:
            self.close()
            raise SensorBusError(f"sensor bus {self.port}: expected a byte at least every {self.silence_s} s, "
                                 f"got none for {now - self._last_byte_s:.3f} s (master silent or unplugged)")
        return []

    def records(self, timeout_s: float, until: type | None = None) -> list[Record]:
        """The records that arrive within ``timeout_s``: returns as soon as one arrived (or, with
        ``until``, one of that type), else an empty list when the time is up."""
        deadline = self.clock() + timeout_s
        out: list[Record] = []
        while True:
            new = self.poll()
            out.extend(new)
            if (new and until is None) or (until is not None and any(isinstance(r, until) for r in new)):
                return out
            if self.clock() >= deadline:
                return out

    def counters(self) -> dict[str, int]:
        return self.parser.counters()

    @property
    def clock_offset_s(self) -> float | None:
        return self.parser.clock_offset_s

    def take_coil_events(self) -> list[CoilEvent]:
        return self.parser.take_coil_events()

    @property
    def master_status(self) -> MasterStatus | None:
        return self.parser.master_status

    def close(self) -> None:
        """Close the port (RTS released before DTR; both are already low)."""
        if self.closed:
            return
        self.closed = True
        try:
            _release_lines(self._serial)
        except Exception:  # noqa: BLE001 (the device may be gone)
            pass
        try:
            self._serial.close()
        except Exception:  # noqa: BLE001
            pass

    def __enter__(self) -> "SensorBusReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
