"""The predecessor robot's text stream (``--sensor-protocol modtenv1``): rows in, measurement records out.

The predecessor's base controller (an Arduino MEGA) prints ``\\r\\n``-terminated text rows at 115200 baud:

* ``AMBIENT,t_ms,bridge_id,0xADDR,ax,ay,az,gx,gy,gz,mx,my,mz``: one board read with every coil off;
* ``DATA,t_ms,active_coil_id,0xADDR,reading_bridge_id,0xADDR,ax,ay,az,gx,gy,gz,mx_raw,my_raw,mz_raw,
  mx_debias,my_debias,mz_debias``: the next board read with one coil on (``debias`` = raw - that board's
  latest AMBIENT reading, computed by the controller);
* ``SEQMAG,t_ms,active_coil_id,source_bridge_id,mx,my,mz``: the cycle's de-biased fields again, one per joint,
  dumped at the cycle's end (an entry the controller did not fill prints ``SEQMAG,0,i,i+1,nan,nan,nan``).

A cycle is framed by ``# ==================== Cycle N ====================`` and
``# Sequential array dump complete``; other ``#`` lines and blank lines are comments. The controller's
cycle is, for each joint c = 0..N-1: AMBIENT of board c+1, coil c on, wait, DATA of board c+1, coil off.
Magnetometer values are in uT; a failed read prints ``nan`` in every reading field.

Assumptions (each a parameter; the issue does not say):

* **Board indices.** ``bridge_id`` is the index in the controller's address table, which lists the chain
  from the base: bridge 0 is our board 0 (the base; on that robot a placeholder, address 0x01, whose coil
  is a MEGA pin and which has no IMU, so it never prints a reading), bridge b is board b. ``active_coil_id``
  c is the coil of board c, read by board c + 1, as ours. Each bridge's ``0xADDR`` is remembered from its
  first row; a later row naming the same bridge with another address is refused (``bad_address``), so a
  shifted row cannot land on another board.
* **Units.** Magnetometer: uT (the issue). Accelerometer: ``accel_unit`` (default ``"m/s^2"``, the unit the
  controller's column header ``ax_ms2`` and conversion claim); gyroscope: ``gyro_unit`` (default
  ``"deg/s"``, its header ``gx_dps``). The predecessor's own notes say the bridges export raw counts
  (+-2 g, +-250 deg/s) which the controller scales as if they were mg and deg/s; ``"counts"`` undoes that
  (16384 counts per g, 131 per deg/s). :class:`ParseReport` gives the median norm of the boards'
  specific force, which is ~9.81 m/s^2 only when the unit is right.
* **Axes.** That robot's network says a straight joint is +z of its sensor frame (its chain runs along
  the sensor's +z), ours that a straight joint hangs along -z with +g along +z at rest. Readings are turned
  into our board frame by ``board_from_sensor`` (default :data:`BOARD_FROM_SENSOR`, a half turn about x).

What becomes of the rows (records in row order, stamps in s of the MEGA's ``millis()``):

* every AMBIENT row updates its board's latest coil-off reading and emits an :class:`AttitudeFrame` of
  every board's latest reading (``board_t_s`` each board's own row stamp; a board not read yet: NaN
  readings stamped with the frame's time). That robot has **no quaternions**: ``quat_xyzw`` is NaN for
  every board, which every observer's quaternion check treats as unusable (no identity is made up);
* every DATA row emits two :class:`MagRound` of its coil: an empty one (no receiver read) when the coil
  was switched on, ``coil_settle_ms`` before the read, and one with the receiver's raw coil-on field. An
  observer's coil-field extractor then forms dB = raw - the receiver's latest AMBIENT reading, which is
  the controller's own de-biased field (the empty round lets the extractor see the read as settled). The
  row's accelerometer and gyroscope columns (read with the coil on) are not used;
* SEQMAG rows only cross-check the DATA rows' de-biased field (``seqmag_mismatch``).

A ``nan`` reading is missing data, kept on its own board as NaN; it is not a malformed row. Malformed
rows are refused, counted by kind with their line numbers (:class:`ParseReport`), and never shift any
other board's data: wrong field count, unparsable number, unknown tag, a row outside a cycle, a second
row of one board in a cycle (``duplicate_board``), a board or coil out of range or a DATA row whose
receiver is not coil + 1 (``bad_board``), another address (``bad_address``), a stamp before the previous
row's (``time_backwards``), a cycle that ends without a board's row (``missing_board``, at the cycle's
end marker), a cycle start inside a cycle (``unterminated_cycle``).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numpy as np

from tdcr.plants.hardware.clock import ClockOffset
from tdcr.plants.measurements import AttitudeFrame, MagRound, Record

BAUD = 115200
#: our board frame from that robot's sensor frame: a half turn about x (its +z, along its chain, is our -z)
BOARD_FROM_SENSOR = np.diag([1.0, -1.0, -1.0])
G0_M_S2 = 9.80665
#: printed accelerometer value -> m/s^2
ACCEL_UNITS = {"m/s^2": 1.0, "g": G0_M_S2, "mg": G0_M_S2 * 1e-3,
               # raw +-2 g counts (16384 per g) that the controller printed as mg * 1e-3 * G0
               "counts": 1.0 / (16384.0 * 1e-3)}
#: printed gyroscope value -> rad/s
GYRO_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "counts": math.pi / 180.0 / 131.0}
UT_TO_T = 1e-6
#: the controller waits this long after switching a coil on before it reads (COIL_SETTLE_MS)
COIL_SETTLE_MS = 20.0
FIELDS = {"AMBIENT": 13, "DATA": 18, "SEQMAG": 7}
CYCLE_START = re.compile(r"^#\s*=+\s*Cycle\s+(\d+)\s*=+\s*$")
CYCLE_END = "# Sequential array dump complete"
MALFORMED_KINDS = ("field_count", "bad_number", "unknown_tag", "outside_cycle", "duplicate_board", "bad_board",
                   "bad_address", "time_backwards", "time_jump", "missing_board", "unterminated_cycle",
                   "seqmag_mismatch", "too_many_boards")
#: consecutive rows come ~50-300 ms apart: a stamp this far behind is the controller restarting, one this far
#: ahead is a wild value (unless the next row carries on from it: the controller was silent that long)
MAX_ROW_STEP_MS = 10_000
#: the largest module count that is inferred (bridge ids beyond are a stray row, or a --modules to give)
MAX_BOARD_ID = 64
#: a stamp behind the last one and this close to the controller's boot (millis() from 0) is its restart
BOOT_MS = 5_000
#: cycles looked at to infer the robot's N when it is not given (a bridge must appear in two of them)
INFER_CYCLES = 3
#: line numbers kept per kind (the rest are counted)
MAX_LINES = 50
#: specific-force norms kept for the report's median (the first ones: memory stays bounded on a live stream)
MAX_ACCEL_NORMS = 20000
#: the longest line the live reader holds while it waits for its end (a DATA row is ~150 bytes)
MAX_LINE_BYTES = 4096
#: a SEQMAG entry and its DATA row's de-biased field may differ by their printed rounding (3 decimals, uT)
SEQMAG_TOLERANCE_UT = 2e-3


class MalformedRow(ValueError):
    """A row that cannot be taken; ``kind`` is one of MALFORMED_KINDS."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class Ambient:
    line: int
    t_ms: int
    board: int
    address: int
    accel: np.ndarray   # (3,) as printed
    gyro: np.ndarray
    mag_uT: np.ndarray


