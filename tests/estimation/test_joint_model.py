"""The joint model: rig sampling, labels, training on held-out sessions, numpy == torch, artifacts, CSV."""

import numpy as np
import pytest

from tdcr.estimation.joint_data import CSV_COLUMNS, JointDataset
from tdcr.estimation.joint_model import M_E, JointModel
from tdcr.estimation.training import angular_errors_deg, train_joint_model
from tdcr.plants.sim.training_rig import collect, fibonacci_cap_cells, hinge_angles, sample_cap
from scipy.spatial.transform import Rotation


@pytest.fixture(scope="module")
def rig_data(config):
    return JointDataset.from_rig(collect(config, 3000, 4, seed=1))


@pytest.fixture(scope="module")
def training(rig_data):
    """(model, report, net): what train_joint_model returns and the torch network it trained.

    train_joint_model keeps its network to itself; torch's global forward hook catches the module that
    training runs (the optimizer updates it in place, so after training it holds the trained weights).
    """
    import torch
    from torch.nn.modules.module import register_module_forward_hook

    nets: list[torch.nn.Module] = []

    def keep(module, args, output):
        if isinstance(module, torch.nn.Sequential) and not any(module is n for n in nets):
            nets.append(module)

    handle = register_module_forward_hook(keep)
    try:
        model, report = train_joint_model(rig_data, holdout_sessions=[3], epochs=40, seed=0)
    finally:
        handle.remove()
    assert len(nets) == 1, f"expected training to run one network, caught {len(nets)}"
    return model, report, nets[0]


@pytest.fixture(scope="module")
def trained(training):
    return training[:2]


