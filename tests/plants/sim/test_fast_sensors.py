"""The compiled sensor kernels agree with independent reference computations."""

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.sim.coil import dipole_field
from tdcr.plants.sim.fast_sensors import ambient_field_S, game_rotation_report, magnetometer_bits


def test_ambient_field_is_earth_plus_rotor_dipoles_in_the_board_frame():
    rng = np.random.default_rng(0)
    k, m = 7, 4
    p_WS = rng.normal(0, 0.1, (k, 3))
    R = Rotation.random(k, random_state=1)
    offset = rng.normal(0, 0.003, (k, 3))
    spool = rng.uniform(-3, 3, (k, m))
    motors = rng.normal(0, 0.05, (m, 3)) + [0, 0, 0.1]
    radial = np.column_stack([np.cos(np.arange(m)), np.sin(np.arange(m)), np.zeros(m)])
    earth = np.array([20e-6, 0.0, -45e-6])
    got = ambient_field_S(p_WS, R.as_matrix(), offset, spool, motors, radial, 272.5, 0.02, earth)
    for i in range(k):
        p_WM = p_WS[i] + R[i].apply(offset[i])
        b = earth.copy()
        for j in range(m):
            a = 272.5 * spool[i, j]
            moment = 0.02 * (np.cos(a) * radial[j] + np.sin(a) * np.array([0, 0, 1.0]))
            b += dipole_field((p_WM - motors[j])[None, :], moment)[0]
        np.testing.assert_allclose(got[i], R[i].inv().apply(b), rtol=1e-10, atol=1e-15)
    off = ambient_field_S(p_WS, R.as_matrix(), offset, spool, motors, radial, 272.5, 0.0, earth)
    np.testing.assert_allclose(off, R.inv().apply(earth), atol=1e-18)


def test_game_rotation_report_matches_scipy():
    rng = np.random.default_rng(2)
    n = 9
    psi = rng.uniform(-np.pi, np.pi, n)
    tilt = rng.normal(0, 0.05, (n, 2))
    tilt[0] = 0.0
    q_WS = Rotation.random(n, random_state=3)
    got = game_rotation_report(psi, tilt, q_WS.as_quat())
    ref = Rotation.from_euler("z", psi[:, None]) * Rotation.from_rotvec(np.column_stack([tilt, np.zeros(n)])) * q_WS
    np.testing.assert_allclose(Rotation.from_quat(got).as_matrix(), ref.as_matrix(), atol=1e-12)
    assert np.all(got[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)


def test_magnetometer_bits_apply_iron_noise_and_lsb():
    rng = np.random.default_rng(4)
    k = 6
    soft = np.eye(3) + rng.normal(0, 0.03, (k, 3, 3))
    hard = rng.normal(0, 8e-6, (k, 3))
    true = rng.normal(0, 50e-6, (k, 3))
    noise = rng.normal(0, 0.6e-6, (k, 3))
    lsb = 0.0146e-6
    got = magnetometer_bits(soft, hard, true, noise, lsb)
    ref = np.round((np.einsum("kij,kj->ki", soft, true) + hard + noise) / lsb) * lsb
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-18)
    np.testing.assert_allclose(magnetometer_bits(soft, hard, true, noise, 0.0),
                               np.einsum("kij,kj->ki", soft, true) + hard + noise, atol=1e-18)