@dataclass(frozen=True)
class Data:
    line: int
    t_ms: int
    coil: int
    coil_address: int
    board: int
    address: int
    accel: np.ndarray
    gyro: np.ndarray
    raw_uT: np.ndarray
    debias_uT: np.ndarray


@dataclass(frozen=True)
class SeqMag:
    line: int
    t_ms: int
    coil: int
    board: int
    debias_uT: np.ndarray


@dataclass(frozen=True)
class CycleStart:
    line: int
    number: int


@dataclass(frozen=True)
class CycleEnd:
    line: int


Row = Ambient | Data | SeqMag | CycleStart | CycleEnd


def _int(text: str, what: str) -> int:
    try:
        value = int(text.strip())
    except ValueError:
        raise MalformedRow("bad_number", f"{what}: expected an integer, got {text!r}") from None
    if value < 0:
        raise MalformedRow("bad_number", f"{what}: expected an integer >= 0, got {value}")
    return value


def _address(text: str, what: str) -> int:
    t = text.strip()
    if not t.lower().startswith("0x"):
        raise MalformedRow("bad_number", f"{what}: expected a hexadecimal address 0x.., got {text!r}")
    try:
        return int(t, 16)
    except ValueError:
        raise MalformedRow("bad_number", f"{what}: expected a hexadecimal address 0x.., got {text!r}") from None


