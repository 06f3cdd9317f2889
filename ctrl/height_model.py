"""The reduced model of the tip height that the MPC plans with: a static map h = g(s) and a first-order lag.

Which model, and why: the chain's dynamics (40 degrees of freedom, stops,
slack, friction) are far faster than a 54 ms control period except for one
thing, how the tip height follows the tendon (a lag of ~0.1-0.2 s); and the
quasi-static relation between the active spool's position s and the tip
height is strongly nonlinear (slack first, then a steepening curve). So the
model is identified from the simulated robot rather than derived: a slow
ramp of the chosen tendon gives the static map g(s) (a table, slopes by
finite differences), a step gives the lag tau. The MPC linearizes g along
its predicted trajectory each step and corrects the map's offset (a tip
load, axial compression) with a disturbance estimate, so the table needs to
be right in shape, not in absolute value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.plants.files import cached_file, write_atomically
from tdcr.plants.robot import RobotConfig

#: identification: the ramp's speed (slow enough to be quasi-static) and how far it goes
RAMP_RAD_S = 0.3
RAMP_TOP_M = 0.120


@dataclass(frozen=True)
class HeightMap:
    """g(s): tip height above straight (m) at spool positions s (rad, from the reference), and the lag tau."""

    spool_rad: np.ndarray
    height_m: np.ndarray
    lag_s: float

    def __post_init__(self) -> None:
        if len(self.spool_rad) < 3 or np.any(np.diff(self.spool_rad) <= 0):
            raise ValueError("height map: expected at least 3 increasing spool positions")
        if not self.lag_s > 0:
            raise ValueError(f"height map: expected a positive lag, got {self.lag_s!r}")

    def height(self, s_rad: np.ndarray) -> np.ndarray:
        """g(s), extrapolated linearly beyond the table."""
        s = np.asarray(s_rad, dtype=float)
        h = np.interp(s, self.spool_rad, self.height_m)
        lo, hi = self.spool_rad[[0, -1]]
        slope_hi = (self.height_m[-1] - self.height_m[-2]) / (self.spool_rad[-1] - self.spool_rad[-2])
        return np.where(s > hi, self.height_m[-1] + slope_hi * (s - hi), np.where(s < lo, self.height_m[0], h))

    def slope(self, s_rad: np.ndarray) -> np.ndarray:
        """dg/ds (m/rad), from the table's segments; never below ``min_slope`` so the tendon keeps authority."""
        s = np.asarray(s_rad, dtype=float)
        seg = np.clip(np.searchsorted(self.spool_rad, s) - 1, 0, len(self.spool_rad) - 2)
        g = (self.height_m[seg + 1] - self.height_m[seg]) / (self.spool_rad[seg + 1] - self.spool_rad[seg])
        return np.maximum(g, self.min_slope)

    @property
    def min_slope(self) -> float:
        """A tenth of the table's mean slope: the slack region still points the planner the right way."""
        return 0.1 * float((self.height_m[-1] - self.height_m[0]) / (self.spool_rad[-1] - self.spool_rad[0]))


def identify_height_map(config: RobotConfig, *, tendon: int = 0, robot_seed: int = 0,
                        use_cache: bool = True) -> HeightMap:
    """Ramp the tendon slowly on the simulated robot (true height, no load) and fit the lag from a step."""
    path = cached_file("height_map", config.to_toml(), tendon, robot_seed, RAMP_RAD_S, RAMP_TOP_M, 1)
    if use_cache and path.exists():
        with np.load(path) as z:
            return HeightMap(z["spool_rad"], z["height_m"], float(z["lag_s"]))
    s, h = _ramp(config, tendon, robot_seed)
    grid = np.linspace(0.0, s[-1], 41)
    # the ramp's own lag is removed by a tiny shift: at 0.3 rad/s, tau ~ 0.15 s is 0.05 rad
    table = HeightMap(grid, np.maximum.accumulate(np.interp(grid, s, h)), 0.15)
    hm = HeightMap(grid, table.height_m, _fit_lag(config, tendon, robot_seed, table))
    if use_cache:
        write_atomically(path, lambda f: np.savez(f, spool_rad=hm.spool_rad, height_m=hm.height_m, lag_s=hm.lag_s))
    return hm


def _plant(config: RobotConfig, tendon: int, robot_seed: int):
    from tdcr.plants.sim.plant import SimPlant

    plant = SimPlant(config, seed=robot_seed, robot_seed=robot_seed)
    enabled = np.zeros(config.tendons.count, dtype=bool)
    enabled[tendon] = True
    plant.set_torque_enabled(enabled)
    return plant


def _run(plant, tendon: int, velocity_at, until_s: float) -> np.ndarray:
    """(t, spool, true height) rows while commanding velocity_at(t) on the tendon."""
    from tdcr.plants.measurements import GroundTruth, SpoolState

    rows, s = [], 0.0
    L = plant.config.pivot_spacing_m
    while plant.time_s < until_s:
        v = np.zeros(plant.config.tendons.count)
        v[tendon] = velocity_at(plant.time_s)
        plant.command(v)
        for r in plant.next_frame():
            if isinstance(r, SpoolState):
                s = float(r.position_rad[tendon])
            elif isinstance(r, GroundTruth):
                rows.append((r.t_s, s, r.tip_height_m(L)))
    return np.array(rows)


def _ramp(config: RobotConfig, tendon: int, robot_seed: int) -> tuple[np.ndarray, np.ndarray]:
    plant = _plant(config, tendon, robot_seed)
    rows = _run(plant, tendon, lambda t: RAMP_RAD_S if t > 0.5 else 0.0, 0.5 + 40.0)
    s0 = rows[rows[:, 0] < 0.5, 1].mean()
    top = np.flatnonzero(rows[:, 2] >= RAMP_TOP_M)
    rows = rows[: top[0] + 1] if len(top) else rows
    s, h = rows[:, 1] - s0, rows[:, 2]
    keep = np.concatenate([[True], np.diff(s) > 1e-6])
    return s[keep], h[keep]


def _fit_lag(config: RobotConfig, tendon: int, robot_seed: int, table: HeightMap) -> float:
    """tau minimizing the error of h_dot = (g(s) - h) / tau against a fast pull-and-hold of the tendon."""
    plant = _plant(config, tendon, robot_seed)
    s_top = float(np.interp(0.5 * RAMP_TOP_M, table.height_m, table.spool_rad))
    rows = _run(plant, tendon, lambda t: 2.5 if 0.5 < t < 0.5 + s_top / 2.5 else 0.0, 0.5 + s_top / 2.5 + 2.0)
    t, s, h = rows.T
    target = table.height(s - s[t < 0.5].mean())
    best = None
    for tau in np.arange(0.02, 0.6, 0.01):
        model = np.empty_like(h)
        model[0] = h[0]
        for k in range(1, len(h)):
            dt = t[k] - t[k - 1]
            model[k] = model[k - 1] + dt / (tau + dt) * (target[k - 1] - model[k - 1])
        err = float(np.mean((model - h) ** 2))
        if best is None or err < best[0]:
            best = (err, float(tau))
    return best[1]
