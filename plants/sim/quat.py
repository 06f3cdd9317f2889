"""Vectorized quaternion arithmetic for the simulation's hot loop.

Scalar-last (x, y, z, w) like the BNO086 and scipy. Public APIs take and give
``scipy.spatial.transform.Rotation``; these helpers exist because the sensor
models compose a few hundred small rotations per simulated second, where
Rotation's per-call overhead dominates. ``tests/plants/sim/test_quat.py``
checks each against scipy.
"""

from __future__ import annotations

import numpy as np


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (n, 4) quaternions (apply b first, then a)."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = aw * bx + ax * bw + ay * bz - az * by
    out[:, 1] = aw * by - ax * bz + ay * bw + az * bx
    out[:, 2] = aw * bz + ax * by - ay * bx + az * bw
    out[:, 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def to_matrix(q: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions -> (n, 3, 3) rotation matrices."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def from_wxyz(q: np.ndarray) -> np.ndarray:
    """MuJoCo's scalar-first order to scalar-last."""
    return q[..., [1, 2, 3, 0]]


def about_z(psi: np.ndarray) -> np.ndarray:
    """Rotations by psi (n,) about z, (n, 4)."""
    h = 0.5 * np.asarray(psi, dtype=float)
    z = np.zeros_like(h)
    return np.stack([z, z, np.sin(h), np.cos(h)], axis=-1)


def from_rotvec(rv: np.ndarray) -> np.ndarray:
    """Rotation vectors (n, 3) -> (n, 4)."""
    theta = np.linalg.norm(rv, axis=-1, keepdims=True)
    small = theta < 1e-8
    s = np.where(small, 0.5 - theta**2 / 48.0, np.sin(0.5 * theta) / np.where(small, 1.0, theta))
    return np.concatenate([rv * s, np.cos(0.5 * theta)], axis=-1)


def heading_tilt(psi: np.ndarray, tilt_xy: np.ndarray) -> np.ndarray:
    """about_z(psi) * from_rotvec((tx, ty, 0)) in closed form, (n,) and (n, 2) -> (n, 4)."""
    theta = np.hypot(tilt_xy[:, 0], tilt_xy[:, 1])
    s = 0.5 * np.sinc(theta / (2 * np.pi))            # sin(theta/2) / theta, 1/2 at 0
    tx, ty, tw = s * tilt_xy[:, 0], s * tilt_xy[:, 1], np.cos(0.5 * theta)
    sz, cz = np.sin(0.5 * psi), np.cos(0.5 * psi)
    out = np.empty((len(psi), 4))
    out[:, 0] = cz * tx - sz * ty
    out[:, 1] = cz * ty + sz * tx
    out[:, 2] = sz * tw
    out[:, 3] = cz * tw
    return out


def positive_w(q: np.ndarray) -> np.ndarray:
    """The same rotations with w >= 0 (one representative of +-q)."""
    return q * np.where(q[:, 3:4] < 0, -1.0, 1.0)
