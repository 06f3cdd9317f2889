"""Iron calibration sessions: the boards turned by hand through many attitudes in the Earth field, coils off.

Two forms:

* :func:`rotation_samples`: raw readings of one board at uniformly random attitudes (unit tests).
* :class:`IronSession`: the session as a recording holds it (``tdcr simulate --scenario iron-session``).
  A hand holds the assembled stack of boards (one module pitch apart, straight) and turns it,
  mostly about the wrist and less in tilt, so the sphere of field directions is covered unevenly;
  a steel object on the bench (an induced dipole) adds a stray field that changes as the hand
  moves the stack near it. The stream is ordinary attitude frames on the bus's sweep timing:
  Game Rotation Vector, accelerometer, gyroscope and magnetometer of every board.

The readings are what each magnetometer reports: soft @ R_WS^T B_W + hard + noise, quantized.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.measurements import AttitudeFrame, Record
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.spread import BoardSpread, robot_spread

#: mu_0 / (4 pi), T m / A
MU0_4PI = 1e-7
#: the hand: peak angular speeds about the wrist (stack axis) and the two tilt axes, rad/s
HAND_RATE_RAD_S = (1.6, 1.1, 0.8)
#: the hand's slow wander in position, m (peak), and the stack's mean position's distance from the steel
HAND_WANDER_M = 0.06
#: a steel bench frame magnetized by the Earth field: an induced dipole (estimate: ~0.3 A m^2 for a
#: metre of steel tube), 50 cm from the stack's mean position
STRAY_MOMENT_A_M2 = 0.3
STRAY_DISTANCE_M = 0.5
GRAVITY_M_S2 = 9.81


def earth_field_W(config: RobotConfig) -> np.ndarray:
    """The Earth field in the world frame (magnetic north along +x), T."""
    s = config.sensors
    return s.earth_field_T * np.array([np.cos(s.earth_inclination_rad), 0.0, -np.sin(s.earth_inclination_rad)])


def rotation_samples(config: RobotConfig, spread: BoardSpread, board: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) raw readings of ``board`` at n uniformly random attitudes, T (no stray field)."""
    if not 0 <= board < spread.n_boards:
        raise ValueError(f"iron rig: expected a board in 0..{spread.n_boards - 1}, got {board}")
    s = config.sensors
    B_S = Rotation.random(n, random_state=rng).inv().apply(earth_field_W(config))
    m = B_S @ spread.soft_iron[board].T + spread.hard_iron_T[board] + rng.normal(0, s.mag_noise_T, (n, 3))
    return np.round(m / s.mag_lsb_T) * s.mag_lsb_T if s.mag_lsb_T > 0 else m


def dipole_field_T(moment_A_m2: np.ndarray, r_m: np.ndarray) -> np.ndarray:
    """Field (k, 3) of a point dipole ``moment_A_m2`` (3,) at offsets ``r_m`` (k, 3) from it."""
    d = np.linalg.norm(r_m, axis=1, keepdims=True)
    rhat = r_m / d
    return MU0_4PI * (3 * rhat * (rhat @ moment_A_m2)[:, None] - moment_A_m2) / d**3


