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
CALIBRATION_FORMAT_VERSION = 2
#: the file's "kind" in its metadata (a joint model is refused as a calibration, and the reverse)
CALIBRATION_KIND = "robot_calibration"
#: an iron correction's gains (W's eigenvalues) outside these are no magnetometer's
LIMITS_IRON_GAIN = (0.2, 5.0)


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
    scatter = np.linalg.svd(m - m.mean(axis=0), compute_uv=False)
    if scatter[-1] < 0.1 * scatter[0]:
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


def parent_frame_targets(Q_parent: np.ndarray, u_q: np.ndarray, dpsi_rad: float | np.ndarray = 0.0) -> np.ndarray:
    """The child's direction in the parent board's own frame, (k, 3): Q_{i-1}^T Rz(-dpsi) u_i^q.

    A board whose heading origin is psi reports Q = Rz(psi) Q_true, and its
    u^q = R(q) R(q^0)^T e is Rz(psi) u_true. The child's true direction in the
    parent's frame, Q_true,{i-1}^T u_true,i, is then Q_{i-1}^T Rz(psi_{i-1} - psi_i) u_i^q:
    only the difference dpsi = psi_i - psi_{i-1} of the two origins enters.
    """
    v = about_z(-dpsi_rad).apply(np.asarray(u_q, dtype=float))
    return np.einsum("kji,kj->ki", np.asarray(Q_parent, dtype=float), v)   # Q^T v per pair


@dataclass(frozen=True)
class AlignmentFit:
    """One joint's window fit: A (3, 3), the heading-origin offset dpsi (rad), the RMS angle after the fit (rad),
    and the fit's conditioning: the standard deviation of each fitted parameter (rad; A's rotation vector,
    then dpsi when fitted), from the residuals' Jacobian at the solution (the prior included), and
    ``fix_std_rad``, what that uncertainty makes of a fix at the window's own poses."""

    A: np.ndarray
    dpsi_rad: float
    rms_rad: float
    param_std_rad: np.ndarray
    pulses: int
    fix_std_rad: float = 0.0
    heading_drift_share: float = 0.0   # the child's heading drift per rad of its travel, when fitted

    @property
    def worst_std_deg(self) -> float:
        return float(np.degrees(np.max(self.param_std_rad))) if len(self.param_std_rad) else 0.0


#: the prior on A_i's size where the heading offsets are known (shared or read off the Earth field): two
#: boards' mounting (3 deg of yaw and 1 deg of tilt each) and the rig's own offset add up to ~7 deg; the prior
#: only holds the part of A_i a window hardly sees (the turn about a joint that barely bends)
PRIOR_A_RAD = np.radians(10.0)
#: the prior where A_i and the offset are fitted together: about a vertical parent a turn of the receiver
#: about its axis and the offset move a fix alike, and the prior gives that part to the offset
PRIOR_A_WITH_OFFSET_RAD = np.radians(5.0)


def fit_alignment(model, dB_S: np.ndarray, Q_parent: np.ndarray, u_q: np.ndarray, *, W: np.ndarray | None = None,
                  A: np.ndarray | None = None, fit_heading: bool = False,
                  prior_A_rad: float | None = None) -> tuple[np.ndarray, float, float]:
    """A_i, dpsi and the RMS angle (rad) of :func:`fit_alignment_report` (its conditioning dropped)."""
    fit = fit_alignment_report(model, dB_S, Q_parent, u_q, W=W, A=A, fit_heading=fit_heading, prior_A_rad=prior_A_rad)
    return fit.A, fit.dpsi_rad, fit.rms_rad


#: the heading offset's starting points: the best of a 10 deg grid (by the residual there), each refined
START_OFFSETS = 2


