"""The inertial baselines integrate acceleration and, as in the paper, saturate within a trial."""

import numpy as np
import pytest

from tdcr.estimation.inertial import InertialObserver
from tdcr.experiments.metrics import score
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.sim import scenarios


@pytest.fixture(scope="module")
def trial(config):
    sc = scenarios.build("3d-curl", config, 4)
    return [r for frame in sc.frames(sc.make_plant(config, 4), 15.0) for r in frame]


@pytest.mark.parametrize("constrained", [True, False])
def test_integrated_acceleration_saturates(config, trial, constrained):
    obs = InertialObserver(config.n_boards, config.pivot_spacing_m, constrained=constrained)
    est = [e for r in trial if (e := obs.update(r)) is not None]
    s = score(est, [r for r in trial if isinstance(r, GroundTruth)])
    assert s.backbone_rmse_mm > 50.0  # the paper: 100-300 mm within a second or so
    last = est[-1]
    assert np.all(np.isfinite(last.backbone_W))
    reach = config.pivot_spacing_m * np.arange(config.n_modules + 1)
    assert np.all(np.linalg.norm(last.backbone_W, axis=1) <= reach + 1e-9)  # never beyond the chain's reach
    if constrained:
        np.testing.assert_allclose(np.linalg.norm(np.diff(last.backbone_W, axis=0), axis=1), config.pivot_spacing_m)
        # every joint within its bend limit of its parent (the base hangs along e = -z)
        u = np.vstack([[0.0, 0.0, -1.0], last.directions_W])
        bends = np.arccos(np.clip(np.sum(u[1:] * u[:-1], axis=1), -1.0, 1.0))
        assert np.all(bends <= config.bend_limit_rad + 1e-9)
        assert np.max(bends) > 0.9 * config.bend_limit_rad  # saturated: curled onto the stops
