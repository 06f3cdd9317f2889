"""Small drivers shared by the simulation tests."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.measurements import GroundTruth
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.plant import SimPlant


def quiet(config: RobotConfig, **realism) -> RobotConfig:
    """The config with the named realism switches set (e.g. twist=False)."""
    return dataclasses.replace(config, realism=dataclasses.replace(config.realism, **realism))


def last_truth(records) -> GroundTruth:
    return [r for r in records if isinstance(r, GroundTruth)][-1]


def relative_bends_rad(truth: GroundTruth) -> np.ndarray:
    """(N,) angle between each body's axis and its parent's (bend, twist excluded)."""
    R = Rotation.from_quat(truth.body_quat_xyzw)
    e = np.array([0.0, 0.0, -1.0])
    axes = R.apply(e)
    return np.arccos(np.clip(np.sum(axes[1:] * axes[:-1], axis=1), -1.0, 1.0))


def wind(plant: SimPlant, tendon: int, velocity_rad_s: float, seconds: float, free_others: bool = True):
    """Wind one spool at a constant velocity for a while, the others torque-off."""
    n = plant.config.tendons.count
    enabled = np.ones(n, dtype=bool)
    if free_others:
        enabled[:] = False
        enabled[tendon] = True
    plant.set_torque_enabled(enabled)
    v = np.zeros(n)
    v[tendon] = velocity_rad_s
    plant.command(v)
    records = plant.run_until(plant.time_s + seconds)
    plant.command(np.zeros(n))
    return records
