"""The hot-loop quaternion helpers agree with scipy's Rotation."""

import numpy as np
from scipy.spatial.transform import Rotation

from plants.sim import quat


def test_product_matrix_and_constructors_match_scipy():
    rng = np.random.default_rng(0)
    a, b = Rotation.random(50, random_state=1), Rotation.random(50, random_state=2)
    np.testing.assert_allclose(quat.to_matrix(a.as_quat()), a.as_matrix(), atol=1e-12)
    prod = quat.multiply(a.as_quat(), b.as_quat())
    np.testing.assert_allclose(Rotation.from_quat(prod).as_matrix(), (a * b).as_matrix(), atol=1e-12)
    psi = rng.uniform(-np.pi, np.pi, 50)
    np.testing.assert_allclose(quat.to_matrix(quat.about_z(psi)), Rotation.from_euler("z", psi[:, None]).as_matrix(), atol=1e-12)
    rv = rng.normal(0, 0.3, (50, 3))
    rv[0] = 0.0
    rv[1] = 1e-10
    np.testing.assert_allclose(quat.to_matrix(quat.from_rotvec(rv)), Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    tilt = rng.normal(0, 0.05, (50, 2))
    tilt[0] = 0.0
    combined = quat.heading_tilt(psi, tilt)
    reference = Rotation.from_euler("z", psi[:, None]) * Rotation.from_rotvec(np.column_stack([tilt, np.zeros(50)]))
    np.testing.assert_allclose(quat.to_matrix(combined), reference.as_matrix(), atol=1e-12)
    q = quat.positive_w(-a.as_quat())
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(quat.to_matrix(q), a.as_matrix(), atol=1e-12)
