"""Calibration from recordings alone (``tdcr calibrate``): the same functions on the simulated and the real robot.

Two sessions, each an ordinary recording (docs/calibration.md):

* the **iron session**: every board turned by hand through many attitudes in the Earth field, coils
  off. Per board an ellipsoid fit (:func:`estimation.calibration.fit_ellipsoid`) gives W_i and the
  hard-iron offset, after robust rejection of readings a stray field bent; the fit is refused when
  the session covers too little of the sphere of field directions or fits too poorly.
* the **initialization window**: the robot hanging still and straight (q^0 capture), then bending
  in several directions with the coils pulsing. The window fits A_i and the boards' heading origins
  (:mod:`estimation.window`), and from its residuals the filter's noise densities.

Every refusal names what is missing and what was expected (:class:`CalibrationRefused`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.estimation.calibration import IronCalibration, fit_ellipsoid
from tdcr.estimation.capture import CaptureCheck, check_capture
from tdcr.plants.measurements import AttitudeFrame, Record

#: a board counts as turning above this angular speed (its readings then sample new attitudes)
TURNING_RAD_S = 0.15
#: the fewest turning readings per board, and the share of the sphere they must cover
MIN_IRON_READINGS = 60
MIN_COVERAGE = 0.60
#: cells of the coverage count: equal-area (Fibonacci) cells on the sphere of field directions
COVERAGE_CELLS = 100
#: the worst acceptable RMS residual of an iron fit, as a share of the field's magnitude
MAX_IRON_RMS_SHARE = 0.05
#: robust refit: readings further than this many robust standard deviations (and REJECT_FLOOR_T) are dropped
REJECT_SIGMAS = 4.0
REJECT_FLOOR_T = 0.5e-6


class CalibrationRefused(ValueError):
    """A session too poor to fit: the message names what is missing and what was expected."""


@dataclass(frozen=True)
class IronFit:
    """One board's iron fit and its quality."""

    board: int
    iron: IronCalibration
    readings: int        # turning readings in the session
    used: int            # kept after the robust rejection
    coverage: float      # share of the sphere's cells the corrected field directions visit

    def as_dict(self) -> dict:
        return {"board": self.board, "readings": self.readings, "used": self.used,
                "coverage_pct": round(100 * self.coverage, 1), "rms_uT": round(1e6 * self.iron.residual_rms, 3)}


def fibonacci_cells(k: int) -> np.ndarray:
    """k equal-area cell centres on the unit sphere (k, 3)."""
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5**0.5) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def sphere_coverage(directions: np.ndarray, cells: int = COVERAGE_CELLS) -> float:
    """Share of ``cells`` equal-area cells that hold at least one of the unit ``directions`` (k, 3)."""
    d = np.asarray(directions, dtype=float)
    if len(d) == 0:
        return 0.0
    centres = fibonacci_cells(cells)
    return len(np.unique(np.argmax(d @ centres.T, axis=1))) / cells


def turning_readings(records, n_boards: int) -> list[np.ndarray]:
    """Per board, the fresh magnetometer readings (k, 3) taken while it turned (coils off: attitude blocks only)."""
    out: list[list[np.ndarray]] = [[] for _ in range(n_boards)]
    last = np.full((n_boards, 3), np.nan)
    for r in records:
        if not isinstance(r, AttitudeFrame):
            continue
        if r.n_boards != n_boards:
            raise CalibrationRefused(f"iron session: expected frames of {n_boards} boards, got one of {r.n_boards} "
                                     f"at t = {r.t_s:.3f} s")
        m, w = r.mag_S, np.linalg.norm(r.gyro_S, axis=1)
        fresh = ~np.all(m == last, axis=1) & np.all(np.isfinite(m), axis=1) & (w > TURNING_RAD_S)
        for b in np.flatnonzero(fresh):
            out[b].append(np.array(m[b]))
        last = np.array(m)
    return [np.array(x).reshape(-1, 3) for x in out]


