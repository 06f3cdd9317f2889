"""Each board's heading origin read off the Earth field (docs/calibration.md, "Heading origins").

A Game Rotation Vector has no magnetometer in it: board i reports q_i = Rz(psi_i) R_WS,i with an origin
psi_i of its own, which drifts with the board's travel. The board's magnetometer, between coil pulses,
reads the Earth field in S: m_i = R_WS,i^T B_W. Rotated by the reported attitude,

    R(q_i) W_i (m_i - h_i) = Rz(psi_i) B_W,

so the horizontal part points at psi_i + az(B_W). The site's azimuth az(B_W) is the same for every
board, so psi_i - psi_0 is measured, frame by frame, with no model of the joint and no bending: it
separates the origins from the receivers' turn about their axes, which the coil pulses alone cannot
where a parent hangs near vertical. It needs the iron correction (W_i, h_i) and a field undisturbed
near the boards; :meth:`EarthHeadings.usable` says where the readings agree with one Earth field.
"""

from __future__ import annotations

import warnings

import numpy as np

from tdcr.estimation.fast_chain import rotate_by_quaternions

#: the span (s) over which a board's heading phasor is averaged: its ~1-2 deg per-frame noise falls to a fraction
SMOOTHING_S = 2.0
#: a board's readings agree with one Earth field: its horizontal magnitude within this share of the boards'
#: median, and its heading's scatter about the smoothed one below MAX_SCATTER_RAD
MAX_MAGNITUDE_SHARE = 0.25
MAX_SCATTER_RAD = np.radians(6.0)


