"""The fused observer on a simulated minute: aligned fixes, health, and no worse than the quaternion chain."""

import numpy as np
import pytest

from tdcr.estimation.calibration import fit_ellipsoid
from tdcr.estimation.estimate import Health
from tdcr.estimation.fused import FusedObserver
from tdcr.estimation.joint_data import JointDataset
from tdcr.estimation.quaternion import QuaternionObserver
from tdcr.estimation.training import train_joint_model
from tdcr.experiments.metrics import score
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.sim import scenarios
from tdcr.plants.sim.iron_rig import rotation_samples
from tdcr.plants.sim.training_rig import collect


@pytest.fixture(scope="module")
def minute(config):
    data = JointDataset.from_rig(collect(config, 4000, 3, seed=0))
    model, _ = train_joint_model(data, holdout_sessions=[2], epochs=40, seed=0)
    sc = scenarios.build("3d-curl", config, 3)
    plant = sc.make_plant(config, 3)
    rng = np.random.default_rng(0)
    fits = [fit_ellipsoid(rotation_samples(config, plant.spread, b, 300, rng), config.sensors.earth_field_T)
            for b in range(config.n_boards)]
    iron = np.array([f.W for f in fits])
    records = [r for frame in sc.frames(plant, 60.0) for r in frame]
    # the hard iron too, as a calibration gives it: the observer then follows each board's heading on the Earth field
    hard = np.array([f.hard_iron_T for f in fits])
    return model, iron, records, hard


def test_fused_tracks_like_the_chain_in_a_short_trial_and_applies_fixes(config, minute):
    model, iron, records, hard = minute
    truth = [r for r in records if isinstance(r, GroundTruth)]
    fused = FusedObserver(config.n_boards, config.pivot_spacing_m, model, iron=iron, hard_iron_T=hard, init_s=45.0)
    est = [e for r in records if (e := fused.update(r)) is not None]
    chain = QuaternionObserver(config.n_boards, config.pivot_spacing_m)
    est_q = [e for r in records if (e := chain.update(r)) is not None]
    s_f, s_q = score(est, truth), score(est_q, truth)
    assert fused.headings_found == "shared"  # the boards were powered together
    # the paper: "magnetic corrections offered little benefit during 13-30 s trials" (here about none)
    assert s_f.backbone_rmse_mm < 1.1 * s_q.backbone_rmse_mm and s_f.backbone_rmse_mm < 5.0
    last = est[-1]
    period = config.n_modules * config.bus.pair_period_s
    assert np.all(last.mag_fix_age_s < 2 * period)              # every joint corrected since the window ended
    assert not np.any(last.health & Health.NO_MAGNETIC_FIX)
    assert np.all(np.isinf(est[10].mag_fix_age_s))              # none inside the initialization window
    # fixes kept P below the random walk alone (p0 + sigma_b^2 t) in the two directions a fix sees;
    # along u_hat (the tangent update's unobservable direction) it is the walk itself
    walk = fused.filters.p0 + fused.sigma_b**2 * (last.t_s - est[0].t_s)
    eig = np.linalg.eigvalsh(last.covariance)
    assert np.all(eig[:, :2] < 0.95 * walk) and np.all(eig[:, 2] <= 1.001 * walk)


def test_fused_needs_matching_calibration(config, minute):
    model, _, _, _ = minute
    with pytest.raises(ValueError, match="expected iron corrections of shape"):
        FusedObserver(config.n_boards, config.pivot_spacing_m, model, iron=np.zeros((3, 3, 3)))
    with pytest.raises(ValueError, match="expected parent 'fused' or 'quaternion'"):
        FusedObserver(config.n_boards, config.pivot_spacing_m, model, parent="base")


