"""The simulated training rig of the joint model (paper, Joint Model and Training).

A fixed, levelled proximal board with the coil and a distal board on one
joint, driven to stationary targets on a spherical cap:
cos(lambda) ~ U[cos lambda_max, 1], theta ~ U[-pi, pi), spread over
equal-solid-angle Fibonacci cells with per-cell quotas. At each target, 2-3
pulses give six coil-on magnetometer samples, with coil-off samples before
and after; the stationary accelerometer gives the label. Each session
re-places the rig (another heading in the Earth field, another ambient drift).

The rig's boards are calibrated (their soft iron is the identity; hard iron
cancels in dB). It returns raw samples; ``estimation.joint_data`` turns them
into (dB, label) pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.coil import FastCoilField, fast_field_for, pulse_current_A


def fibonacci_cap_cells(n_cells: int, lambda_max_rad: float) -> np.ndarray:
    """Centres of n equal-solid-angle cells on the cap colatitude <= lambda_max, (n, 3) (about -z)."""
    k = np.arange(n_cells) + 0.5
    cos_lam = 1.0 - (1.0 - np.cos(lambda_max_rad)) * k / n_cells
    theta = np.pi * (1 + 5**0.5) * k
    s = np.sqrt(1 - cos_lam**2)
    return np.column_stack([s * np.cos(theta), s * np.sin(theta), -cos_lam])


def sample_cap(n_poses: int, lambda_max_rad: float, rng: np.random.Generator, *, per_cell: int = 8) -> np.ndarray:
    """Directions u (n, 3) about -z with cos(lambda) ~ U[cos lambda_max, 1], theta ~ U[-pi, pi),
    accepted into Fibonacci cells until each holds its quota."""
    n_cells = max(1, n_poses // per_cell)
    cells = fibonacci_cap_cells(n_cells, lambda_max_rad)
    quota = np.full(n_cells, n_poses // n_cells)
    quota[: n_poses - quota.sum()] += 1
    out: list[np.ndarray] = []
    while sum(len(o) for o in out) < n_poses:
        m = 4 * n_poses
        cos_lam = rng.uniform(np.cos(lambda_max_rad), 1.0, m)
        theta = rng.uniform(-np.pi, np.pi, m)
        s = np.sqrt(1 - cos_lam**2)
        u = np.column_stack([s * np.cos(theta), s * np.sin(theta), -cos_lam])
        cell = np.argmax(u @ cells.T, axis=1)
        for c in np.unique(cell):
            take = u[cell == c][: quota[c]]
            quota[c] -= len(take)
            out.append(take)
    return np.vstack(out)[:n_poses]


def hinge_angles(u: np.ndarray) -> np.ndarray:
    """The sim joint's (x, y) hinge angles that point the child along u: u = Rx(a) Ry(b) e, (n, 2)."""
    return np.column_stack([np.arctan2(u[:, 1], -u[:, 2]), np.arcsin(np.clip(-u[:, 0], -1, 1))])


@dataclass(frozen=True)
class RigSamples:
    """Raw rig data, per pose i (arrays over poses first)."""

    session: np.ndarray     # (n,) session index
    u_true: np.ndarray      # (n, 3) child direction in the parent frame (for checks only)
    t_on_s: np.ndarray      # (n, 6) coil-on sample times
    m_on_T: np.ndarray      # (n, 6, 3) coil-on readings, child board frame
    t_off_s: np.ndarray     # (n, 4) coil-off sample times around the pulses
    m_off_T: np.ndarray     # (n, 4, 3)
    accel_m_s2: np.ndarray  # (n, 3) mean stationary specific force, child frame


