"""A robot built unlike the simulator's own, emitting our records: the calibration's test against data we did not make.

No MuJoCo, no shared code with ``plants/sim`` beyond the coil's design (``plants/coil.py``, the paper's
trace) and the record types. What differs from our simulator, as a review found on another program's
recordings:

* joints are no-twist swings (one rotation about an axis perpendicular to the parent's), not hinge pairs;
* each board's Game Rotation Vector has its own heading origin (spread ``heading_spread_deg`` per board),
  and it drifts by ``drift_share`` of the board's accumulated angular travel with its own sign, plus a
  residual yaw of ``rest_yaw_deg_per_min`` with its own sign, so the drifts never cancel;
* every board is mounted off by ``mount_yaw_deg`` in yaw and ``mount_tilt_deg`` in tilt;
* the window bends the chain to ``bend_deg`` per joint in eight directions, 5 s each, after ``still_s``;
* ``stray_T``: a field turning in the world at the first boards (servo magnets beside the base), which
  their magnetometers read between pulses;
* the bus: a 60 ms attitude sweep, postponed while a coil pulses; every 0.3 s one coil pulses for 40 ms
  (coils 0..N-1 in turn), its receiver read in four rounds at 5, 15, 25 and 35 ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.coil import reference_field_C
from tdcr.plants.measurements import AttitudeFrame, MagRound
from tdcr.plants.robot import RobotConfig

G = 9.81


@dataclass
class ForeignRobot:
    config: RobotConfig
    seed: int = 0
    heading_spread_deg: float = 3.0
    drift_share: float = 0.0065
    rest_yaw_deg_per_min: float = 0.3
    mount_yaw_deg: float = 3.0
    mount_tilt_deg: float = 1.0
    bend_deg: float = 20.0
    still_s: float = 3.0
    stroke_s: float = 5.0
    mag_noise_T: float = 0.6e-6
    frame_s: float = 0.060
    pair_s: float = 0.300
    #: a field turning in the world at 0.5 Hz at these boards (servo magnets beside the base), T per board
    stray_T: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        n = self.config.n_boards
        self.psi0 = np.radians(self.heading_spread_deg) * rng.standard_normal(n) + rng.uniform(-np.pi, np.pi)
        self.drift_sign = rng.choice([-1.0, 1.0], n)
        self.rest_sign = rng.choice([-1.0, 1.0], n)
        tilt_dir = rng.uniform(-np.pi, np.pi, n)
        yaw = np.radians(self.mount_yaw_deg) * rng.choice([-1.0, 1.0], n)
        tilt = np.radians(self.mount_tilt_deg) * np.column_stack([np.cos(tilt_dir), np.sin(tilt_dir), np.zeros(n)])
        self.R_BS = Rotation.from_rotvec(tilt) * Rotation.from_rotvec(yaw[:, None] * np.array([0.0, 0.0, 1.0]))
        self.R_BS = Rotation.from_rotvec(np.vstack([np.zeros(3), self.R_BS.as_rotvec()[1:]]))  # the base board exact
        self.rng = rng
        s = self.config.sensors
        self.earth_W = s.earth_field_T * np.array([np.cos(s.earth_inclination_rad), 0.0, -np.sin(s.earth_inclination_rad)])
        # the pulse current that gives ~100 uT at the straight neighbour
        self.current_A = 1.0
        rest = self._coil_field_S(0, self.bodies(0.0))
        self.current_A = self.config.coil.neighbour_field_T / np.linalg.norm(rest)

    @property
    def seconds(self) -> float:
        return self.still_s + 8 * self.stroke_s

    # --- kinematics -----------------------------------------------------------
    def bends_rotvec(self, t_s: float) -> np.ndarray:
        """(N, 3) each joint's swing (rotation vector, perpendicular to z in its parent's frame)."""
        n = self.config.n_modules
        tau = t_s - self.still_s
        k = int(np.floor(tau / self.stroke_s))
        if tau < 0 or k >= 8:
            return np.zeros((n, 3))
        phase = (tau - k * self.stroke_s) / self.stroke_s
        amp = np.radians(self.bend_deg) * np.sin(np.pi * phase) ** 2
        az = k * np.pi / 4
        axis = np.array([-np.sin(az), np.cos(az), 0.0])  # a swing toward azimuth az
        return np.tile(amp * axis, (n, 1))

    def bodies(self, t_s: float) -> tuple[Rotation, np.ndarray]:
        """Body attitudes R_WB (N + 1) and pivots p_0..p_N (N + 1, 3) at t."""
        rv = self.bends_rotvec(t_s)
        R = [Rotation.identity()]
        p = [np.zeros(3)]
        for j in range(self.config.n_modules):
            R.append(R[-1] * Rotation.from_rotvec(rv[j]))
            p.append(p[-1] + R[-1].apply([0.0, 0.0, -self.config.pivot_spacing_m]))
        return Rotation.concatenate(R), np.array(p)

    def board_poses(self, state) -> tuple[Rotation, np.ndarray]:
        """Board attitudes R_WS (n_boards) and positions (n_boards, 3): board 0 19 mm above p_0, board i 10 mm
        below p_{i-1} on body i."""
        R_WB, p = state
        c = self.config
        R_WS = R_WB * self.R_BS
        pos = np.vstack([[0.0, 0.0, c.electronics_offset_m + c.pivot_to_next_m]] +
                        [p[i - 1] + R_WB[i].apply([0.0, 0.0, -c.pivot_radius_m]) for i in range(1, c.n_boards)])
        return R_WS, pos

    def _coil_field_S(self, coil: int, state) -> np.ndarray:
        """The field of ``coil``'s pulse at its receiver's magnetometer, in the receiver's sensor frame."""
        R_WS, pos = self.board_poses(state)
        chip = np.asarray(self.config.mag_chip_offset_m)
        r = coil + 1
        p_mag = pos[r] + R_WS[r].apply(chip)
        p_C = R_WS[coil].inv().apply(p_mag - pos[coil])   # the coil in its board's plane
        B_W = R_WS[coil].apply(self.current_A * reference_field_C(p_C[None, :], self.config.coil)[0])
        return R_WS[r].inv().apply(B_W)

    # --- the stream -----------------------------------------------------------
    def records(self) -> list:
        c = self.config
        n = c.n_boards
        psi = self.psi0.copy()
        last_R = None
        out = []
        t, next_pair, coil = 0.0, 0.1, 0
        dt = 0.005
        frame_next = self.frame_s
        rounds: list[float] = []
        while t < self.seconds:
            state = self.bodies(t)
            R_WS, _ = self.board_poses(state)
            if last_R is not None:
                omega = (last_R.inv() * R_WS).magnitude() / dt
                psi += self.drift_sign * self.drift_share * omega * dt
                psi += self.rest_sign * np.radians(self.rest_yaw_deg_per_min) / 60.0 * dt
            else:
                omega = np.zeros(n)
            last_R = R_WS
            earth_S = R_WS.inv().apply(self.earth_W)
            in_burst = bool(rounds) or (t - (next_pair - self.pair_s) < 0.040 and t >= next_pair - self.pair_s)
            if t >= frame_next - 1e-9 and not in_burst:  # the master sweeps the attitudes between bursts only
                q = (Rotation.from_rotvec(psi[:, None] * np.array([0.0, 0.0, 1.0])) * R_WS).as_quat()
                accel = R_WS.inv().apply([0.0, 0.0, G])
                gyro = np.tile(omega[:, None], (1, 3)) / np.sqrt(3.0)
                mag = earth_S + self.rng.normal(0.0, self.mag_noise_T, (n, 3))
                for b, amp in enumerate(self.stray_T):
                    stray_W = amp * np.array([np.cos(np.pi * t), np.sin(np.pi * t), 0.0])
                    mag[b] += R_WS[b].inv().apply(stray_W)
                out.append(AttitudeFrame(t, np.full(n, t), q, accel, gyro, mag))
                frame_next += self.frame_s
            if t >= next_pair - 1e-9:
                rounds = [t + d for d in (0.005, 0.015, 0.025, 0.035)]
                pulse_coil = coil
                coil = (coil + 1) % (n - 1)
                next_pair += self.pair_s
            if rounds and t >= rounds[0] - 1e-9:
                rounds.pop(0)
                boards = np.array([b for b in range(n) if b != pulse_coil])
                m = earth_S[boards] + self.rng.normal(0.0, self.mag_noise_T, (len(boards), 3))
                m[boards == pulse_coil + 1] += self._coil_field_S(pulse_coil, state)
                out.append(MagRound(t, pulse_coil, boards, m))
            t = round(t + dt, 9)
        self.final_psi = psi.copy()   # each board's heading origin where the stream ended
        return out