def fit_iron_board(m_T: np.ndarray, field_T: float, board: int = 0) -> IronFit:
    """W and h of one board from its turning readings (k, 3), with robust rejection and its quality checked.

    Raises CalibrationRefused when there are too few readings, they cover less than MIN_COVERAGE of
    the sphere, or the fit's RMS residual exceeds MAX_IRON_RMS_SHARE of the field.
    """
    m = np.asarray(m_T, dtype=float)
    if len(m) < MIN_IRON_READINGS:
        raise CalibrationRefused(f"iron session: board {board} has {len(m)} readings while turning, expected >= "
                                 f"{MIN_IRON_READINGS} (turn every board by hand through many attitudes)")
    keep = np.ones(len(m), dtype=bool)
    try:
        for _ in range(3):
            fit = fit_ellipsoid(m[keep], field_T)
            r = np.linalg.norm(fit.apply(m), axis=1) - field_T
            med = np.median(r[keep])
            scatter = 1.4826 * np.median(np.abs(r[keep] - med))
            new = np.abs(r - med) <= max(REJECT_SIGMAS * scatter, REJECT_FLOOR_T)
            if np.array_equal(new, keep) or new.sum() < MIN_IRON_READINGS:
                break
            keep = new
        fit = fit_ellipsoid(m[keep], field_T)
    except ValueError as err:
        raise CalibrationRefused(f"iron session: board {board}: {err}") from None
    directions = fit.apply(m[keep])
    coverage = sphere_coverage(directions / np.linalg.norm(directions, axis=1, keepdims=True))
    if coverage < MIN_COVERAGE:
        raise CalibrationRefused(f"iron session: board {board} covers {100 * coverage:.0f} % of the sphere, expected "
                                 f">= {100 * MIN_COVERAGE:.0f} % (turn it through more attitudes, upside down too)")
    if fit.residual_rms > MAX_IRON_RMS_SHARE * field_T:
        raise CalibrationRefused(f"iron session: board {board} fits with an RMS residual of "
                                 f"{1e6 * fit.residual_rms:.2f} uT, expected <= {1e6 * MAX_IRON_RMS_SHARE * field_T:.2f} uT "
                                 "(a stray field nearby? move away from steel and the servos)")
    return IronFit(board, fit, len(m), int(keep.sum()), coverage)


def fit_iron_session(records, n_boards: int, field_T: float) -> list[IronFit]:
    """Every board's iron fit from an iron-session recording's records (refused as a whole if one board fails)."""
    readings = turning_readings(records, n_boards)
    return [fit_iron_board(readings[b], field_T, b) for b in range(n_boards)]


# --- the initialization window -------------------------------------------------------------------
#: the fewest window pulses per joint, and the worst acceptable alignment (RMS angle, parameter std)
MIN_WINDOW_PULSES = 8
MAX_ALIGNMENT_RMS_RAD = np.radians(8.0)
MAX_FIX_STD_RAD = np.radians(3.0)
#: the noise densities are kept within these bounds (a window of ~16 pulses per joint measures them roughly)
SIGMA_M_BOUNDS_RAD = (np.radians(1.0), np.radians(15.0))
SIGMA_B_BOUNDS = (2e-4, 2e-2)
#: lags (in pulses of one joint) over which the drift density is regressed
DRIFT_LAGS = (1, 2, 3, 4, 5)


@dataclass(frozen=True)
class WindowFit:
    """What an initialization window gives: A_i, this power-up's q^0 and heading origins, and the noise densities."""

    alignment: np.ndarray            # (n_boards, 3, 3)
    heading_origins_rad: np.ndarray  # (n_boards,)
    q0_xyzw: np.ndarray              # (n_boards, 4)
    headings: str                    # "shared", "apart" (fitted) or "earth" (read off the Earth field)
    fits: list                       # per board an AlignmentFit (None for the base)
    capture: CaptureCheck
    sigma_m_rad: float
    sigma_b_rad_per_sqrt_s: float
    p0_rad2: float
    warnings: list

    def quality(self) -> list[dict]:
        return [{"joint": i, "pulses": f.pulses, "rms_deg": round(float(np.degrees(f.rms_rad)), 2),
                 "param_std_deg": round(f.worst_std_deg, 2), "fix_std_deg": round(float(np.degrees(f.fix_std_rad)), 2),
                 "heading_origin_deg": round(float(np.degrees(self.heading_origins_rad[i])), 2)}
                for i, f in enumerate(self.fits) if f is not None]


