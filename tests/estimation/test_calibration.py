"""Iron calibration: the ellipsoid fit recovers soft and hard iron from rotation data."""

import numpy as np
import pytest

from estimation.calibration import fit_ellipsoid
from plants.sim.iron_rig import rotation_samples
from plants.sim.spread import sample_spread


def test_ellipsoid_fit_undoes_soft_and_hard_iron(config):
    spread = sample_spread(config, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for board in range(config.n_boards):
        m = rotation_samples(config, spread, board, 600, rng)
        cal = fit_ellipsoid(m, config.sensors.earth_field_T)
        np.testing.assert_allclose(cal.hard_iron_T, spread.hard_iron_T[board], atol=0.3e-6)
        # symmetric soft iron: W is its inverse (the fit's scale is the Earth field's)
        np.testing.assert_allclose(cal.W @ spread.soft_iron[board], np.eye(3), atol=0.01)
        assert cal.residual_rms < 1.2 * config.sensors.mag_noise_T


def test_too_few_or_flat_readings_are_rejected(config):
    with pytest.raises(ValueError, match="at least 9 readings"):
        fit_ellipsoid(np.zeros((5, 3)), 50e-6)
    rng = np.random.default_rng(2)
    flat = np.column_stack([rng.normal(size=(50, 2)) * 50e-6, np.zeros(50)])  # the board only turned about z
    with pytest.raises(ValueError):
        fit_ellipsoid(flat, 50e-6)
