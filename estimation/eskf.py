"""The per-segment error-state filter of the fused estimator (eq:eskf-state, eq:eskf-update).

Each segment keeps a small rotation b (rotation vector) that corrects its
quaternion-chain direction, u_hat = exp([b]x) u_q, and its covariance P.
Between magnetic fixes P grows as a random walk; a fix u_m updates b through
the innovation y = Log(u_q -> u_m) - b. The component of b about u_q does not
change u_hat and no fix can see it: it is damped toward zero.
"""

from __future__ import annotations

import numpy as np

from estimation.fast_chain import rotate_by_rotvecs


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


class SegmentFilterBank:
    """b (N, 3) and P (N, 3, 3) of every segment, with eq:eskf-state and eq:eskf-update.

    Parameters
    ----------
    n : segments (joints)
    sigma_b : random-walk density of the direction error, rad / sqrt(s)
    sigma_m : standard deviation of a magnetic fix's direction, rad
    damping_s : time constant of the decay of b's unobservable component about u_q
    p0 : initial variance, rad^2
    """

    def __init__(self, n: int, sigma_b: float, sigma_m: float, damping_s: float = 5.0, p0: float = 0.1) -> None:
        for name, v in (("sigma_b", sigma_b), ("sigma_m", sigma_m), ("damping_s", damping_s), ("p0", p0)):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"segment filter: expected {name} > 0, got {v!r}")
        if n < 1:
            raise ValueError(f"segment filter: expected at least one segment, got {n}")
        self.sigma_b, self.sigma_m, self.damping_s, self.p0 = sigma_b, sigma_m, damping_s, p0
        self.b = np.zeros((n, 3))
        self.P = np.tile(p0 * np.eye(3), (n, 1, 1))

    def predict(self, dt_s: float, u_q: np.ndarray) -> np.ndarray:
        """P <- P + sigma_b^2 dt I (eq:eskf-state); damp b about u_q; return u_hat = exp([b]x) u_q (N, 3)."""
        if dt_s < 0:
            raise ValueError(f"segment filter: expected dt >= 0 s, got {dt_s}")
        self.P = self.P + (self.sigma_b**2 * dt_s) * np.eye(3)
        along = np.sum(self.b * u_q, axis=1, keepdims=True)
        self.b = self.b - (1.0 - np.exp(-dt_s / self.damping_s)) * along * u_q
        return self.directions(u_q)

    def directions(self, u_q: np.ndarray) -> np.ndarray:
        return rotate_by_rotvecs(self.b, np.ascontiguousarray(u_q, dtype=float))

    def update(self, i: int, u_q: np.ndarray, u_m: np.ndarray) -> np.ndarray:
        """One magnetic fix of segment i (eq:eskf-update); return the innovation y."""
        y = log_between(u_q, u_m) - self.b[i]
        P = self.P[i]
        K = P @ np.linalg.inv(P + self.sigma_m**2 * np.eye(3))
        self.b[i] = self.b[i] + K @ y
        self.P[i] = (np.eye(3) - K) @ P
        return y
