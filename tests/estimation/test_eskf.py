"""eq:eskf-state and eq:eskf-update: the minimum rotation, convergence, covariance, the unobservable part."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estimation.eskf import SegmentFilter, log_between


def unit(v):
    return np.asarray(v, float) / np.linalg.norm(v)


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


def test_fixes_pull_the_direction_onto_the_magnetic_one():
    rng = np.random.default_rng(1)
    u_q = unit([0.2, 0.1, -1.0])
    drift = Rotation.from_rotvec([0.0, 0.0, 0.15])  # a heading error of the quaternion chain
    u_true = drift.apply(u_q)
    f = SegmentFilter(sigma_b=1e-3, sigma_m=np.radians(5.0))
    for _ in range(200):
        f.predict(3.0, u_q)
        noisy = Rotation.from_rotvec(rng.normal(0, np.radians(5.0) / np.sqrt(2), 3)).apply(u_true)
        f.update(u_q, unit(noisy))
    est = f.direction(u_q)
    assert np.degrees(np.arccos(np.clip(est @ u_true, -1, 1))) < 1.5
    assert np.trace(f.P) < 3 * np.radians(5.0) ** 2 / 20  # many fixes shrank the covariance


def test_covariance_follows_the_scalar_kalman_recursion():
    f = SegmentFilter(sigma_b=0.01, sigma_m=0.1, p0=0.04)
    u = unit([0, 0, -1.0])
    f.predict(2.0, u)
    p_prior = 0.04 + 0.01**2 * 2.0
    np.testing.assert_allclose(f.P, p_prior * np.eye(3))
    f.update(u, unit([0.05, 0, -1.0]))
    np.testing.assert_allclose(f.P, p_prior * 0.01 / (p_prior + 0.01) * np.eye(3), rtol=1e-12)


def test_the_unobservable_component_is_damped_and_does_not_move_the_estimate():
    u = unit([0.1, -0.2, -1.0])
    f = SegmentFilter(sigma_b=1e-3, sigma_m=0.1, damping_s=2.0)
    f.b = 0.3 * u  # pure rotation about u_q
    np.testing.assert_allclose(f.direction(u), u, atol=1e-12)
    f.predict(2.0, u)
    assert np.linalg.norm(f.b) == pytest.approx(0.3 * np.exp(-1.0), rel=1e-9)


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="sigma_m > 0"):
        SegmentFilter(sigma_b=1e-3, sigma_m=0.0)
    with pytest.raises(ValueError, match="dt >= 0"):
        SegmentFilter(sigma_b=1e-3, sigma_m=0.1).predict(-1.0, unit([0, 0, -1.0]))
