"""A text-row emulator of the predecessor robot's base controller (``modtenv1``) on a pseudo-terminal.

:func:`render_records` turns measurement records (a SimPlant's, or any) into that controller's rows, the
inverse of :mod:`tdcr.plants.hardware.modtenv1` as far as the format holds: per coil burst c (a run of
MagRounds of coil c), an ``AMBIENT`` row of board c + 1 from the latest attitude frame before the burst
(coil off), then a ``DATA`` row of board c + 1 with the burst's last finite reading of that board
(raw) and raw - ambient (de-biased); a cycle starts with coil 0 and closes when the coil number falls (a
last cycle only when whole), with its ``SEQMAG`` dump. Readings go back into the sensor frame (``board_from_sensor`` transposed) and the
printed units (uT, ``accel_unit``, ``gyro_unit``). Board 0 (the base: the controller's placeholder with no
IMU) is never printed, as on that robot.
A burst that ended without a finite reading of its receiver prints no rows (the parser reports it missing).

:class:`ModTenV1Emulator` writes those rows to a :class:`PseudoTerminal` from a thread, and can inject a
failed read (``nan`` rows, as that controller prints them), a malformed row or a dropped row.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Iterable, Iterator

import numpy as np

from tdcr.plants.hardware.emulators.pty import PseudoTerminal
from tdcr.plants.hardware.modtenv1 import ACCEL_UNITS, BOARD_FROM_SENSOR, GYRO_UNITS, UT_TO_T, _unit
from tdcr.plants.measurements import AttitudeFrame, MagRound, Record

#: the predecessor's address table (bridge 0, the base, is the placeholder 0x01); more boards get 0x60..
ADDRESSES = (0x01, 0x42, 0x43, 0x44, 0x46, 0x48, 0x50, 0x51, 0x52, 0x54, 0x53)


def address(board: int) -> int:
    return ADDRESSES[board] if board < len(ADDRESSES) else 0x60 + board


def _fmt(values: np.ndarray, digits: int) -> str:
    return ",".join("nan" if not np.isfinite(v) else f"{v:.{digits}f}" for v in values)


@dataclass
class Joint:
    """One joint's rows of a cycle, in the sensor frame and printed units."""

    coil: int
    t_ambient_ms: int
    accel: np.ndarray
    gyro: np.ndarray
    ambient_uT: np.ndarray
    t_data_ms: int
    accel_on: np.ndarray
    gyro_on: np.ndarray
    raw_uT: np.ndarray


def format_cycle(number: int, joints: list[Joint], *, nan_boards: Iterable[int] = (),
                 drop_boards: Iterable[int] = ()) -> list[str]:
    """The rows of one cycle (without line endings), as that controller prints them.

    ``nan_boards``: boards whose reads failed (their AMBIENT and DATA rows print ``nan``, the SEQMAG entry the
    controller's unfilled ``SEQMAG,0,c,c+1,nan,nan,nan``); ``drop_boards``: boards whose AMBIENT row is lost.
    """
    nan_boards, drop_boards = set(nan_boards), set(drop_boards)
    out = ["", f"# ==================== Cycle {number} ===================="]
    seq = []
    for j in joints:
        b = j.coil + 1
        out.append("# Collecting ambient bias (all coils OFF)")
        if b not in drop_boards:
            if b in nan_boards:
                out.append(f"AMBIENT,{j.t_ambient_ms},{b},0x{address(b):X}," + ",".join(["nan"] * 9))
            else:
                out.append(f"AMBIENT,{j.t_ambient_ms},{b},0x{address(b):X},{_fmt(j.accel, 6)},{_fmt(j.gyro, 3)},"
                           f"{_fmt(j.ambient_uT, 3)}")
        out.append(f"# Coil {j.coil} (0x{address(j.coil):X}) ON - collecting data from active_coil_id")
        head = f"DATA,{j.t_data_ms},{j.coil},0x{address(j.coil):X},{b},0x{address(b):X},"
        if b in nan_boards:
            out.append(head + ",".join(["nan"] * 12))
            seq.append(f"SEQMAG,0,{j.coil},{b},nan,nan,nan")
        else:
            debias = np.round(j.raw_uT, 3) - np.round(j.ambient_uT, 3)
            out.append(head + f"{_fmt(j.accel_on, 6)},{_fmt(j.gyro_on, 3)},{_fmt(j.raw_uT, 3)},{_fmt(debias, 3)}")
            seq.append(f"SEQMAG,{j.t_data_ms},{j.coil},{b},{_fmt(debias, 3)}")
    out.append(f"# Sequential Magnetometer Array Dump ({len(joints)} elements)")
    out.extend(seq)
    out.append("# Sequential array dump complete")
    out.append(f"# Cycle {number} complete")
    return out