def horizontal_azimuth_rad(q_xyzw: np.ndarray, m_S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (rad) and magnitude (T) of the horizontal part of R(q) m for each board ((n, 4), (n, 3))."""
    h = rotate_by_quaternions(np.ascontiguousarray(q_xyzw, dtype=float), np.ascontiguousarray(m_S, dtype=float))
    return np.arctan2(h[:, 1], h[:, 0]), np.hypot(h[:, 0], h[:, 1])


class EarthHeadings:
    """Each board's psi_i - psi_0 from the Earth field over a window, with its quality.

    Every frame's azimuths are kept (a window is a minute: ~1000 frames); :meth:`offsets_at` averages the
    boards' heading phasors over SMOOTHING_S centred on each time asked for, so a heading that drifts with
    its board's travel is read without lag.

    Parameters
    ----------
    n_boards : boards, 0 the base
    iron_W : (n_boards, 3, 3) soft-iron corrections; hard_iron_T : (n_boards, 3) offsets (zero if None)
    """

    def __init__(self, n_boards: int, iron_W: np.ndarray, hard_iron_T: np.ndarray | None = None) -> None:
        self.n = n_boards
        self.W = np.asarray(iron_W, dtype=float)
        if self.W.shape != (n_boards, 3, 3):
            raise ValueError(f"earth headings: expected iron corrections of shape {(n_boards, 3, 3)}, got {self.W.shape}")
        self.h = np.zeros((n_boards, 3)) if hard_iron_T is None else np.asarray(hard_iron_T, dtype=float)
        if self.h.shape != (n_boards, 3):
            raise ValueError(f"earth headings: expected hard-iron offsets of shape {(n_boards, 3)}, got {self.h.shape}")
        self._t: list[float] = []
        self._z: list[np.ndarray] = []            # exp(i (psi_b + az(B_W))) per frame, (n_boards,); 0 where unread
        self._magnitudes: list[np.ndarray] = []   # NaN where unread
        self._cache: tuple | None = None           # (frames, times, running phasor sums) for headings_at

    @property
    def frames(self) -> int:
        return len(self._t)

    @property
    def first_t_s(self) -> float:
        """The first frame's time (NaN before any)."""
        return self._t[0] if self._t else float("nan")

    @property
    def last_t_s(self) -> float:
        """The last frame's time (NaN before any)."""
        return self._t[-1] if self._t else float("nan")

    def update(self, t_s: float, q_xyzw: np.ndarray, mag_S: np.ndarray) -> None:
        """One attitude frame's quaternions and magnetometer readings (coil off)."""
        m = np.einsum("nij,nj->ni", self.W, np.asarray(mag_S, dtype=float) - self.h)
        q = np.asarray(q_xyzw, dtype=float)
        read = np.all(np.isfinite(m), axis=1) & np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
        if not np.any(read):
            return
        az, mag = np.zeros(self.n), np.full(self.n, np.nan)
        az[read], mag[read] = horizontal_azimuth_rad(q[read], m[read])   # a board unread this frame weighs nothing
        self._t.append(float(t_s))
        self._z.append(np.where(read & (mag > 0), np.exp(1j * az), 0.0))
        self._magnitudes.append(mag)

    def _sums(self) -> tuple[np.ndarray, np.ndarray]:
        """Frame times and the running sums of the phasors (frames + 1, n_boards), built once per new frame."""
        if self._cache is None or self._cache[0] != len(self._t):
            Z = np.array(self._z)
            self._cache = (len(self._t), np.array(self._t), np.vstack([np.zeros(self.n, dtype=complex), np.cumsum(Z, axis=0)]))
        return self._cache[1], self._cache[2]

    def headings_at(self, t_s) -> np.ndarray:
        """(len(t_s), n_boards) each board's psi_b + az(B_W) at each time (rad): the mean phasor of its frames within
        SMOOTHING_S / 2 of it (the nearest frame where none is; NaN where the board read nothing there)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if not self._t:
            return np.full((len(t), self.n), np.nan)
        tt, c = self._sums()
        lo = np.searchsorted(tt, t - SMOOTHING_S / 2, side="left")
        hi = np.searchsorted(tt, t + SMOOTHING_S / 2, side="right")
        near = np.clip(np.searchsorted(tt, t), 0, len(tt) - 1)
        empty = hi <= lo
        lo, hi = np.where(empty, near, lo), np.where(empty, near + 1, hi)
        mean = c[hi] - c[lo]
        return np.where(np.abs(mean) > 0, np.angle(mean), np.nan)

    def offsets_at(self, t_s) -> np.ndarray:
        """(len(t_s), n_boards) psi_b - psi_0 at each time (rad, wrapped; :meth:`headings_at`)."""
        h = self.headings_at(t_s)
        return np.angle(np.exp(1j * (h - h[:, :1])))

    def offsets_rad(self) -> np.ndarray:
        """(n_boards,) psi_i - psi_0 over the last SMOOTHING_S (their mean phasors: the value SMOOTHING_S / 2 before
        the last frame; NaN before any frame)."""
        if not self._t:
            return np.full(self.n, np.nan)
        return self.offsets_at([self._t[-1] - SMOOTHING_S / 2])[0]

    def scatter_rad(self) -> np.ndarray:
        """(n_boards,) RMS of each board's own heading about its smoothed one (its noise and its disturbances;
        inf for a board read in fewer than 2 frames)."""
        if len(self._t) < 2:
            return np.full(self.n, np.inf)
        Z = np.array(self._z)
        smooth = self.headings_at(np.array(self._t))
        read = (np.abs(Z) > 0) & np.isfinite(smooth)
        dev = np.where(read, np.angle(Z * np.exp(-1j * np.nan_to_num(smooth))), 0.0)
        n = read.sum(axis=0)
        return np.where(n >= 2, np.sqrt(np.sum(dev**2, axis=0) / np.maximum(n, 1)), np.inf)

    def usable(self) -> np.ndarray:
        """(n_boards,) whether each board's readings agree with one undisturbed Earth field (see the constants)."""
        if self.frames < 10:
            return np.zeros(self.n, dtype=bool)
        M = np.array(self._magnitudes)
        read = np.sum(np.isfinite(M), axis=0)
        with warnings.catch_warnings(), np.errstate(all="ignore"):    # a board never read: its median is NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mag = np.nanmedian(M, axis=0)
            share = np.abs(mag / np.nanmedian(mag) - 1.0)
        ok = (read >= 10) & np.isfinite(share) & (share < MAX_MAGNITUDE_SHARE) & (self.scatter_rad() < MAX_SCATTER_RAD)
        return ok & (mag > 0)


