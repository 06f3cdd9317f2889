"""The calibration on a robot the simulator did not make (tests/estimation/foreign_robot.py): no-twist swing
joints, heading origins 3 deg apart per board that drift with each board's travel (its own sign) and a
residual yaw, mounts off by 3 deg in yaw and 1 deg in tilt, a window of eight 20 deg bends.

Measured (seed 1, the rig-trained default joint model):

* the paper's shared-heading recipe fits A_i 0.6-36 deg off the same robot's fit with exact shared origins
  (joints 3-6 16-36 deg), the failure a review found on another program's recordings;
* origins fitted per board with their drift (``headings="fit"``) bring that to 1.7-6.3 deg: about a vertical
  parent, A_i's turn about the joint axis and the origin trade off and the window cannot tell them apart;
* origins read off the Earth field by each board's magnetometer (``headings="earth"``, chosen by "auto")
  break that trade: A_i then lies 0.05-0.7 deg from the exact-origin fit, every joint;
* with the base's two boards disturbed (a turning stray field), only joints 1 and 2 fall back to fitted
  origins (3.2 and 1.7 deg); the rest keep the Earth field.

What A_i must come to. The joint model was trained on a rig whose own boards sit a little off (their
coil tilt, chip offset and mounting): with every mount of this robot exact, the window fits the same
~2.0 deg tilt on joints 1-5 (a noise-free, drift-free window with one shared origin: ``rig``); that is A_i's
truth for exact mounts. A mount rotates a board about the joint's axis or tilts it:

* a child mounted C off turns its field by C: A_i takes C;
* a parent yawed by Y about the axis turns the coil (on the axis) and the parent's frame together, which is
  a turn of the child about its own axis relative to the coil: A_i takes Y^T;
* a parent tilted turns the coil about its centre, 19 mm above the pivot, and the parent's frame with it:
  to first order the child's direction in the parent's frame is then what the rig saw, and A_i takes nothing
  of it (a robot with tilted mounts alone fits A_i within 2.2 deg of C alone, against 2.9 deg of the
  pairwise R_BS,i-1^T R_BS,i).

So A_i's truth is rig_i Y_{i-1}^T C_i. Measured: every A_i within 2.0 deg of it (0.3-2.0 deg; against the
pairwise mounts, without the rig's offset, 1.5-4.2 deg). The prior on |A_i| is 10 deg where the origins are
known; with the 5 deg prior that is kept where the origins are fitted with A_i, the same fit came to 3.0 deg
(seed 1; 2.9 on seed 2; measured with the joint model as trained before each rig session spanned the cap).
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
    # the same robot with exact mounts, its window noise-free, drift-free and with one origin: the rig's own offset
    rig = ForeignRobot(config, seed=1, mount_yaw_deg=0.0, mount_tilt_deg=0.0, heading_spread_deg=0.0, drift_share=0.0,
                       rest_yaw_deg_per_min=0.0, mag_noise_T=1e-9)
    out["rig"] = calibrate_window(rig.records(), model, I, config.n_boards, config.pivot_spacing_m, headings="shared",
                                  strict=False)
    return out


def yaw_part(R: Rotation) -> Rotation:
    """The turn about z of a mount (its first Euler angle, z-y-x)."""
    return Rotation.from_euler("z", R.as_euler("ZYX")[0])


def truth_alignment(rig, robot, i: int) -> np.ndarray:
    """A_i's truth: the rig's offset, the parent's yaw undone, the child's mount (see the module docstring)."""
    return rig.alignment[i] @ (yaw_part(robot.R_BS[i - 1]).inv() * robot.R_BS[i]).as_matrix()


def off_deg(a, b, config) -> np.ndarray:
    return np.array([angles_deg(a.alignment[i], b.alignment[i]) for i in range(1, config.n_boards)])


def test_auto_reads_the_origins_off_the_earth_field_only_where_they_are_apart(fits):
    assert fits["ideal"].headings == "shared"
    assert fits["hard"].headings == "earth"


def test_the_shared_recipe_is_fooled_and_the_earth_field_is_not(fits, config):
    ideal = fits["ideal"]
    assert np.max(off_deg(fits["hard_shared"], ideal, config)) > 15.0   # the recipe the review caught, reproduced
    assert np.max(off_deg(fits["hard_fit"], ideal, config)) < 7.0       # fitted origins: measured 6.3
    assert np.max(off_deg(fits["hard"], ideal, config)) < 1.0           # read off the Earth field: measured 0.7


def test_every_alignment_comes_within_3_deg_of_the_truth(fits, config):
    """The issue's bound: every A_i within 3 deg of rig_i Y_{i-1}^T C_i (measured 2.0 deg); the rig's offset is
    the same ~2.0 deg tilt on joints 1-5 (it belongs to the model, not to a mount); and the pairwise mount
    rotation, which treats a parent's tilt as a turn of the coil about the pivot, is the worse account."""
    robot, rig, hard = fits["robot"], fits["rig"], fits["hard"]
    truth = [truth_alignment(rig, robot, i) for i in range(1, config.n_boards)]
    off = np.array([angles_deg(hard.alignment[i], truth[i - 1]) for i in range(1, config.n_boards)])
    print(f"\nA_i against the truth: {np.round(off, 2).tolist()} deg")
    assert np.max(off) < 2.5, off   # the bound is 3; with A_i's former 5 deg prior 2.95
    tilt = np.array([Rotation.from_matrix(rig.alignment[i]).as_rotvec() for i in range(1, 6)])
    assert np.degrees(np.max(np.linalg.norm(tilt - tilt.mean(axis=0), axis=1))) < 0.5   # one offset, not noise
    assert 1.0 < np.degrees(np.linalg.norm(tilt.mean(axis=0))) < 3.0
    pairwise = np.array([angles_deg(hard.alignment[i], rig.alignment[i] @ (robot.R_BS[i - 1].inv() * robot.R_BS[i])
                                    .as_matrix()) for i in range(1, config.n_boards)])
    assert np.mean(pairwise) > np.mean(off)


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
    their origins (3.2 and 1.7 deg from the exact-origin fit), joints 3-9 still take the Earth field (<= 0.7 deg);
    before, the whole chain fell back to fitted origins (up to 6.3 deg)."""
    stray, ideal = fits["stray"], fits["ideal"]
    assert stray.headings == "earth"
    off = off_deg(stray, ideal, config)
    assert np.max(off[2:]) < 1.0 and np.max(off[:2]) < 3.5, off
