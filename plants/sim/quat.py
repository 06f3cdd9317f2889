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
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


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


def positive_w(q: np.ndarray) -> np.ndarray:
    """The same rotations with w >= 0 (one representative of +-q)."""
    return np.where(q[..., 3:4] < 0, -q, q)
