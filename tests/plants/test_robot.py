import dataclasses
import math

import pytest

from tdcr.plants.config_io import ConfigError
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.model import compile_model
from tdcr.plants.sim.spread import sample_spread
import numpy as np


def test_paper_geometry_defaults(config):
    assert config.pivot_spacing_m == pytest.approx(0.029)
    assert config.n_modules == 9 and config.n_boards == 10
    assert config.length_m == pytest.approx(0.261)  # the paper: nine 29 mm segments, 261 mm
    assert config.disk_diameter_m == pytest.approx(0.050)
    assert math.degrees(config.bend_limit_rad) == pytest.approx(30.0)
    assert config.tendons.count == 4
    assert config.coil.alpha == (0.085, 0.100, 0.050) and config.coil.beta_rad == (0.5, 0.2, -0.4)


def test_toml_round_trip(tmp_path, config):
    changed = dataclasses.replace(config, n_modules=8, tendons=dataclasses.replace(config.tendons, routing_radius_m=0.018))
    path = tmp_path / "robot.toml"
    path.write_text(changed.to_toml())
    assert RobotConfig.from_toml(path) == changed


@pytest.mark.parametrize("data, field", [
    ({"n_modules": 0}, "n_modules"),
    ({"n_modules": 65}, "n_modules"),
    ({"n_modules": 2.5}, "n_modules"),
    ({"tendons": {"stiffness_N_per_m": -1.0}}, "tendons.stiffness_N_per_m"),
    ({"sensors": {"mag_noise_T": float("nan")}}, "sensors.mag_noise_T"),
    ({"coil": {"alpha": [0.1, 0.2]}}, "coil.alpha"),
    ({"realism": {"twist": "yes"}}, "realism.twist"),
    ({"tendons": {"routing_radius_m": 0.024, "count": 4}, "disk_diameter_m": 0.04}, "tendons.routing_radius_m"),
])
def test_bad_values_name_the_field(data, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as err:
        RobotConfig.from_dict(data)
    assert "expected" in str(err.value) and "got" in str(err.value)


def test_unknown_key_is_rejected_with_its_path(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text("n_modules = 8\n[tendons]\nstifness_N_per_m = 3000.0\n")
    with pytest.raises(ConfigError, match=r"tendons\.stifness_N_per_m: unknown key"):
        RobotConfig.from_toml(path)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        RobotConfig.from_toml(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("n_modules = = 3")
    with pytest.raises(ConfigError, match="valid TOML"):
        RobotConfig.from_toml(bad)


@pytest.mark.parametrize("n", [1, 2, 8, 64])
def test_any_module_count_compiles(n, config):
    cfg = config.with_modules(n)
    model, index = compile_model(cfg, sample_spread(cfg, np.random.default_rng(0)))
    assert len(index.body_ids) == n + 1 and len(index.board_site_ids) == n + 1
    assert index.bend_qpos.shape == (n, 2)
    assert model.ntendon == 4


@pytest.mark.parametrize("data, field, why", [
    ({"bus": {"coil_on_s": 0.5}}, "bus.coil_on_s", "less than bus.pair_period_s"),
    ({"bus": {"coil_on_s": 0.3}}, "bus.coil_on_s", "less than bus.pair_period_s"),
    ({"bus": {"pair_period_s": 0.01}}, "bus.coil_on_s", "less than bus.pair_period_s"),
    ({"bus": {"mag_block_s": 0.01}}, "bus.coil_on_s", "at least one magnetometer round"),
    ({"bus": {"clock_resolution_s": 0.001}}, "bus.clock_resolution_s", "no coarser than bus.mag_block_s"),
    ({"sensors": {"mag_rate_hz": 500.0}}, "sensors.mag_integration_s", "at most one conversion period"),
    ({"joint_height_m": 0.03}, "joint_height_m", "less than the pivot spacing"),
    ({"disk_thickness_m": 0.009}, "disk_thickness_m", "less than half the joint height"),
    ({"neck_diameter_m": 0.05}, "neck_diameter_m", "less than disk_diameter_m"),
    ({"neck_diameter_m": 0.045}, "tendons.routing_radius_m", "outside the neck"),
    ({"mag_chip_offset_m": [0.02, 0.02, 0.0]}, "mag_chip_offset_m", "within the disk radius"),
    ({"spool": {"velocity_limit_rad_s": 0.02}}, "spool.velocity_limit_rad_s", "at least one velocity register unit"),
    ({"spool": {"current_unit_A": 0.9, "stall_tension_N": 10.0}}, "spool.current_unit_A", "finer than the stall current"),
    ({"coil": {"neighbour_field_T": 3.5e-4}}, "coil.neighbour_field_T", "full scale"),
])
def test_fields_that_do_not_fit_together_are_refused_by_name(data, field, why):
    """Each field alone is in range; together they make a schedule that never advances, parts that do not fit,
    or limits out of order."""
    with pytest.raises(ConfigError, match=field.replace(".", r"\.") + ": expected .*" + why):
        RobotConfig.from_dict(data)


def test_the_simulator_never_waits_on_a_schedule_that_cannot_advance(monkeypatch):
    from tdcr.plants.robot import BusConfig
    from tdcr.plants.sim import schedule
    from tdcr.plants.sim.plant import SimPlant

    stuck = BusConfig(pair_period_s=0.04, coil_on_s=0.04)  # each field valid; only RobotConfig sees the relation
    with pytest.raises(schedule.ScheduleError, match="never leave the burst"):
        next(schedule.events(stuck, 10))
    plant = SimPlant(RobotConfig(n_modules=2), seed=0)
    monkeypatch.setattr(schedule, "MAX_EVENTS_PER_FRAME", 3)  # a sweep of 3 boards needs 3 block reads and more
    with pytest.raises(schedule.ScheduleError, match="without an attitude frame"):
        for _ in range(10):
            plant.next_frame()


def test_a_pair_period_shorter_than_a_sweep_still_advances():
    """Bursts then alternate with single sweeps: slower frames, but frames."""
    from tdcr.plants.sim.plant import SimPlant

    plant = SimPlant(RobotConfig.from_dict({"bus": {"pair_period_s": 0.045}}), seed=0)
    records = plant.run_until(1.0)
    from tdcr.plants.measurements import AttitudeFrame
    assert 8 <= sum(isinstance(r, AttitudeFrame) for r in records) <= 12  # one 52 ms sweep per ~92 ms burst + sweep


@pytest.mark.parametrize("data, field, why", [
    ({"coil": {"outer_radius_m": 0.021}}, "coil.outer_radius_m", "a trace that fits on the disk"),
    ({"coil": {"pitch_m": 0.002}}, "coil.turns_per_layer", "turns that fit inside the outer radius"),
])
def test_a_coil_that_does_not_fit_its_board_is_refused(data, field, why):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.") + ": expected " + why):
        RobotConfig.from_dict(data)
