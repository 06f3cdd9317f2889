"""The fused magnetic-inertial observer (paper, Fusion): quaternion chain + magnetic fixes through a per-segment ESKF.

Per attitude frame: u_i^q from the quaternion chain, P_i grown and
u_hat_i = exp([b_i]x) u_i^q (eq:eskf-state), then eq:backbone and eq:height.
Per coil pulse read by board i: u_i^m = Q_{i-1} M_e f(A_i W_i dB_i)
(eq:directions, with the parent's reported attitude Q_{i-1} = R(q_{i-1}) and
A_i between board frames, docs/calibration.md) and one eq:eskf-update. The
parent's attitude is taken at the pulse from its quaternion
(``parent="quaternion"``, the paper's choice and the default) or times its
fused correction exp([b_{i-1}]x) (``parent="fused"``, so that corrections
chain down from the fixed base). On simulated 80 s curls both scored the
same (3d: 3.0 / 3.0 mm backbone RMSE, 2d: 2.2 / 2.2 mm, boards powered apart
2.3 / 2.3 mm), so the paper's stays the default.

During the initialization window (``init_s``) pulses only collect
(dB_i, Q_{i-1}, u_i^q); at its end the calibration is fitted joint by joint
from the base (:func:`estimation.calibration.fit_alignment`): A_i unless a
saved one is given (``alignment=``), and the boards' heading origins psi_i
as ``headings`` says ("shared": all equal, the paper; "fit": one per board;
"auto", the default: per board when the information criterion prefers it,
:func:`prefers_apart`). After the window u_i^q and Q_i are taken with their
origins removed: Rz(-psi_i) u_i^q and Rz(-psi_i) Q_i.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.estimation.calibration import AlignmentFit, about_z, alignment_rms, fit_alignment_report
from tdcr.estimation.chain import backbone_points, joint_bends_rad, joint_twists_rad, tip_height_m
from tdcr.estimation.coil_field import CoilFieldExtractor, CoilPulse
from tdcr.estimation.compression import smoothed_current
from tdcr.estimation.eskf import SegmentFilterBank
from tdcr.estimation.estimate import Estimate, Health
from tdcr.estimation.joint_model import JointModel
from tdcr.estimation.quaternion import QuaternionObserver
from tdcr.estimation.earth_heading import SMOOTHING_S, EarthHeadings, HeadingDrift
from tdcr.plants.measurements import AttitudeFrame, Record, SpoolState

#: defaults: sigma_m about the joint model's magnetic error on the robot (a few degrees);
#: sigma_b the heading drift of 0.65 % of travel at ~0.3 rad/s of joint motion
SIGMA_M_RAD = np.radians(4.0)
SIGMA_B_RAD_PER_SQRT_S = 2e-3
STALE_AFTER_S = 10.0
#: the window's heading origins: one shared (the paper), one per board fitted with its drift ("fit"), one per
#: board read off the Earth field ("earth"), or whichever explains the window best ("auto")
HEADINGS = ("auto", "shared", "fit", "earth")
#: headings="auto": per-board origins are chosen when they lower the Bayesian information criterion of the
#: window's fit, n ln(RSS_shared / RSS_apart) > k ln n (n pulses, k the origins added), and by at least this
#: share of the RMS angle (a fit that gains less is noise, however many pulses)
AUTO_MIN_RMS_GAIN = 0.05
#: the fixes kept in ``FusedObserver.fixes`` (the latest; ~14 min of a 9-module robot's pulses): memory stays
#: bounded however long the run; ``on_fix`` streams every fix out
FIX_HISTORY = 2048
#: the chain starts right (q^0 is captured hanging straight): a small initial error variance,
#: so that the first fixes do not replace it outright
P0_RAD2 = np.radians(0.5) ** 2
#: gates on a fix: a direction past the joint model's training cap (plus this margin) is outside what f
#: learnt; an innovation beyond this chi-square bound (2 dof, 99.9 %) disagrees with the chain beyond both
#: noises. GATE_RELEASE consecutive innovation rejections on one joint mean the chain, not the fix, is off:
#: the next fix is taken.
GATE_CAP_MARGIN_RAD = np.radians(3.0)
GATE_CHI2 = 13.8
GATE_RELEASE = 3
#: the joint model assumes joints that do not twist (paper, Joint Model and Training): a receiver turned about
#: its axis also moves its off-axis magnetometer (3.6 mm from the axis) in the coil's field, which no turn of
#: the measured field undoes. A fix is refused while the chain measures its joint twisted
#: (:func:`estimation.chain.joint_twists_rad`) by more than a universal joint's own twist at its bend b,
#: about b^2 / 4 (the rig's hinge pairs: 2 atan2(sin(a/2) sin(c/2), cos(a/2) cos(c/2)) for hinge angles a
#: and c, at most b^2 / 4 on the diagonal; 3.4 deg at a 28 deg cap), plus GATE_TWIST_RAD for the chain's
#: relative heading noise (~1 deg) and the rig's own mounting. The
#: boards' heading drift would read as twist (a fix sees a direction, not a turn about it, so it cannot
#: correct that drift): it is taken off with each board's Earth-field heading
#: (:class:`estimation.earth_heading.HeadingDrift`); where one of a joint's boards does not read an
#: undisturbed Earth field (or the observer had no window of its own) its twist is taken beyond its own slow
#: trend, an exponential mean over TWIST_TREND_S.
GATE_TWIST_RAD = np.radians(3.0)
TWIST_TREND_S = 30.0


def _bic(fits: list, common: list[int]) -> float:
    """The Bayesian information criterion of a chain's window fits over the joints ``common`` to every candidate."""
    n = sum(fits[i].pulses for i in common)
    k = sum(len(fits[i].param_std_rad) for i in common)
    rss = sum(fits[i].rms_rad**2 * fits[i].pulses for i in common)
    return float(n * np.log(max(rss, 1e-300) / max(n, 1)) + k * np.log(max(n, 2)))