class IronSession:
    """The hand-turned iron session of simulated robot ``robot_seed`` (see the module docstring).

    Parameters
    ----------
    config : the robot
    seed : the hand's path, the noise and the boards' power-up
    robot_seed : which simulated robot (its boards' iron, as in every other session of that robot)
    stray : the steel object's field on or off
    hand_rate_rad_s : peak angular speed about the stack axis and the two tilt axes
    """

    def __init__(self, config: RobotConfig, *, seed: int = 0, robot_seed: int | None = None, stray: bool = True,
                 hand_rate_rad_s: tuple[float, float, float] = HAND_RATE_RAD_S) -> None:
        self.config = config
        root = np.random.SeedSequence([seed, 7])
        path_seed, noise_seed, power_up_seed = root.spawn(3)
        self.spread = robot_spread(config, seed if robot_seed is None else robot_seed,
                                   np.random.default_rng(power_up_seed))
        self.rng = np.random.default_rng(noise_seed)
        path = np.random.default_rng(path_seed)
        n = config.n_boards
        # the hand's rates: a few sines per axis, incommensurate, random phases
        self._freq = path.uniform(0.08, 0.45, (3, 3))
        self._phase = path.uniform(-np.pi, np.pi, (3, 3))
        self._rate = np.asarray(hand_rate_rad_s, dtype=float)
        self._wander_freq = path.uniform(0.03, 0.1, 3)
        self._wander_phase = path.uniform(-np.pi, np.pi, 3)
        self._R_hand = Rotation.from_rotvec(path.normal(0.0, 0.3, 3))
        azimuth = path.uniform(-np.pi, np.pi)
        self._stray_at_W = STRAY_DISTANCE_M * np.array([np.cos(azimuth), np.sin(azimuth), -0.3])
        earth = earth_field_W(config)
        self._stray_moment = (STRAY_MOMENT_A_M2 * earth / np.linalg.norm(earth)) if stray else np.zeros(3)
        self._earth_W = earth
        # boards one module pitch apart along the held stack, board 0 at the hand
        self._board_B = np.column_stack([np.zeros(n), np.zeros(n), -config.pivot_spacing_m * np.arange(n)])
        self._R_BS = self.spread.R_BS
        bus = config.bus
        self._block_s = bus.block_s + bus.block_gap_s
        self._sweep_s = n * self._block_s
        self._heading = self.spread.heading0_rad.copy()
        self.time_s = 0.0
        self._last_mag = np.zeros((n, 3))

    def _hand_rate(self, t_s: float) -> np.ndarray:
        """The hand's angular velocity in its own frame (3,), rad/s."""
        s = np.sin(2 * np.pi * self._freq * t_s + self._phase)  # (3 axes, 3 sines)
        return self._rate * s.mean(axis=1) * np.sqrt(3.0)

    def _hand_position_W(self, t_s: float) -> np.ndarray:
        return HAND_WANDER_M * np.sin(2 * np.pi * self._wander_freq * t_s + self._wander_phase)

    def next_frame(self) -> list[Record]:
        """One sweep of every board's attitude block (the hand's turn integrated block by block)."""
        cfg, sens, sp = self.config, self.config.sensors, self.spread
        n = cfg.n_boards
        t_blocks = self.time_s + self._block_s * (np.arange(n) + 1)
        t_mid = t_blocks - self._block_s / 2
        steps = Rotation.from_rotvec(np.array([self._hand_rate(t) for t in t_mid]) * self._block_s)
        turns = []
        R = self._R_hand
        for b in range(n):
            R = R * steps[b]
            turns.append(R)
        self._R_hand = R
        R_hand = Rotation.concatenate(turns)                          # the hand at each block
        omega_B = np.array([self._hand_rate(t) for t in t_blocks])    # (n, 3) in the hand's frame
        R_WS = R_hand * self._R_BS
        p_W = np.array([self._hand_position_W(t) for t in t_blocks]) + R_hand.apply(self._board_B)
        B_W = self._earth_W + dipole_field_T(self._stray_moment, p_W - self._stray_at_W)
        B_S = R_WS.inv().apply(B_W)
        mag = np.einsum("bij,bj->bi", sp.soft_iron, B_S) + sp.hard_iron_T + self.rng.normal(0.0, sens.mag_noise_T, (n, 3))
        accel = R_WS.inv().apply([0.0, 0.0, GRAVITY_M_S2]) + sp.accel_bias_S + self.rng.normal(0, sens.accel_noise_m_s2, (n, 3))
        gyro = self._R_BS.inv().apply(omega_B) + sp.gyro_bias_S + self.rng.normal(0, sens.gyro_noise_rad_s, (n, 3))
        # each Game Rotation Vector's heading origin drifts with its board's travel
        self._heading += sp.drift_per_rad * np.linalg.norm(omega_B, axis=1) * self._sweep_s
        quats = (Rotation.from_rotvec(self._heading[:, None] * np.array([0.0, 0.0, 1.0])) * R_WS).as_quat()
        if sens.mag_lsb_T > 0:
            mag = np.round(mag / sens.mag_lsb_T) * sens.mag_lsb_T
        self.time_s = float(t_blocks[-1])
        return [AttitudeFrame(self.time_s, t_blocks, quats, accel, gyro, mag)]

