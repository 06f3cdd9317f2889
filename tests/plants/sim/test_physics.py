"""Physics of the simulated chain: rest, tendon pulls, slack, limits, loads, statics, stability."""

import numpy as np
import pytest

from plants.measurements import GroundTruth
from plants.sim.plant import SimPlant
from tests.plants.sim.helpers import last_truth, quiet, relative_bends_rad, wind


def test_straight_robot_at_rest_stays_straight(config):
    plant = SimPlant(config, seed=3)
    truth = last_truth(plant.run_until(5.0))
    assert np.degrees(relative_bends_rad(truth)).max() < 0.3
    np.testing.assert_allclose(truth.backbone_W[:, :2], 0.0, atol=2e-4)
    # hanging straight, joint i carries the weight of the N - i + 1 modules below it
    n, k = config.n_modules, config.realism.axial_stiffness_N_per_m
    sag = sum((n - i + 1) * config.module_mass_kg * 9.81 / k for i in range(1, n + 1))
    assert truth.tip_height_m(config.pivot_spacing_m) == pytest.approx(-sag, rel=0.02)


@pytest.mark.parametrize("tendon", [0, 1, 2, 3])
def test_pulling_a_tendon_bends_toward_it_and_raises_the_tip(config, tendon):
    plant = SimPlant(config, seed=tendon)
    wind(plant, tendon, 1.5, 2.0)
    truth = last_truth(plant.run_until(plant.time_s + 1.0))
    angle = 2 * np.pi * tendon / config.tendons.count
    toward = np.array([np.cos(angle), np.sin(angle)])
    tip_xy = truth.backbone_W[-1, :2]
    assert tip_xy @ toward > 0.03                       # moved toward the tendon's side
    sideways = toward[0] * tip_xy[1] - toward[1] * tip_xy[0]
    assert abs(sideways) < 0.1 * (tip_xy @ toward)  # and not sideways
    assert truth.tip_height_m(config.pivot_spacing_m) > 0.01
    assert truth.tendon_tension_N[tendon] > 0.5


def test_a_slack_tendon_pushes_nothing(config):
    plant = SimPlant(config, seed=5)
    records = wind(plant, 0, -2.0, 2.0, free_others=False)  # pay tendon 0 out 40 mm: slack
    truth = last_truth(records + plant.run_until(plant.time_s + 1.0))
    assert truth.tendon_tension_N[0] == 0.0
    assert np.degrees(relative_bends_rad(truth)).max() < 0.3


def test_joint_limits_hold_under_a_hard_pull(config):
    plant = SimPlant(config, seed=6)
    wind(plant, 1, 3.0, 6.0)  # far past the workspace: every joint at its stop
    assert plant.tendon_tension_N()[1] <= config.spool.stall_tension_N * 1.2  # the servo stalled
    # the stop is a soft constraint: at the 30 N stall, with every joint on its stop, it yields ~4 deg
    lim = config.bend_limit_rad + np.radians(5.0)
    q = plant.data.qpos[plant.index.bend_qpos[plant.index.bend_qpos >= 0]]
    assert np.abs(q).max() < lim
    assert np.all(np.isfinite(plant.data.qpos))


def test_a_tip_load_lowers_the_tip_and_removing_it_restores_it(config):
    plant = SimPlant(config, seed=7)
    wind(plant, 0, 1.5, 2.0)
    L = config.pivot_spacing_m
    h_curled = last_truth(plant.run_until(plant.time_s + 2.0)).tip_height_m(L)
    plant.attach_tip_load()  # 500 g
    h_loaded = last_truth(plant.run_until(plant.time_s + 3.0)).tip_height_m(L)
    plant.detach_tip_load()
    h_back = last_truth(plant.run_until(plant.time_s + 8.0)).tip_height_m(L)  # the chain swings back first
    assert h_loaded < h_curled - 0.01
    assert h_back == pytest.approx(h_curled, abs=0.004)  # joint friction leaves a little hysteresis
    with pytest.raises(ValueError, match="expected a mass >= 0 kg"):
        plant.attach_tip_load(-1.0)


def test_single_joint_static_equilibrium(config):
    """N = 1 with no twist or compression: k theta + m g (L/2) sin theta = T * moment arm."""
    cfg = quiet(config.with_modules(1), twist=False, axial_compression=False, manufacturing_spread=False)
    plant = SimPlant(cfg, seed=0, planar=True)
    wind(plant, 0, 0.5, 1.5, free_others=True)
    truth = last_truth(plant.run_until(plant.time_s + 4.0))
    theta = float(plant.data.qpos[plant.index.bend_qpos[0, 1]])
    tension = truth.tendon_tension_N[0]
    # tendon 0 runs from the base hole (r, 0, h) to the module hole R_y(theta) (r, 0, -h)
    r, h = cfg.tendons.routing_radius_m, cfg.joint_height_m / 2 + cfg.disk_thickness_m / 2

    def length(th):
        c, s = np.cos(th), np.sin(th)
        p = np.array([c * r + s * (-h), 0.0, -s * r + c * (-h)])
        return np.linalg.norm(np.array([r, 0.0, h]) - p)

    arm = -(length(theta + 1e-6) - length(theta - 1e-6)) / 2e-6
    m, L = cfg.module_mass_kg, cfg.pivot_spacing_m
    restoring = cfg.joint_stiffness_Nm_per_rad * abs(theta) + m * 9.81 * (L / 2) * np.sin(abs(theta))
    assert abs(theta) > np.radians(5)
    assert tension * abs(arm) == pytest.approx(restoring, rel=0.05)  # joint friction is the slack


def test_thirty_minutes_at_the_defaults_stay_finite_and_within_limits(config):
    """Cyclic curls into the joint stops for 30 min of simulated time (the paper's static-hold length)."""
    from plants.sim import scenarios

    sc = scenarios.build("3d-curl", config, seed=11)
    plant = sc.make_plant(config, seed=11, truth_rate_hz=10.0)
    lim = config.bend_limit_rad + np.radians(2.0)
    spool = np.zeros(config.tendons.count)
    worst = 0.0
    while plant.time_s < 1800.0:
        sc.drive(plant, plant.time_s, spool)
        for r in plant.next_frame():
            if hasattr(r, "goal_velocity_rad_s"):
                spool = r.position_rad
        q = plant.data.qpos[plant.index.bend_qpos[plant.index.bend_qpos >= 0]]
        worst = max(worst, float(np.abs(q).max()))
    assert np.all(np.isfinite(plant.data.qpos)) and np.all(np.isfinite(plant.data.qvel))
    assert worst < lim
