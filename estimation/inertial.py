"""The inertial baselines of the paper's Table I: positions by integrating acceleration.

The paper gives them one line each ("constrained acceleration + quaternions",
"acceleration only") and says they "saturated in every trial ... consistent
with joint accelerations below residual accelerometer bias". Our reading:

* ``accel-quat``: each board's specific force is turned into the world (its
  Game Rotation Vector, relative to the straight reference) and gravity is
  removed; the result is integrated twice from rest into a displacement of
  the board, and the chain is rebuilt under the robot's constraints: the fixed
  pivot spacing, p_i = p_{i-1} + L u_i with u_i along x_i - p_{i-1} (x_i the
  straight pivot position plus board i's displacement), and each joint within
  its bend limit of its parent (u_i clipped to the cone of half-angle
  ``bend_limit_rad`` about u_{i-1}). Saturated, it curls to the stops.
* ``accel``: no attitude at all: the specific force minus its straight-hanging
  mean is integrated twice in the board's own frame taken as fixed, and the
  points are x_i themselves, only kept within the chain's reach
  (|p_i| <= i L): they saturate there.

Both start from rest after the first 0.5 s (the straight-hanging specific
force is captured there).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.estimation.chain import E_AXIS, tip_height_m
from tdcr.estimation.estimate import Estimate, Health
from tdcr.estimation.inputs import check_frame, check_quaternions
from tdcr.plants.measurements import AttitudeFrame, Record

GRAVITY_M_S2 = 9.81


class InertialObserver:
    """See the module docstring; ``constrained`` selects accel-quat (True) or accel (False)."""

    def __init__(self, n_boards: int, pivot_spacing_m: float, *, constrained: bool, capture_s: float = 0.5,
                 bend_limit_rad: float = np.radians(30.0)) -> None:
        if n_boards < 2:
            raise ValueError(f"observer: expected at least 2 boards (a base and one module), got {n_boards}")
        self.name = "accel-quat" if constrained else "accel"
        self.n_boards, self.L, self.constrained, self.capture_s = n_boards, pivot_spacing_m, constrained, capture_s
        self.bend_limit_rad = bend_limit_rad
        self.reset()

    def reset(self) -> None:
        n = self.n_boards
        self._window_a: list[np.ndarray] = []
        self._t0: float | None = None
        self._t_last: float | None = None
        self.a0: np.ndarray | None = None  # mean specific force while hanging straight
        self.vel = np.zeros((n, 3))
        self.disp = np.zeros((n, 3))
        self._last_t = -np.inf

    def update(self, record: Record) -> Estimate | None:
        if not isinstance(record, AttitudeFrame):
            return None
        self._last_t = check_frame(record, self.n_boards, self._last_t)
        good = np.all(np.isfinite(record.accel_S), axis=1)
        if self.constrained:  # the unconstrained variant reads no attitude (it runs on boards that report none)
            good &= check_quaternions(record.quat_xyzw)
        if self.a0 is None:
            if self._t0 is None:
                self._t0 = record.t_s
            if good[1:].all():  # the base board's reading is never used (p_0 = 0): a base without an IMU will do
                self._window_a.append(np.where(good[:, None], record.accel_S, 0.0))
            if record.t_s - self._t0 < self.capture_s or not self._window_a:
                return None
            self.a0 = np.mean(self._window_a, axis=0)
            self._t_last = record.t_s
        dt = record.t_s - self._t_last
        self._t_last = record.t_s
        a = np.where(good[:, None], record.accel_S, self.a0)
        if self.constrained:
            # the Game Rotation Vector's frame has z up: specific force into it, minus gravity
            q = np.where(good[:, None], record.quat_xyzw, [0.0, 0.0, 0.0, 1.0])
            lin = Rotation.from_quat(q).apply(a) - np.array([0.0, 0.0, GRAVITY_M_S2])
        else:
            lin = a - self.a0                                   # the board taken as never rotating
        self.vel += lin * dt
        self.disp += self.vel * dt
        n = self.n_boards - 1
        straight = np.column_stack([np.zeros(n + 1), np.zeros(n + 1), -self.L * np.arange(n + 1)])
        x = straight[1:] + self.disp[1:]
        p = np.zeros((n + 1, 3))
        if self.constrained:
            u_parent = E_AXIS
            for i in range(1, n + 1):
                u_i = _within_cone(x[i - 1] - p[i - 1], u_parent, self.bend_limit_rad)
                p[i] = p[i - 1] + self.L * u_i
                u_parent = u_i
        else:
            reach = self.L * np.arange(1, n + 1)
            r = np.linalg.norm(x, axis=1)
            p[1:] = x * np.minimum(1.0, reach / np.maximum(r, 1e-12))[:, None]
        seg = np.diff(p, axis=0)
        norms = np.linalg.norm(seg, axis=1, keepdims=True)
        u = np.where(norms > 1e-12, seg / np.maximum(norms, 1e-12), E_AXIS)
        health = np.full(n, int(Health.NO_MAGNETIC_FIX), dtype=np.int64)
        if self.constrained:
            health[~good[1:]] |= int(Health.BAD_QUATERNION)
        return Estimate(record.t_s, p, u, tip_height_m(u, self.L), health, np.zeros((n, 3, 3)), np.full(n, np.inf))


def _within_cone(d: np.ndarray, axis: np.ndarray, half_angle_rad: float) -> np.ndarray:
    """The unit direction of d, turned toward the unit ``axis`` until within ``half_angle_rad`` of it."""
    norm = np.linalg.norm(d)
    if norm < 1e-12:
        return axis
    u = d / norm
    if np.dot(u, axis) >= np.cos(half_angle_rad):
        return u
    side = u - np.dot(u, axis) * axis
    s = np.linalg.norm(side)
    side = side / s if s > 1e-12 else np.cross(axis, [1.0, 0.0, 0.0]) / max(np.linalg.norm(np.cross(axis, [1.0, 0.0, 0.0])), 1e-12)
    return np.cos(half_angle_rad) * axis + np.sin(half_angle_rad) * side