def test_magnetic_only_follows_the_fixes_without_drift_or_quaternions(config, minute):
    from tdcr.estimation.magnetic import MagneticObserver

    model, iron, records, _ = minute
    truth = [r for r in records if isinstance(r, GroundTruth)]
    mag = MagneticObserver(config.n_boards, config.pivot_spacing_m, model, iron=iron, init_s=45.0)
    est = [e for r in records if (e := mag.update(r)) is not None]
    after = [e for e in est if e.t_s > 45.0 + config.n_modules * config.bus.pair_period_s]
    s = score(after, truth)
    # sparse fixes (one per joint per 2.7 s) during motion: worse than the chain, as in the paper
    assert 1.0 < s.backbone_rmse_mm < 40.0
    assert not np.any(after[-1].health & Health.NO_MAGNETIC_FIX)
    inside = [e for e in est if e.t_s < 40.0]
    assert np.all(inside[-1].health & Health.NO_MAGNETIC_FIX)
    np.testing.assert_allclose(inside[-1].directions_W, np.tile([0, 0, -1.0], (config.n_modules, 1)))


def test_fused_converges_from_arbitrary_per_board_headings(config, minute):
    """Boards powered at different times: the window's fit finds each board's heading origin, and the fused
    chain lands on one frame while the quaternion chain stays broken."""
    from tests.plants.sim.helpers import quiet

    model, iron, _, _ = minute
    cfg = quiet(config, independent_headings=True)
    sc = scenarios.build("3d-curl", cfg, 4)
    plant = sc.make_plant(cfg, 4)
    records = [r for frame in sc.frames(plant, 60.0) for r in frame]
    truth = [r for r in records if isinstance(r, GroundTruth) and r.t_s > 45.0]
    fused = FusedObserver(cfg.n_boards, cfg.pivot_spacing_m, model, iron=iron, init_s=45.0)
    s_f = score([e for r in records if (e := fused.update(r)) is not None and e.t_s > 45.0], truth)
    chain = QuaternionObserver(cfg.n_boards, cfg.pivot_spacing_m)
    s_q = score([e for r in records if (e := chain.update(r)) is not None and e.t_s > 45.0], truth)
    assert s_q.backbone_rmse_mm > 15.0 and fused.headings_found == "apart"
    # converged onto one frame, though not to the shared-origin accuracy (each origin from ~16 window pulses)
    assert s_f.backbone_rmse_mm < min(10.0, 0.25 * s_q.backbone_rmse_mm) and s_f.tip_rmse_mm < 20.0
    # the origins relative to board 1 (board 1 against the never-tilting base is one world heading)
    true = plant.spread.heading0_rad[2:] - plant.spread.heading0_rad[1]
    found = fused.heading[2:] - fused.heading[1]
    assert np.degrees(np.max(np.abs(np.angle(np.exp(1j * (found - true)))))) < 15.0


def test_fixes_are_kept_in_a_bounded_window_and_streamed_out(config, minute, monkeypatch):
    import tdcr.estimation.fused as fused_module

    model, iron, records, hard = minute
    monkeypatch.setattr(fused_module, "FIX_HISTORY", 5)
    streamed = []
    fused = FusedObserver(config.n_boards, config.pivot_spacing_m, model, iron=iron, hard_iron_T=hard, init_s=45.0,
                          on_fix=streamed.append)
    for r in records:
        fused.update(r)
    assert fused.fix_count == len(streamed) > 20 and len(fused.fixes) == 5
    assert list(fused.fixes) == streamed[-5:]


def test_rounds_of_another_robot_are_refused(config, minute):
    from tdcr.plants.measurements import MagRound

    model, iron, records, _ = minute
    fused = FusedObserver(config.n_boards, config.pivot_spacing_m, model, iron=iron, init_s=45.0)
    n = config.n_boards
    for coil, boards, match in ((99, [1, 2], "coil among 0..8"), (-3, [1, 2], "coil among 0..8"),
                                (0, [1, 12], "receivers among boards 0..9")):
        with pytest.raises(ValueError, match=match):
            fused.update(MagRound(1.0, coil, np.array(boards), np.zeros((2, 3))))
    with pytest.raises(ValueError, match="distinct receivers other than the coil's board"):
        MagRound(1.0, 2, np.array([1, 2]), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="distinct receivers"):
        MagRound(1.0, 0, np.array([1, 1]), np.zeros((2, 3)))
    assert n == 10