def _residual_vectors(model, pairs, A: np.ndarray, W: np.ndarray, dpsi: float) -> tuple[np.ndarray, np.ndarray]:
    """Each window pulse's rotation vector (k, 3) from the target (the chain's direction) to the fix."""
    from tdcr.estimation.calibration import parent_frame_targets
    from tdcr.estimation.eskf import log_between

    dB, R_par, u_q = (np.array([p[k] for p in pairs]) for k in range(3))
    v = model.child_direction((dB @ W.T) @ A.T)
    t = parent_frame_targets(R_par, u_q, dpsi)
    r = np.array([log_between(a / np.linalg.norm(a), b / np.linalg.norm(b)) for a, b in zip(t, v)])
    # back into the world (the parent's frame turned by its attitude) so that drift adds up across pulses
    return np.einsum("kij,kj->ki", R_par, r), np.arange(len(r))


def noise_densities(model, observer, pulse_times: list[np.ndarray]) -> tuple[float, float, bool]:
    """sigma_m and sigma_b from the window's residuals after the fit, and whether sigma_b was measured.

    A residual r_k (the rotation from the chain's direction to the fix) holds the fix's noise and the
    chain's drift since the window began; over a lag of j pulses E|r_{k+j} - r_k|^2 = 2 sigma_m^2 +
    2 sigma_b^2 dt (the drift seen in the two directions a fix observes). A line through the lagged
    differences gives both, kept within SIGMA_M_BOUNDS_RAD and SIGMA_B_BOUNDS. A window too short to
    resolve the drift (its slope within two standard errors of zero) keeps the estimator's default
    sigma_b (``estimation/fused.py``), and says so.
    """
    from tdcr.estimation.fused import SIGMA_B_RAD_PER_SQRT_S

    dts, d2 = [], []
    for i, fit in enumerate(observer.alignment_fits):
        if fit is None or i >= len(observer.window_pairs):
            continue
        r, _ = _residual_vectors(model, observer.window_pairs[i], fit.A, observer.iron[i], fit.dpsi_rad)
        t = pulse_times[i]
        for lag in DRIFT_LAGS:
            if len(r) > lag:
                dts.append(t[lag:] - t[:-lag])
                d2.append(np.sum((r[lag:] - r[:-lag]) ** 2, axis=1))
    if not dts:
        raise CalibrationRefused("initialization window: expected pulses on at least one joint, got none")
    dt, y = np.concatenate(dts), np.concatenate(d2)
    X = np.column_stack([np.full(len(dt), 2.0), 2.0 * dt])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    var_m, var_b = coef
    dof = max(1, len(y) - 2)
    cov = np.linalg.pinv(X.T @ X) * float(np.sum((y - X @ coef) ** 2)) / dof
    rms = np.sqrt(np.nanmedian([f.rms_rad ** 2 for f in observer.alignment_fits if f is not None]))
    sigma_m = float(np.clip(np.sqrt(var_m) if var_m > 0 else rms, *SIGMA_M_BOUNDS_RAD))
    measured = bool(var_b > 2.0 * np.sqrt(max(cov[1, 1], 0.0)))
    sigma_b = float(np.clip(np.sqrt(var_b), *SIGMA_B_BOUNDS)) if measured else SIGMA_B_RAD_PER_SQRT_S
    return sigma_m, sigma_b, measured