class _Cycles:
    """Records in, Joint lists (one per cycle) out (the streaming core of :func:`render_records`)."""

    def __init__(self, accel_unit, gyro_unit, board_from_sensor) -> None:
        self.accel_div = _unit(accel_unit, ACCEL_UNITS, "accel_unit")
        self.gyro_div = _unit(gyro_unit, GYRO_UNITS, "gyro_unit")
        self.S = np.asarray(board_from_sensor, dtype=float).T      # sensor from board
        self.frame: AttitudeFrame | None = None
        self.burst: dict | None = None
        self.joints: list[Joint] = []

    def feed(self, record: Record) -> list[list[Joint]]:
        done: list[list[Joint]] = []
        if isinstance(record, MagRound):
            if self.burst is not None and self.burst["coil"] != record.coil:
                done += self._end_burst()
            if self.burst is None:
                if self.frame is None:
                    return done
                self.burst = {"coil": record.coil, "frame": self.frame, "last": None}
            hits = np.nonzero(np.asarray(record.boards) == record.coil + 1)[0]
            if len(hits) and np.all(np.isfinite(record.mag_S[hits[0]])):
                self.burst["last"] = (record.t_s, np.array(record.mag_S[hits[0]]))
        elif isinstance(record, AttitudeFrame):
            if self.burst is not None:
                done += self._end_burst()
            self.frame = record
        return done

    def _end_burst(self) -> list[list[Joint]]:
        burst, self.burst = self.burst, None
        c, frame, last = burst["coil"], burst["frame"], burst["last"]
        b = c + 1
        done = []
        if last is None or b >= frame.n_boards:
            return done
        if self.joints and c <= self.joints[-1].coil:
            done.append(self.joints)
            self.joints = []
        if not self.joints and c != 0:
            return done            # a cycle starts with coil 0 (the controller's loop); a partial first one is not shown
        S = self.S
        accel = S @ frame.accel_S[b] / self.accel_div
        gyro = S @ frame.gyro_S[b] / self.gyro_div
        t_amb = int(round(frame.board_t_s[b] * 1e3))
        t_data = max(int(round(last[0] * 1e3)), t_amb + 1)
        self.joints.append(Joint(c, t_amb, accel, gyro, S @ frame.mag_S[b] / UT_TO_T, t_data, accel, gyro,
                                 S @ last[1] / UT_TO_T))
        return done

    def flush(self) -> list[list[Joint]]:
        """The cycles still held: the last one only if it is whole (coils 0..N-1), as the controller prints it."""
        done = self._end_burst() if self.burst is not None else []
        if self.joints and self.frame is not None and len(self.joints) == self.frame.n_boards - 1:
            done.append(self.joints)
        self.joints = []
        return done


def render_records(records: Iterable[Record], *, accel_unit: str | float = "m/s^2", gyro_unit: str | float = "deg/s",
                   board_from_sensor: np.ndarray = BOARD_FROM_SENSOR, first_cycle: int = 0,
                   nan_reads: Iterable[tuple[int, int]] = (), dropped_rows: Iterable[tuple[int, int]] = ()) -> Iterator[str]:
    """modtenv1 rows (without line endings) of records: see the module docstring.

    ``nan_reads``, ``dropped_rows``: (cycle, board) pairs whose reads fail or whose AMBIENT row is lost.
    """
    nan_reads, dropped_rows = set(nan_reads), set(dropped_rows)
    cycles = _Cycles(accel_unit, gyro_unit, board_from_sensor)
    number = first_cycle

    def emit(joints):
        nonlocal number
        rows = format_cycle(number, joints, nan_boards=[b for k, b in nan_reads if k == number],
                            drop_boards=[b for k, b in dropped_rows if k == number])
        number += 1
        return rows

    for r in records:
        for joints in cycles.feed(r):
            yield from emit(joints)
    for joints in cycles.flush():
        yield from emit(joints)


def render_log(records: Iterable[Record], **options) -> str:
    """The text of a saved log (``\\r\\n`` line endings) of records (:func:`render_records`' options)."""
    return "".join(line + "\r\n" for line in render_records(records, **options))


class ModTenV1Emulator:
    """The predecessor's base controller on a pty, streaming rows of records from a thread.

    Parameters
    ----------
    records : the records to stream (e.g. a SimPlant's, flattened from ``scenario.frames``)
    line_period_s : pause after each row (0: as fast as the line takes them; the real rate is ~1.2
        cycles per second for 10 joints)
    nan_reads, dropped_rows : (cycle, board) pairs, as for :func:`render_records`
    malformed_cycles : cycles in which one DATA row is printed with a field missing
    hang_up : close the pty after the last row (the client sees the device unplugged)
    """

    def __init__(self, records: Iterable[Record], *, line_period_s: float = 0.0, nan_reads=(), dropped_rows=(),
                 malformed_cycles: Iterable[int] = (), hang_up: bool = True, **options) -> None:
        self.pty = PseudoTerminal()
        self.port = self.pty.port
        self._rows = render_records(records, nan_reads=nan_reads, dropped_rows=dropped_rows, **options)
        self.line_period_s = line_period_s
        self.malformed_cycles = set(malformed_cycles)
        self.hang_up = hang_up
        self.rows_written = 0
        self.sent: list[str] = []          # the rows written, as written (without line endings)
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="modtenv1-emulator", daemon=True)

    def start(self) -> "ModTenV1Emulator":
        self._thread.start()
        return self

    def _send(self, data: bytes) -> bool:
        while data and not self._stop.is_set():
            n = self.pty.write(data)
            data = data[n:]
            if data:
                time.sleep(0.002)
        return not data

    def _run(self) -> None:
        cycle, broken = None, set()
        try:
            for row in self._rows:
                if row.startswith("# ====") and "Cycle" in row:
                    cycle = int(row.split("Cycle")[1].strip(" =")) if row.split("Cycle")[1].strip(" =").isdigit() else cycle
                if cycle in self.malformed_cycles and cycle not in broken and row.startswith("DATA,"):
                    row = row.rsplit(",", 1)[0]           # a field lost on the line
                    broken.add(cycle)
                if not self._send(row.encode() + b"\r\n"):
                    return
                self.rows_written += 1
                self.sent.append(row)
                if self.line_period_s:
                    time.sleep(self.line_period_s)
        finally:
            self.done.set()
            if self.hang_up and not self._stop.is_set():
                time.sleep(0.2)       # let the client drain the line before it goes away
                self.pty.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.pty.close()

    def __enter__(self) -> "ModTenV1Emulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
