"""Iron calibration: the ellipsoid fit recovers soft and hard iron from rotation data."""

import numpy as np
import pytest

from tdcr.estimation.calibration import fit_ellipsoid
from tdcr.plants.sim.iron_rig import rotation_samples
from tdcr.plants.sim.spread import sample_spread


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


@pytest.fixture(scope="module")
def rig_model(config):
    from tdcr.estimation.joint_data import JointDataset
    from tdcr.estimation.training import train_joint_model
    from tdcr.plants.sim.training_rig import collect

    data = JointDataset.from_rig(collect(config, 2000, 2, seed=5))
    model, _ = train_joint_model(data, holdout_sessions=[1], epochs=30, seed=0)
    return model, data


def test_alignment_recovers_a_rotated_receiver(rig_model):
    """A receiver mounted turned by Q reads Q^T dB; the fit finds A = Q from bending data."""
    from scipy.spatial.transform import Rotation

    from tdcr.estimation.calibration import fit_alignment

    model, data = rig_model
    rng = np.random.default_rng(6)
    pick = rng.choice(len(data), 120, replace=False)
    Q = Rotation.from_rotvec([0.04, -0.03, 0.12])
    target = model.child_direction(data.dB_S[pick])            # what an aligned receiver would give
    still_parent = np.tile(np.eye(3), (len(pick), 1, 1))
    A, dpsi, rms = fit_alignment(model, Q.inv().apply(data.dB_S[pick]), still_parent, target)
    assert np.degrees((Rotation.from_matrix(A) * Q.inv()).magnitude()) < 0.5
    assert dpsi == 0.0 and rms < np.radians(0.2)
    with pytest.raises(ValueError, match="at least 3 matching"):
        fit_alignment(model, data.dB_S[:2], still_parent[:2], target[:2])
    with pytest.raises(ValueError, match="nothing to fit"):
        fit_alignment(model, data.dB_S[pick], still_parent, target, A=np.eye(3))


@pytest.mark.parametrize("dpsi_true", [2.0, -2.9, 0.4])
def test_heading_offset_between_boards_is_recovered_while_the_parent_tilts(rig_model, dpsi_true):
    """Boards powered apart: u^q of the child is turned by dpsi about world z; the fit finds dpsi,
    alone with a saved A, and together with A when the parent is tilted (the two then differ)."""
    from scipy.spatial.transform import Rotation

    from tdcr.estimation.calibration import fit_alignment

    model, data = rig_model
    rng = np.random.default_rng(7)
    pick = rng.choice(len(data), 60, replace=False)
    d = model.child_direction(data.dB_S[pick])                   # the child in the parent's frame
    tilt = rng.uniform(0.2, 0.8, len(pick))                      # the parent tilted 11-46 deg
    az = rng.uniform(-np.pi, np.pi, len(pick))
    Q_par = Rotation.from_rotvec(np.column_stack([tilt * np.cos(az), tilt * np.sin(az), np.zeros(len(pick))]))
    u_q = Rotation.from_rotvec([0, 0, dpsi_true]).apply(Q_par.apply(d))
    _, dpsi, rms = fit_alignment(model, data.dB_S[pick], Q_par.as_matrix(), u_q, A=np.eye(3), fit_heading=True)
    assert abs(np.angle(np.exp(1j * (dpsi - dpsi_true)))) < np.radians(0.2) and rms < np.radians(0.2)
    mount = Rotation.from_rotvec([0.03, -0.02, 0.05])             # a few degrees, as assembled
    A, dpsi, _ = fit_alignment(model, mount.inv().apply(data.dB_S[pick]), Q_par.as_matrix(), u_q, fit_heading=True)
    assert abs(np.angle(np.exp(1j * (dpsi - dpsi_true)))) < np.radians(1.0)
    assert np.degrees((Rotation.from_matrix(A) * mount.inv()).magnitude()) < 1.0


def test_saved_calibration_round_trips_and_rejects_bad_files(tmp_path):
    from tdcr.estimation.calibration import RobotCalibration

    rng = np.random.default_rng(8)
    cal = RobotCalibration(np.eye(3) + 0.01 * rng.normal(size=(4, 3, 3)), rng.normal(0, 1e-6, (4, 3)),
                           np.tile(np.eye(3), (4, 1, 1)), {"robot": "test"})
    back = RobotCalibration.load(cal.save(tmp_path / "cal.npz"), n_boards=4)
    np.testing.assert_array_equal(back.iron_W, cal.iron_W)
    np.testing.assert_array_equal(back.hard_iron_T, cal.hard_iron_T)
    assert back.metadata["robot"] == "test" and back.metadata["format_version"] == 2
    with pytest.raises(ValueError, match=r"expected one for this robot's 8 modules \(9 boards\), got one for 3 modules"):
        RobotCalibration.load(tmp_path / "cal.npz", n_boards=9)
    with pytest.raises(FileNotFoundError, match="calibration: expected an .npz"):
        RobotCalibration.load(tmp_path / "none.npz")
    np.savez(tmp_path / "other.npz", iron_W=cal.iron_W)
    with pytest.raises(ValueError, match="expected a JSON metadata array"):
        RobotCalibration.load(tmp_path / "other.npz")
    np.savez(tmp_path / "other.npz", iron_W=cal.iron_W, metadata=np.array('{"format_version": 1}'))
    with pytest.raises(ValueError, match="missing hard_iron_T, alignment"):
        RobotCalibration.load(tmp_path / "other.npz")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(ValueError, match="calibration: expected an .npz file"):
        RobotCalibration.load(tmp_path / "text.npz")
    with pytest.raises(ValueError, match="expected finite alignment of shape"):
        RobotCalibration(cal.iron_W, cal.hard_iron_T, np.full((4, 3, 3), np.nan))


def test_a_calibration_that_no_robot_could_have_is_refused():
    """An alignment that is not a rotation, an iron gain of zero, a parameter that is a flag: refused when built or
    loaded, naming the part, never passed on to an observer that would diverge on it."""
    from tdcr.estimation.calibration import RobotCalibration

    eye = np.tile(np.eye(3), (3, 1, 1))
    good = dict(iron_W=eye, hard_iron_T=np.zeros((3, 3)), alignment=eye)
    RobotCalibration(**good, sigma_m_rad=0.05, axial_stiffness_N_per_m=4e4)
    reflection = eye.copy()
    reflection[1] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match=r"alignment A_i to be a rotation .* board\(s\) 1"):
        RobotCalibration(**{**good, "alignment": reflection})
    with pytest.raises(ValueError, match=r"alignment A_i to be a rotation .* board\(s\) 0, 1, 2"):
        RobotCalibration(**{**good, "alignment": 5 * eye})
    with pytest.raises(ValueError, match=r"W_i with gains .* board\(s\) 2"):
        RobotCalibration(**{**good, "iron_W": np.stack([np.eye(3), np.eye(3), np.zeros((3, 3))])})
    for name, value in (("sigma_m_rad", True), ("sigma_b_rad_per_sqrt_s", 1e6), ("p0_rad2", -1.0),
                        ("axial_stiffness_N_per_m", float("nan"))):
        with pytest.raises(ValueError, match=f"expected {name} in"):
            RobotCalibration(**good, **{name: value})
