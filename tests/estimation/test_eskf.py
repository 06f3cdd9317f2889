"""eq:eskf-state and eq:eskf-update: the minimum rotation, convergence, covariance, the unobservable part."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr.estimation.eskf import SegmentFilterBank, log_between
from tdcr.estimation.fast_chain import rotate_by_rotvecs


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_log_between_is_the_minimum_rotation():
    rng = np.random.default_rng(0)
    for _ in range(50):
        u, v = unit(rng.normal(size=3)), unit(rng.normal(size=3))
        r = log_between(u, v)
        np.testing.assert_allclose(Rotation.from_rotvec(r).apply(u), v, atol=1e-12)
        assert abs(r @ u) < 1e-12  # no component about u
        assert np.linalg.norm(r) == pytest.approx(np.arccos(np.clip(u @ v, -1, 1)), abs=1e-12)
    u = unit([0, 0, -1.0])
    np.testing.assert_allclose(log_between(u, u), 0.0)
    np.testing.assert_allclose(Rotation.from_rotvec(log_between(u, -u)).apply(u), -u, atol=1e-12)


def test_vectorized_rotation_matches_scipy():
    rng = np.random.default_rng(3)
    rv, v = rng.normal(0, 0.5, (20, 3)), rng.normal(size=(20, 3))
    rv[0] = 0.0
    np.testing.assert_allclose(rotate_by_rotvecs(rv, v), Rotation.from_rotvec(rv).apply(v), atol=1e-12)


def test_fixes_pull_the_direction_onto_the_magnetic_one():
    rng = np.random.default_rng(1)
    u_q = unit(np.array([[0.2, 0.1, -1.0], [0.0, -0.3, -1.0]]))
    drift = Rotation.from_rotvec([0.0, 0.0, 0.15])  # a heading error of the quaternion chain
    u_true = drift.apply(u_q)
    bank = SegmentFilterBank(2, sigma_b=1e-3, sigma_m=np.radians(5.0))
    for _ in range(200):
        bank.predict(3.0, u_q)
        for i in range(2):
            noisy = Rotation.from_rotvec(rng.normal(0, np.radians(5.0) / np.sqrt(2), 3)).apply(u_true[i])
            bank.update(i, u_q[i], unit(noisy))
    est = bank.directions(u_q)
    assert np.degrees(np.arccos(np.clip(np.sum(est * u_true, axis=1), -1, 1))).max() < 1.5
    assert np.trace(bank.P[0]) < 3 * np.radians(5.0) ** 2 / 20  # many fixes shrank the covariance


def test_covariance_follows_the_scalar_kalman_recursion():
    bank = SegmentFilterBank(1, sigma_b=0.01, sigma_m=0.1, p0=0.04)
    u = unit(np.array([[0, 0, -1.0]]))
    bank.predict(2.0, u)
    p_prior = 0.04 + 0.01**2 * 2.0
    np.testing.assert_allclose(bank.P[0], p_prior * np.eye(3))
    bank.update(0, u[0], unit([0.05, 0, -1.0]))
    np.testing.assert_allclose(bank.P[0], p_prior * 0.01 / (p_prior + 0.01) * np.eye(3), rtol=1e-12)


def test_the_unobservable_component_is_damped_and_does_not_move_the_estimate():
    u = unit(np.array([[0.1, -0.2, -1.0]]))
    bank = SegmentFilterBank(1, sigma_b=1e-3, sigma_m=0.1, damping_s=2.0)
    bank.b[0] = 0.3 * u[0]  # pure rotation about u_q
    np.testing.assert_allclose(bank.directions(u), u, atol=1e-12)
    bank.predict(2.0, u)
    assert np.linalg.norm(bank.b[0]) == pytest.approx(0.3 * np.exp(-1.0), rel=1e-9)


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="sigma_m > 0"):
        SegmentFilterBank(2, sigma_b=1e-3, sigma_m=0.0)
    with pytest.raises(ValueError, match="dt >= 0"):
        SegmentFilterBank(1, sigma_b=1e-3, sigma_m=0.1).predict(-1.0, unit(np.array([[0, 0, -1.0]])))


def _heading_error_run(update):
    """A board whose quaternion heading is off by 6 deg: fixes at poses around the cap, then a new pose."""
    rng = np.random.default_rng(4)
    heading_error = Rotation.from_rotvec([0.0, 0.0, np.radians(6.0)])
    bank = SegmentFilterBank(1, sigma_b=2e-3, sigma_m=np.radians(2.0), update=update)
    for k in range(120):
        az = 2 * np.pi * k / 7.3
        u_true = unit([np.sin(0.5) * np.cos(az), np.sin(0.5) * np.sin(az), -np.cos(0.5)])
        u_q = heading_error.inv().apply(u_true)
        bank.predict(0.3, u_q[None])
        noisy = Rotation.from_rotvec(rng.normal(0, np.radians(2.0) / np.sqrt(2), 3)).apply(u_true)
        bank.update(0, u_q, unit(noisy))
    u_new = unit([np.sin(0.5) * np.cos(1.0), np.sin(0.5) * np.sin(1.0), -np.cos(0.5)])  # a pose between fixes
    est = bank.directions(heading_error.inv().apply(u_new)[None])[0]
    return np.degrees(np.arccos(np.clip(est @ u_new, -1, 1))), bank


def test_tangent_update_learns_a_heading_error_across_poses():
    """With H = -[u_hat]x the filter learns b ~ 6 deg about world z, right at poses it never saw;
    the paper's update (H = I) keeps re-estimating a per-pose correction and lags a moving pose."""
    err_tangent, bank = _heading_error_run("tangent")
    err_paper, _ = _heading_error_run("paper")
    assert err_tangent < 1.0
    assert np.degrees(bank.b[0, 2]) == pytest.approx(6.0, abs=1.5)
    assert err_paper > 2.0 * err_tangent
