"""The calibration on a robot the simulator did not make (tests/estimation/foreign_robot.py): no-twist swing
joints, heading origins 3 deg apart per board that drift with each board's travel (its own sign) and a
residual yaw, mounts off by 3 deg in yaw and 1 deg in tilt, a window of eight 20 deg bends.

Measured (seed 1, the rig-trained default joint model):

* the paper's shared-heading recipe fits A_i 0.5-35 deg off the same robot's fit with exact shared origins
  (joints 3-6 12-35 deg), the failure a review found on another program's recordings;
* origins fitted per board with their drift (``headings="fit"``) bring that to 0.5-5.0 deg: about a vertical
  parent, A_i's turn about the joint axis and the origin trade off and the window cannot tell them apart;
* origins read off the Earth field by each board's magnetometer (``headings="earth"``, chosen by "auto")
  break that trade: A_i then lies 0.04-0.5 deg from the exact-origin fit, every joint;
* with the base's two boards disturbed (a turning stray field), only joints 1 and 2 fall back to fitted
  origins (2.1 and 1.2 deg); the rest keep the Earth field.

Against the mounts' pairwise rotation R_BS,i-1^T R_BS,i the Earth-field fit lies 1-4.0 deg off, as does the
fit with exact origins (up to 3.9 deg): the rest is the receiver-side A_i's own limit (a coil board mounted
1 deg off turns its coil about its centre, 19 mm from the pivot, which no receiver rotation reproduces:
with tilted mounts alone 2.5 deg; the 5 deg prior on A_i shrinks a 6 deg pairwise yaw: with yawed mounts
alone 3.3 deg; with neither 1.4 deg, the rig's hinge pairs against these swing joints). The issue's 3 deg
against the mounts is therefore not reached; against the best the joint model allows, it is.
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
    for name, headings in (("hard", "auto"), ("hard_fit", "fit"), ("hard_shared", "shared")):
        out[name] = calibrate_window(hard_records, model, I, config.n_boards, config.pivot_spacing_m,
                                     headings=headings, strict=False)
    # the same robot with the servos' magnets beside the base: boards 0 and 1 read a turning 15 and 5 uT
    stray = ForeignRobot(config, seed=1, stray_T=(15e-6, 5e-6))
    out["stray"] = calibrate_window(stray.records(), model, I, config.n_boards, config.pivot_spacing_m, strict=False)
    return out


def off_deg(a, b, config) -> np.ndarray:
    return np.array([angles_deg(a.alignment[i], b.alignment[i]) for i in range(1, config.n_boards)])


def test_auto_reads_the_origins_off_the_earth_field_only_where_they_are_apart(fits):
    assert fits["ideal"].headings == "shared"
    assert fits["hard"].headings == "earth"


def test_the_shared_recipe_is_fooled_and_the_earth_field_is_not(fits, config):
    ideal = fits["ideal"]
    assert np.max(off_deg(fits["hard_shared"], ideal, config)) > 15.0   # the recipe the review caught, reproduced
    assert np.max(off_deg(fits["hard_fit"], ideal, config)) < 6.0       # fitted origins: measured 5.0
    assert np.max(off_deg(fits["hard"], ideal, config)) < 1.0           # read off the Earth field: measured 0.5
    robot = fits["robot"]
    pairwise = [(robot.R_BS[i - 1].inv() * robot.R_BS[i]).as_matrix() for i in range(1, config.n_boards)]
    vs_mounts = [angles_deg(fits["hard"].alignment[i], pairwise[i - 1]) for i in range(1, config.n_boards)]
    floor = [angles_deg(ideal.alignment[i], pairwise[i - 1]) for i in range(1, config.n_boards)]
    assert np.max(vs_mounts) < np.max(floor) + 0.5 and np.max(vs_mounts) < 4.5   # measured 4.0 and 3.9


def test_the_earth_origins_match_the_robots_own(fits, config):
    """psi_i - psi_0 where the window ended, against the robot's: its 3 deg spread plus each board's drift (the tip
    board's ~19 deg): read off the Earth field over the window's last 2 s, every board within a degree."""
    robot = fits["robot"]
    true = robot.final_psi - robot.final_psi[0]
    found = fits["hard"].heading_origins_rad
    err = np.degrees(np.angle(np.exp(1j * (found - true))))
    assert np.max(np.abs(err)) < 1.2, err           # measured 0.8: the boards' magnetometer noise over 2 s


def test_the_origins_drift_with_their_boards_travel_and_the_fit_follows(fits, config):
    """With each origin drifting 0.65 % of its board's travel (the tip board's ~19 deg over the window), fitting
    the drift brings every joint's residual to within 1.3x (and 0.5 deg) of the equal-origin robot's."""
    ideal, hard = fits["ideal"].quality(), fits["hard_fit"].quality()
    for a, b in zip(hard, ideal):
        assert a["rms_deg"] < 1.3 * b["rms_deg"] + 0.5, (a, b)
    drift = np.array([f.heading_drift_share for f in fits["hard_fit"].fits if f is not None])
    assert np.max(np.abs(drift)) > 0.002               # the fit did use the drift term


def test_a_disturbed_base_leaves_the_earth_field_to_the_joints_that_read_it(fits, config):
    """Boards 0 and 1 disturbed (a turning stray field, as the servos' magnets): joints 1 and 2 are fitted with
    their origins (2.1 and 1.2 deg from the exact-origin fit), joints 3-9 still take the Earth field (<= 0.5 deg);
    before, the whole chain fell back to fitted origins (up to 5.0 deg)."""
    stray, ideal = fits["stray"], fits["ideal"]
    assert stray.headings == "earth"
    off = off_deg(stray, ideal, config)
    assert np.max(off[2:]) < 1.0 and np.max(off[:2]) < 3.0, off
