"""BNO086 Game Rotation Vector, accelerometer and gyroscope models.

The Game Rotation Vector fuses accelerometer and gyroscope only, so its tilt
is referenced to gravity while its heading (rotation about world z) starts at
an arbitrary origin per board and drifts: by ``heading_drift_per_rad`` of
every radian the board turns (the paper: ~0.65 %), plus a residual gyro-bias
rate at rest. Tilt carries a slow first-order Gauss-Markov error. The
reported attitude of board b is R_GS = Rz(psi_b) R_tilt,b R_WS,b.
"""

from __future__ import annotations

import numpy as np

from tdcr.plants.robot import SensorConfig
from tdcr.plants.sim import fast_sensors
from tdcr.plants.sim.spread import BoardSpread


class GameRotationVector:
    """Heading and tilt error states of every board."""

    def __init__(self, sensors: SensorConfig, spread: BoardSpread, rng: np.random.Generator) -> None:
        self.sensors = sensors
        self.spread = spread
        self.rng = rng
        n = spread.n_boards
        self.heading_rad = spread.heading0_rad.copy()
        self.travel_rad = np.zeros(n)
        self.tilt_rad = rng.normal(0.0, sensors.tilt_noise_rad, (n, 2))

    def advance(self, dt_s: np.ndarray, omega_norm_rad_s: np.ndarray) -> None:
        """Accumulate each board's heading drift over its own dt (n_boards,) at its true angular speed (n_boards,)."""
        dt = np.maximum(np.broadcast_to(np.asarray(dt_s, dtype=float), self.heading_rad.shape), 0.0)
        step = omega_norm_rad_s * dt
        self.travel_rad += step
        self.heading_rad += self.spread.drift_per_rad * step + self.spread.rest_drift_rad_s * dt
        a = np.exp(-dt / self.sensors.tilt_noise_tau_s)[:, None]
        self.tilt_rad = a * self.tilt_rad + np.sqrt(1 - a * a) * self.rng.normal(0.0, self.sensors.tilt_noise_rad, self.tilt_rad.shape)

    def report(self, q_WS: np.ndarray) -> np.ndarray:
        """q_GS of every board, xyzw (n_boards, 4), given their true attitudes q_WS (n_boards, 4)."""
        return fast_sensors.game_rotation_report(self.heading_rad, self.tilt_rad, np.ascontiguousarray(q_WS))
