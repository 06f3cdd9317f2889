"""Compiled (numba) kernels for the observers' per-frame arithmetic.

The compiled code is cached beside this module (``__pycache__``, ``cache=True``), keyed by this
file and holding the module's import name (``tdcr....``): a change of either recompiles it.

* :func:`directions_from_quaternions`: u_i = R(q_i) R(q_i^0)^T e for boards 1..N (eq:directions),
  checked against ``tdcr.estimation.chain`` (scipy) in ``tests/estimation/test_fast_chain.py``.
* :func:`rotate_by_rotvecs`: exp([b_i]x) u_i row by row (eq:eskf-state), checked against scipy.
* :func:`rotate_by_quaternions`: R(q_i) v_i row by row (the Earth field in the world frame, every frame
  after the window), checked against scipy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _rotate(qx, qy, qz, qw, vx, vy, vz):  # pragma: no cover - compiled
    # v' = v + 2 w (q x v) + 2 q x (q x v)
    tx = 2.0 * (qy * vz - qz * vy)
    ty = 2.0 * (qz * vx - qx * vz)
    tz = 2.0 * (qx * vy - qy * vx)
    return (vx + qw * tx + (qy * tz - qz * ty), vy + qw * ty + (qz * tx - qx * tz), vz + qw * tz + (qx * ty - qy * tx))


@njit(cache=True)
def directions_from_quaternions(q_xyzw, q0_xyzw):  # pragma: no cover - compiled
    """(n_boards, 4) attitudes and straight references (unit, scalar-last) -> (n_boards - 1, 3) u^q."""
    n = q_xyzw.shape[0]
    out = np.empty((n - 1, 3))
    for b in range(1, n):
        # R(q0)^T e: rotate e = -z by the conjugate of q0
        x, y, z = _rotate(-q0_xyzw[b, 0], -q0_xyzw[b, 1], -q0_xyzw[b, 2], q0_xyzw[b, 3], 0.0, 0.0, -1.0)
        x, y, z = _rotate(q_xyzw[b, 0], q_xyzw[b, 1], q_xyzw[b, 2], q_xyzw[b, 3], x, y, z)
        out[b - 1, 0], out[b - 1, 1], out[b - 1, 2] = x, y, z
    return out


@njit(cache=True)
def rotate_by_rotvecs(rv, v):  # pragma: no cover - compiled
    """exp([rv_i]x) v_i for every row, (n, 3) and (n, 3) -> (n, 3)."""
    n = v.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        theta = math.sqrt(rv[i, 0] ** 2 + rv[i, 1] ** 2 + rv[i, 2] ** 2)
        if theta < 1e-12:
            out[i, 0], out[i, 1], out[i, 2] = v[i, 0], v[i, 1], v[i, 2]
            continue
        s = math.sin(0.5 * theta) / theta
        x, y, z = _rotate(s * rv[i, 0], s * rv[i, 1], s * rv[i, 2], math.cos(0.5 * theta), v[i, 0], v[i, 1], v[i, 2])
        out[i, 0], out[i, 1], out[i, 2] = x, y, z
    return out


@njit(cache=True)
def rotate_by_quaternions(q_xyzw, v):  # pragma: no cover - compiled
    """R(q_i) v_i for every row, (n, 4) quaternions (any length but zero, scalar-last) and (n, 3) -> (n, 3)."""
    n = v.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        r = math.sqrt(q_xyzw[i, 0] ** 2 + q_xyzw[i, 1] ** 2 + q_xyzw[i, 2] ** 2 + q_xyzw[i, 3] ** 2)
        x, y, z = _rotate(q_xyzw[i, 0] / r, q_xyzw[i, 1] / r, q_xyzw[i, 2] / r, q_xyzw[i, 3] / r, v[i, 0], v[i, 1], v[i, 2])
        out[i, 0], out[i, 1], out[i, 2] = x, y, z
    return out