def collect(config: RobotConfig, n_poses: int, n_sessions: int, seed: int, *,
            lambda_max_rad: float | None = None, coil_field: FastCoilField | None = None) -> RigSamples:
    """Simulate ``n_poses`` stationary targets spread over ``n_sessions`` sessions."""
    if n_poses < n_sessions or n_sessions < 1:
        raise ValueError(f"rig: expected at least one pose per session and one session, got {n_poses} poses, {n_sessions} sessions")
    rng = np.random.default_rng(seed)
    lam = config.bend_limit_rad - np.radians(2.0) if lambda_max_rad is None else lambda_max_rad
    field = coil_field or fast_field_for(config)
    current = pulse_current_A(config, field)
    s, real = config.sensors, config.realism
    u = sample_cap(n_poses, lam, rng)
    u = u[rng.permutation(n_poses)]   # sample_cap returns them cell by cell (by colatitude): every session spans the cap
    session = np.sort(rng.integers(0, n_sessions, n_poses))
    session[:n_sessions] = np.arange(n_sessions)
    session.sort()
    # the rig's own boards: coil placement on the proximal board, the distal board's chip and mounting
    coil_offset = rng.normal(0, real.coil_offset_std_m, 3) * real.manufacturing_spread
    R_PC = Rotation.from_rotvec(np.r_[rng.normal(0, real.coil_tilt_std_rad, 2) * real.manufacturing_spread, 0.0])
    mag_offset = np.asarray(config.mag_chip_offset_m) + rng.normal(0, real.mag_offset_std_m, 3) * real.manufacturing_spread
    R_mount = Rotation.from_rotvec(np.r_[rng.normal(0, real.board_tilt_std_rad, 2), rng.normal(0, s.assembly_yaw_rad)])
    accel_bias = rng.normal(0, s.accel_bias_m_s2, 3)
    earth = s.earth_field_T * np.array([np.cos(s.earth_inclination_rad), 0.0, -np.sin(s.earth_inclination_rad)])
    heading = rng.uniform(-np.pi, np.pi, n_sessions)
    drift = rng.normal(0, 1e-6, (n_sessions, 3))  # T/s of ambient drift while a pose is held

    a_b = hinge_angles(u)
    R_joint = Rotation.from_euler("XY", a_b)  # intrinsic: Rx(a) then Ry(b), as the sim's hinges
    R_PS = R_joint * R_mount
    pivot_P = np.array([0.0, 0.0, -(config.electronics_offset_m + config.pivot_to_next_m)])
    p_mag_P = pivot_P + R_joint.apply([0.0, 0.0, -config.board_below_pivot_m]) + R_PS.apply(mag_offset)
    p_C = R_PC.inv().apply(p_mag_P - coil_offset)
    B_coil_S = R_PS.inv().apply(R_PC.apply(current * field.field_C(p_C)))           # (n, 3)
    ambient_P = Rotation.from_euler("z", heading[session][:, None]).apply(earth)      # levelled rig
    ambient_S = R_PS.inv().apply(ambient_P)
    d_S = R_PS.inv().apply(drift[session])

    t_on = np.array([0.014, 0.025, 0.036, 0.314, 0.325, 0.336])                       # two pulses, three samples each
    t_off = np.array([-0.20, -0.10, 0.45, 0.55])
    lsb = s.mag_lsb_T

    def read(t: np.ndarray, coil_on: bool) -> np.ndarray:
        m = ambient_S[:, None, :] + d_S[:, None, :] * t[None, :, None]
        if coil_on:
            m = m + B_coil_S[:, None, :]
        m = m + rng.normal(0, s.mag_noise_T, m.shape)
        return np.round(m / lsb) * lsb if lsb > 0 else m

    m_on, m_off = read(t_on, True), read(t_off, False)
    g_S = R_PS.inv().apply([0.0, 0.0, 9.81])
    accel = g_S + accel_bias + rng.normal(0, s.accel_noise_m_s2 / np.sqrt(50), (n_poses, 3))
    return RigSamples(session, u, np.tile(t_on, (n_poses, 1)), m_on, np.tile(t_off, (n_poses, 1)), m_off, accel)
