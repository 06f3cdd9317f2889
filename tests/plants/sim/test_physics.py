"""Physics of the simulated chain: rest, tendon pulls, slack, limits, loads, statics, friction, stability."""

import dataclasses

import numpy as np
import pytest

from tdcr.plants.sim.plant import SimPlant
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


@pytest.mark.parametrize("module_mass_kg", [None, 1.0], ids=["paper-module", "heavy-module"])
def test_single_joint_static_equilibrium(config, module_mass_kg):
    """N = 1, no twist or compression: k theta + m g (L/2) sin theta = sum_k T_k * moment arm_k.

    The module's centre of mass hangs L/2 below its pivot (midway to the next pivot). With the paper's 20 g
    module gravity's share (~0.7 mN m at 14 deg) is within the friction slack, so a second case weights the
    module to 1 kg: gravity then carries more of the tendon's torque than the neck does, and a centre of mass
    anywhere but L/2 below the pivot misses the balance by tens of mN m.
    """
    cfg = quiet(config.with_modules(1), twist=False, axial_compression=False, manufacturing_spread=False)
    if module_mass_kg is not None:
        cfg = dataclasses.replace(cfg, module_mass_kg=module_mass_kg)
    plant = SimPlant(cfg, seed=0, planar=True)
    wind(plant, 0, 0.5, 1.5, free_others=True)
    truth = last_truth(plant.run_until(plant.time_s + 4.0))
    theta = float(plant.data.qpos[plant.index.bend_qpos[0, 1]])
    r, h = cfg.tendons.routing_radius_m, cfg.joint_height_m / 2 + cfg.disk_thickness_m / 2

    def length(th, angle):
        """Tendon from the base hole to the module hole, the module turned by th about y."""
        hole = np.array([r * np.cos(angle), r * np.sin(angle)])
        c, s = np.cos(th), np.sin(th)
        p = np.array([c * hole[0] - s * h, hole[1], -s * hole[0] - c * h])
        return np.linalg.norm(np.array([hole[0], hole[1], h]) - p)

    torque = 0.0  # about y, from every taut tendon (the torque-off ones hold their backdrive friction)
    for k, tension in enumerate(truth.tendon_tension_N):
        angle = 2 * np.pi * k / cfg.tendons.count
        torque += -tension * (length(theta + 1e-6, angle) - length(theta - 1e-6, angle)) / 2e-6
    m, L = cfg.module_mass_kg, cfg.pivot_spacing_m
    elastic = cfg.joint_stiffness_Nm_per_rad * theta
    gravity = m * 9.81 * (L / 2) * np.sin(theta)
    assert abs(theta) > np.radians(5)
    if module_mass_kg is not None:
        assert abs(gravity) > abs(elastic)  # the case is gravity's: ~31 mN m against the neck's ~26 mN m
        assert abs(gravity) > 20 * 1.5 * cfg.tendons.joint_friction_Nm
    # joint friction (0.4 mN m) is the slack
    assert torque == pytest.approx(elastic + gravity, abs=1.5 * cfg.tendons.joint_friction_Nm)


