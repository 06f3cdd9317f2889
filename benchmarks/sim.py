"""Simulated seconds per wall second of one robot with all sensors and the schedule."""

from __future__ import annotations

import statistics
import time

import numpy as np

from plants.robot import RobotConfig
from plants.sim import scenarios


def _rtf(n_modules: int, sim_seconds: float, repeats: int) -> float:
    config = RobotConfig().with_modules(n_modules)
    values = []
    for rep in range(repeats):
        sc = scenarios.build("3d-curl", config, seed=rep)
        plant = sc.make_plant(config, seed=rep)
        spool = np.zeros(config.tendons.count)
        t0 = time.perf_counter()
        while plant.time_s < sim_seconds:
            sc.drive(plant, plant.time_s, spool)
            for r in plant.next_frame():
                if hasattr(r, "goal_velocity_rad_s"):
                    spool = r.position_rad
        values.append(plant.time_s / (time.perf_counter() - t0))
    return statistics.median(values)


def sim_rtf_n9(quick: bool = False) -> list[dict]:
    return [{"name": "sim_rtf_n9", "value": _rtf(9, 10.0 if quick else 30.0, 3), "unit": "sim s / wall s"}]


def sim_rtf_n32(quick: bool = False) -> list[dict]:
    return [{"name": "sim_rtf_n32", "value": _rtf(32, 5.0 if quick else 15.0, 3), "unit": "sim s / wall s"}]
