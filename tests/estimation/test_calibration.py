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


def test_alignment_recovers_a_rotated_receiver(config):
    """A receiver mounted turned by Q reads Q^T dB; the fit finds A = Q from bending data."""
    from scipy.spatial.transform import Rotation

    from estimation.calibration import fit_alignment
    from estimation.joint_data import JointDataset
    from estimation.training import train_joint_model
    from plants.sim.training_rig import collect

    data = JointDataset.from_rig(collect(config, 2000, 2, seed=5))
    model, _ = train_joint_model(data, holdout_sessions=[1], epochs=30, seed=0)
    rng = np.random.default_rng(6)
    pick = rng.choice(len(data), 120, replace=False)
    Q = Rotation.from_rotvec([0.04, -0.03, 0.12])
    target = model.child_direction(data.dB_S[pick])            # what an aligned receiver would give
    A, rms = fit_alignment(model, Q.inv().apply(data.dB_S[pick]), target)
    assert np.degrees((Rotation.from_matrix(A) * Q.inv()).magnitude()) < 0.5
    assert rms < np.radians(0.2)
    with pytest.raises(ValueError, match="at least 3 matching"):
        fit_alignment(model, data.dB_S[:2], target[:2])