def fit_alignment_report(model, dB_S: np.ndarray, Q_parent: np.ndarray, u_q: np.ndarray, *, W: np.ndarray | None = None,
                         A: np.ndarray | None = None, fit_heading: bool = False,
                         prior_A_rad: float | None = None, loss: str = "soft_l1",
                         travel_rad: np.ndarray | None = None, known_dpsi_rad: np.ndarray | None = None,
                         prior_drift: float = 0.01) -> AlignmentFit:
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
      prior |A| ~ ``prior_A_rad`` (mounting errors are small; PRIOR_A_WITH_OFFSET_RAD, 5 deg, by default) gives
      that part to the offset.

    Whenever A is fitted the prior holds it where the window cannot see it: a joint that hardly bends
    in the window leaves A's turn about its axis to the prior (PRIOR_A_RAD, 10 deg, by default where the
    offset is known), not to the noise.

    Parameters
    ----------
    model : a JointModel
    dB_S : (k, 3) coil fields of the window's pulses (raw receiver frame)
    Q_parent : (k, 3, 3) the parent board's attitude R(q_{i-1}) at each pulse
    u_q : (k, 3) the child's quaternion direction at each pulse
    W : the receiver's iron correction (identity if None)

    loss : scipy's robust loss on the angular residuals ("soft_l1": a pulse that a stray field or a
        contact bent weighs like its angle only up to ~3 deg, then less; "linear": plain least squares)
    travel_rad : (k,) the child board's accumulated angular travel at each pulse; with ``fit_heading`` the
        offset then drifts, dpsi_k = dpsi + d travel_k + known_dpsi_k, and the drift share d (a Game Rotation
        Vector's ~0.65 % of travel, its own sign per board; prior |d| ~ ``prior_drift``) is fitted too
    known_dpsi_rad : (k,) a known part of the offset at each pulse (minus the parent's own drift)

    Returns
    -------
    An :class:`AlignmentFit`: A (3, 3), dpsi = psi_i - psi_{i-1} (rad), the RMS angle after the fit
    (rad) and the parameters' standard deviations.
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
    fit_drift = fit_heading and travel_rad is not None
    travel = np.zeros(len(x)) if travel_rad is None else np.asarray(travel_rad, dtype=float)
    known = np.zeros(len(x)) if known_dpsi_rad is None else np.asarray(known_dpsi_rad, dtype=float)
    if travel.shape != (len(x),) or known.shape != (len(x),):
        raise ValueError(f"alignment: expected one travel and one known offset per pulse ({len(x)}), got "
                         f"{travel.shape} and {known.shape}")
    if prior_A_rad is None:
        prior_A_rad = PRIOR_A_WITH_OFFSET_RAD if (fit_A and fit_heading) else PRIOR_A_RAD
    # the priors weigh |A| and |d| against the angular residuals (a few degrees each)
    prior_weight = np.radians(3.0) / prior_A_rad
    drift_weight = np.radians(3.0) / prior_drift
    n_A = 3 * fit_A

    def unpack(p: np.ndarray) -> tuple[np.ndarray, float, float]:
        A_p = Rotation.from_rotvec(p[:3]).as_matrix() if fit_A else A
        return A_p, (p[n_A] if fit_heading else 0.0), (p[n_A + 1] if fit_drift else 0.0)

    def offsets(dpsi: float, drift: float) -> np.ndarray:
        return dpsi + drift * travel + known

    def sin_cos(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        A_p, dpsi, drift = unpack(p)
        v = model.child_direction(x @ A_p.T)
        t = parent_frame_targets(Q_parent, u_q, offsets(dpsi, drift))
        return np.linalg.norm(np.cross(v, t), axis=1), np.sum(v * t, axis=1)

    def residual(p: np.ndarray) -> np.ndarray:
        s, c = sin_cos(p)
        r = np.where(c > 0, s, 2.0 - s)  # sin of the angle, monotone past 90 deg
        priors = []
        if fit_A:
            priors.append(prior_weight * p[:3])
        if fit_drift:
            priors.append([drift_weight * p[n_A + 1]])
        return np.concatenate([r, *priors]) if priors else r

    starts = [np.zeros(n_A)]
    if fit_heading:  # the offset is arbitrary: start from the two best of a 10 deg grid of it, keep the best
        at = [np.concatenate([starts[0], [d], [0.0] * fit_drift]) for d in np.radians(np.arange(-180, 180, 10))]
        cost = [float(np.sum(residual(p) ** 2)) for p in at]
        starts = [at[k] for k in np.argsort(cost)[:START_OFFSETS]]
    scale = np.radians(3.0)
    kw = {"method": "lm"} if loss == "linear" else {"method": "trf", "loss": loss, "f_scale": scale}
    best = min((least_squares(residual, p0, **kw) for p0 in starts), key=lambda sol: sol.cost)
    A_fit, dpsi, drift = unpack(best.x)
    rms = alignment_rms(model, dB_S, Q_parent, u_q, A_fit, W=W, dpsi_rad=offsets(dpsi, drift))
    J = np.asarray(best.jac, dtype=float)
    dof = max(1, len(x) - len(best.x))
    s2 = float(np.sum(residual(best.x)[: len(x)] ** 2)) / dof
    cov = np.linalg.pinv(J.T @ J) * s2
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # the fix's own uncertainty at the window's poses: the parameters' covariance through the data rows
    J_data = J[: len(x)]
    fix_std = float(np.sqrt(max(np.mean(np.einsum("ki,ij,kj->k", J_data, cov, J_data)), 0.0)))
    return AlignmentFit(A_fit, float(np.angle(np.exp(1j * dpsi))), rms, std, len(x), fix_std, float(drift))


def alignment_rms(model, dB_S: np.ndarray, Q_parent: np.ndarray, u_q: np.ndarray, A: np.ndarray, *,
                  W: np.ndarray | None = None, dpsi_rad: float | np.ndarray = 0.0) -> float:
    """RMS angle (rad) between M_e f(A W dB) and the parent-frame targets, for a given A and heading offset (one,
    or one per pulse)."""
    x = np.asarray(dB_S, dtype=float) @ (np.eye(3) if W is None else W).T
    v = model.child_direction(x @ np.asarray(A).T)
    return float(np.sqrt(np.mean(angle_between(v, parent_frame_targets(Q_parent, u_q, dpsi_rad)) ** 2)))


@dataclass(frozen=True)
class RobotCalibration:
    """One robot's saved calibration (docs/calibration.md), every part made from recordings (``tdcr calibrate``).

    Per robot: ``iron_W`` (n_boards, 3, 3), ``hard_iron_T`` (n_boards, 3) and ``alignment``
    (n_boards, 3, 3), A_i between board frames (:func:`fit_alignment`), so it holds across power
    cycles. Per power-up, when the window was recorded in the same power-up as the trials:
    ``q0_xyzw`` (n_boards, 4) and ``heading_origins_rad`` (n_boards,), so those trials are fused
    from their first frame. The filter's own parameters, measured on the window:
    ``sigma_m_rad`` (one fix's direction noise), ``sigma_b_rad_per_sqrt_s`` (the chain's drift
    density) and ``p0_rad2`` (the initial variance, from the alignment's residuals); and
    ``axial_stiffness_N_per_m`` from a loaded session. A part that was not measured is None.
    """

    iron_W: np.ndarray          # (n_boards, 3, 3)
    hard_iron_T: np.ndarray     # (n_boards, 3)
    alignment: np.ndarray       # (n_boards, 3, 3)
    metadata: dict = field(default_factory=dict)
    q0_xyzw: np.ndarray | None = None             # (n_boards, 4), this power-up's straight reference
    heading_origins_rad: np.ndarray | None = None  # (n_boards,), this power-up's origins relative to the base
    sigma_m_rad: float | None = None
    sigma_b_rad_per_sqrt_s: float | None = None
    p0_rad2: float | None = None
    axial_stiffness_N_per_m: float | None = None

    def __post_init__(self) -> None:
        n = len(self.iron_W)
        arrays = [("iron_W", self.iron_W, (n, 3, 3)), ("hard_iron_T", self.hard_iron_T, (n, 3)),
                  ("alignment", self.alignment, (n, 3, 3))]
        if self.q0_xyzw is not None:
            arrays.append(("q0_xyzw", self.q0_xyzw, (n, 4)))
        if self.heading_origins_rad is not None:
            arrays.append(("heading_origins_rad", self.heading_origins_rad, (n,)))
        for name, arr, shape in arrays:
            a = np.asarray(arr)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"calibration: expected finite {name} of shape {shape}, got {a.shape}")
        if self.q0_xyzw is not None and not np.allclose(np.linalg.norm(self.q0_xyzw, axis=1), 1.0, atol=1e-6):
            raise ValueError("calibration: expected unit quaternions in q0_xyzw, got some of another length")
        A = np.asarray(self.alignment, dtype=float)
        bad = [b for b in range(n) if not (np.allclose(A[b] @ A[b].T, np.eye(3), atol=1e-6)
                                           and np.linalg.det(A[b]) > 0)]
        if bad:
            raise ValueError(f"calibration: expected each alignment A_i to be a rotation (orthonormal, det +1), got "
                             f"another matrix on board(s) {', '.join(map(str, bad))}")
        gains = np.linalg.svd(np.asarray(self.iron_W, dtype=float), compute_uv=False)   # (n, 3)
        bad = [b for b in range(n) if not (LIMITS_IRON_GAIN[0] < gains[b].min() and gains[b].max() < LIMITS_IRON_GAIN[1])]
        if bad:
            raise ValueError(f"calibration: expected each W_i with gains (singular values) in {LIMITS_IRON_GAIN}, got "
                             f"others on board(s) {', '.join(map(str, bad))}")
        for name, hi in (("sigma_m_rad", 1.0), ("sigma_b_rad_per_sqrt_s", 1.0), ("p0_rad2", np.pi**2),
                         ("axial_stiffness_N_per_m", 1e10)):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (np.isfinite(v) and 0 < v <= hi):
                raise ValueError(f"calibration: expected {name} in (0, {hi:g}] (or not given), got {v!r}")

    #: the scalar parameters, saved in the metadata
    PARAMETERS = ("sigma_m_rad", "sigma_b_rad_per_sqrt_s", "p0_rad2", "axial_stiffness_N_per_m")

    @property
    def n_boards(self) -> int:
        return len(self.iron_W)

    def save(self, path: str | Path) -> Path:
        """Write the calibration at exactly ``path`` (atomically)."""
        meta = {**self.metadata, "format_version": CALIBRATION_FORMAT_VERSION, "kind": CALIBRATION_KIND,
                "n_modules": self.n_boards - 1,
                "parameters": {k: (None if getattr(self, k) is None else float(getattr(self, k))) for k in self.PARAMETERS}}
        arrays = {"iron_W": self.iron_W, "hard_iron_T": self.hard_iron_T, "alignment": self.alignment}
        if self.q0_xyzw is not None:
            arrays["q0_xyzw"] = self.q0_xyzw
        if self.heading_origins_rad is not None:
            arrays["heading_origins_rad"] = self.heading_origins_rad
        return write_atomically(path, lambda f: np.savez(f, **arrays, metadata=np.array(json.dumps(meta))),
                                replaces=is_npz_artifact(CALIBRATION_KIND))

    @classmethod
    def load(cls, path: str | Path, n_boards: int | None = None) -> "RobotCalibration":
        """Read a saved calibration; with ``n_boards`` also check that it is for a robot of that size."""
        path = require_file(path, "calibration", "an .npz file written by tdcr evaluate or RobotCalibration.save")
        meta, z = read_npz_artifact(path, "calibration", CALIBRATION_KIND, CALIBRATION_FORMAT_VERSION,
                                    ("iron_W", "hard_iron_T", "alignment"), optional=("q0_xyzw", "heading_origins_rad"),
                                    accept_versions=(1,))
        params = meta.get("parameters") or {}
        if not isinstance(params, dict):
            raise ValueError(f"calibration: expected a parameters table in {path}'s metadata, got {params!r}")
        try:
            cal = cls(z["iron_W"], z["hard_iron_T"], z["alignment"], meta, z.get("q0_xyzw"), z.get("heading_origins_rad"),
                      **{k: params.get(k) for k in cls.PARAMETERS})
        except ValueError as err:
            raise ValueError(f"{err} (in {path})") from None
        if n_boards is not None:
            cal.check_robot(n_boards, f" in {path}")
        return cal

    def check_robot(self, n_boards: int, where: str = "") -> None:
        """Refuse a calibration made for a robot of another size, naming both module counts."""
        if self.n_boards != n_boards:
            raise ValueError(f"calibration: expected one for this robot's {n_boards - 1} modules ({n_boards} boards), "
                             f"got one for {self.n_boards - 1} modules ({self.n_boards} boards){where}")