def calibrate_window(records, model, iron_W: np.ndarray, n_boards: int, pivot_spacing_m: float, *,
                     headings: str = "auto", capture_s: float = 0.5, strict: bool = True,
                     hard_iron_T: np.ndarray | None = None) -> WindowFit:
    """A_i, the heading origins, q^0 and the noise densities from an initialization-window recording's records.

    The whole recording is the window: q^0 from its first ``capture_s`` (checked still and straight),
    then every coil pulse. ``strict``: refuse (CalibrationRefused) a window that moved during the
    capture, has too few pulses on a joint, or fits an alignment too poorly; otherwise those are warnings.
    ``hard_iron_T`` (n_boards, 3), with ``iron_W``: the magnetometers' iron, for the heading origins read off
    the Earth field (headings "earth", or "auto" where the origins are apart).
    """
    from tdcr.estimation.fused import P0_RAD2, FusedObserver

    obs = FusedObserver(n_boards, pivot_spacing_m, model, iron=iron_W, init_s=np.inf, headings=headings,
                        hard_iron_T=hard_iron_T)
    capture: list[AttitudeFrame] = []
    t_first = None
    for r in records:
        if isinstance(r, AttitudeFrame):
            if t_first is None:
                t_first = r.t_s
            if r.t_s - t_first < capture_s:
                capture.append(r)
        obs.update(r)
    if not capture:
        raise CalibrationRefused("initialization window: expected attitude frames, got none")
    check = check_capture(capture)
    problems = check.problems()
    counts = obs.window_pulses
    short = [i for i in range(1, n_boards) if counts[i] < MIN_WINDOW_PULSES]
    if short:
        problems.append(f"the window holds too few coil pulses on joint(s) {', '.join(map(str, short))} "
                        f"({min(counts[i] for i in short)}, expected >= {MIN_WINDOW_PULSES}): "
                        "record a longer window (45 s) with the coils pulsing")
    if strict and problems:
        raise CalibrationRefused("initialization window: " + "; ".join(problems))
    if any(c >= 3 for c in counts[1:]):
        obs.finish_window()
    else:
        raise CalibrationRefused("initialization window: expected coil pulses (at least 3 on a joint), got none")
    bad = [(i, f) for i, f in enumerate(obs.alignment_fits) if f is not None
           and (f.rms_rad > MAX_ALIGNMENT_RMS_RAD or f.fix_std_rad > MAX_FIX_STD_RAD)]
    for i, f in bad:
        problems.append(f"joint {i}'s alignment fits with an RMS angle of {np.degrees(f.rms_rad):.1f} deg and leaves "
                        f"its fixes uncertain by {np.degrees(f.fix_std_rad):.1f} deg, expected <= "
                        f"{np.degrees(MAX_ALIGNMENT_RMS_RAD):.0f} and {np.degrees(MAX_FIX_STD_RAD):.0f} deg "
                        "(bend the robot in more directions, longer)")
    if strict and bad:
        raise CalibrationRefused("initialization window: " + "; ".join(problems))
    sigma_m, sigma_b, measured = noise_densities(model, obs, [np.array([p[3] for p in pairs]) for pairs in obs.window_pairs])
    if not measured:
        problems.append(f"the window is too short to resolve the chain's drift: sigma_b kept at the estimator's "
                        f"default {sigma_b:g} rad/sqrt(s)")
    # the initial variance: the chain starts right (q^0 captured straight) up to what the calibration leaves
    # uncertain in a fix at the window's poses (and, with per-board origins, in each origin)
    fix_std = [f.fix_std_rad for f in obs.alignment_fits if f is not None]
    # the heading offset is the parameter after A's three (then the drift, when fitted)
    origin_std = [min(float(f.param_std_rad[3]), np.pi) for f in obs.alignment_fits
                  if f is not None and len(f.param_std_rad) >= 4]
    p0 = P0_RAD2 + (float(np.median(fix_std)) ** 2 if fix_std else 0.0) + (
        float(np.median(origin_std)) ** 2 if origin_std and obs.headings_found == "apart" else 0.0)
    return WindowFit(obs.align.copy(), obs.heading.copy(), np.array(obs.chain.q0), obs.headings_found,
                     list(obs.alignment_fits), check, sigma_m, sigma_b, p0, problems)
