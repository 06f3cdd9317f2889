"""Accuracy metrics against ground truth, each defined once (the paper's Table I).

Comparison frame, as the paper's: one shared time offset and one world
heading, fitted from segment attitudes (joint directions) over the whole
trial; no per-frame fitting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.estimation.chain import angle_between
from tdcr.estimation.estimate import Estimate
from tdcr.plants.measurements import GroundTruth


@dataclass(frozen=True)
class TruthTrack:
    """Ground truth as arrays: times (T,), pivots (T, N + 1, 3), joint directions (T, N, 3)."""

    t_s: np.ndarray
    backbone_W: np.ndarray
    directions_W: np.ndarray

    @classmethod
    def of(cls, truth: list[GroundTruth]) -> "TruthTrack":
        if not truth:
            raise ValueError("metrics: expected ground truth records, got none (a hardware recording has none)")
        return cls(np.array([g.t_s for g in truth]), np.array([g.backbone_W for g in truth]),
                   np.array([g.joint_dir_W for g in truth]))

    def at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pivots and directions at times t_s, linearly interpolated (directions renormalized)."""
        t = np.clip(t_s, self.t_s[0], self.t_s[-1])
        i = np.clip(np.searchsorted(self.t_s, t) - 1, 0, len(self.t_s) - 2)
        w = ((t - self.t_s[i]) / (self.t_s[i + 1] - self.t_s[i]))[:, None, None]
        p = (1 - w) * self.backbone_W[i] + w * self.backbone_W[i + 1]
        u = (1 - w) * self.directions_W[i] + w * self.directions_W[i + 1]
        return p, u / np.linalg.norm(u, axis=2, keepdims=True)


def fit_heading_rad(est_dirs: np.ndarray, true_dirs: np.ndarray) -> float:
    """The rotation about z that best maps estimated onto true directions (least squares, closed form)."""
    e, g = est_dirs.reshape(-1, 3), true_dirs.reshape(-1, 3)
    s = np.sum(e[:, 0] * g[:, 1] - e[:, 1] * g[:, 0])
    c = np.sum(e[:, 0] * g[:, 0] + e[:, 1] * g[:, 1])
    return float(np.arctan2(s, c))


def _rounded(fields: dict, digits: int) -> dict:
    """A report's fields with floats rounded."""
    return {k: (round(v, digits) if isinstance(v, float) else v) for k, v in fields.items()}


@dataclass(frozen=True)
class Scores:
    backbone_rmse_mm: float
    tip_rmse_mm: float
    link_angle_rmse_deg: float
    heading_deg: float
    time_offset_ms: float
    frames: int

    def as_dict(self) -> dict:
        return _rounded(self.__dict__, 4)


@dataclass(frozen=True)
class Aligned:
    """Estimates in the truth's frame after the one fitted heading and time offset."""

    t_s: np.ndarray           # (T,) estimate stamps
    backbone_W: np.ndarray    # (T, N + 1, 3) estimated points, rotated by the heading
    directions_W: np.ndarray  # (T, N, 3)
    truth_backbone_W: np.ndarray
    truth_directions_W: np.ndarray
    heading_rad: float
    time_offset_s: float

    def point_errors_m(self) -> np.ndarray:
        """(T, N) distance of each segment endpoint p_1..p_N from the truth."""
        return np.linalg.norm(self.backbone_W[:, 1:] - self.truth_backbone_W[:, 1:], axis=2)


def align(estimates: list[Estimate], truth: list[GroundTruth], *,
          offsets_s: np.ndarray = np.arange(-0.1, 0.1001, 0.005)) -> Aligned:
    """Fit one time offset (grid) and one world heading (closed form) to the joint directions."""
    if not estimates:
        raise ValueError("metrics: expected estimates, got none")
    track = TruthTrack.of(truth)
    t = np.array([e.t_s for e in estimates])
    u_est = np.array([e.directions_W for e in estimates])
    p_est = np.array([e.backbone_W for e in estimates])
    if u_est.shape[1] != track.directions_W.shape[1]:
        raise ValueError(f"metrics: expected {track.directions_W.shape[1]} joints as in the truth, got {u_est.shape[1]}")
    best = None
    for dt in offsets_s:
        _, u_true = track.at(t + dt)
        psi = fit_heading_rad(u_est, u_true)
        R = Rotation.from_euler("z", psi)
        err = float(np.mean(angle_between(R.apply(u_est.reshape(-1, 3)).reshape(u_est.shape), u_true) ** 2))
        if best is None or err < best[0]:
            best = (err, float(dt), psi)
    _, dt, psi = best
    p_true, u_true = track.at(t + dt)
    R = Rotation.from_euler("z", psi)
    return Aligned(t, R.apply(p_est.reshape(-1, 3)).reshape(p_est.shape), R.apply(u_est.reshape(-1, 3)).reshape(u_est.shape),
                   p_true, u_true, psi, dt)


