"""The reduced model the backbone-shape MPC plans with: joint bends as identified functions of a tendon pair's pull.

The four tendons work as two antagonistic pairs (0 with 2 along x, 1 with 3
along y). The shape MPC drives each pair mirrored: the agonist winds by a
and its antagonist pays out by a, so neither buckles the chain nor goes taut
against the other. A pair's pull a (rad, positive toward tendon 0 or 1)
bends joint j by theta_j(|a|) toward that side; theta_j is identified from a
slow single-tendon ramp (the antagonist paying out freely, as when mirrored),
from the estimated joint bends (``ctrl/identify.py``). The two pairs' bends are composed per joint:
joint j turns by the rotation vector theta_j(a_x) (-y) + theta_j(a_y) (+x)
(toward +x and +y), and eq:backbone chains the joints. Why this model: the
bend profile along the chain is strongly non-uniform (distal joints bend
first) and set by friction and gravity, so it is measured, not derived; the
composition of two pairs is the constant-profile approximation, good for the
small bends a shape target asks for and corrected online by the MPC's
disturbance estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation



@dataclass(frozen=True)
class BendMap:
    """theta (n_grid, N) joint bends (rad) at pulls a (n_grid,) (rad), for a robot of pivot spacing L."""

    pull_rad: np.ndarray
    bend_rad: np.ndarray
    pivot_spacing_m: float

    def __post_init__(self) -> None:
        if self.bend_rad.ndim != 2 or len(self.bend_rad) != len(self.pull_rad) or np.any(np.diff(self.pull_rad) <= 0):
            raise ValueError("bend map: expected increasing pulls and one row of joint bends per pull")

    @property
    def n_joints(self) -> int:
        return self.bend_rad.shape[1]

    def bends(self, pull_rad) -> np.ndarray:
        """theta_j for signed pulls (odd in a): (N,) for one pull, (B, N) for B of them."""
        a = np.asarray(pull_rad, dtype=float)
        pos = np.interp(np.abs(a), self.pull_rad, np.arange(len(self.pull_rad), dtype=float))
        lo = np.minimum(pos.astype(int), len(self.pull_rad) - 2)
        frac = (pos - lo)[..., None]
        th = (1.0 - frac) * self.bend_rad[lo] + frac * self.bend_rad[lo + 1]
        return np.sign(a)[..., None] * th

    def backbones(self, a_x: np.ndarray, a_y: np.ndarray) -> np.ndarray:
        """Backbone points (B, N + 1, 3) for B pairs of pulls (eq:backbone over the composed joint rotations)."""
        a_x, a_y = np.atleast_1d(a_x).astype(float), np.atleast_1d(a_y).astype(float)
        rv = self.bends(a_x)[..., None] * np.array([0.0, -1.0, 0.0]) + self.bends(a_y)[..., None] * np.array([1.0, 0.0, 0.0])
        u = np.empty((len(a_x), self.n_joints, 3))
        R = Rotation.identity(len(a_x))
        for j in range(self.n_joints):  # sequential along the chain, vectorized over the B shapes
            R = R * Rotation.from_rotvec(rv[:, j])
            u[:, j] = R.apply([0.0, 0.0, -1.0])
        return np.concatenate([np.zeros((len(a_x), 1, 3)), self.pivot_spacing_m * np.cumsum(u, axis=1)], axis=1)

    def backbone(self, a_x: float, a_y: float) -> np.ndarray:
        """Backbone points (N + 1, 3) for one pair of pulls."""
        return self.backbones(a_x, a_y)[0]

    def jacobians(self, a_x: np.ndarray, a_y: np.ndarray, step_rad: float = 0.02) -> np.ndarray:
        """d(backbone)/d(a_x, a_y) by central differences, (B, N + 1, 3, 2).

        Inside the slack (|a| below :attr:`slack_rad`) the step reaches past it, so that the
        planner still sees which way a pull bends the chain.
        """
        a_x, a_y = np.atleast_1d(a_x).astype(float), np.atleast_1d(a_y).astype(float)
        hx = np.maximum(step_rad, self.slack_rad - np.abs(a_x))
        hy = np.maximum(step_rad, self.slack_rad - np.abs(a_y))
        p = self.backbones(np.concatenate([a_x + hx, a_x - hx, a_x, a_x]), np.concatenate([a_y, a_y, a_y + hy, a_y - hy]))
        b = len(a_x)
        dx = (p[:b] - p[b:2 * b]) / (2 * hx)[:, None, None]
        dy = (p[2 * b:3 * b] - p[3 * b:]) / (2 * hy)[:, None, None]
        return np.stack([dx, dy], axis=-1)

    def jacobian(self, a_x: float, a_y: float, step_rad: float = 0.02) -> np.ndarray:
        """d(backbone)/d(a_x, a_y) at one pair of pulls, (N + 1, 3, 2)."""
        return self.jacobians(a_x, a_y, step_rad)[0]

    @property
    def slack_rad(self) -> float:
        """The pull at which some joint first bends by 1 deg (the tendon's slack taken up)."""
        bent = np.flatnonzero(np.max(self.bend_rad, axis=1) >= np.radians(1.0))
        return float(self.pull_rad[bent[0]]) if len(bent) else float(self.pull_rad[-1])

    @property
    def max_pull_rad(self) -> float:
        return float(self.pull_rad[-1])