#: what the controller's float printing (Arduino's Print) writes for a value that is no number: kept as NaN
NOT_A_NUMBER = ("nan", "-nan", "inf", "-inf", "ovf")


def _floats(fields: list[str], what: str) -> np.ndarray:
    """Finite numbers, or what the controller prints for none (``nan``, ``inf``, ``ovf``: a failed or
    overflowed read, kept as NaN); anything else is unparsable."""
    out = np.empty(len(fields))
    for k, text in enumerate(fields):
        t = text.strip()
        if t.lower() in NOT_A_NUMBER:
            out[k] = np.nan
            continue
        try:
            out[k] = float(t)
        except ValueError:
            raise MalformedRow("bad_number", f"{what}: expected a number or nan, got {text!r}") from None
        if not math.isfinite(out[k]):
            raise MalformedRow("bad_number", f"{what}: expected a finite number or nan, got {text!r}")
    return out


def parse_row(text: str, line: int = 0) -> Row | None:
    """One line of the stream as a row; None for a comment or a blank line.

    Raises
    ------
    MalformedRow : wrong field count, unparsable number or unknown tag (``.kind`` says which)
    """
    s = text.strip()
    if not s:
        return None
    if s.startswith("#"):
        m = CYCLE_START.match(s)
        if m:
            return CycleStart(line, int(m.group(1)))
        if s == CYCLE_END:
            return CycleEnd(line)
        return None
    parts = s.split(",")
    tag = parts[0].strip()
    if tag not in FIELDS:
        raise MalformedRow("unknown_tag", f"row: expected a tag among {', '.join(FIELDS)}, got {tag[:20]!r}")
    if len(parts) != FIELDS[tag]:
        raise MalformedRow("field_count", f"{tag} row: expected {FIELDS[tag]} fields, got {len(parts)}")
    t_ms = _int(parts[1], f"{tag} t_ms")
    if tag == "AMBIENT":
        v = _floats(parts[4:13], "AMBIENT reading")
        return Ambient(line, t_ms, _int(parts[2], "AMBIENT bridge_id"), _address(parts[3], "AMBIENT address"),
                       v[0:3], v[3:6], v[6:9])
    if tag == "DATA":
        v = _floats(parts[6:18], "DATA reading")
        return Data(line, t_ms, _int(parts[2], "DATA active_coil_id"), _address(parts[3], "DATA coil address"),
                    _int(parts[4], "DATA reading_bridge_id"), _address(parts[5], "DATA reading address"),
                    v[0:3], v[3:6], v[6:9], v[9:12])
    v = _floats(parts[4:7], "SEQMAG field")
    return SeqMag(line, t_ms, _int(parts[2], "SEQMAG active_coil_id"), _int(parts[3], "SEQMAG source_bridge_id"), v)


