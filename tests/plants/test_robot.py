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
