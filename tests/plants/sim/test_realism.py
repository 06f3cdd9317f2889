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
    """The field the plant puts at two magnetometers, with every spool at 0 and then at 0.3 rad, no coil on.

    Read off each plant as built (its own switch, dipole and motors), not from an argument the test passes.
    """
    boards = np.array([1, 2])
    changes = {}
    for on in (True, False):
        plant = SimPlant(quiet(config, motor_stray_field=on), seed=3)
        assert plant.mags.pulse[0] < 0  # no coil pulse yet: the field is Earth's and the motors'
        lay = plant.index.sensors

        def field(spool_rad):
            rows = np.tile(plant.data.sensordata, (len(boards), 1))  # the resting chain, one row per board
            rows[:, lay.spool_pos] = spool_rad * plant.config.spool.radius_m  # the slider carries the spool angle
            return plant._true_fields_S(boards, rows, np.zeros(len(boards)))

        changes[on] = np.linalg.norm(field(0.0) - field(0.3), axis=1)
    on, off = changes[True], changes[False]
    assert 0.5e-6 < on[0] < 30e-6 and on[1] < on[0]  # a few uT near the base, falling off
    assert off.max() == 0.0


def test_planar_and_realism_off_models_have_fewer_dofs(config):
    spread = sample_spread(config, np.random.default_rng(0))
    full, _ = compile_model(config, spread)
    bare, _ = compile_model(quiet(config, twist=False, axial_compression=False), spread)
    planar, _ = compile_model(config, spread, planar=True)
    spools = config.tendons.count
    assert full.nv == 4 * config.n_modules + spools and bare.nv == 2 * config.n_modules + spools
    assert planar.nv == 2 * config.n_modules + spools  # slide + one hinge
