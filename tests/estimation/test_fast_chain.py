"""The compiled chain kernels equal their scipy references (eq:directions, a rotation of vectors by quaternions)."""

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.estimation.chain import quaternion_directions, relative_rotations
from tdcr.estimation.fast_chain import directions_from_quaternions, rotate_by_quaternions


def test_directions_kernel_matches_the_reference():
    q = Rotation.random(12, random_state=0).as_quat()
    q0 = Rotation.random(12, random_state=1).as_quat()
    np.testing.assert_allclose(directions_from_quaternions(q, q0), quaternion_directions(relative_rotations(q, q0)),
                               atol=1e-12)


def test_quaternion_rotation_kernel_matches_the_reference_at_any_length():
    rng = np.random.default_rng(2)
    R = Rotation.random(15, random_state=3)
    v = rng.normal(0.0, 40e-6, (15, 3))
    scale = rng.uniform(0.5, 2.0, (15, 1))             # a reported quaternion a little off unit length
    np.testing.assert_allclose(rotate_by_quaternions(R.as_quat() * scale, v), R.apply(v), atol=1e-18)
