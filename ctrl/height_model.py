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



@dataclass(frozen=True)
class HeightMap:
    """g(s): tip height above straight (m) at spool positions s (rad, from the reference), the lag tau and the
    dead time (s) between a spool's motion and the estimate's first response."""

    spool_rad: np.ndarray
    height_m: np.ndarray
    lag_s: float
    dead_time_s: float = 0.0

    def __post_init__(self) -> None:
        if len(self.spool_rad) < 3 or np.any(np.diff(self.spool_rad) <= 0):
            raise ValueError("height map: expected at least 3 increasing spool positions")
        if not np.all(np.isfinite(self.height_m)) or len(self.height_m) != len(self.spool_rad):
            raise ValueError("height map: expected one finite height per spool position")
        if not self.lag_s > 0:
            raise ValueError(f"height map: expected a positive lag, got {self.lag_s!r}")
        if not (np.isfinite(self.dead_time_s) and self.dead_time_s >= 0):
            raise ValueError(f"height map: expected a dead time >= 0 s, got {self.dead_time_s!r}")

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