def choose_headings(candidates: dict[str, list]) -> str:
    """headings="auto": "shared" unless one origin per board is clearly better (:func:`prefers_apart`); then, when
    the Earth field gave each board's origin ("earth"), those if they explain the pulses at least as well by the
    information criterion as the fitted ones (they cost no parameter: the fit keeps A_i's three, where the
    fitted origins add two per joint and trade against A_i's turn about the joint's axis)."""
    if not prefers_apart(candidates["shared"], candidates["apart"]):
        return "shared"
    earth = candidates.get("earth")
    if earth is not None:
        common = [i for i in range(len(earth)) if all(c[i] is not None for c in candidates.values())]
        if common and _bic(earth, common) <= _bic(candidates["apart"], common):
            return "earth"
    return "apart"


def prefers_apart(shared: list, apart: list) -> bool:
    """Whether one heading origin per board explains a window's pulses better than one shared origin, by the BIC
    (see AUTO_MIN_RMS_GAIN). ``shared`` and ``apart`` are the per-board AlignmentFits (None where unfitted)."""
    pairs = [(s, a) for s, a in zip(shared, apart) if s is not None and a is not None]
    if not pairs:
        return False
    n = sum(a.pulses for _, a in pairs)
    added = sum(len(a.param_std_rad) - len(s.param_std_rad) for s, a in pairs)
    rss_shared = sum(s.rms_rad**2 * s.pulses for s, _ in pairs)
    rss_apart = sum(a.rms_rad**2 * a.pulses for _, a in pairs)
    if rss_apart <= 0:
        return rss_shared > 0
    gain = 1.0 - np.sqrt(rss_apart / rss_shared)
    return bool(n * np.log(rss_shared / rss_apart) > max(added, len(pairs)) * np.log(n) and gain > AUTO_MIN_RMS_GAIN)


