"""The kinematic chain from board attitudes: eq:directions (quaternion part), eq:backbone, eq:height.

Indexing: boards 0..N (0 on the base), joints 1..N. Joint i's direction is
board i's axis e = -z rotated by its attitude change since the straight
reference: u_i^q = R_i e with R_i = R(q_i) R(q_i^0)^T. Arrays over joints
have N rows; arrays over backbone points have N + 1 (p_0..p_N).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: the hanging axis of every module, e = -z
E_AXIS = np.array([0.0, 0.0, -1.0])


def relative_rotations(q_xyzw: np.ndarray, q0_xyzw: np.ndarray) -> Rotation:
    """R_i = R(q_i) R(q_i^0)^T for every board (eq:directions), from (n, 4) scalar-last quaternions."""
    return Rotation.from_quat(q_xyzw) * Rotation.from_quat(q0_xyzw).inv()


def quaternion_directions(R_boards: Rotation) -> np.ndarray:
    """u_i^q = R_i e for joints 1..N (eq:directions), (N, 3), given R over boards 0..N."""
    return R_boards[1:].apply(E_AXIS)


def backbone_points(directions: np.ndarray, pivot_spacing_m: float) -> np.ndarray:
    """p_0 = 0, p_i = p_{i-1} + L u_i (eq:backbone): (N, 3) directions -> (N + 1, 3) points."""
    u = np.asarray(directions, dtype=float)
    return np.vstack([np.zeros((1, 3)), pivot_spacing_m * np.cumsum(u, axis=0)])


def tip_height_m(directions: np.ndarray, pivot_spacing_m: float, rest_length_m: float | None = None) -> float:
    """h = L sum_i (1 + u_{i,z}) (eq:height): the tip's height above straight hanging.

    With links compressed to ``pivot_spacing_m`` from ``rest_length_m`` (estimation/compression.py),
    h = sum_i (L_rest + L u_{i,z}): the straight reference keeps its rest length.
    """
    u = np.asarray(directions, dtype=float)
    if rest_length_m is None:
        return float(pivot_spacing_m * np.sum(1.0 + u[:, 2]))
    return float(np.sum(rest_length_m + pivot_spacing_m * u[:, 2]))


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors along the last axis, rad (robust near 0 and pi)."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.arctan2(cross, np.sum(a * b, axis=-1))


def joint_bends_rad(directions: np.ndarray) -> np.ndarray:
    """(N,) angle of each joint direction to its parent's (joint 1 to the base's e), rad."""
    u = np.asarray(directions, dtype=float)
    return angle_between(u, np.vstack([E_AXIS, u[:-1]]))


def joint_twists_rad(q_xyzw: np.ndarray, q0_xyzw: np.ndarray, headings_rad: np.ndarray | None = None,
                     headings0_rad: np.ndarray | None = None) -> np.ndarray:
    """(N,) each joint's twist since the straight reference: its child board's turn about its own hanging axis
    relative to its parent, rad in (-pi, pi].

    With G_i = Rz(-psi_i) R(q_i) (heading origins psi removed) and G_i^0 the same at q^0 (with the origins
    ``headings0_rad`` it had then, when they have drifted since; ``headings_rad`` if not given), the child's rotation
    relative to its parent since the reference is D_i = (G_{i-1}^0T G_i^0)^T (G_{i-1}^T G_i), in the child's
    frame; its twist is the swing-twist angle of D_i about the child's axis there, R(q_i^0)^T e. A hinge pair
    Rx(a) Ry(b) twists by 2 atan2(sin(a/2) sin(b/2), cos(a/2) cos(b/2)), about a b / 2; a no-twist swing by 0.
    """
    q, q0 = np.asarray(q_xyzw, dtype=float), np.asarray(q0_xyzw, dtype=float)
    psi = np.zeros(len(q)) if headings_rad is None else np.asarray(headings_rad, dtype=float)
    psi0 = psi if headings0_rad is None else np.asarray(headings0_rad, dtype=float)
    z = np.array([0.0, 0.0, 1.0])
    G = Rotation.from_rotvec(np.outer(-psi, z)) * Rotation.from_quat(q)
    G0 = Rotation.from_rotvec(np.outer(-psi0, z)) * Rotation.from_quat(q0)
    D = (G0[:-1].inv() * G0[1:]).inv() * (G[:-1].inv() * G[1:])
    axis = Rotation.from_quat(q0[1:]).inv().apply(E_AXIS)
    d = D.as_quat()
    return np.angle(np.exp(2j * np.arctan2(np.sum(d[:, :3] * axis, axis=1), d[:, 3])))


def mean_rotation(quats_xyzw: np.ndarray) -> np.ndarray:
    """Chordal mean of rotations sampled over time, (t, n, 4) -> (n, 4) (for q^0 capture)."""
    return np.array([Rotation.from_quat(quats_xyzw[:, b]).mean().as_quat() for b in range(quats_xyzw.shape[1])])