def test_joint_friction_holds_a_hysteresis_loop(config):
    """A joint driven up and back down by a slow external torque ends on different sides of its
    friction-free equilibrium: the loop's width is about 2 F / k (Coulomb friction F)."""
    from tdcr.plants.sim.plant import HandForce

    def angle_at(cfg, down: bool) -> float:
        plant = SimPlant(cfg, seed=0, planar=True)
        plant.set_torque_enabled([False] * 4)
        theta = plant.index.bend_qpos[0, 1]
        peak, mid = 0.008, 0.004  # N m about y: small enough that the tendons stay slack
        steps = 40
        path = list(np.linspace(0, peak, steps)) + list(np.linspace(peak, mid, steps // 2)) if down else \
            list(np.linspace(0, mid, steps // 2))
        for tau in path:
            plant.set_hand(HandForce(modules=(1,), torque_W=(0.0, float(tau), 0.0)))
            plant.run_until(plant.time_s + 0.05)
        plant.run_until(plant.time_s + 0.5)
        return float(plant.data.qpos[theta])

    cfg = quiet(config.with_modules(1), twist=False, axial_compression=False)
    width = angle_at(cfg, down=True) - angle_at(cfg, down=False)
    k = cfg.joint_stiffness_Nm_per_rad + cfg.module_mass_kg * 9.81 * cfg.pivot_spacing_m / 2
    assert width == pytest.approx(2 * cfg.tendons.joint_friction_Nm / k, rel=0.3)
    frictionless = dataclasses.replace(cfg, tendons=dataclasses.replace(cfg.tendons, joint_friction_Nm=0.0))
    assert abs(angle_at(frictionless, down=True) - angle_at(frictionless, down=False)) < 0.1 * width


def test_thirty_minutes_at_the_defaults_stay_finite_and_within_limits(config):
    """Cyclic curls into the joint stops for 30 min of simulated time (the paper's static-hold length)."""
    from tdcr.plants.sim import scenarios

    sc = scenarios.build("3d-curl", config, seed=11)
    plant = sc.make_plant(config, seed=11, truth_rate_hz=10.0)
    # the stop is a soft constraint: the tip module chatters on it by ~2 deg at the curl's peaks, and it
    # yields ~4 deg under the servo's stall force
    lim = config.bend_limit_rad + np.radians(4.5)
    worst = 0.0
    for _ in sc.frames(plant, 1800.0):
        q = plant.data.qpos[plant.index.bend_qpos[plant.index.bend_qpos >= 0]]
        worst = max(worst, float(np.abs(q).max()))
    assert np.all(np.isfinite(plant.data.qpos)) and np.all(np.isfinite(plant.data.qvel))
    assert worst < lim


def test_spool_states_report_dynamixel_register_resolution(config):
    plant = SimPlant(config, seed=8)
    records = wind(plant, 0, 1.3, 1.0)
    states = [r for r in records if hasattr(r, "goal_velocity_rad_s")]
    pos = np.array([s.position_rad for s in states])
    vel = np.array([s.velocity_rad_s for s in states])
    tick = 2 * np.pi / config.spool.ticks_per_rev
    unit = config.spool.velocity_unit_rev_per_min * 2 * np.pi / 60
    np.testing.assert_allclose(pos / tick, np.round(pos / tick), atol=1e-9)
    np.testing.assert_allclose(vel / unit, np.round(vel / unit), atol=1e-9)
    # the servo followed its 1.3 rad/s goal (profile acceleration first), winding tendon 0
    assert pos[-1, 0] == pytest.approx(1.3 * 1.0 - 1.3**2 / (2 * config.spool.acceleration_limit_rad_s2), abs=0.08)
    assert vel[-1, 0] == pytest.approx(1.3, abs=0.05)


def test_present_current_reads_the_tendon_tension_of_torque_on_servos(config):
    """I = T r / k_t (plus 5 mA noise, 2.69 mA units) while the servo holds; zero while torque-off."""
    from tdcr.plants.measurements import GroundTruth, SpoolState

    plant = SimPlant(config, seed=5)
    plant.set_torque_enabled(np.array([True, False, False, False]))
    states, truths = [], []
    while plant.time_s < 4.0:
        plant.command(np.array([1.5 if plant.time_s < 2.5 else 0.0, 0, 0, 0]))
        for r in plant.next_frame():
            (states if isinstance(r, SpoolState) else truths if isinstance(r, GroundTruth) else []).append(r)
    held = [s for s in states if s.t_s > 3.0]
    current = np.array([s.current_A for s in held])
    tension = np.mean([g.tendon_tension_N for g in truths if g.t_s > 3.0], axis=0)
    sp = config.spool
    assert tension[0] > 2.0                                   # the tendon is loaded
    assert np.mean(current[:, 0]) * sp.torque_constant_Nm_per_A / sp.radius_m == pytest.approx(tension[0], rel=0.1)
    np.testing.assert_array_equal(current[:, 1:], 0.0)
    np.testing.assert_allclose(current[:, 0] / sp.current_unit_A, np.round(current[:, 0] / sp.current_unit_A), atol=1e-9)


def test_writing_torque_on_to_a_servo_that_holds_it_changes_nothing(config):
    """Torque Enable written again (a driver that repeats its settings, the servo emulator on every goal) leaves a
    winding servo winding: only a servo switched on anchors its set point where its spool is."""
    twice, once = SimPlant(config, seed=5), SimPlant(config, seed=5)
    for plant in (twice, once):
        plant.set_torque_enabled([True, False, False, False])
        plant.command([1.5, 0.0, 0.0, 0.0])
    for _ in range(40):  # every 50 ms, as the emulator's servos pass each goal on
        twice.set_torque_enabled([True, False, False, False])
        twice.run_until(twice.time_s + 0.05)
    once.run_until(twice.time_s)
    a, b = last_truth(twice.run_until(twice.time_s + 0.01)), last_truth(once.run_until(once.time_s + 0.01))
    assert a.tip_height_m(config.pivot_spacing_m) > 0.01  # it wound in
    np.testing.assert_allclose(a.backbone_W, b.backbone_W, atol=1e-4)
