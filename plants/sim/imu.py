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

from plants.robot import SensorConfig
from plants.sim.spread import BoardSpread


def rot_z(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def small_rotation(rx: float, ry: float) -> np.ndarray:
    """Rotation matrix of the rotation vector (rx, ry, 0) (exact Rodrigues)."""
    theta = np.hypot(rx, ry)
    if theta < 1e-12:
        return np.eye(3)
    k = np.array([rx, ry, 0.0]) / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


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

    def advance(self, dt_s: float, omega_norm_rad_s: np.ndarray) -> None:
        """Accumulate heading drift over dt from each board's true angular speed (n_boards,)."""
        if dt_s <= 0:
            return
        step = omega_norm_rad_s * dt_s
        self.travel_rad += step
        self.heading_rad += self.spread.drift_per_rad * step + self.spread.rest_drift_rad_s * dt_s
        a = np.exp(-dt_s / self.sensors.tilt_noise_tau_s)
        self.tilt_rad = a * self.tilt_rad + np.sqrt(1 - a * a) * self.rng.normal(0.0, self.sensors.tilt_noise_rad, self.tilt_rad.shape)

    def report_matrix(self, board: int, R_WS: np.ndarray) -> np.ndarray:
        """R_GS of one board given its true attitude R_WS (3, 3)."""
        return rot_z(self.heading_rad[board]) @ small_rotation(*self.tilt_rad[board]) @ R_WS
