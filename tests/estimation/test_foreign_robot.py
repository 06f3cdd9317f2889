"""The calibration on a robot the simulator did not make (tests/estimation/foreign_robot.py): no-twist swing
joints, heading origins 3 deg apart per board that drift with each board's travel (its own sign) and a
residual yaw, mounts off by 3 deg in yaw and 1 deg in tilt, a window of eight 20 deg bends.

Measured (seed 1, the rig-trained default joint model): the paper's shared-heading recipe fits A_i
0.5-35 deg off the same robot's fit with exact shared origins (joints 3-6 12-35 deg), the failure a
review found on another program's recordings; ``headings="auto"`` now picks per-board origins there
(and one shared origin on the same robot built with equal origins), and with each origin's drift
fitted against its board's travel the window's residuals fall to the equal-origin robot's (per joint
0.7-2.5 deg). A_i then lies 0.7-5.0 deg from the equal-origin fit and 1.8-7.5 deg from the mounts'
pairwise rotation R_BS,i-1^T R_BS,i; even with exact shared origins the rig-trained model sits
2.1-3.9 deg from that rotation (its own bias on this geometry). The issue's goal, every A_i within
3 deg of the truth, is not reached: with an origin per board, A_i's turn about the joint axis and the
origin trade off wherever the parent hangs near vertical, and the window cannot tell them apart.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr.estimation.calibrate import calibrate_window
from tests.estimation.foreign_robot import ForeignRobot


def angles_deg(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.degrees((Rotation.from_matrix(A) * Rotation.from_matrix(B).inv()).magnitude())


@pytest.fixture(scope="module")
def fits(config):
    from tdcr.experiments.sim_robot import sim_joint_model

    model = sim_joint_model(config)
    I = np.tile(np.eye(3), (config.n_boards, 1, 1))
    ideal = ForeignRobot(config, seed=1, heading_spread_deg=0.0, drift_share=0.0, rest_yaw_deg_per_min=0.0)
    hard = ForeignRobot(config, seed=1)
    out = {"robot": hard}
    out["ideal"] = calibrate_window(ideal.records(), model, I, config.n_boards, config.pivot_spacing_m, strict=False)
    hard_records = hard.records()
    out["hard"] = calibrate_window(hard_records, model, I, config.n_boards, config.pivot_spacing_m, strict=False)
    out["hard_shared"] = calibrate_window(hard_records, model, I, config.n_boards, config.pivot_spacing_m,
                                          headings="shared", strict=False)
    return out


def test_auto_finds_the_origins_apart_only_where_they_are(fits):
    assert fits["ideal"].headings == "shared"
    assert fits["hard"].headings == "apart"


def test_the_shared_recipe_is_fooled_and_the_per_board_fit_is_not(fits, config):
    ideal, hard, shared = fits["ideal"], fits["hard"], fits["hard_shared"]
    joints = range(1, config.n_boards)
    off_shared = np.array([angles_deg(shared.alignment[i], ideal.alignment[i]) for i in joints])
    off_auto = np.array([angles_deg(hard.alignment[i], ideal.alignment[i]) for i in joints])
    assert np.max(off_shared) > 15.0                  # the recipe the review caught, reproduced
    assert np.max(off_auto) < 6.0                      # measured 5.0 (see the module docstring: 3 is not reached)
    robot = fits["robot"]
    pairwise = [(robot.R_BS[i - 1].inv() * robot.R_BS[i]).as_matrix() for i in joints]
    assert np.max([angles_deg(hard.alignment[i], pairwise[i - 1]) for i in joints]) < 8.0


def test_the_origins_drift_with_their_boards_travel_and_the_fit_follows(fits, config):
    """With each origin drifting 0.65 % of its board's travel (the tip board's ~19 deg over the window), fitting
    the drift brings every joint's residual to within 1.3x (and 0.5 deg) of the equal-origin robot's."""
    ideal, hard = fits["ideal"].quality(), fits["hard"].quality()
    for a, b in zip(hard, ideal):
        assert a["rms_deg"] < 1.3 * b["rms_deg"] + 0.5, (a, b)
    drift = np.array([f.heading_drift_share for f in fits["hard"].fits if f is not None])
    assert np.max(np.abs(drift)) > 0.002               # the fit did use the drift term