def score(estimates: list[Estimate], truth: list[GroundTruth], *,
          offsets_s: np.ndarray = np.arange(-0.1, 0.1001, 0.005)) -> Scores:
    """Backbone RMSE over all segment endpoints p_1..p_N and frames, tip RMSE (Euclidean), link angular RMSE,
    in the comparison frame of :func:`align`."""
    a = align(estimates, truth, offsets_s=offsets_s)
    d = a.point_errors_m()
    return Scores(
        backbone_rmse_mm=float(1e3 * np.sqrt(np.mean(d**2))),
        tip_rmse_mm=float(1e3 * np.sqrt(np.mean(d[:, -1] ** 2))),
        link_angle_rmse_deg=float(np.degrees(np.sqrt(np.mean(angle_between(a.directions_W, a.truth_directions_W) ** 2)))),
        heading_deg=float(np.degrees(a.heading_rad)),
        time_offset_ms=1e3 * a.time_offset_s,
        frames=len(estimates),
    )


def drift_mm_per_50s(estimates: list[Estimate]) -> float:
    """The paper's drift: change of the estimated tip per 50 s, averaged over x, y and z, mm.

    Each coordinate's change is the least-squares slope of the tip position
    over the recording (so a periodic motion contributes only its trend), in
    absolute value, times 50 s. It needs no ground truth and, as the paper
    says, may include physical motion (creep).
    """
    if len(estimates) < 2:
        raise ValueError(f"drift: expected at least 2 estimates, got {len(estimates)}")
    t = np.array([e.t_s for e in estimates])
    if t[-1] - t[0] <= 0:
        raise ValueError("drift: expected estimates spanning some time, got one instant")
    tip = np.array([e.backbone_W[-1] for e in estimates])
    slope = np.polyfit(t - t[0], tip, 1)[0]            # (3,) m/s
    return float(1e3 * 50.0 * np.mean(np.abs(slope)))


@dataclass(frozen=True)
class MagneticErrors:
    """Angle between each magnetic fix u_i^m and the true joint direction at coil activation, deg."""

    median_deg: float
    rms_deg: float
    p95_deg: float
    fixes: int

    def as_dict(self) -> dict:
        return _rounded(self.__dict__, 3)


def fix_errors_deg(fixes, truth: list[GroundTruth], aligned: Aligned) -> np.ndarray:
    """Each magnetic fix's angle to the true joint direction at coil activation, deg, in the comparison
    frame of ``aligned`` (its heading and time offset).

    ``fixes``: (t_s, joint index 0..N-1, u_m (3,)) triples, e.g. ``FusedObserver.fixes``.
    """
    fixes = list(fixes)
    if not fixes:
        return np.zeros(0)
    track = TruthTrack.of(truth)
    t = np.array([f[0] for f in fixes])
    j = np.array([f[1] for f in fixes], dtype=int)
    u_m = Rotation.from_euler("z", aligned.heading_rad).apply(np.array([f[2] for f in fixes]))
    _, u_true = track.at(t + aligned.time_offset_s)
    return np.degrees(angle_between(u_m, u_true[np.arange(len(t)), j]))


def magnetic_errors(errors_deg: np.ndarray) -> MagneticErrors:
    """Median, RMS and 95th percentile of fix errors (:func:`fix_errors_deg`, possibly pooled over trials)."""
    err = np.asarray(errors_deg, dtype=float)
    if err.size == 0:
        raise ValueError("metrics: expected magnetic fixes, got none (did the initialization window end?)")
    return MagneticErrors(float(np.median(err)), float(np.sqrt(np.mean(err**2))), float(np.percentile(err, 95)), err.size)
