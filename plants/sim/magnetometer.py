"""Magnetometer conversions: timing, blending across coil switches, iron, noise, bits.

Each board's magnetometer converts at ``mag_rate_hz`` with its own phase; a
read returns the latest finished conversion, so two reads inside one period
return the same bits and a new conversion changes them. A conversion averages
the field over its last ``mag_integration_s``; one that straddles a coil
switch holds a blend, which is why the estimator waits for settling.
Measured = soft_iron @ true + hard_iron + noise, quantized to the LSB.
"""

from __future__ import annotations

import numpy as np

from tdcr.plants.robot import SensorConfig
from tdcr.plants.sim import fast_sensors
from tdcr.plants.sim.spread import BoardSpread

def coil_fraction(t_end_s: float, window_s: float, on_s: float, off_s: float) -> float:
    """Fraction of the window [t_end - window, t_end] during which the coil was on [on, off)."""
    if window_s <= 0:
        return 1.0 if on_s <= t_end_s < off_s else 0.0
    lo, hi = t_end_s - window_s, t_end_s
    return max(0.0, min(hi, off_s) - max(lo, on_s)) / window_s


class MagnetometerBank:
    """Conversion state of every board's magnetometer."""

    def __init__(self, sensors: SensorConfig, spread: BoardSpread, rng: np.random.Generator) -> None:
        self.sensors = sensors
        self.spread = spread
        self.rng = rng
        n = spread.n_boards
        self.period_s = 1.0 / sensors.mag_rate_hz
        self.phase_s = rng.uniform(0.0, self.period_s, n)
        self.conversion = np.full(n, -1, dtype=np.int64)
        self.value_T = np.zeros((n, 3))
        # the latest coil pulse: (coil, t_on, t_off); t_off = inf while on
        self.pulse: tuple[int, float, float] = (-1, -np.inf, -np.inf)

    def coil_on(self, coil: int, t_s: float) -> None:
        self.pulse = (coil, t_s, np.inf)

    def coil_off(self, t_s: float) -> None:
        coil, t_on, _ = self.pulse
        self.pulse = (coil, t_on, t_s)

    def latch(self, boards: np.ndarray, t_s: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which of ``boards`` (read at ``t_s``, one time or one per board) finished a new conversion since their last read, and when.

        Returns the fresh boards (m,) and their conversion end times (m,); their
        values must then be supplied with :meth:`fill` before they are read.
        """
        boards = np.asarray(boards, dtype=np.int64)
        k = np.floor((t_s - self.phase_s[boards]) / self.period_s).astype(np.int64)
        new = k != self.conversion[boards]
        fresh = boards[new]
        self.conversion[fresh] = k[new]
        return fresh, self.phase_s[fresh] + k[new] * self.period_s

    def coil_fractions(self, t_conv_s: np.ndarray) -> np.ndarray:
        """Coil-on fraction of each conversion window ending at ``t_conv_s`` (m,)."""
        _, t_on, t_off = self.pulse
        w = self.sensors.mag_integration_s
        t = np.asarray(t_conv_s, dtype=float)
        if w <= 0:
            return ((t >= t_on) & (t < t_off)).astype(float)
        return np.maximum(0.0, np.minimum(t, t_off) - np.maximum(t - w, t_on)) / w

    def measure(self, boards: np.ndarray, true_S: np.ndarray) -> np.ndarray:
        """The bits of conversions of ``boards`` (m,) of the true field at each (m, 3) T: iron, noise, LSB."""
        s = self.spread
        noise = self.rng.normal(0.0, self.sensors.mag_noise_T, true_S.shape)
        return fast_sensors.magnetometer_bits(s.soft_iron[boards], s.hard_iron_T[boards], np.ascontiguousarray(true_S),
                                              noise, self.sensors.mag_lsb_T)

    def fill(self, boards: np.ndarray, true_S: np.ndarray) -> None:
        """Store the conversions of ``boards`` from the true field at each (m, 3) T."""
        if len(boards):
            self.value_T[boards] = self.measure(boards, true_S)

    def values(self, boards: np.ndarray) -> np.ndarray:
        """The latest conversion of each board, (k, 3) T."""
        return self.value_T[np.asarray(boards, dtype=np.int64)].copy()