@dataclass
class ParseReport:
    """What a parse found besides the records.

    Attributes
    ----------
    rows_read : lines read (blank lines included)
    rows_used : AMBIENT, DATA and SEQMAG rows taken
    cycles : cycles closed (by their end marker or a new start)
    malformed : kind -> line numbers (the first MAX_LINES); ``counts`` kind -> how many
    n_boards : boards (N + 1), given or inferred from the first cycles
    restarts : line numbers where the controller's clock began again (its stamps re-based: the rows are kept)
    """

    rows_read: int = 0
    rows_used: int = 0
    comments: int = 0
    cycles: int = 0
    n_boards: int | None = None
    malformed: dict[str, list[int]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    messages: dict[str, str] = field(default_factory=dict)     # the first message of each kind
    accel_norms: list[float] = field(default_factory=list)
    records: dict[str, int] = field(default_factory=lambda: {"attitude_frames": 0, "mag_rounds": 0})
    restarts: list[int] = field(default_factory=list)

    def add(self, kind: str, line: int, message: str) -> None:
        lines = self.malformed.setdefault(kind, [])
        if len(lines) < MAX_LINES:
            lines.append(line)
        self.counts[kind] = self.counts.get(kind, 0) + 1
        self.messages.setdefault(kind, f"line {line}: {message}")

    @property
    def malformed_rows(self) -> int:
        return sum(self.counts.values())

    def accel_norm_median_m_s2(self) -> float | None:
        """Median |specific force| over the boards' AMBIENT rows, m/s^2 (~9.81 at rest when the unit is right)."""
        return round(float(np.median(self.accel_norms)), 4) if self.accel_norms else None

    def as_dict(self, first_lines: int = 10) -> dict:
        return {"rows_read": self.rows_read, "rows_used": self.rows_used, "comment_lines": self.comments,
                "cycles": self.cycles, "n_boards": self.n_boards, "records": dict(self.records),
                "malformed_rows": self.malformed_rows,
                "malformed": {k: {"count": self.counts[k], "first_lines": self.malformed[k][:first_lines],
                                  "first_message": self.messages[k]} for k in sorted(self.counts)},
                "accel_norm_median_m_s2": self.accel_norm_median_m_s2(), "controller_restarts_at_lines": self.restarts}


class CycleAssembler:
    """Rows in (one line at a time, :meth:`feed`), records out; the same for a saved log and a live port.

    Parameters
    ----------
    n_modules : N (boards 0..N); None: inferred from the first cycle (its largest bridge id)
    accel_unit, gyro_unit : a key of ACCEL_UNITS / GYRO_UNITS, or the factor to m/s^2 / rad/s
    board_from_sensor : (3, 3) rotation, our board frame from the sensor's
    coil_settle_ms : how long before its DATA row the coil was switched on
    """

    def __init__(self, *, n_modules: int | None = None, accel_unit: str | float = "m/s^2",
                 gyro_unit: str | float = "deg/s", board_from_sensor: np.ndarray = BOARD_FROM_SENSOR,
                 coil_settle_ms: float = COIL_SETTLE_MS) -> None:
        if n_modules is not None and (isinstance(n_modules, bool) or not isinstance(n_modules, int) or n_modules < 1):
            raise ValueError(f"modtenv1: expected n_modules an integer >= 1 or None, got {n_modules!r}")
        self.accel_scale = _unit(accel_unit, ACCEL_UNITS, "accel_unit")
        self.gyro_scale = _unit(gyro_unit, GYRO_UNITS, "gyro_unit")
        R = np.asarray(board_from_sensor, dtype=float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise ValueError(f"modtenv1: expected board_from_sensor a (3, 3) rotation, got {R.tolist()}")
        if not (isinstance(coil_settle_ms, (int, float)) and 0 < coil_settle_ms < 1000):
            raise ValueError(f"modtenv1: expected coil_settle_ms in (0, 1000) ms, got {coil_settle_ms!r}")
        self.R = R
        self.coil_settle_us = int(round(coil_settle_ms * 1000))
        self.report = ParseReport(n_boards=None if n_modules is None else n_modules + 1)
        self._line = 0
        self._in_cycle = False
        self._pending: list[tuple[dict, int]] = []  # the first cycles (and their end lines) while N is inferred
        self._cycle: dict | None = None
        self._addresses: dict[int, int] = {}
        self._last_t_ms: int | None = None  # the last accepted stamp, re-based
        self._rebase_ms = 0                 # what the controller's restarts added to its clock
        self._jump_to: int | None = None    # a refused jump ahead, accepted if the next row carries on from it
        self._state: dict | None = None

    # --- rows ------------------------------------------------------------------------------
    def feed(self, text: str) -> list[Record]:
        """One line (with or without its line ending); returns the records it completes (possibly none)."""
        self._line += 1
        rep = self.report
        rep.rows_read += 1
        try:
            row = parse_row(text, self._line)
        except MalformedRow as err:
            rep.add(err.kind, self._line, str(err))
            return []
        if row is None:
            if text.strip():
                rep.comments += 1
            return []
        if isinstance(row, CycleStart):
            out = []
            if self._in_cycle:
                rep.add("unterminated_cycle", row.line, f"cycle start: expected the end marker of the cycle begun at "
                        f"line {self._cycle['line']}, got a new cycle {row.number}")
                out = self._close(row.line)
            self._in_cycle = True
            self._cycle = {"line": row.line, "number": row.number, "rows": []}
            return out
        if isinstance(row, CycleEnd):
            if not self._in_cycle:
                rep.add("outside_cycle", row.line, "end marker: expected it to close a cycle, got none open")
                return []
            return self._close(row.line)
        if not self._in_cycle:
            rep.add("outside_cycle", row.line, f"{type(row).__name__.upper()} row: expected it inside a cycle "
                    "(after '# ==== Cycle N ====')")
            return []
        self._cycle["rows"].append(row)
        return []

    def finish(self) -> list[Record]:
        """The end of the stream: a cycle still open is closed (``unterminated_cycle``), and the cycles kept to
        infer N are taken."""
        if self._in_cycle:
            self.report.add("unterminated_cycle", self._line, f"cycle begun at line {self._cycle['line']}: expected "
                            "its end marker, got the end of the stream")
            return self._close(self._line, final=True)
        return self._infer_boards() if self._pending else []

    # --- cycles ----------------------------------------------------------------------------
    def _close(self, end_line: int, final: bool = False) -> list[Record]:
        cycle, self._cycle, self._in_cycle = self._cycle, None, False
        self.report.cycles += 1
        if self.report.n_boards is not None:
            return self._take_cycle(cycle, end_line)
        self._pending.append((cycle, end_line))
        if len(self._pending) < INFER_CYCLES and not final:
            return []
        return self._infer_boards()

    def _infer_boards(self) -> list[Record]:
        """N from the first cycles: the largest bridge that shows in two of them (in the one, with one cycle), so
        that neither a cycle missing its top board nor a stray row sets it; then those cycles' records."""
        rep = self.report
        seen = [{r.board for r in c["rows"]} | {r.coil + 1 for r in c["rows"] if not isinstance(r, Ambient)}
                for c, _ in self._pending]
        counts: dict[int, int] = {}
        for ids in seen:
            for b in ids:
                counts[b] = counts.get(b, 0) + 1
        need = 1 if len(self._pending) == 1 else 2
        common = [b for b, k in counts.items() if k >= need]
        if not common:
            return []
        top = max(common)
        if top > MAX_BOARD_ID:
            line = self._pending[0][0]["line"]
            raise ValueError(f"modtenv1: expected at most {MAX_BOARD_ID} modules, got bridges up to {top} in the cycles "
                             f"from line {line}: give the robot's module count (--modules)")
        rep.n_boards = top + 1
        pending, self._pending = self._pending, []
        return [r for c, end in pending for r in self._take_cycle(c, end)]

    def _take_cycle(self, cycle: dict, end_line: int) -> list[Record]:
        rep = self.report
        n = rep.n_boards
        if self._state is None:
            self._state = {"t": np.full(n, np.nan), "accel": np.full((n, 3), np.nan), "gyro": np.full((n, 3), np.nan),
                           "mag": np.full((n, 3), np.nan)}
        seen = {"AMBIENT": set(), "DATA": set(), "SEQMAG": set()}
        debias: dict[int, np.ndarray] = {}
        out: list[Record] = []
        for row in cycle["rows"]:
            try:
                out.extend(self._take(row, seen, debias))
                rep.rows_used += 1
            except MalformedRow as err:
                rep.add(err.kind, row.line, str(err))
        for tag, want in (("AMBIENT", range(1, n)), ("DATA", range(n - 1)), ("SEQMAG", range(n - 1))):
            missing = [k for k in want if k not in seen[tag]]
            if missing:
                what = "boards" if tag == "AMBIENT" else "coils"
                rep.add("missing_board", end_line, f"cycle {cycle['number']}: expected {tag} rows of {what} "
                        f"{want.start}..{want.stop - 1}, got none of {missing}")
        for rec in out:
            rep.records["attitude_frames" if isinstance(rec, AttitudeFrame) else "mag_rounds"] += 1
        return out

    def _check_board(self, board: int, address: int | None, tag: str, what: str) -> None:
        n = self.report.n_boards
        if not 0 <= board < n:
            raise MalformedRow("bad_board", f"{tag} row: expected {what} among 0..{n - 1}, got {board}")
        if address is None:
            return
        known = self._addresses.setdefault(board, address)
        if known != address:
            raise MalformedRow("bad_address", f"{tag} row: expected bridge {board} at address 0x{known:X} (its first "
                               f"row's), got 0x{address:X}")

    def _time(self, t_ms: int, tag: str, line: int) -> float:
        """The row's stamp in s on one increasing clock. A stamp behind the last one by more than MAX_ROW_STEP_MS,
        or within BOOT_MS of 0, is the controller restarting (millis() from 0 again: the clock is re-based so that
        stamps keep increasing, and it is reported); one slightly behind, or one far ahead that the next row does
        not carry on from (a wild value under a parseable number), is refused."""
        t = t_ms + self._rebase_ms
        last = self._last_t_ms
        if last is not None and t < last:
            if last - t <= MAX_ROW_STEP_MS and t_ms >= BOOT_MS:
                raise MalformedRow("time_backwards", f"{tag} row: expected t_ms >= {last - self._rebase_ms} (the "
                                   f"previous row's), got {t_ms}")
            self._rebase_ms += last - t + 1
            t = t_ms + self._rebase_ms
            self.report.restarts.append(line)
        elif last is not None and t - last > MAX_ROW_STEP_MS:
            follows = self._jump_to is not None and 0 <= t - self._jump_to <= MAX_ROW_STEP_MS
            if not follows:
                self._jump_to = t
                raise MalformedRow("time_jump", f"{tag} row: expected t_ms within {MAX_ROW_STEP_MS} ms of the previous "
                                   f"row's {last - self._rebase_ms}, got {t_ms}")
        self._jump_to = None
        self._last_t_ms = t
        return (t * 1000) * 1e-6     # whole microseconds, as recordings store them (bit for bit)

    def _take(self, row: Row, seen: dict, debias: dict) -> list[Record]:
        st = self._state
        if isinstance(row, Ambient):
            self._check_board(row.board, row.address, "AMBIENT", "bridge_id")
            if row.board == 0:
                raise MalformedRow("bad_board", "AMBIENT row: expected a module's board 1.. (the base has no IMU), got 0")
            if row.board in seen["AMBIENT"]:
                raise MalformedRow("duplicate_board", f"AMBIENT row: expected one row of board {row.board} per cycle, "
                                   "got a second")
            t_s = self._time(row.t_ms, "AMBIENT", row.line)
            seen["AMBIENT"].add(row.board)
            b = row.board
            st["t"][b] = t_s
            st["accel"][b] = self.R @ (row.accel * self.accel_scale)
            st["gyro"][b] = self.R @ (row.gyro * self.gyro_scale)
            st["mag"][b] = self.R @ (row.mag_uT * UT_TO_T)
            if np.all(np.isfinite(st["accel"][b])) and len(self.report.accel_norms) < MAX_ACCEL_NORMS:
                self.report.accel_norms.append(float(np.linalg.norm(st["accel"][b])))
            n = self.report.n_boards
            board_t = np.where(np.isfinite(st["t"]), st["t"], t_s)
            return [AttitudeFrame(t_s, board_t, np.full((n, 4), np.nan), st["accel"].copy(), st["gyro"].copy(),
                                  st["mag"].copy())]
        if isinstance(row, Data):
            self._check_board(row.coil, row.coil_address, "DATA", "active_coil_id")
            self._check_board(row.board, row.address, "DATA", "reading_bridge_id")
            if row.board != row.coil + 1:
                raise MalformedRow("bad_board", f"DATA row: expected coil {row.coil} read by board {row.coil + 1}, "
                                   f"got board {row.board}")
            if row.coil in seen["DATA"]:
                raise MalformedRow("duplicate_board", f"DATA row: expected one row of coil {row.coil} per cycle, got a second")
            t_s = self._time(row.t_ms, "DATA", row.line)
            seen["DATA"].add(row.coil)
            debias[row.coil] = row.debias_uT
            raw = self.R @ (row.raw_uT * UT_TO_T)
            t_on_s = max((row.t_ms + self._rebase_ms) * 1000 - self.coil_settle_us, 0) * 1e-6
            return [MagRound(t_on_s, row.coil, np.zeros(0, dtype=np.int64), np.zeros((0, 3))),
                    MagRound(t_s, row.coil, np.array([row.board], dtype=np.int64), raw[None, :])]
        if isinstance(row, SeqMag):
            self._check_board(row.coil, None, "SEQMAG", "active_coil_id")
            self._check_board(row.board, None, "SEQMAG", "source_bridge_id")
            if row.board != row.coil + 1:
                raise MalformedRow("bad_board", f"SEQMAG row: expected coil {row.coil} read by board {row.coil + 1}, "
                                   f"got board {row.board}")
            if row.coil in seen["SEQMAG"]:
                raise MalformedRow("duplicate_board", f"SEQMAG row: expected one row of coil {row.coil} per cycle, got a second")
            seen["SEQMAG"].add(row.coil)
            d = debias.get(row.coil)
            if d is not None and not np.allclose(d, row.debias_uT, atol=SEQMAG_TOLERANCE_UT, rtol=0, equal_nan=True):
                self.report.add("seqmag_mismatch", row.line, f"SEQMAG row of coil {row.coil}: expected the de-biased field "
                                f"of its DATA row {np.round(d, 3).tolist()} uT, got {row.debias_uT.tolist()}")
            return []
        raise AssertionError(f"modtenv1: unexpected row {row!r}")  # pragma: no cover


def _unit(unit: str | float, table: dict[str, float], what: str) -> float:
    if isinstance(unit, str):
        if unit not in table:
            raise ValueError(f"modtenv1: expected {what} one of {', '.join(map(repr, table))} or a factor, got {unit!r}")
        return table[unit]
    if isinstance(unit, bool) or not isinstance(unit, (int, float)) or not (math.isfinite(unit) and unit > 0):
        raise ValueError(f"modtenv1: expected {what} one of {', '.join(map(repr, table))} or a factor > 0, got {unit!r}")
    return float(unit)


def parse_log(lines: Iterable[str], **options) -> tuple[list[Record], ParseReport]:
    """Records of a saved log (an iterable of lines, e.g. an open text file) and what the parse found.

    ``options``: those of :class:`CycleAssembler` (``n_modules``, ``accel_unit``, ``gyro_unit``, ...).
    """
    asm = CycleAssembler(**options)
    records: list[Record] = []
    for text in lines:
        records.extend(asm.feed(text))
    records.extend(asm.finish())
    return records, asm.report


class ModTenV1Disconnected(ConnectionError):
    """The controller's port went away (unplugged, or the emulator closed it)."""


class ModTenV1Reader:
    """The live stream from the predecessor's controller: iterate for records (as :func:`parse_log` gives them).

    The port is opened with DTR and RTS held low, so opening it does not reset the MEGA. Lines are read with
    ``timeout_s``; no byte for ``stall_s`` raises TimeoutError, a vanished port ModTenV1Disconnected, each
    naming the port. ``report`` is the live :class:`ParseReport`. Use as a context manager.
    """

    def __init__(self, port: str, baud: int = BAUD, *, timeout_s: float = 0.2, stall_s: float = 5.0,
                 **options) -> None:
        import serial

        if isinstance(baud, bool) or not isinstance(baud, int) or baud <= 0:
            raise ValueError(f"modtenv1 reader: expected a baud rate > 0, got {baud!r}")
        if not (isinstance(stall_s, (int, float)) and stall_s > 0 and isinstance(timeout_s, (int, float)) and timeout_s > 0):
            raise ValueError(f"modtenv1 reader: expected timeout_s and stall_s > 0, got {timeout_s!r} and {stall_s!r}")
        self.port, self.stall_s = port, float(stall_s)
        self._asm = CycleAssembler(**options)
        self._serial_error = serial.SerialException
        s = serial.Serial()
        s.port, s.baudrate, s.timeout = port, baud, timeout_s
        s.dtr = False        # applied as the port opens: no edge on DTR/RTS, no reset
        s.rts = False
        try:
            s.open()
        except (serial.SerialException, OSError) as err:
            raise ModTenV1Disconnected(f"modtenv1 reader: expected to open {port}, got {err}") from None
        self._serial = s
        self._buffer = b""
        self._last_byte_s = time.monotonic()
        self._offset = ClockOffset()
        self.closed = False

    @property
    def report(self) -> ParseReport:
        return self._asm.report

    def _read_lines(self) -> list[str]:
        """The whole lines that arrived within one read (waiting up to the port's timeout for the first byte)."""
        try:
            chunk = self._serial.read(max(1, self._serial.in_waiting))
        except (self._serial_error, OSError) as err:
            raise ModTenV1Disconnected(f"modtenv1 reader: expected the stream on {self.port}, got a disconnect "
                                       f"({err})") from None
        now = time.monotonic()
        if not chunk:
            if now - self._last_byte_s > self.stall_s:
                raise TimeoutError(f"modtenv1 reader: expected rows on {self.port}, got nothing for "
                                   f"{now - self._last_byte_s:.1f} s (controller stalled or not running?)")
            return []
        self._last_byte_s = now
        self._buffer += chunk
        *whole, self._buffer = self._buffer.split(b"\n")
        if len(self._buffer) > MAX_LINE_BYTES:  # no line end where one had to be: garbage on the line
            self._asm.report.add("field_count", self._asm._line + 1, f"a line of over {MAX_LINE_BYTES} bytes without "
                                 "its end: discarded")
            self._buffer = b""
        return [raw.rstrip(b"\r").decode("ascii", errors="replace") for raw in whole]

    def lines(self) -> Iterator[str]:
        """Whole lines as they arrive (without their ending)."""
        while not self.closed:
            yield from self._read_lines()

    def __iter__(self) -> Iterator[Record]:
        try:
            for text in self.lines():
                yield from self._asm.feed(text)
        except (ModTenV1Disconnected, TimeoutError):
            yield from self._asm.finish()  # what was held back (the cycles N is inferred from) before the error
            raise

    def records(self, timeout_s: float) -> list[Record]:
        """The records completed within ``timeout_s`` (returns as soon as there are some): the RobotPlant's read.
        Keeps :attr:`clock_offset_s`."""
        deadline = time.monotonic() + timeout_s
        out: list[Record] = []
        while not out and not self.closed:
            for text in self._read_lines():
                out.extend(self._asm.feed(text))
            if time.monotonic() >= deadline:
                break
        now = time.monotonic()
        for r in out:
            self._offset.update(now, r.t_s)
        return out

    @property
    def clock_offset_s(self) -> float | None:
        """Host monotonic time minus the controller's, s: the smallest over the last 10 s (None before a record)."""
        return self._offset.value_s

    def counters(self) -> dict:
        """Rows read and used, cycles, records, and the malformed rows by kind (``malformed_rows``: all of them)."""
        r = self.report
        return {"rows_read": r.rows_read, "rows_used": r.rows_used, "cycles": r.cycles, **r.records,
                **{f"malformed_{k}": v for k, v in r.counts.items()}, "malformed_rows": sum(r.counts.values())}

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self._serial.close()
            except (self._serial_error, OSError):
                pass

    def __enter__(self) -> "ModTenV1Reader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
