"""Fast coil field: evaluations per second and max relative error against magpylib."""

from __future__ import annotations

import statistics
import time

import numpy as np

from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.coil import fast_field_for, reference_field_C


def coil_field(quick: bool = False) -> list[dict]:
    config = RobotConfig()
    fast = fast_field_for(config)
    rng = np.random.default_rng(0)
    pts = rng.uniform(fast.lo, fast.hi, size=(200_000, 3))
    rates = []
    for _ in range(5):
        t0 = time.perf_counter()
        fast.field_C(pts)
        rates.append(len(pts) / (time.perf_counter() - t0))
    check = rng.uniform(fast.lo, fast.hi, size=(2000 if quick else 20000, 3))
    ref = reference_field_C(check, config.coil)
    err = np.linalg.norm(fast.field_C(check) - ref, axis=1) / np.linalg.norm(ref, axis=1)
    return [
        {"name": "coil_field_evals_per_s", "value": statistics.median(rates), "unit": "evaluations/s (batch of 200k)"},
        {"name": "coil_field_max_rel_error", "value": float(err.max()), "unit": "fraction, over the neighbour's reachable box"},
    ]
