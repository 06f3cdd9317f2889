"""Axial compression of the joints under tendon tension: link lengths for eq:backbone and eq:height.

The paper's chain keeps every link at its rest length L ("the fixed-length
approximation", which it names as violated under contact). Under tendon
tension the hourglass joints also shorten: with all tendons running the
whole chain, each joint carries their summed tension T, and shortens by
T / k_axial. The tension comes from the servos' Present Current:
T_k = I_k k_t / r_spool for a servo winding against its tendon. With that,
each link is L' = L - T / k_axial, the points are p_i = p_{i-1} + L' u_i, and
the tip height above the (uncompressed) straight configuration is
h = sum_i (L + L' u_{i,z}) = N (L - L') + L' sum_i (1 + u_{i,z}).

k_axial is the robot's, measured in a loaded session (the calibration's ``axial_stiffness_N_per_m``);
without one the observer keeps the paper's fixed length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: a link never shortens below this share of its rest length, whatever a current reading says
MIN_LENGTH_SHARE = 0.8


#: the servos' Present Current is smoothed per reading (~0.1 s, 5 readings at 50 Hz): one reading's noise is
#: ~1 N of tension. One constant for the observer's compression, the env's tension limit and the loaded session.
CURRENT_SMOOTHING = 0.2


def smoothed_current(previous_A: np.ndarray | None, reading_A: np.ndarray) -> np.ndarray:
    """The exponentially smoothed current after one more reading (the reading itself when there is none before)."""
    reading = np.asarray(reading_A, dtype=float)
    return reading if previous_A is None else previous_A + CURRENT_SMOOTHING * (reading - previous_A)


def tension_from_current_N(current_A: np.ndarray, spool_radius_m: float, torque_constant_Nm_per_A: float) -> np.ndarray:
    """Each tendon's tension from its servo's Present Current, T = I k_t / r_spool (negative readings count as none)."""
    return np.maximum(np.asarray(current_A, dtype=float), 0.0) * torque_constant_Nm_per_A / spool_radius_m


@dataclass(frozen=True)
class LinkCompression:
    """The joint's axial stiffness and the servos' constants that turn a current into a tension."""

    axial_stiffness_N_per_m: float
    spool_radius_m: float
    torque_constant_Nm_per_A: float

    def __post_init__(self) -> None:
        for name in ("axial_stiffness_N_per_m", "spool_radius_m", "torque_constant_Nm_per_A"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"link compression: expected {name} > 0, got {v!r}")

    def tension_N(self, current_A: np.ndarray) -> np.ndarray:
        """Each tendon's tension from its servo's current (negative readings count as none)."""
        return tension_from_current_N(current_A, self.spool_radius_m, self.torque_constant_Nm_per_A)

    def link_length_m(self, rest_length_m: float, current_A: np.ndarray) -> float:
        """L' = L - sum_k T_k / k_axial, never below MIN_LENGTH_SHARE L."""
        shorter = float(np.sum(self.tension_N(current_A))) / self.axial_stiffness_N_per_m
        return max(MIN_LENGTH_SHARE * rest_length_m, rest_length_m - shorter)