def test_cap_sampling_is_uniform_in_cos_colatitude_and_fills_its_cells():
    rng = np.random.default_rng(0)
    lam = np.radians(28.0)
    u = sample_cap(4000, lam, rng)
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0)
    cos_lam = -u[:, 2]
    assert cos_lam.min() >= np.cos(lam) - 1e-12
    hist, _ = np.histogram(cos_lam, bins=8, range=(np.cos(lam), 1.0))
    assert hist.min() > 0.85 * hist.mean() and hist.max() < 1.15 * hist.mean()
    theta = np.arctan2(u[:, 1], u[:, 0])
    hist, _ = np.histogram(theta, bins=8, range=(-np.pi, np.pi))
    assert hist.min() > 0.85 * hist.mean()
    cells = fibonacci_cap_cells(len(u) // 8, lam)
    counts = np.bincount(np.argmax(u @ cells.T, axis=1), minlength=len(cells))
    assert counts.max() - counts.min() <= 1  # the quotas


def test_every_rig_session_spans_the_cap(config):
    """Each session re-places the rig over the whole cap, so that a held-out session tests the bends the model
    trained on (the poses were once dealt to sessions in sample_cap's order, by colatitude: the held-out
    session then held the largest bends, and the model trained only to 24 deg of a 28 deg cap)."""
    samples = collect(config, 1200, 3, seed=2)
    lam = config.bend_limit_rad - np.radians(2.0)
    bend = np.arccos(np.clip(-samples.u_true[:, 2], -1.0, 1.0))
    for k in range(3):
        b = bend[samples.session == k]
        assert np.percentile(b, 99) > 0.95 * lam and np.median(b) < 0.75 * lam, (k, np.degrees([b.min(), b.max()]))


def test_hinge_angles_point_the_child_and_the_label_is_the_parent_axis(config):
    rng = np.random.default_rng(1)
    u = sample_cap(200, np.radians(28), rng)
    R = Rotation.from_euler("XY", hinge_angles(u))
    np.testing.assert_allclose(R.apply([0, 0, -1.0]), u, atol=1e-12)
    # a noise-free label (minus the normalized specific force) is R^T e, and M_e R^T e is u up to the
    # universal joint's own twist (zero on the axes, ~ab/2 between them)
    label = -R.inv().apply([0, 0, 9.81]) / 9.81
    np.testing.assert_allclose(label, R.inv().apply([0, 0, -1.0]), atol=1e-12)
    err = angular_errors_deg(label @ M_E.T, u)
    assert err.max() < 2.5


def test_held_out_sessions_are_predicted_within_the_papers_error(trained):
    model, report = trained
    assert report.holdout_samples > 500 and report.holdout_sessions == (3,)
    assert report.holdout_median_deg < 5.4     # the paper's median magnetic error
    assert report.holdout_median_deg < 2.5     # and near our goal of 2 deg with this small set
    assert report.holdout_p95_deg < 8.0


def test_numpy_forward_pass_equals_torch(training, rig_data):
    """The numpy f is the network training produced: the same outputs as the trained torch module itself."""
    import torch

    model, _, net = training
    # the input scaling is the training sessions' (sessions 0-2; session 3 held out), unit fields
    train, _ = rig_data.split([3])
    unit = train.dB_S / np.linalg.norm(train.dB_S, axis=1, keepdims=True)
    np.testing.assert_allclose(model.input_mean, unit.mean(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.input_std, unit.std(axis=0), rtol=1e-6)
    # training and held-out fields through both
    dB = np.concatenate([rig_data.dB_S[:200], rig_data.dB_S[rig_data.session == 3][:200]])
    x = dB / np.linalg.norm(dB, axis=1, keepdims=True)
    with torch.no_grad():
        out = net(torch.tensor((x - model.input_mean) / model.input_std, dtype=torch.float64))
        expected = torch.nn.functional.normalize(out, dim=1).numpy()
    np.testing.assert_allclose(model.predict(dB), expected, rtol=0, atol=1e-12)
    one = model.predict(rig_data.dB_S[0])
    assert one.shape == (3,) and np.linalg.norm(one) == pytest.approx(1.0)
    # f removes the amplitude: a weaker pulse predicts the same axis
    np.testing.assert_allclose(model.predict(0.3 * rig_data.dB_S[:20]), model.predict(rig_data.dB_S[:20]), atol=1e-12)


def test_artifact_round_trip_and_bad_files(trained, tmp_path, rig_data):
    model, report = trained
    path = model.save(tmp_path / "jm.npz")
    back = JointModel.load(path)
    np.testing.assert_array_equal(back.predict(rig_data.dB_S[:50]), model.predict(rig_data.dB_S[:50]))
    assert back.metadata["format_version"] == 1 and back.metadata["report"]["holdout_median_deg"] == round(report.holdout_median_deg, 4)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        JointModel.load(tmp_path / "missing.npz")
    odd = model.save(tmp_path / "m.txt")  # written where asked, under the name asked
    assert odd == tmp_path / "m.txt" and odd.exists() and not (tmp_path / "m.txt.npz").exists()
    np.testing.assert_array_equal(JointModel.load(odd).predict(rig_data.dB_S[:5]), model.predict(rig_data.dB_S[:5]))


def test_a_calibration_is_not_a_joint_model_nor_the_reverse(trained, tmp_path):
    from tdcr.estimation.calibration import RobotCalibration

    model, _ = trained
    cal = RobotCalibration(np.tile(np.eye(3), (4, 1, 1)), np.zeros((4, 3)), np.tile(np.eye(3), (4, 1, 1)))
    with pytest.raises(ValueError, match="expected a file of kind 'joint_model', got 'robot_calibration'"):
        JointModel.load(cal.save(tmp_path / "cal.npz"))
    with pytest.raises(ValueError, match="expected a file of kind 'robot_calibration', got 'joint_model'"):
        RobotCalibration.load(model.save(tmp_path / "jm.npz"))


def test_a_model_from_a_rig_of_another_geometry_is_refused(trained, config):
    import dataclasses

    from tdcr.estimation.joint_model import joint_geometry
    from tdcr.estimation.observers import make_observer

    model, _ = trained
    rigged = JointModel(model.weights, model.biases, model.input_mean, model.input_std,
                        {**model.metadata, "rig_geometry": joint_geometry(config)})
    for n in (1, 8, 9):  # one joint's model holds for any number of modules
        make_observer("fused", config.with_modules(n), joint_model=rigged)
    other = dataclasses.replace(config, pivot_to_next_m=0.012)
    with pytest.raises(ValueError, match=r"pivot_to_next_m: trained 0.01, robot 0.012"):
        make_observer("fused", other, joint_model=rigged)


def test_csv_round_trip_and_bad_csv(rig_data, tmp_path):
    path = rig_data.to_csv(tmp_path / "rig.csv")
    back = JointDataset.from_csv(path)
    np.testing.assert_array_equal(back.session, rig_data.session)
    np.testing.assert_allclose(back.dB_S, rig_data.dB_S, rtol=1e-8)
    np.testing.assert_allclose(back.label, rig_data.label, atol=1e-6)
    bad = tmp_path / "bad.csv"
    bad.write_text("session,dBx\n0,1\n")
    with pytest.raises(ValueError, match="expected the columns session, dB_x_T"):
        JointDataset.from_csv(bad)
    worse = tmp_path / "worse.csv"
    worse.write_text(",".join(CSV_COLUMNS) + "\n0,1e-5,0,x,0,0,9.8\n")
    with pytest.raises(ValueError, match="expected numbers on line 2"):
        JointDataset.from_csv(worse)


def test_training_needs_both_sides_of_the_split_and_an_epoch(rig_data):
    with pytest.raises(ValueError, match="expected samples both in and out"):
        train_joint_model(rig_data, holdout_sessions=[99], epochs=1)
    with pytest.raises(ValueError, match="expected at least 1 epoch, got 0"):
        train_joint_model(rig_data, holdout_sessions=[3], epochs=0)


def test_an_artifact_never_replaces_a_file_of_another_kind(trained, tmp_path):
    import zipfile

    from tdcr.estimation.calibration import RobotCalibration
    from tdcr.plants.files import OutputError

    model, _ = trained
    cal_path = RobotCalibration(np.tile(np.eye(3), (4, 1, 1)), np.zeros((4, 3)), np.tile(np.eye(3), (4, 1, 1))).save(
        tmp_path / "cal.npz")
    with zipfile.ZipFile(tmp_path / "thesis.zip", "w") as z:
        z.writestr("thesis.txt", "years of work")
    for other in (cal_path, tmp_path / "thesis.zip"):
        before = other.read_bytes()
        with pytest.raises(OutputError, match="an existing file of another kind"):
            model.save(other)
        assert other.read_bytes() == before
    model.save(tmp_path / "jm.npz")
    model.save(tmp_path / "jm.npz")  # its own kind: replaced
