"""Simulated seconds per wall second of one robot with all sensors and the schedule."""

from __future__ import annotations

import statistics
import time


from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim import scenarios


def _rtf(n_modules: int, sim_seconds: float, repeats: int) -> tuple[float, float]:
    """Median real-time factor of a 3d-curl run, and of its bare physics stepped from the same state."""
    import copy

    import mujoco

    config = RobotConfig().with_modules(n_modules)
    full, physics = [], []
    for rep in range(repeats):
        sc = scenarios.build("3d-curl", config, seed=rep)
        plant = sc.make_plant(config, seed=rep)
        t0 = time.perf_counter()
        for _ in sc.frames(plant, sim_seconds):
            pass
        full.append(plant.time_s / (time.perf_counter() - t0))
        data = copy.copy(plant.data)
        steps = int(round(min(5.0, sim_seconds) / plant.dt_s))
        t0 = time.perf_counter()
        mujoco.mj_step(plant.model, data, nstep=steps)
        physics.append(steps * plant.dt_s / (time.perf_counter() - t0))
    return statistics.median(full), statistics.median(physics)


def _results(n: int, sim_seconds: float) -> list[dict]:
    full, physics = _rtf(n, sim_seconds, 3)
    return [{"name": f"sim_rtf_n{n}", "value": full, "unit": "sim s / wall s (3d-curl, all sensors and the schedule)"},
            {"name": f"sim_physics_rtf_n{n}", "value": physics, "unit": "sim s / wall s (MuJoCo steps alone, same run)"}]


def sim_rtf_n9(quick: bool = False) -> list[dict]:
    return _results(9, 10.0 if quick else 30.0)


def sim_rtf_n32(quick: bool = False) -> list[dict]:
    return _results(32, 5.0 if quick else 15.0)
