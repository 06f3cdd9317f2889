"""Per-board calibration (paper, Calibration and Reconstruction).

* q^0, the straight-hanging attitudes: ``estimation.chain.mean_rotation``.
* W_i and the hard-iron offset from an ellipsoid fit to ambient readings
  taken while the board rotates: W (m - h) lies on a sphere of the Earth
  field's radius. W is the symmetric positive-definite solution (the fit
  cannot see a rotation; the alignment A_i absorbs it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class IronCalibration:
    """W (3, 3) soft-iron and gain correction and h (3,) hard-iron offset of one magnetometer, T."""

    W: np.ndarray
    hard_iron_T: np.ndarray
    residual_rms: float

    def apply(self, m_T: np.ndarray) -> np.ndarray:
        """W (m - h) for readings (k, 3) or (3,)."""
        return (np.asarray(m_T) - self.hard_iron_T) @ self.W.T


def fit_ellipsoid(m_T: np.ndarray, field_T: float) -> IronCalibration:
    """Least-squares ellipsoid through readings (k, 3) taken over many attitudes in a field of |B| = field_T.

    Fits x^T A x + b^T x = 1 (a general centred quadric), then h = -A^{-1} b / 2
    and W = field_T * (A / (1 + h^T A h))^{1/2}.
    """
    m = np.asarray(m_T, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3 or len(m) < 9:
        raise ValueError(f"ellipsoid fit: expected at least 9 readings of shape (k, 3), got {m.shape}")
    spread = np.linalg.svd(m - m.mean(axis=0), compute_uv=False)
    if spread[-1] < 0.1 * spread[0]:
        raise ValueError("ellipsoid fit: expected readings spread over many attitudes, got readings close to a plane "
                         "(rotate the board about more than one axis)")
    scale = np.max(np.abs(m))
    x, y, z = (m / scale).T
    D = np.column_stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, x, y, z])
    p, *_ = np.linalg.lstsq(D, np.ones(len(m)), rcond=None)
    A = np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])
    b = p[6:]
    h = -0.5 * np.linalg.solve(A, b)
    A_n = A / (1.0 + h @ A @ h)
    evals, evecs = np.linalg.eigh(A_n)
    if np.any(evals <= 0):
        raise ValueError("ellipsoid fit: expected readings spread over many attitudes, got a degenerate quadric "
                         "(rotate the board through more orientations)")
    W = field_T * (evecs @ np.diag(np.sqrt(evals)) @ evecs.T) / scale
    cal = IronCalibration(W, h * scale, 0.0)
    r = np.linalg.norm(cal.apply(m), axis=1) - field_T
    return IronCalibration(W, h * scale, float(np.sqrt(np.mean(r**2))))


def fit_alignment(model, dB_S: np.ndarray, target: np.ndarray, *, W: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """A_i: the rotation applied to W dB before f that best matches M_e f(A W dB) to the targets.

    The targets are R_{i-1}^T u_i^q over the initialization window (the child's
    quaternion direction seen in the parent's frame). Stationary data fix the
    tilt part; bending about different axes fixes the part about the axis.

    Parameters
    ----------
    model : a JointModel
    dB_S : (k, 3) coil fields of the window's pulses (raw receiver frame)
    target : (k, 3) unit target directions
    W : the receiver's iron correction (identity if None)

    Returns
    -------
    A (3, 3) and the RMS angle after the fit, rad.
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    x = np.asarray(dB_S, dtype=float) @ (np.eye(3) if W is None else W).T
    t = np.asarray(target, dtype=float)
    if len(x) < 3 or x.shape != t.shape:
        raise ValueError(f"alignment: expected at least 3 matching (field, target) pairs, got {x.shape} and {t.shape}")

    def residual(rv: np.ndarray) -> np.ndarray:
        v = model.child_direction(Rotation.from_rotvec(rv).apply(x))
        return np.linalg.norm(np.cross(v, t), axis=1)  # sin of the angle: smooth near zero

    sol = least_squares(residual, np.zeros(3), method="lm")
    A = Rotation.from_rotvec(sol.x).as_matrix()
    v = model.child_direction(x @ A.T)
    ang = np.arctan2(np.linalg.norm(np.cross(v, t), axis=1), np.sum(v * t, axis=1))
    return A, float(np.sqrt(np.mean(ang**2)))
