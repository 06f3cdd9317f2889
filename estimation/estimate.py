"""What an observer reports each attitude frame."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntFlag

import numpy as np


class Health(IntFlag):
    """Per-segment health flags (0 = healthy)."""

    OK = 0
    BAD_QUATERNION = 1        # the board's quaternion was NaN or zero: its last good attitude is held
    NO_MAGNETIC_FIX = 2       # no magnetic correction yet
    STALE_MAGNETIC_FIX = 4    # the last fix is older than a few correction periods
    BAD_FIELD = 8             # the coil field was zero, saturated or not settled: fix rejected


@dataclass(frozen=True, eq=False)
class Estimate:
    """The observer's estimate at one attitude frame.

    Attributes
    ----------
    t_s : the frame's stamp
    backbone_W : (N + 1, 3) pivots p_0..p_N in the base frame, m (eq:backbone)
    directions_W : (N, 3) unit joint directions u_hat_1..u_hat_N (on joints)
    tip_height_m : eq:height
    health : (N,) Health flags per segment
    covariance : (N, 3, 3) rotation-error covariance per segment, rad^2 (zero where not estimated)
    mag_fix_age_s : (N,) time since each joint's last magnetic fix (inf: none)
    """

    t_s: float
    backbone_W: np.ndarray
    directions_W: np.ndarray
    tip_height_m: float
    health: np.ndarray
    covariance: np.ndarray
    mag_fix_age_s: np.ndarray

    def __post_init__(self) -> None:
        for a in (self.backbone_W, self.directions_W, self.health, self.covariance, self.mag_fix_age_s):
            a.setflags(write=False)
        if not (np.all(np.isfinite(self.backbone_W)) and np.all(np.isfinite(self.directions_W))):
            raise FloatingPointError(f"estimate at t = {self.t_s}: expected finite points and directions, got NaN")

    @property
    def n_joints(self) -> int:
        return len(self.directions_W)