class FusedObserver:
    """See the module docstring.

    Parameters
    ----------
    n_boards, pivot_spacing_m : the robot
    model : the joint direction model f
    iron : per-board W_i (n_boards, 3, 3); identity when not given
    parent : "fused" or "quaternion", where R_{i-1} comes from
    init_s : the initialization window
    alignment : per-board A_i (n_boards, 3, 3) from a saved calibration; fitted in the window when not given
    update : the ESKF update, "tangent" (default: the fix's own Jacobian H = -[u_hat]x) or "paper"
        (eq:eskf-update as written, H = I); see :class:`estimation.eskf.SegmentFilterBank`. On a
        simulated 500 s cyclic run (50 pull-release cycles) "tangent" scored 6.4 mm backbone RMSE,
        "paper" 7.7 and the quaternion chain 7.7; on the Table I trials all three tie (3.5 mm pooled).
    compression : a LinkCompression (estimation/compression.py) to shorten the links by the tendons'
        tension read from the servos' current; None keeps the paper's fixed length L
    headings : "shared" (one origin for all boards, the paper), "fit" (one per board, estimated in the
        window with its drift), "earth" (one per board, read off the Earth field by each board's
        magnetometer, ``estimation/earth_heading.py``) or "auto" (all fitted: per board only if one shared
        origin explains the window's pulses clearly worse, from the Earth field when it explains them at
        least as well as the best; :func:`choose_headings`; ``headings_found`` says which)
    hard_iron_T : per-board hard-iron offsets (n_boards, 3), with ``iron``, for the Earth field's headings
    on_fix : called with (t_s, joint 0..N-1, u_m (3,)) for every magnetic fix applied; ``fixes`` keeps
        only the latest FIX_HISTORY of them and ``fix_count`` counts them all
    gate : refuse fixes past the joint model's training cap (``training_cap_rad`` in its metadata), fixes
        whose innovation is beyond GATE_CHI2 and fixes of a joint the chain measures twisted (GATE_TWIST_RAD;
        ``fixes_gated`` counts each); False takes every fix
    q0_xyzw, heading_origins_rad : a calibration's q^0 and heading origins of the same power-up (both with
        ``alignment``): the chain is referenced at once and fixes apply from the first frame
    p0_rad2 : the filter's initial variance (a calibration's measure of it)
    """

    def __init__(self, n_boards: int, pivot_spacing_m: float, model: JointModel, *, iron: np.ndarray | None = None,
                 parent: str = "quaternion", init_s: float = 45.0, sigma_b: float = SIGMA_B_RAD_PER_SQRT_S,
                 sigma_m: float = SIGMA_M_RAD, alignment: np.ndarray | None = None, headings: str = "auto",
                 update: str = "tangent", compression=None, on_fix=None, q0_xyzw: np.ndarray | None = None,
                 heading_origins_rad: np.ndarray | None = None, p0_rad2: float = P0_RAD2, gate: bool = True,
                 hard_iron_T: np.ndarray | None = None) -> None:
        if parent not in ("fused", "quaternion"):
            raise ValueError(f"fused observer: expected parent 'fused' or 'quaternion', got {parent!r}")
        if headings not in HEADINGS:
            raise ValueError(f"fused observer: expected headings one of {', '.join(map(repr, HEADINGS))}, got {headings!r}")
        self.name = "fused"
        self.n_boards = n_boards
        self.L = pivot_spacing_m
        self.model = model
        self.iron = np.tile(np.eye(3), (n_boards, 1, 1)) if iron is None else np.asarray(iron, dtype=float)
        if self.iron.shape != (n_boards, 3, 3):
            raise ValueError(f"fused observer: expected iron corrections of shape {(n_boards, 3, 3)}, got {self.iron.shape}")
        self.hard_iron_T = None if hard_iron_T is None else np.asarray(hard_iron_T, dtype=float)
        self.parent = parent
        self.headings = headings
        self.update_mode = update
        self.compression = compression
        self.on_fix = on_fix
        self.saved_alignment = None if alignment is None else np.asarray(alignment, dtype=float)
        if self.saved_alignment is not None and self.saved_alignment.shape != (n_boards, 3, 3):
            raise ValueError(f"fused observer: expected alignments of shape {(n_boards, 3, 3)}, "
                             f"got {self.saved_alignment.shape}")
        self.saved_q0 = None if q0_xyzw is None else np.asarray(q0_xyzw, dtype=float)
        self.saved_headings = None if heading_origins_rad is None else np.asarray(heading_origins_rad, dtype=float)
        if self.saved_headings is not None and (self.saved_alignment is None or self.saved_q0 is None):
            raise ValueError("fused observer: expected heading origins together with the alignment and q^0 of the "
                             "same calibration, got heading origins alone")
        if self.saved_headings is not None and self.saved_headings.shape != (n_boards,):
            raise ValueError(f"fused observer: expected heading origins of shape {(n_boards,)}, "
                             f"got {self.saved_headings.shape}")
        self.init_s = init_s
        self.sigma_b, self.sigma_m, self.p0 = sigma_b, sigma_m, p0_rad2
        self.gate = gate
        cap = (getattr(model, "metadata", None) or {}).get("training_cap_rad")
        self.training_cap_rad = float(cap) if isinstance(cap, (int, float)) and cap > 0 else None
        self.reset()

    @classmethod
    def from_calibration(cls, n_boards: int, pivot_spacing_m: float, model: JointModel, calibration, *,
                         same_power_up: bool = False, spool=None, **kwargs) -> "FusedObserver":
        """An observer with a saved calibration's W_i, A_i and measured noise densities.

        ``same_power_up``: the trial was recorded in the power-up of the calibration's window, so its q^0 and
        heading origins hold and the trial is fused from its first frame (docs/calibration.md).
        ``spool``: the servos' SpoolConfig; with it, and a calibration that measured the joints' axial
        stiffness, the links shorten by the tendons' tension (``estimation/compression.py``).
        """
        from tdcr.estimation.compression import LinkCompression

        calibration.check_robot(n_boards)
        opts = {"iron": calibration.iron_W, "hard_iron_T": calibration.hard_iron_T, "alignment": calibration.alignment}
        if spool is not None and calibration.axial_stiffness_N_per_m is not None:
            opts["compression"] = LinkCompression(calibration.axial_stiffness_N_per_m, spool.radius_m,
                                                  spool.torque_constant_Nm_per_A)
        for key, value in (("sigma_m", calibration.sigma_m_rad), ("sigma_b", calibration.sigma_b_rad_per_sqrt_s),
                           ("p0_rad2", calibration.p0_rad2)):
            if value is not None:
                opts[key] = value
        if same_power_up:
            if calibration.q0_xyzw is None or calibration.heading_origins_rad is None:
                raise ValueError("fused observer: expected a calibration with q^0 and heading origins for a trial in "
                                 "its power-up, got one without (calibrate from an initialization-window recording)")
            opts["q0_xyzw"], opts["heading_origins_rad"] = calibration.q0_xyzw, calibration.heading_origins_rad
        return cls(n_boards, pivot_spacing_m, model, **{**opts, **kwargs})

    def reset(self) -> None:
        n = self.n_boards - 1
        self.chain = QuaternionObserver(self.n_boards, self.L, q0_xyzw=self.saved_q0)
        self.coil = CoilFieldExtractor(self.n_boards)
        self.filters = SegmentFilterBank(n, self.sigma_b, self.sigma_m, p0=self.p0, update=self.update_mode)
        saved = self.saved_alignment
        self.align = np.tile(np.eye(3), (self.n_boards, 1, 1)) if saved is None else saved.copy()
        self.heading = np.zeros(self.n_boards)  # psi_i relative to the base, rad
        self.headings_found: str | None = None
        self.alignment_rms_rad = np.full(self.n_boards, np.nan)
        self.alignment_fits: list[AlignmentFit | None] = [None] * self.n_boards
        self.window_pairs: list[list[tuple]] = []
        self._pairs: list[list[tuple]] = [[] for _ in range(self.n_boards)]
        # a saved alignment with shared headings, or with this power-up's origins, leaves nothing to fit
        self._aligned = saved is not None and (self.headings == "shared" or self.saved_headings is not None)
        if self.saved_headings is not None:
            self.heading = self.saved_headings.copy()
            self.headings_found = "calibration"
        self._t_start: float | None = None
        self._t_last: float | None = None
        self._u_q: np.ndarray | None = None
        self._fix_t = np.full(n, -np.inf)
        self._current_A: np.ndarray | None = None
        self._travel = np.zeros(self.n_boards)        # each board's accumulated angular travel (rad), from its quaternions
        self.earth = EarthHeadings(self.n_boards, self.iron, self.hard_iron_T)   # the origins from the Earth field
        self._drift: HeadingDrift | None = None   # after the window: each origin's drift, from the Earth field
        self._q_prev: np.ndarray | None = None
        self.heading_drift_per_rad = np.zeros(self.n_boards)
        #: the latest magnetic fixes applied: (t_s, joint 0..N-1, u_m (3,)) in the observer's world
        self.fixes: deque[tuple[float, int, np.ndarray]] = deque(maxlen=FIX_HISTORY)
        self.fix_count = 0
        self.fixes_gated = {"training_cap": 0, "innovation": 0, "twist": 0}
        self._gated_run = np.zeros(n, dtype=int)
        self._twist_trend = np.ones(n, dtype=complex)    # each joint's slow twist as a phasor, from none at q^0
        self._twist_t = np.full(n, np.nan)
        self._bad_field = np.zeros(n, dtype=bool)

    # --- magnetic fixes ---------------------------------------------------
    def _parent_rotation(self, i: int) -> Rotation:
        """The parent board's attitude for joint i (1-based), heading origin removed: Rz(-psi_{i-1}) R(q_{i-1}),
        times the parent's fused correction with ``parent="fused"``."""
        R = about_z(-self.heading[i - 1]) * Rotation.from_quat(self.chain.last_quaternions[i - 1])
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
            # headings not yet removed: raw; with each board's travel so far (its heading drifts with it)
            self._pairs[i].append((pulse.dB_S, R_par.as_matrix(), u_q, pulse.t_s, self._travel[i], self._travel[i - 1]))
            return
        v = self.model.child_direction(self.align[i] @ (self.iron[i] @ pulse.dB_S))
        u_m = R_par.apply(v)
        u_m = u_m / np.linalg.norm(u_m)
        if not np.all(np.isfinite(u_m)):  # a field the model cannot turn into a direction is no fix
            self._bad_field[i - 1] = True
            return
        if self.gate and not self._passes_gates(i - 1, v, u_q, u_m, pulse.t_s):
            return
        self.filters.update(i - 1, u_q, u_m)
        self._fix_t[i - 1] = pulse.t_s
        fix = (pulse.t_s, i - 1, u_m)
        self.fixes.append(fix)
        self.fix_count += 1
        if self.on_fix is not None:
            self.on_fix(fix)

    def _twist_rad(self, j: int, t_s: float) -> float:
        """|twist| of joint j (0-based) now, rad.

        Where both its boards' origins are followed on the Earth field (:class:`HeadingDrift`) each board's
        origin now and where q^0 was captured are known: with one shared origin (fitted as it was at the
        capture) psi0 = psi_shared and psi = psi0 + the window's drift + the drift since; with origins found at
        the window's end psi = psi_end + the drift since and psi0 = psi_end - the window's drift. Where one
        board is not followed its drift would read as twist, and the twist is taken beyond its own trend (a
        phasor mean over TWIST_TREND_S from no twist at q^0's capture)."""
        psi = psi0 = self.heading[j:j + 2]
        d = self._drift
        followed = d is not None and bool(np.all(d.measured[j:j + 2]))
        if followed and self.headings_found == "shared":
            psi = psi0 + d.window_drift_rad[j:j + 2] + d.drift_rad()[j:j + 2]
        elif followed:
            psi, psi0 = psi0 + d.drift_rad()[j:j + 2], psi0 - d.window_drift_rad[j:j + 2]
        twist = float(joint_twists_rad(self.chain.last_quaternions[j:j + 2], self.chain.q0[j:j + 2], psi, psi0)[0])
        if followed:
            return abs(twist)
        z = np.exp(1j * twist)
        dt = 0.0 if np.isnan(self._twist_t[j]) else max(t_s - self._twist_t[j], 0.0)
        self._twist_trend[j] += (1.0 - np.exp(-dt / TWIST_TREND_S)) * (z - self._twist_trend[j])
        self._twist_t[j] = t_s if np.isnan(self._twist_t[j]) else max(self._twist_t[j], t_s)
        return abs(float(np.angle(z * np.conj(self._twist_trend[j]))))

    def _passes_gates(self, j: int, v_parent: np.ndarray, u_q: np.ndarray, u_m: np.ndarray, t_s: float) -> bool:
        """The training-cap, twist and innovation gates for a fix of joint j (0-based); counts what they refuse."""
        chain_bend = float(joint_bends_rad(self._u_q)[j])
        if self._twist_rad(j, t_s) > chain_bend**2 / 4.0 + GATE_TWIST_RAD:
            self.fixes_gated["twist"] += 1
            return False
        if self.training_cap_rad is not None:
            bend = float(np.arccos(np.clip(-v_parent[2] / np.linalg.norm(v_parent), -1.0, 1.0)))
            if bend > self.training_cap_rad + GATE_CAP_MARGIN_RAD:
                self.fixes_gated["training_cap"] += 1
                return False
        if self.filters.mahalanobis2(j, u_q, u_m) > GATE_CHI2 and self._gated_run[j] < GATE_RELEASE:
            self._gated_run[j] += 1
            self.fixes_gated["innovation"] += 1
            return False
        self._gated_run[j] = 0
        return True

    def _fit_alignments(self) -> None:
        """The window's calibration, joint by joint from the base (see the module docstring)."""
        usable = self.earth.usable()
        earth_ok = bool(np.any(usable[1:] & usable[:-1]))     # a joint whose two boards read the Earth field
        if self.headings == "auto":
            fits = {"shared": self._fit_chain("shared"), "apart": self._fit_chain("apart")}
            if earth_ok:
                fits["earth"] = self._fit_chain("earth")
            self.headings_found = choose_headings({k: v[3] for k, v in fits.items()})
            chosen = fits[self.headings_found]
        else:
            mode = {"fit": "apart"}.get(self.headings, self.headings)
            if mode == "earth" and not earth_ok:
                bad = np.flatnonzero(~usable)
                raise ValueError(f"fused observer: expected two neighbouring boards whose magnetometers read one Earth "
                                 f"field for headings='earth', got disturbed or missing readings on board(s) "
                                 f"{', '.join(map(str, bad))} (scatter {np.round(np.degrees(self.earth.scatter_rad()), 1).tolist()} deg)")
            chosen = self._fit_chain(mode)
            self.headings_found = mode
        self.align, self.heading, self.alignment_rms_rad, self.alignment_fits = chosen
        self.heading_drift_per_rad = np.array([0.0 if f is None else f.heading_drift_share for f in chosen[3]])
        self.window_pairs = self._pairs
        self._pairs = [[] for _ in range(self.n_boards)]
        self._aligned = True

    @property
    def window_pulses(self) -> list[int]:
        """Pulses collected so far per board (0 for the base) while the window is open."""
        return [len(p) for p in self._pairs]

    def finish_window(self) -> None:
        """End the initialization window now (fit A_i and the heading origins from the pulses so far)."""
        if not self._aligned:
            self._fit_alignments()

    def _fit_chain(self, mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[AlignmentFit | None]]:
        """A_i, psi_i at the window's end, the fit's RMS angle of every board and each joint's fit, from the window's
        pulses. ``mode``: "shared" (one origin), "apart" (one per board, fitted: each board's heading also drifts
        with its travel, d_i per rad, fitted from the base down: joint i sees psi_i - psi_{i-1} = dpsi_i + d_i T_i
        - d_{i-1} T_{i-1}) or "earth" (one per board: a joint whose two boards both read an undisturbed Earth
        field takes psi_i - psi_{i-1} from it at each pulse, ``estimation/earth_heading.py``, and fits A_i alone;
        the other joints are fitted as "apart")."""
        align, rms = self.align.copy(), np.full(self.n_boards, np.nan)
        step_end = np.zeros(self.n_boards)          # psi_i - psi_{i-1} where the window ended
        drift = np.zeros(self.n_boards)
        fits: list[AlignmentFit | None] = [None] * self.n_boards
        usable = self.earth.usable() if mode == "earth" else np.zeros(self.n_boards, dtype=bool)
        H_end = self.earth.headings_at([self.earth.last_t_s - SMOOTHING_S / 2])[0] if mode == "earth" else None
        for i in range(1, self.n_boards):
            pairs = self._pairs[i]
            if len(pairs) < 3:
                continue                                  # no data: the parent's origin
            dB, R_par, u_q = (np.array([p[k] for p in pairs]) for k in range(3))
            saved = None if self.saved_alignment is None else self.saved_alignment[i]
            # "earth": the joints whose two boards both read the Earth field take it; the others are fitted
            earth = None
            if usable[i] and usable[i - 1]:  # psi_i - psi_{i-1} at each pulse (pulses it did not see: out)
                H = self.earth.headings_at(np.array([p[3] for p in pairs]))
                earth = np.angle(np.exp(1j * (H[:, i] - H[:, i - 1])))
                seen = np.isfinite(earth)
                if np.sum(seen) >= 3:
                    dB, R_par, u_q, earth = dB[seen], R_par[seen], u_q[seen], earth[seen]
                else:
                    earth = None
            fit_heading = mode == "apart" or (mode == "earth" and earth is None)
            if earth is not None:
                step_end[i] = np.angle(np.exp(1j * (H_end[i] - H_end[i - 1])))
                if saved is not None:  # nothing to fit: how well the saved A explains the window
                    rms[i] = alignment_rms(self.model, dB, R_par, u_q, saved, W=self.iron[i], dpsi_rad=earth)
                    align[i], fits[i] = saved, AlignmentFit(saved, 0.0, rms[i], np.zeros(0), len(dB))
                else:
                    fits[i] = fit_alignment_report(self.model, dB, R_par, u_q, W=self.iron[i], known_dpsi_rad=earth)
                    align[i], rms[i] = fits[i].A, fits[i].rms_rad
            elif saved is not None and not fit_heading:  # nothing to fit: how well the saved A explains the window
                align[i], rms[i] = saved, alignment_rms(self.model, dB, R_par, u_q, saved, W=self.iron[i])
                fits[i] = AlignmentFit(saved, 0.0, rms[i], np.zeros(0), len(dB))
            else:
                travel = np.array([p[4] for p in pairs]) if fit_heading else None
                # the parent's own drift since the window began: measured where it reads the Earth field,
                # else its fitted share of its travel
                parent_end = drift[i - 1] * self._travel[i - 1]
                known = -drift[i - 1] * np.array([p[5] for p in pairs]) if fit_heading else None
                if fit_heading and usable[i - 1]:
                    H0 = self.earth.headings_at([self.earth.first_t_s])[0, i - 1]
                    moved = np.angle(np.exp(1j * (self.earth.headings_at(np.array([p[3] for p in pairs]))[:, i - 1] - H0)))
                    known = -np.nan_to_num(moved)
                    parent_end = float(np.angle(np.exp(1j * (H_end[i - 1] - H0))))
                fits[i] = fit_alignment_report(self.model, dB, R_par, u_q, W=self.iron[i], A=saved,
                                               fit_heading=fit_heading, travel_rad=travel, known_dpsi_rad=known)
                align[i], rms[i] = fits[i].A, fits[i].rms_rad
                drift[i] = fits[i].heading_drift_share
                # the offset where the window ended: each origin drifted with its board's travel since it began
                step_end[i] = fits[i].dpsi_rad + drift[i] * self._travel[i] - parent_end
        return align, np.cumsum(step_end), rms, fits

    # --- the observer protocol -------------------------------------------
    def update(self, record: Record) -> Estimate | None:
        pulse = self.coil.update(record)
        if pulse is not None:
            self._on_pulse(pulse)
        if isinstance(record, SpoolState):  # the servos' current, smoothed over ~0.1 s of 50 Hz readings
            c = np.asarray(record.current_A, dtype=float)
            if self._current_A is not None:  # a reading that is not a number keeps that servo's last value
                c = np.where(np.isfinite(c), c, self._current_A)
            if np.all(np.isfinite(c)):
                self._current_A = smoothed_current(self._current_A, c)
        if not isinstance(record, AttitudeFrame):
            return None
        chain = self.chain.update(record)
        q = self.chain.last_quaternions
        if not self._aligned:
            self.earth.update(record.t_s, record.quat_xyzw, record.mag_S)
        elif self.gate:
            if self._drift is None:   # the boards' drift after the window, where their Earth field is read right
                self._drift = HeadingDrift(self.earth, enabled=self.hard_iron_T is not None)
            self._drift.update(record.t_s, record.quat_xyzw, record.mag_S)
        if q is not None:
            if self._q_prev is not None and not self._aligned:
                self._travel += (Rotation.from_quat(self._q_prev).inv() * Rotation.from_quat(q)).magnitude()
            self._q_prev = np.array(q)
        if chain is None:
            return None
        if self._t_start is None:
            self._t_start = record.t_s
        if not self._aligned and record.t_s - self._t_start >= self.init_s:
            self._fit_alignments()
        self._u_q = np.array(chain.directions_W)  # writable: scipy refuses read-only buffers
        if self._aligned and np.any(self.heading):
            self._u_q = self._remove_headings(self._u_q)
        dt = 0.0 if self._t_last is None else record.t_s - self._t_last
        self._t_last = record.t_s
        u, cov = self._directions(dt)
        age = record.t_s - self._fix_t
        health = self._health(chain.health & ~int(Health.NO_MAGNETIC_FIX), age)
        L = self.L
        if self.compression is not None and self._current_A is not None:
            L = self.compression.link_length_m(self.L, self._current_A)
        return Estimate(record.t_s, backbone_points(u, L), u, tip_height_m(u, L, rest_length_m=self.L), health, cov, age)

    def _remove_headings(self, u: np.ndarray) -> np.ndarray:
        """Rz(-psi_i) u_i for every joint (N, 3)."""
        return about_z(-self.heading[1:]).apply(u)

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
