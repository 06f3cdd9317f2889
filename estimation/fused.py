"""The fused magnetic-inertial observer (paper, Fusion): quaternion chain + magnetic fixes through a per-segment ESKF.

Per attitude frame: u_i^q from the quaternion chain, P_i grown and
u_hat_i = exp([b_i]x) u_i^q (eq:eskf-state), then eq:backbone and eq:height.
Per coil pulse read by board i: u_i^m = R_{i-1} M_e f(A_i W_i dB_i)
(eq:directions) and one eq:eskf-update. The parent's rotation R_{i-1} is
taken at the pulse from its quaternion (``parent="quaternion"``, the paper's
choice and the default) or from its fused estimate exp([b_{i-1}]x) R_{i-1}
(``parent="fused"``, so that corrections chain down from the fixed base). On
a 120 s simulated 3d-curl the paper's choice scored 2.9 mm backbone RMSE and
the chained one 8.2 mm (A_i is fitted against the unfused parent, so the
chained parent's later corrections leak into its children).
During the initialization window (``init_s``) pulses only collect pairs
(dB_i, R_{i-1}^T u_i^q); at its end A_i is fitted per receiver.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from estimation.calibration import fit_alignment
from estimation.chain import backbone_points, tip_height_m
from estimation.coil_field import CoilFieldExtractor, CoilPulse
from estimation.eskf import SegmentFilterBank
from estimation.estimate import Estimate, Health
from estimation.joint_model import JointModel
from estimation.quaternion import QuaternionObserver
from plants.measurements import AttitudeFrame, Record

#: defaults: sigma_m about the joint model's magnetic error on the robot (a few degrees);
#: sigma_b the heading drift of 0.65 % of travel at ~0.3 rad/s of joint motion
SIGMA_M_RAD = np.radians(4.0)
SIGMA_B_RAD_PER_SQRT_S = 2e-3
STALE_AFTER_S = 10.0
#: the chain starts right (q^0 is captured hanging straight): a small initial error variance,
#: so that the first fixes do not replace it outright
P0_RAD2 = np.radians(0.5) ** 2


class FusedObserver:
    """See the module docstring.

    Parameters
    ----------
    n_boards, pivot_spacing_m : the robot
    model : the joint direction model f
    iron : per-board W_i (n_boards, 3, 3); identity when not given
    parent : "fused" or "quaternion", where R_{i-1} comes from
    init_s : the initialization window for A_i
    """

    def __init__(self, n_boards: int, pivot_spacing_m: float, model: JointModel, *, iron: np.ndarray | None = None,
                 parent: str = "quaternion", init_s: float = 45.0, sigma_b: float = SIGMA_B_RAD_PER_SQRT_S,
                 sigma_m: float = SIGMA_M_RAD) -> None:
        if parent not in ("fused", "quaternion"):
            raise ValueError(f"fused observer: expected parent 'fused' or 'quaternion', got {parent!r}")
        self.name = "fused"
        self.n_boards = n_boards
        self.L = pivot_spacing_m
        self.model = model
        self.iron = np.tile(np.eye(3), (n_boards, 1, 1)) if iron is None else np.asarray(iron, dtype=float)
        if self.iron.shape != (n_boards, 3, 3):
            raise ValueError(f"fused observer: expected iron corrections of shape {(n_boards, 3, 3)}, got {self.iron.shape}")
        self.parent = parent
        self.init_s = init_s
        self.sigma_b, self.sigma_m = sigma_b, sigma_m
        self.reset()

    def reset(self) -> None:
        n = self.n_boards - 1
        self.chain = QuaternionObserver(self.n_boards, self.L)
        self.coil = CoilFieldExtractor(self.n_boards)
        self.filters = SegmentFilterBank(n, self.sigma_b, self.sigma_m, p0=P0_RAD2)
        self.align = np.tile(np.eye(3), (self.n_boards, 1, 1))
        self._pairs: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(self.n_boards)]
        self._aligned = False
        self._t_start: float | None = None
        self._t_last: float | None = None
        self._u_q: np.ndarray | None = None
        self._fix_t = np.full(n, -np.inf)
        self._bad_field = np.zeros(n, dtype=bool)

    # --- magnetic fixes ---------------------------------------------------
    def _parent_rotation(self, i: int) -> Rotation:
        """R_{i-1} for joint i (1-based), from the quaternion or the parent's fused estimate."""
        R = self.chain.last_rotations[i - 1]
        if self.parent == "fused" and i >= 2:
            R = Rotation.from_rotvec(self.filters.b[i - 2]) * R
        return R

    def _on_pulse(self, pulse: CoilPulse) -> None:
        i = pulse.receiver  # joint index, 1..N
        if not 1 <= i < self.n_boards or self._u_q is None or self.chain.last_rotations is None:
            return
        if not pulse.ok:
            self._bad_field[i - 1] = pulse.samples > 0 or "saturated" in pulse.reason
            return
        self._bad_field[i - 1] = False
        u_q = self._u_q[i - 1]
        R_par = self._parent_rotation(i)
        if not self._aligned:
            self._pairs[i].append((pulse.dB_S, R_par.inv().apply(u_q)))
            return
        v = self.model.child_direction(self.align[i] @ (self.iron[i] @ pulse.dB_S))
        u_m = R_par.apply(v)
        self.filters.update(i - 1, u_q, u_m / np.linalg.norm(u_m))
        self._fix_t[i - 1] = pulse.t_s

    def _fit_alignments(self) -> None:
        for i in range(1, self.n_boards):
            pairs = self._pairs[i]
            if len(pairs) >= 3:
                dB = np.array([p[0] for p in pairs])
                target = np.array([p[1] for p in pairs])
                self.align[i], _ = fit_alignment(self.model, dB, target, W=self.iron[i])
        self._aligned = True

    # --- the observer protocol -------------------------------------------
    def update(self, record: Record) -> Estimate | None:
        pulse = self.coil.update(record)
        if pulse is not None:
            self._on_pulse(pulse)
        if not isinstance(record, AttitudeFrame):
            return None
        chain = self.chain.update(record)
        if chain is None:
            return None
        if self._t_start is None:
            self._t_start = record.t_s
        self._u_q = np.array(chain.directions_W)  # writable: scipy refuses read-only buffers
        if not self._aligned and record.t_s - self._t_start >= self.init_s:
            self._fit_alignments()
        dt = 0.0 if self._t_last is None else record.t_s - self._t_last
        self._t_last = record.t_s
        u, cov = self._directions(dt)
        age = record.t_s - self._fix_t
        health = self._health(chain.health & ~int(Health.NO_MAGNETIC_FIX), age)
        return Estimate(record.t_s, backbone_points(u, self.L), u, tip_height_m(u, self.L), health, cov, age)

    def _directions(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """This frame's joint directions (N, 3) and their covariance (N, 3, 3): eq:eskf-state."""
        u = self.filters.predict(dt_s, self._u_q)
        return u / np.linalg.norm(u, axis=1, keepdims=True), self.filters.P.copy()

    def _health(self, base: np.ndarray, age_s: np.ndarray) -> np.ndarray:
        """Per-segment flags: no fix yet, a stale fix, a rejected field."""
        h = np.asarray(base, dtype=np.int64)
        h = np.where(np.isinf(age_s), h | int(Health.NO_MAGNETIC_FIX), h)
        h = np.where(np.isfinite(age_s) & (age_s > STALE_AFTER_S), h | int(Health.STALE_MAGNETIC_FIX), h)
        return np.where(self._bad_field, h | int(Health.BAD_FIELD), h).astype(np.int64)
