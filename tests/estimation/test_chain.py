"""eq:directions (quaternion part), eq:backbone and eq:height against closed forms."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr.estimation.chain import (E_AXIS, backbone_points, joint_twists_rad, mean_rotation, quaternion_directions,
                                  relative_rotations, tip_height_m)

L = 0.029


def constant_curvature_directions(n: int, delta_rad: float, azimuth_rad: float = 0.0) -> np.ndarray:
    """Joint i bent by i * delta in the plane at azimuth: a circular-arc backbone."""
    i = np.arange(1, n + 1)
    return np.column_stack([np.sin(i * delta_rad) * np.cos(azimuth_rad), np.sin(i * delta_rad) * np.sin(azimuth_rad),
                            -np.cos(i * delta_rad)])


@pytest.mark.parametrize("delta_deg", [0.0, 3.0, 10.0, 25.0])
def test_constant_curvature_backbone_lies_on_its_circle(delta_deg):
    n, d = 9, np.radians(delta_deg)
    p = backbone_points(constant_curvature_directions(n, d, 0.7), L)
    assert p.shape == (n + 1, 3) and np.all(p[0] == 0)
    np.testing.assert_allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), L)
    if d > 0:
        # consecutive chords of equal length turning by delta: all points on one circle
        radius = L / (2 * np.sin(d / 2))
        planar = np.column_stack([p[:, 0] / np.cos(0.7), p[:, 2]])  # the bending plane's coordinates
        centre = np.array([radius * np.cos(d / 2), radius * np.sin(d / 2)]) * np.array([1.0, -1.0])
        # the first chord points straight down-ish; fit the centre instead of deriving it
        A = np.column_stack([2 * planar, np.ones(len(planar))])
        sol, *_ = np.linalg.lstsq(A, np.sum(planar**2, axis=1), rcond=None)
        r_fit = np.sqrt(sol[2] + sol[0] ** 2 + sol[1] ** 2)
        assert r_fit == pytest.approx(radius, rel=1e-9)
        del centre
    h = tip_height_m(constant_curvature_directions(n, d), L)
    assert h == pytest.approx(L * np.sum(1 - np.cos(np.arange(1, n + 1) * d)), abs=1e-15)
    assert h == pytest.approx(p[-1, 2] + n * L, abs=1e-12)  # the height is the tip's z above -N L


def test_relative_rotations_round_trip_and_heading_invariance():
    rng = np.random.default_rng(0)
    q0 = Rotation.random(10, random_state=1)
    R_true = Rotation.from_rotvec(rng.normal(0, 0.3, (10, 3)))
    q = (R_true * q0).as_quat()
    R = relative_rotations(q, q0.as_quat())
    np.testing.assert_allclose(R.as_matrix(), R_true.as_matrix(), atol=1e-12)
    # a board whose heading origin differs by psi reports Rz(psi) * (its attitude): u comes out turned by psi
    psi = 0.8
    Rz = Rotation.from_euler("z", psi)
    R_h = relative_rotations((Rz * R_true * q0).as_quat(), (Rz * q0).as_quat())
    u = quaternion_directions(R_h)
    np.testing.assert_allclose(u, Rz.apply(R_true[1:].apply(E_AXIS)), atol=1e-12)


def test_mean_rotation_of_a_still_window():
    rng = np.random.default_rng(2)
    base = Rotation.random(3, random_state=3)
    noisy = np.stack([(Rotation.from_rotvec(rng.normal(0, 1e-3, (3, 3))) * base).as_quat() for _ in range(200)])
    m = Rotation.from_quat(mean_rotation(noisy))
    assert np.degrees((m * base.inv()).magnitude()).max() < 0.02


def board_quaternions(joints: Rotation, mounts: Rotation, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(q, q^0) of boards 0..N on a chain whose joint i turns body i by ``joints[i-1]`` in body i-1's frame:
    board i reports Rz(psi_i) B_i M_i (its own heading origin, its mount M_i); at q^0 the chain hangs straight."""
    B = [Rotation.identity()]
    for j in range(len(joints)):
        B.append(B[-1] * joints[j])
    Rz = Rotation.from_euler("z", np.asarray(psi)[:, None])
    return (Rz * Rotation.concatenate(B) * mounts).as_quat(), (Rz * mounts).as_quat()


def test_joint_twists_are_the_turn_about_the_childs_own_axis():
    """A swing then a turn tau about the child's axis (-z) reads tau; a hinge pair Rx(a) Ry(b) its own
    2 atan2(sin(a/2) sin(b/2), cos(a/2) cos(b/2)) about +z; whatever the boards' mounts and heading origins
    (removed), and a heading origin left in one board reads as that board's turn when the chain hangs straight."""
    rng = np.random.default_rng(4)
    n = 6
    mounts = Rotation.from_rotvec(rng.normal(0, np.radians(4.0), (n + 1, 3)))
    psi = rng.uniform(-np.pi, np.pi, n + 1)
    tau = np.radians(rng.uniform(-25, 25, n))
    az = rng.uniform(-np.pi, np.pi, n)
    swings = Rotation.from_rotvec(np.radians(rng.uniform(5, 30, n))[:, None] * np.column_stack([np.cos(az), np.sin(az), 0 * az]))
    q, q0 = board_quaternions(swings * Rotation.from_rotvec(np.outer(tau, E_AXIS)), mounts, psi)
    np.testing.assert_allclose(joint_twists_rad(q, q0, psi), tau, atol=1e-9)
    np.testing.assert_allclose(joint_twists_rad(*board_quaternions(swings, mounts, psi), psi), 0.0, atol=1e-9)
    a, b = np.radians(rng.uniform(-20, 20, n)), np.radians(rng.uniform(-20, 20, n))
    q, q0 = board_quaternions(Rotation.from_euler("XY", np.column_stack([a, b])), mounts, psi)
    hinge = -2 * np.arctan2(np.sin(a / 2) * np.sin(b / 2), np.cos(a / 2) * np.cos(b / 2))   # about e = -z
    np.testing.assert_allclose(joint_twists_rad(q, q0, psi), hinge, atol=1e-9)
    assert np.max(np.abs(hinge)) > np.radians(1.0)          # the hinge pair's twist is there to be seen
    # origins that drifted between the capture and now (psi0 -> psi): given both, the twist is exact; taking
    # the origins as they are now for the capture too reads the drift as twist
    drift = np.radians(rng.uniform(-10, 10, n + 1))
    q, q0 = board_quaternions(swings * Rotation.from_rotvec(np.outer(tau, E_AXIS)), mounts, psi + drift)
    _, q0 = board_quaternions(Rotation.identity(n), mounts, psi)
    np.testing.assert_allclose(joint_twists_rad(q, q0, psi + drift, psi), tau, atol=1e-9)
    assert np.max(np.abs(joint_twists_rad(q, q0, psi + drift) - tau)) > np.radians(1.0)
    # straight, board 3's origin 7 deg off what is removed: joints 3 and 4 read it, with opposite signs
    q, q0 = board_quaternions(Rotation.identity(n), mounts, psi)
    q_off = (Rotation.from_euler("z", np.radians(7.0) * (np.arange(n + 1) == 3)[:, None]) * Rotation.from_quat(q)).as_quat()
    np.testing.assert_allclose(np.degrees(joint_twists_rad(q_off, q0, psi)), [0, 0, -7, 7, 0, 0], atol=1e-9)
