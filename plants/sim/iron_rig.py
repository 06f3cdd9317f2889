"""Iron calibration data: each board turned by hand through many attitudes in the Earth field.

The readings are what the board's magnetometer reports, coil off, servos far
away: soft @ R_WS^T B_earth + hard + noise, quantized.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.spread import BoardSpread


def rotation_samples(config: RobotConfig, spread: BoardSpread, board: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) raw readings of ``board`` at n random attitudes, T."""
    if not 0 <= board < spread.n_boards:
        raise ValueError(f"iron rig: expected a board in 0..{spread.n_boards - 1}, got {board}")
    s = config.sensors
    earth = s.earth_field_T * np.array([np.cos(s.earth_inclination_rad), 0.0, -np.sin(s.earth_inclination_rad)])
    B_S = Rotation.random(n, random_state=rng).inv().apply(earth)
    m = B_S @ spread.soft_iron[board].T + spread.hard_iron_T[board] + rng.normal(0, s.mag_noise_T, (n, 3))
    return np.round(m / s.mag_lsb_T) * s.mag_lsb_T if s.mag_lsb_T > 0 else m
