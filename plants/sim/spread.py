"""Per-board manufacturing spread, drawn once per simulated robot from its seed.

Coil centre and tilt on its board, magnetometer chip offset, board mounting
tilt and yaw, hard- and soft-iron distortion, accelerometer and gyro biases,
per-board heading drift rate and sign. Everything here is fixed for the life
of one physical robot, except the Game Rotation Vector heading origins: they
are set at each power-up, so a plant draws them from its session's seed
(``session_rng``). What changes sample to sample lives in the sensor models.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.robot import RobotConfig


@dataclass(frozen=True)
class BoardSpread:
    """Arrays over boards, each (n_boards, ...)."""

    R_BS: Rotation            # board S mounted on body B (tilt and assembly yaw)
    coil_offset_S: np.ndarray  # (n_boards, 3) m, coil centre on the board
    R_SC: Rotation            # coil tilt on its board
    mag_offset_S: np.ndarray   # (n_boards, 3) m, magnetometer chip position on the board
    hard_iron_T: np.ndarray    # (n_boards, 3)
    soft_iron: np.ndarray      # (n_boards, 3, 3) measured = soft_iron @ true
    accel_bias_S: np.ndarray   # (n_boards, 3) m/s^2
    gyro_bias_S: np.ndarray    # (n_boards, 3) rad/s
    heading0_rad: np.ndarray   # (n_boards,) initial Game Rotation Vector heading origin
    drift_per_rad: np.ndarray  # (n_boards,) signed heading drift per rad of travel
    rest_drift_rad_s: np.ndarray  # (n_boards,) signed heading drift at rest

    @property
    def n_boards(self) -> int:
        return len(self.heading0_rad)


def _small_rotations(rng: np.random.Generator, n: int, tilt_std: float, yaw_std: float) -> Rotation:
    rv = np.column_stack([rng.normal(0, tilt_std, n), rng.normal(0, tilt_std, n), rng.normal(0, yaw_std, n)])
    return Rotation.from_rotvec(rv)


def robot_spread_seed(robot_seed: int) -> np.random.SeedSequence:
    """The seed of one physical robot's spread (the one place this formula lives)."""
    return np.random.SeedSequence([int(robot_seed), 1])


def robot_spread(config: RobotConfig, robot_seed: int, session_rng: np.random.Generator | None = None) -> BoardSpread:
    """The spread of simulated robot ``robot_seed`` (its heading origins from ``session_rng`` when given)."""
    return sample_spread(config, np.random.default_rng(robot_spread_seed(robot_seed)), session_rng)


def sample_spread(config: RobotConfig, rng: np.random.Generator,
                  session_rng: np.random.Generator | None = None) -> BoardSpread:
    """Draw one robot's spread; switches in ``config.realism`` zero their part.

    The base board (0) is the reference: its mounting is exact by definition.
    The heading origins come from ``session_rng`` (one power-up) when given, else from ``rng``.
    """
    n = config.n_boards
    s, real = config.sensors, config.realism
    manuf = real.manufacturing_spread
    R_BS = _small_rotations(rng, n, real.board_tilt_std_rad if manuf else 0.0, s.assembly_yaw_rad)
    rv = R_BS.as_rotvec()
    rv[0] = 0.0
    R_BS = Rotation.from_rotvec(rv)
    coil_offset = rng.normal(0, real.coil_offset_std_m, (n, 3)) * manuf
    R_SC = _small_rotations(rng, n, real.coil_tilt_std_rad if manuf else 0.0, 0.0)
    mag_offset = np.asarray(config.mag_chip_offset_m) + rng.normal(0, real.mag_offset_std_m, (n, 3)) * manuf
    hard = rng.normal(0, s.hard_iron_T, (n, 3))
    A = rng.normal(0, s.soft_iron, (n, 3, 3))
    soft = np.eye(3) + 0.5 * (A + np.swapaxes(A, 1, 2))
    accel_bias = rng.normal(0, s.accel_bias_m_s2, (n, 3))
    gyro_bias = rng.normal(0, s.gyro_bias_rad_s, (n, 3))
    power_up = rng if session_rng is None else session_rng
    world_heading = power_up.uniform(-np.pi, np.pi)
    if real.independent_headings:
        heading0 = power_up.uniform(-np.pi, np.pi, n)
    else:
        heading0 = np.full(n, world_heading)
    signs = rng.choice([-1.0, 1.0], n)
    drift = signs * s.heading_drift_per_rad * rng.uniform(0.7, 1.3, n)
    rest = rng.normal(0, real.rest_heading_drift_rad_s, n) if real.rest_heading_drift else np.zeros(n)
    return BoardSpread(R_BS, coil_offset, R_SC, mag_offset, hard, soft, accel_bias, gyro_bias,
                       heading0, drift, rest)
