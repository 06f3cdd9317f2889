"""The per-segment error-state filter of the fused estimator (eq:eskf-state, eq:eskf-update).

Each segment keeps a small rotation b (rotation vector) that corrects its
quaternion-chain direction, u_hat = exp([b]x) u_q, and its covariance P.
Between magnetic fixes P grows as a random walk; a fix u_m updates b through
the innovation y = Log(u_q -> u_m) - b. The component of b about u_q does not
change u_hat and no fix can see it: it is damped toward zero.
"""

from __future__ import annotations

import numpy as np

from tdcr.estimation.fast_chain import rotate_by_rotvecs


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
    update : "paper" (eq:eskf-update as written: the innovation Log(u_q -> u_m) - b
        measures b directly, H = I) or "tangent" (the linearized measurement
        u_m = exp([b]x) u_q: H = -[u_hat]x, so a fix informs only the two
        directions of b it can see, and b's part along world z, a heading
        error, is learnt across poses; the part about u_q is then damped
        only slowly, with ``tangent_damping_s``)
    tangent_damping_s : the damping time constant in the "tangent" update
    """

    def __init__(self, n: int, sigma_b: float, sigma_m: float, damping_s: float = 5.0, p0: float = 0.1,
                 update: str = "paper", tangent_damping_s: float = 600.0) -> None:
        if update not in ("paper", "tangent"):
            raise ValueError(f"segment filter: expected update 'paper' or 'tangent', got {update!r}")
        self.mode = update
        self.damping_now_s = damping_s if update == "paper" else tangent_damping_s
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
        self.b = self.b - (1.0 - np.exp(-dt_s / self.damping_now_s)) * along * u_q
        return self.directions(u_q)

    def directions(self, u_q: np.ndarray) -> np.ndarray:
        return rotate_by_rotvecs(self.b, np.ascontiguousarray(u_q, dtype=float))

    def _tangent_terms(self, i: int, u_q: np.ndarray, u_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tangent update's innovation y (2,) and Jacobian H (2, 3) for a fix of segment i, at u_hat."""
        u_hat = rotate_by_rotvecs(self.b[i:i + 1], np.ascontiguousarray(u_q[None], dtype=float))[0]
        u_hat = u_hat / np.linalg.norm(u_hat)
        t1 = np.cross(u_hat, [1.0, 0.0, 0.0] if abs(u_hat[0]) < 0.9 else [0.0, 1.0, 0.0])
        t1 /= np.linalg.norm(t1)
        T = np.vstack([t1, np.cross(u_hat, t1)])          # (2, 3) tangent basis
        y = T @ np.cross(log_between(u_hat, u_m), u_hat)   # the residual direction change, in the plane
        skew = np.array([[0, -u_hat[2], u_hat[1]], [u_hat[2], 0, -u_hat[0]], [-u_hat[1], u_hat[0], 0]])
        return y, -T @ skew                                # d(u_hat)/d(b) = -[u_hat]x, projected

    def mahalanobis2(self, i: int, u_q: np.ndarray, u_m: np.ndarray) -> float:
        """The fix's squared innovation distance y^T S^-1 y before an update of segment i (2 dof in the tangent
        update, 3 in the paper's): what the innovation gate compares with a chi-square bound."""
        P = self.P[i]
        if self.mode == "tangent":
            y, H = self._tangent_terms(i, u_q, u_m)
            S = H @ P @ H.T + self.sigma_m**2 * np.eye(2)
        else:
            y = log_between(u_q, u_m) - self.b[i]
            S = P + self.sigma_m**2 * np.eye(3)
        return float(y @ np.linalg.solve(S, y))

    def update(self, i: int, u_q: np.ndarray, u_m: np.ndarray) -> np.ndarray:
        """One magnetic fix of segment i (eq:eskf-update); return the innovation y."""
        if self.mode == "tangent":
            return self._update_tangent(i, u_q, u_m)
        y = log_between(u_q, u_m) - self.b[i]
        P = self.P[i]
        K = P @ np.linalg.inv(P + self.sigma_m**2 * np.eye(3))
        self.b[i] = self.b[i] + K @ y
        self.P[i] = (np.eye(3) - K) @ P
        return y

    def _update_tangent(self, i: int, u_q: np.ndarray, u_m: np.ndarray) -> np.ndarray:
        """EKF update with the measurement's own Jacobian, in the tangent plane at u_hat (2 rows)."""
        y, H = self._tangent_terms(i, u_q, u_m)
        P = self.P[i]
        S = H @ P @ H.T + self.sigma_m**2 * np.eye(2)
        K = P @ H.T @ np.linalg.inv(S)
        self.b[i] = self.b[i] + K @ y
        self.P[i] = (np.eye(3) - K @ H) @ P
        return y
