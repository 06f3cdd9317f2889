"""Each realism switch changes what it says and nothing breaks with it off."""

import numpy as np
import pytest

from tdcr.plants.sim.model import compile_model
from tdcr.plants.sim.plant import HandForce, SimPlant
from tdcr.plants.sim.spread import sample_spread
from tests.plants.sim.helpers import last_truth, quiet


def test_axial_compression_shortens_loaded_joints_only_when_on(config):
    for on in (True, False):
        plant = SimPlant(quiet(config, axial_compression=on), seed=1)
        plant.attach_tip_load(0.5)
        truth = last_truth(plant.run_until(3.0))
        lengths = np.linalg.norm(np.diff(truth.backbone_W, axis=0), axis=1)
        if on:
            k = config.realism.axial_stiffness_N_per_m
            # hanging, the load and the modules below it pull each joint: it stretches by F / k
            assert np.abs(lengths - config.pivot_spacing_m).max() > 0.5 * 0.5 * 9.81 / k
        else:
            np.testing.assert_allclose(lengths, config.pivot_spacing_m, atol=1e-7)


def test_twist_needs_its_switch_and_a_hand(config):
    torque = HandForce(modules=(9,), torque_W=(0.0, 0.0, 0.01))
    twists = {}
    for on in (True, False):
        plant = SimPlant(quiet(config, twist=on), seed=2)
        plant.set_hand(torque)
        plant.run_until(2.0)
        q = plant.data.qpos[plant.index.twist_qpos] if len(plant.index.twist_qpos) else np.zeros(1)
        twists[on] = np.abs(q).max()
    assert twists[True] == pytest.approx(0.01 / config.realism.twist_stiffness_Nm_per_rad, rel=0.1)
    assert twists[False] == 0.0


def test_manufacturing_spread_switch(config):
    off = sample_spread(quiet(config, manufacturing_spread=False), np.random.default_rng(0))
    on = sample_spread(config, np.random.default_rng(0))
    assert np.abs(off.coil_offset_S).max() == 0.0 and np.allclose(off.R_SC.magnitude(), 0.0)
    np.testing.assert_allclose(off.mag_offset_S, np.tile(config.mag_chip_offset_m, (config.n_boards, 1)))
    assert np.abs(on.coil_offset_S).max() > 0 and on.R_SC.magnitude().max() > 0


def test_motor_stray_field_moves_with_the_spool_only_when_on(config):
    from tdcr.plants.sim.fast_sensors import ambient_field_S
    from tdcr.plants.sim.plant import MOTOR_GEAR_RATIO

    for on in (True, False):
        plant = SimPlant(quiet(config, motor_stray_field=on), seed=3)
        boards = [1, 2]
        p_W = plant.data.site_xpos[plant.index.board_site_ids[boards]]
        R = plant.data.site_xmat[plant.index.board_site_ids[boards]].reshape(-1, 3, 3)
        dipole = config.realism.motor_dipole_A_m2 if on else 0.0

        def field(spool):
            return ambient_field_S(p_W, R, plant.spread.mag_offset_S[boards], spool, plant.motor_pos_W,
                                   plant._motor_radial, MOTOR_GEAR_RATIO, dipole, plant.earth_W)

        change = np.linalg.norm(field(np.zeros((2, 4))) - field(np.full((2, 4), 0.3)), axis=1)
        if on:
            assert 0.5e-6 < change[0] < 30e-6 and change[1] < change[0]  # a few uT near the base, falling off
        else:
            assert change.max() == 0.0


def test_planar_and_realism_off_models_have_fewer_dofs(config):
    spread = sample_spread(config, np.random.default_rng(0))
    full, _ = compile_model(config, spread)
    bare, _ = compile_model(quiet(config, twist=False, axial_compression=False), spread)
    planar, _ = compile_model(config, spread, planar=True)
    spools = config.tendons.count
    assert full.nv == 4 * config.n_modules + spools and bare.nv == 2 * config.n_modules + spools
    assert planar.nv == 2 * config.n_modules + spools  # slide + one hinge
