"""The per-segment error-state filter of the fused estimator (eq:eskf-state, eq:eskf-update).

Each segment keeps a small rotation b (rotation vector) that corrects its
quaternion-chain direction, u_hat = exp([b]x) u_q, and its covariance P.
Between magnetic fixes P grows as a random walk; a fix u_m updates b through
the innovation y = Log(u_q -> u_m) - b. The component of b about u_q does not
change u_hat and no fix can see it: it is damped toward zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


def log_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Log(u -> v): the minimum rotation (rotation vector, perpendicular to u) taking unit u onto unit v."""
    axis = np.cross(u, v)
    s = np.linalg.norm(axis)
    angle = np.arctan2(s, float(np.dot(u, v)))
    if s < 1e-12:
        if np.dot(u, v) > 0:
            return np.zeros(3)
        # opposite: any perpendicular axis
        p = np.cross(u, [1.0, 0.0, 0.0])
        if np.linalg.norm(p) < 1e-6:
            p = np.cross(u, [0.0, 1.0, 0.0])
        return np.pi * p / np.linalg.norm(p)
    return angle * axis / s


@dataclass
class SegmentFilter:
    """b, P of one segment, with the random-walk and measurement noise of eq:eskf-state and eq:eskf-update.

    Parameters
    ----------
    sigma_b : random-walk density of the direction error, rad / sqrt(s)
    sigma_m : standard deviation of a magnetic fix's direction, rad
    damping_s : time constant of the decay of b's unobservable component about u_q
    """

    sigma_b: float
    sigma_m: float
    damping_s: float = 5.0
    p0: float = 0.1

    def __post_init__(self) -> None:
        for name in ("sigma_b", "sigma_m", "damping_s", "p0"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"segment filter: expected {name} > 0, got {v!r}")
        self.b = np.zeros(3)
        self.P = self.p0 * np.eye(3)

    def predict(self, dt_s: float, u_q: np.ndarray) -> np.ndarray:
        """P <- P + sigma_b^2 dt I (eq:eskf-state); damp b about u_q; return u_hat = exp([b]x) u_q."""
        if dt_s < 0:
            raise ValueError(f"segment filter: expected dt >= 0 s, got {dt_s}")
        self.P = self.P + (self.sigma_b**2 * dt_s) * np.eye(3)
        along = float(self.b @ u_q)
        self.b = self.b - (1.0 - np.exp(-dt_s / self.damping_s)) * along * u_q
        return self.direction(u_q)

    def direction(self, u_q: np.ndarray) -> np.ndarray:
        return Rotation.from_rotvec(self.b).apply(np.array(u_q, dtype=float))

    def update(self, u_q: np.ndarray, u_m: np.ndarray) -> np.ndarray:
        """One magnetic fix (eq:eskf-update); return the innovation y."""
        y = log_between(u_q, u_m) - self.b
        K = self.P @ np.linalg.inv(self.P + self.sigma_m**2 * np.eye(3))
        self.b = self.b + K @ y
        self.P = (np.eye(3) - K) @ self.P
        return y
