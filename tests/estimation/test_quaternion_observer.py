"""The quaternion-chain observer on simulated recordings, and its handling of bad input."""

import numpy as np
import pytest

from tdcr.estimation.estimate import Health
from tdcr.estimation.quaternion import QuaternionObserver
from tdcr.experiments.metrics import score
from tdcr.plants.measurements import AttitudeFrame, GroundTruth
from tdcr.plants.sim import scenarios
from tests.plants.sim.helpers import quiet


def run_scenario(config, name, seed, seconds):
    sc = scenarios.build(name, config, seed)
    return [r for frame in sc.frames(sc.make_plant(config, seed), seconds) for r in frame]


def observe(config, records):
    obs = QuaternionObserver(config.n_boards, config.pivot_spacing_m)
    return [e for r in records if (e := obs.update(r)) is not None]


def test_quaternion_chain_tracks_a_short_curl(config):
    records = run_scenario(config, "3d-curl", 3, 12.0)
    estimates = observe(config, records)
    s = score(estimates, [r for r in records if isinstance(r, GroundTruth)])
    # short trials: heading drift (0.65 % of travel) and 0.3 deg tilt noise only
    assert s.backbone_rmse_mm < 3.0 and s.tip_rmse_mm < 5.0
    assert abs(s.time_offset_ms) <= 10.0
    truth_h = [r for r in records if isinstance(r, GroundTruth)][-1].tip_height_m(config.pivot_spacing_m)
    assert estimates[-1].tip_height_m == pytest.approx(truth_h, abs=0.01)


def test_one_world_heading_cannot_fix_boards_powered_apart(config):
    """Arbitrary per-board heading origins break the quaternion chain (magnetic fixes must pull it in)."""
    cfg = quiet(config, independent_headings=True)
    records = run_scenario(cfg, "3d-curl", 3, 12.0)
    s = score(observe(cfg, records), [r for r in records if isinstance(r, GroundTruth)])
    assert s.backbone_rmse_mm > 20.0


def _frame(t, q):
    n = len(q)
    return AttitudeFrame(t, np.full(n, t), np.array(q, dtype=float), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))


def test_bad_quaternions_are_flagged_and_never_reach_the_estimate():
    ident = [[0.0, 0.0, 0.0, 1.0]] * 3
    obs = QuaternionObserver(3, 0.029, capture_s=0.0)
    first = obs.update(_frame(0.0, ident))
    assert first is not None and np.all(first.health == int(Health.NO_MAGNETIC_FIX))
    bad = obs.update(_frame(0.06, [[0, 0, 0, 1.0], [np.nan, 0, 0, 1.0], [0, 0, 0, 0.0]]))
    assert np.all(np.isfinite(bad.backbone_W))
    assert bad.health[0] & Health.BAD_QUATERNION and bad.health[1] & Health.BAD_QUATERNION
    np.testing.assert_allclose(bad.directions_W, [[0, 0, -1.0], [0, 0, -1.0]])  # the last good attitudes held


def test_time_going_backwards_and_missing_boards_are_errors():
    obs = QuaternionObserver(3, 0.029, capture_s=0.0)
    obs.update(_frame(1.0, [[0, 0, 0, 1.0]] * 3))
    with pytest.raises(ValueError, match="expected non-decreasing stamps"):
        obs.update(_frame(0.5, [[0, 0, 0, 1.0]] * 3))
    with pytest.raises(ValueError, match="expected 3 boards in a frame, got 2"):
        obs.update(_frame(1.1, [[0, 0, 0, 1.0]] * 2))
