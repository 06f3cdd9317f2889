"""The compiled chain kernel equals the scipy reference of eq:directions."""

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.estimation.chain import quaternion_directions, relative_rotations
from tdcr.estimation.fast_chain import directions_from_quaternions


def test_directions_kernel_matches_the_reference():
    q = Rotation.random(12, random_state=0).as_quat()
    q0 = Rotation.random(12, random_state=1).as_quat()
    np.testing.assert_allclose(directions_from_quaternions(q, q0), quaternion_directions(relative_rotations(q, q0)),
                               atol=1e-12)
