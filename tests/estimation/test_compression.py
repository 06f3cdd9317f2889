"""Axial compression: tension from servo current, shortened links, and the height of a compressed chain."""

import numpy as np
import pytest

from tdcr.estimation.chain import backbone_points, tip_height_m
from tdcr.estimation.compression import MIN_LENGTH_SHARE, LinkCompression


def test_current_becomes_tension_and_links_shorten_by_the_summed_tension():
    c = LinkCompression(axial_stiffness_N_per_m=40000.0, spool_radius_m=0.01, torque_constant_Nm_per_A=2.41)
    current = np.array([0.083, 0.0, -0.01, 0.0])           # ~20 N on tendon 0; a negative reading is no pull
    np.testing.assert_allclose(c.tension_N(current), [0.083 * 241.0, 0.0, 0.0, 0.0])
    assert c.link_length_m(0.029, current) == pytest.approx(0.029 - 0.083 * 241.0 / 40000.0)
    assert c.link_length_m(0.029, np.array([100.0, 0, 0, 0])) == pytest.approx(MIN_LENGTH_SHARE * 0.029)
    with pytest.raises(ValueError, match="expected axial_stiffness_N_per_m > 0"):
        LinkCompression(0.0, 0.01, 2.41)


def test_height_of_a_compressed_chain_is_measured_from_the_rest_length():
    """Straight down, every link shortened by d: the tip rises by N d; bent, h = sum (L + L' u_z)."""
    n, L, Lc = 8, 0.029, 0.0285
    down = np.tile([0.0, 0.0, -1.0], (n, 1))
    assert tip_height_m(down, Lc, rest_length_m=L) == pytest.approx(n * (L - Lc))
    assert tip_height_m(down, L) == 0.0
    rng = np.random.default_rng(0)
    u = down + rng.normal(0, 0.2, (n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    tip_z = backbone_points(u, Lc)[-1, 2]
    assert tip_height_m(u, Lc, rest_length_m=L) == pytest.approx(n * L + tip_z)   # the truth's definition
