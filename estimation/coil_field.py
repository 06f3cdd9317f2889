"""Extracting each pulse's coil field dB from the raw magnetometer stream (paper, Acquisition).

Online (the observer): for each receiver, dB is the mean of its fresh coil-on
samples minus its latest confirmed coil-off baseline. A coil-on sample is
accepted only after settling (``settle_s`` after the burst's first round, so
that no accepted conversion straddles the switch) and when its bits changed
(a new conversion). A coil-off reading (from the attitude blocks) confirms a
baseline only when it is a new conversion taken at least ``settle_s`` after
the last burst ended.

For training (``training_field``): dB = m_on - b(t), with b fitted linearly to
the coil-off samples around the pulse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.estimation.inputs import check_round
from tdcr.plants.measurements import AttitudeFrame, MagRound, Record
from tdcr.plants.robot import MAG_FULL_SCALE_T

#: a reading at the magnetometer's full scale is saturated (LIS3MDL at +-4 gauss: 400 uT)
SATURATION_T = MAG_FULL_SCALE_T
#: a pulse that moved the receiver by less than this is no field (coil or receiver dead)
MIN_FIELD_T = 5e-6


@dataclass(frozen=True)
class CoilPulse:
    """One coil burst as its receiver saw it.

    Attributes
    ----------
    t_s : stamp of the burst's first round (the coil was on from just before)
    coil : board whose coil fired; receiver = coil + 1 reads it
    dB_S : (3,) mean accepted coil-on sample minus the baseline, raw receiver frame, T
    samples : how many coil-on samples were accepted
    ok : False when no sample was accepted, no baseline was confirmed, or the field is
         zero or saturated (then dB_S is NaN and the observer keeps its last fix)
    reason : why not ok ('' when ok)
    """

    t_s: float
    coil: int
    dB_S: np.ndarray
    samples: int
    ok: bool
    reason: str = ""

    @property
    def receiver(self) -> int:
        return self.coil + 1


class CoilFieldExtractor:
    """Turns the record stream into one ``CoilPulse`` per burst (emitted when the burst ends).

    Parameters
    ----------
    n_boards : N + 1
    settle_s : one conversion period plus its averaging window (90 Hz, 4 ms) with margin
    """

    def __init__(self, n_boards: int, *, settle_s: float = 0.016) -> None:
        self.n_boards = n_boards
        self.settle_s = settle_s
        self.reset()

    def reset(self) -> None:
        n = self.n_boards
        self.baseline_T = np.full((n, 3), np.nan)
        self.baseline_t_s = np.full(n, -np.inf)
        self._last_off_bits = np.full((n, 3), np.nan)
        self._last_burst_end_s = -np.inf
        self._burst: dict | None = None

    def update(self, record: Record) -> CoilPulse | None:
        """Take one record; return the pulse of a burst that just ended, if any."""
        if isinstance(record, MagRound):
            check_round(record, self.n_boards)
            if self._burst is not None and record.coil != self._burst["coil"]:
                done = self._finish()
                self._start(record)
                return done
            if self._burst is None:
                self._start(record)
            self._add(record)
            return None
        if isinstance(record, AttitudeFrame):
            done = self._finish() if self._burst is not None else None
            self._baselines(record)
            return done
        return None

    def _start(self, rnd: MagRound) -> None:
        r = rnd.coil + 1
        self._burst = {"coil": rnd.coil, "t0": rnd.t_s, "last_bits": None, "samples": [], "t_end": rnd.t_s,
                       "saturated": False, "receiver": r}

    def _add(self, rnd: MagRound) -> None:
        b = self._burst
        b["t_end"] = rnd.t_s
        hits = np.nonzero(rnd.boards == b["receiver"])[0]
        if len(hits) == 0:
            return
        value = rnd.mag_S[hits[0]]
        if not np.all(np.isfinite(value)):  # a broken reading is no sample (the pulse may still have others)
            return
        if np.any(np.abs(value) >= SATURATION_T):
            b["saturated"] = True
        fresh = b["last_bits"] is None or not np.array_equal(value, b["last_bits"])
        b["last_bits"] = value
        if fresh and rnd.t_s - b["t0"] >= self.settle_s:
            b["samples"].append(np.array(value))

    def _finish(self) -> CoilPulse:
        b, self._burst = self._burst, None
        self._last_burst_end_s = b["t_end"]
        r = b["receiver"]
        nan = np.full(3, np.nan)
        if r >= self.n_boards:
            return CoilPulse(b["t0"], b["coil"], nan, 0, False, "the tip board's coil has no receiver")
        if not b["samples"]:
            return CoilPulse(b["t0"], b["coil"], nan, 0, False, "no settled coil-on sample")
        if not np.all(np.isfinite(self.baseline_T[r])):
            return CoilPulse(b["t0"], b["coil"], nan, len(b["samples"]), False, "no confirmed coil-off baseline yet")
        if b["saturated"]:
            return CoilPulse(b["t0"], b["coil"], nan, len(b["samples"]), False, "magnetometer saturated")
        dB = np.mean(b["samples"], axis=0) - self.baseline_T[r]
        if np.linalg.norm(dB) < MIN_FIELD_T:
            return CoilPulse(b["t0"], b["coil"], nan, len(b["samples"]), False, "no coil field")
        return CoilPulse(b["t0"], b["coil"], dB, len(b["samples"]), True)

    def _baselines(self, frame: AttitudeFrame) -> None:
        if frame.n_boards != self.n_boards:
            raise ValueError(f"coil field: expected {self.n_boards} boards in a frame, got {frame.n_boards}")
        m = frame.mag_S
        new = ~np.all(m == self._last_off_bits, axis=1)
        settled = frame.board_t_s - self._last_burst_end_s >= self.settle_s
        ok = new & settled & np.all(np.isfinite(m), axis=1) & np.all(np.abs(m) < SATURATION_T, axis=1)
        self.baseline_T[ok] = m[ok]
        self.baseline_t_s[ok] = frame.board_t_s[ok]
        self._last_off_bits = m.copy()


def training_field(t_on_s: np.ndarray, m_on_T: np.ndarray, t_off_s: np.ndarray, m_off_T: np.ndarray) -> np.ndarray:
    """dB = mean(m_on) - b(t_on mean), b fitted linearly (per axis) to the coil-off samples around the pulse.

    Parameters
    ----------
    t_on_s, m_on_T : (k,), (k, 3) accepted coil-on samples of one pose
    t_off_s, m_off_T : (j,), (j, 3) coil-off samples before and after them (j >= 2)
    """
    if len(t_off_s) < 2:
        raise ValueError(f"training field: expected at least 2 coil-off samples around the pulse, got {len(t_off_s)}")
    A = np.column_stack([np.ones(len(t_off_s)), t_off_s - np.mean(t_on_s)])
    coef, *_ = np.linalg.lstsq(A, m_off_T, rcond=None)
    return np.mean(m_on_T, axis=0) - coef[0]