#: a board whose field has not been read for this long after the window (a lost or failing magnetometer) is no
#: longer followed: its drift since is unknown
LOST_AFTER_S = 10.0


class HeadingDrift:
    """Each board's heading drift since the window, read off the Earth field as it goes, in constant memory.

    After the window a board's origin psi_i keeps drifting with its travel. Its heading phasor
    exp(i (psi_i + az(B_W))), averaged exponentially over SMOOTHING_S from the window's last 2 s mean,
    turns by exactly that drift. Only boards whose window readings were :meth:`EarthHeadings.usable` are
    followed, and only while they are read.

    Parameters
    ----------
    earth : the window's :class:`EarthHeadings` (its iron corrections, which boards are usable, and each
        board's heading at the window's start and end)
    enabled : False follows no board (no window was read, or the boards' hard iron is unknown: a field read
        without it can pass the usability checks and still misread the heading)

    Attributes
    ----------
    window_drift_rad : (n_boards,) each board's drift over the window, from its first 2 s (where q^0 was
        captured) to its last 2 s (0 where not followed)
    measured : (n_boards,) whether a board's origin is followed from q^0's capture to its latest reading:
        its drift since the capture is ``window_drift_rad + drift_rad()``
    """

    def __init__(self, earth: EarthHeadings, *, enabled: bool = True) -> None:
        self.W, self.h, self.n = earth.W, earth.h, earth.n
        on = enabled and earth.frames > 0
        end = earth.headings_at([earth.last_t_s - SMOOTHING_S / 2])[0] if on else np.full(self.n, np.nan)
        start = earth.headings_at([earth.first_t_s + SMOOTHING_S / 2])[0] if on else np.full(self.n, np.nan)
        self.use = (earth.usable() if on else np.zeros(self.n, dtype=bool)) & np.isfinite(end) & np.isfinite(start)
        self._ref = np.where(self.use, np.exp(1j * np.nan_to_num(end)), 0.0)
        self._z = self._ref.copy()
        self.window_drift_rad = np.where(self.use, np.angle(np.exp(1j * (np.nan_to_num(end) - np.nan_to_num(start)))), 0.0)
        self._seen = np.full(self.n, earth.last_t_s if on else np.nan)   # each board's latest reading
        self.measured = self.use.copy()

    def update(self, t_s: float, q_xyzw: np.ndarray, mag_S: np.ndarray) -> None:
        """One attitude frame (coil off)."""
        if not np.any(self.use):
            return
        m = np.einsum("nij,nj->ni", self.W, np.asarray(mag_S, dtype=float) - self.h)
        q = np.asarray(q_xyzw, dtype=float)
        read = self.use & np.all(np.isfinite(m), axis=1) & np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
        if np.any(read):
            az, _ = horizontal_azimuth_rad(q[read], m[read])
            a = 1.0 - np.exp(-np.maximum(t_s - self._seen[read], 0.0) / SMOOTHING_S)
            self._z[read] += a * (np.exp(1j * az) - self._z[read])
            self._seen[read] = np.maximum(self._seen[read], t_s)
        self.measured = self.use & (t_s - self._seen < LOST_AFTER_S)

    def drift_rad(self) -> np.ndarray:
        """(n_boards,) each board's heading drift since the window's end (rad, wrapped; 0 where not followed)."""
        return np.where(self.use, np.angle(self._z * np.conj(np.where(self.use, self._ref, 1.0))), 0.0)
