"""Per-board calibration (paper, Calibration and Reconstruction).

* q^0, the straight-hanging attitudes: ``estimation.chain.mean_rotation``.
* W_i and the hard-iron offset from an ellipsoid fit to ambient readings
  taken while the board rotates: W (m - h) lies on a sphere of the Earth
  field's radius. W is the symmetric positive-definite solution (the fit
  cannot see a rotation; the alignment A_i absorbs it).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.estimation.chain import angle_between
from tdcr.plants.files import is_npz_artifact, read_npz_artifact, require_file, write_atomically

#: version of the saved robot calibration (docs/calibration.md)
CALIBRATION_FORMAT_VERSION = 1
#: the file's "kind" in its metadata (a joint model is refused as a calibration, and the reverse)
CALIBRATION_KIND = "robot_calibration"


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


def about_z(psi_rad) -> Rotation:
    """Rz(psi): the heading rotation(s) about world z (a Game Rotation Vector's heading origin)."""
    psi = np.asarray(psi_rad, dtype=float)
    return Rotation.from_rotvec(psi[..., None] * np.array([0.0, 0.0, 1.0]))


def parent_frame_targets(Q_parent: np.ndarray, u_q: np.ndarray, dpsi_rad: float = 0.0) -> np.ndarray:
    """The child's direction in the parent board's own frame, (k, 3): Q_{i-1}^T Rz(-dpsi) u_i^q.

    A board whose heading origin is psi reports Q = Rz(psi) Q_true, and its
    u^q = R(q) R(q^0)^T e is Rz(psi) u_true. The child's true direction in the
    parent's frame, Q_true,{i-1}^T u_true,i, is then Q_{i-1}^T Rz(psi_{i-1} - psi_i) u_i^q:
    only the difference dpsi = psi_i - psi_{i-1} of the two origins enters.
    """
    v = about_z(-dpsi_rad).apply(np.asarray(u_q, dtype=float))
    return np.einsum("kji,kj->ki", np.asarray(Q_parent, dtype=float), v)   # Q^T v per pair


def fit_alignment(model, dB_S: np.ndarray, Q_parent: np.ndarray, u_q: np.ndarray, *, W: np.ndarray | None = None,
                  A: np.ndarray | None = None, fit_heading: bool = False,
                  prior_A_rad: float = np.radians(5.0)) -> tuple[np.ndarray, float, float]:
    """A_i and/or the heading-origin offset psi_i - psi_{i-1} from one joint's initialization-window pulses.

    Minimizes the angle between M_e f(A W dB) and the child's direction in the
    parent board's frame, Q_{i-1}^T Rz(-dpsi) u_i^q (:func:`parent_frame_targets`);
    stationary data fix the tilt part of A, bending the part about the axis.
    A is taken between board frames, not against the straight reference, so it
    is a property of the robot that survives power cycles (the paper's target
    R_{i-1}^T u^q = R(q^0) Q^T u^q also carries the session's heading in R(q^0)).

    * ``A`` None, ``fit_heading`` False: A alone, both boards sharing one heading origin (the paper).
    * ``A`` given, ``fit_heading`` True: the offset alone (a saved A_i; boards powered at other times).
      Observable whenever the child is tilted: the offset turns u_i^q about world z.
    * ``A`` None, ``fit_heading`` True: both. About a vertical parent (the base) a turn of
      the receiver about its axis and a heading offset move the fix alike; the
      prior |A| ~ ``prior_A_rad`` (mounting errors are small) gives that part to the offset.

    Parameters
    ----------
    model : a JointModel
    dB_S : (k, 3) coil fields of the window's pulses (raw receiver frame)
    Q_parent : (k, 3, 3) the parent board's attitude R(q_{i-1}) at each pulse
    u_q : (k, 3) the child's quaternion direction at each pulse
    W : the receiver's iron correction (identity if None)

    Returns
    -------
    A (3, 3), dpsi = psi_i - psi_{i-1} (rad) and the RMS angle after the fit (rad).
    """
    from scipy.optimize import least_squares

    x = np.asarray(dB_S, dtype=float) @ (np.eye(3) if W is None else W).T
    Q_parent, u_q = np.asarray(Q_parent, dtype=float), np.asarray(u_q, dtype=float)
    if len(x) < 3 or x.shape != u_q.shape or Q_parent.shape != (len(x), 3, 3):
        raise ValueError(f"alignment: expected at least 3 matching pulses (fields (k, 3), parent attitudes (k, 3, 3), "
                         f"directions (k, 3)), got {x.shape}, {Q_parent.shape} and {u_q.shape}")
    fit_A = A is None
    if not fit_A and not fit_heading:
        raise ValueError("alignment: nothing to fit (A given and fit_heading False)")
    # the prior weighs |A| against the angular residuals (a few degrees each)
    prior_weight = np.radians(3.0) / prior_A_rad

    def unpack(p: np.ndarray) -> tuple[np.ndarray, float]:
        return (Rotation.from_rotvec(p[:3]).as_matrix() if fit_A else A), (p[-1] if fit_heading else 0.0)

    def sin_cos(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        A_p, dpsi = unpack(p)
        v = model.child_direction(x @ A_p.T)
        t = parent_frame_targets(Q_parent, u_q, dpsi)
        return np.linalg.norm(np.cross(v, t), axis=1), np.sum(v * t, axis=1)

    def residual(p: np.ndarray) -> np.ndarray:
        s, c = sin_cos(p)
        r = np.where(c > 0, s, 2.0 - s)  # sin of the angle, monotone past 90 deg
        return np.concatenate([r, prior_weight * p[:3]]) if fit_A and fit_heading else r

    starts = [np.zeros(3 * fit_A)]
    if fit_heading:  # the offset is arbitrary: start from every 45 deg, keep the best
        starts = [np.concatenate([starts[0], [d]]) for d in np.radians(np.arange(-180, 180, 45))]
    best = min((least_squares(residual, p0, method="lm") for p0 in starts), key=lambda sol: sol.cost)
    A_fit, dpsi = unpack(best.x)
    return A_fit, float(np.angle(np.exp(1j * dpsi))), alignment_rms(model, dB_S, Q_parent, u_q, A_fit, W=W, dpsi_rad=dpsi)


def alignment_rms(model, dB_S: np.ndarray, Q_parent: np.ndarray, u_q: np.ndarray, A: np.ndarray, *,
                  W: np.ndarray | None = None, dpsi_rad: float = 0.0) -> float:
    """RMS angle (rad) between M_e f(A W dB) and the parent-frame targets, for a given A and heading offset."""
    x = np.asarray(dB_S, dtype=float) @ (np.eye(3) if W is None else W).T
    v = model.child_direction(x @ np.asarray(A).T)
    return float(np.sqrt(np.mean(angle_between(v, parent_frame_targets(Q_parent, u_q, dpsi_rad)) ** 2)))


@dataclass(frozen=True)
class RobotCalibration:
    """One robot's saved calibration (docs/calibration.md): per board W_i, the hard-iron offset and A_i.

    ``alignment`` (n_boards, 3, 3) is A_i between board frames (:func:`fit_alignment`), so it holds
    across power cycles; the heading origins and q^0 are per session and are not saved.
    """

    iron_W: np.ndarray          # (n_boards, 3, 3)
    hard_iron_T: np.ndarray     # (n_boards, 3)
    alignment: np.ndarray       # (n_boards, 3, 3)
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.iron_W)
        for name, arr, shape in (("iron_W", self.iron_W, (n, 3, 3)), ("hard_iron_T", self.hard_iron_T, (n, 3)),
                                 ("alignment", self.alignment, (n, 3, 3))):
            a = np.asarray(arr)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"calibration: expected finite {name} of shape {shape}, got {a.shape}")

    @property
    def n_boards(self) -> int:
        return len(self.iron_W)

    def save(self, path: str | Path) -> Path:
        """Write the calibration at exactly ``path`` (atomically)."""
        meta = {**self.metadata, "format_version": CALIBRATION_FORMAT_VERSION, "kind": CALIBRATION_KIND,
                "n_modules": self.n_boards - 1}
        return write_atomically(path, lambda f: np.savez(f, iron_W=self.iron_W, hard_iron_T=self.hard_iron_T,
                                                         alignment=self.alignment, metadata=np.array(json.dumps(meta))),
                                replaces=is_npz_artifact(CALIBRATION_KIND))

    @classmethod
    def load(cls, path: str | Path, n_boards: int | None = None) -> "RobotCalibration":
        """Read a saved calibration; with ``n_boards`` also check that it is for a robot of that size."""
        path = require_file(path, "calibration", "an .npz file written by tdcr evaluate or RobotCalibration.save")
        meta, z = read_npz_artifact(path, "calibration", CALIBRATION_KIND, CALIBRATION_FORMAT_VERSION,
                                    ("iron_W", "hard_iron_T", "alignment"))
        cal = cls(z["iron_W"], z["hard_iron_T"], z["alignment"], meta)
        if n_boards is not None:
            cal.check_robot(n_boards, f" in {path}")
        return cal

    def check_robot(self, n_boards: int, where: str = "") -> None:
        """Refuse a calibration made for a robot of another size, naming both module counts."""
        if self.n_boards != n_boards:
            raise ValueError(f"calibration: expected one for this robot's {n_boards - 1} modules ({n_boards} boards), "
                             f"got one for {self.n_boards - 1} modules ({self.n_boards} boards){where}")
