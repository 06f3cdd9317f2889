"""Accuracy metrics against ground truth, each defined once (the paper's Table I).

Comparison frame, as the paper's: one shared time offset and one world
heading, fitted from segment attitudes (joint directions) over the whole
trial; no per-frame fitting. For each offset on a grid the heading is the
closed-form least-squares rotation about z (:func:`fit_heading_rad`), and the
offset chosen is the one whose directions then differ least (summed squared
chord |Rz(psi) u_est - u_true|^2).

Both passes are sums over frames, so a trial of any length is scored in
constant memory (:class:`StreamingScore`, two passes over a stream of
estimates and truth, as ``tdcr replay`` does); :func:`score` runs the same
code over lists.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Callable, Iterable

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
    def of(cls, truth: list[GroundTruth], *, checked: bool = False) -> "TruthTrack":
        """The track of ``truth`` (each record checked by :func:`check_truth` unless ``checked``)."""
        if not truth:
            raise ValueError("metrics: expected ground truth records, got none (a hardware recording has none)")
        if not checked:
            for g in truth:
                check_truth(g, truth[0])
        t = np.array([g.t_s for g in truth])
        if len(t) > 1 and not np.all(np.diff(t) > 0):
            k = int(np.argmax(np.diff(t) <= 0))
            raise ValueError(f"metrics: expected ground truth in strictly increasing time, got t = {t[k + 1]!r} s "
                             f"after {t[k]!r} s")
        return cls(t, np.array([g.backbone_W for g in truth]), np.array([g.joint_dir_W for g in truth]))

    def at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pivots and directions at times t_s, linearly interpolated (directions renormalized)."""
        if len(self.t_s) == 1:
            n = len(t_s)
            return np.repeat(self.backbone_W, n, axis=0), np.repeat(self.directions_W, n, axis=0)
        t = np.clip(t_s, self.t_s[0], self.t_s[-1])
        i = np.clip(np.searchsorted(self.t_s, t) - 1, 0, len(self.t_s) - 2)
        w = ((t - self.t_s[i]) / (self.t_s[i + 1] - self.t_s[i]))[:, None, None]
        p = (1 - w) * self.backbone_W[i] + w * self.backbone_W[i + 1]
        u = (1 - w) * self.directions_W[i] + w * self.directions_W[i + 1]
        return p, u / np.linalg.norm(u, axis=2, keepdims=True)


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


DEFAULT_OFFSETS_S = np.arange(-0.1, 0.1001, 0.005)


def heading_sums(u_est: np.ndarray, u_true: np.ndarray) -> np.ndarray:
    """(s, c, zz, n) over direction pairs (..., 3): the sums that fix the best heading and its chord error.

    s = sum(e_x g_y - e_y g_x), c = sum(e_x g_x + e_y g_y), zz = sum(e_z g_z), n = count; the heading
    atan2(s, c) minimizes sum |Rz(psi) e - g|^2, which is then 2 n - 2 (hypot(s, c) + zz).
    """
    e, g = u_est.reshape(-1, 3), u_true.reshape(-1, 3)
    return np.array([np.sum(e[:, 0] * g[:, 1] - e[:, 1] * g[:, 0]), np.sum(e[:, 0] * g[:, 0] + e[:, 1] * g[:, 1]),
                     np.sum(e[:, 2] * g[:, 2]), len(e)], dtype=float)


def best_offset(sums: np.ndarray) -> tuple[int, float]:
    """(index of the offset, heading rad) with the least chord error, from (K, 4) :func:`heading_sums`."""
    s, c, zz, n = sums.T
    k = int(np.argmin(2 * n - 2 * (np.hypot(s, c) + zz)))
    return k, float(np.arctan2(s[k], c[k]))


def fit_heading_rad(est_dirs: np.ndarray, true_dirs: np.ndarray) -> float:
    """The rotation about z that best maps estimated onto true directions (least squares, closed form)."""
    s, c, _, _ = heading_sums(est_dirs, true_dirs)
    return float(np.arctan2(s, c))


def check_truth(g: GroundTruth, first: GroundTruth | None = None) -> None:
    """Refuse ground truth that cannot be scored against: non-finite, quaternions that are not unit, or another
    number of bodies than ``first``."""
    if not (np.all(np.isfinite(g.backbone_W)) and np.all(np.isfinite(g.body_quat_xyzw))):
        raise ValueError(f"metrics: expected finite ground truth, got NaN or inf at t = {g.t_s!r} s")
    norms = np.linalg.norm(g.body_quat_xyzw, axis=1)
    if np.any(np.abs(norms - 1.0) > 0.1):
        raise ValueError(f"metrics: expected unit body quaternions in the ground truth, got norms "
                         f"{np.round(norms, 3).tolist()} at t = {g.t_s!r} s")
    if first is not None and len(g.backbone_W) != len(first.backbone_W):
        raise ValueError(f"metrics: expected ground truth of {len(first.backbone_W)} bodies throughout, got "
                         f"{len(g.backbone_W)} at t = {g.t_s!r} s")


class TruthPairing:
    """Pairs estimates with the truth at their stamps (plus offsets), in batches, holding a bounded window.

    Feed truth (strictly increasing in time) and estimates (non-decreasing) in any interleaving;
    ``on_batch(t_s (B,), backbone (B, N + 1, 3), directions (B, N, 3), track)`` is called once the truth
    reaches ``max(offsets)`` past a batch's last estimate (or at :meth:`finish`), with a
    :class:`TruthTrack` window that brackets every time the batch needs, as the whole track would.
    """

    def __init__(self, offsets_s: np.ndarray, on_batch: Callable, batch: int = 64) -> None:
        self.lo, self.hi = float(np.min(offsets_s)), float(np.max(offsets_s))
        self.on_batch, self.batch = on_batch, batch
        self._truth: deque = deque()
        self._pending: list = []
        self._t_last = -np.inf
        self._e_last = -np.inf
        self.estimates = 0
        self.truths = 0

    def truth(self, g: GroundTruth) -> None:
        if not g.t_s > self._t_last:
            raise ValueError(f"metrics: expected ground truth in strictly increasing time, got t = {g.t_s!r} s "
                             f"after {self._t_last!r} s")
        check_truth(g, self._truth[0] if self._truth else None)
        self._t_last = g.t_s
        self._truth.append(g)
        self.truths += 1
        self._flush(final=False)

    def estimate(self, e: Estimate) -> None:
        if e.t_s < self._e_last:
            raise ValueError(f"metrics: expected estimates in time order, got t = {e.t_s!r} s after {self._e_last!r} s")
        self._e_last = e.t_s
        self._pending.append(e)
        self.estimates += 1
        if len(self._pending) >= self.batch:
            self._flush(final=False)

    def finish(self) -> None:
        self._flush(final=True)

    def _flush(self, final: bool) -> None:
        """Hand on the estimates whose truth has arrived (a prefix: estimates come in time order), once there are
        ``batch`` of them (all of them when ``final``)."""
        if not self._pending:
            return
        if not self._truth:
            if final:
                raise ValueError("metrics: expected ground truth records, got none (a hardware recording has none)")
            return
        ready = len(self._pending)
        if not final:
            limit = self._t_last - self.hi
            while ready and self._pending[ready - 1].t_s > limit:
                ready -= 1
            if ready < self.batch:
                return
        batch, self._pending = self._pending[:ready], self._pending[ready:]
        t = np.array([e.t_s for e in batch])
        self.on_batch(t, np.array([e.backbone_W for e in batch]), np.array([e.directions_W for e in batch]),
                      TruthTrack.of(list(self._truth), checked=True))
        # later estimates come no earlier than t[-1]: keep the last sample at or before t[-1] + lo
        keep_from = t[-1] + self.lo
        while len(self._truth) > 1 and self._truth[1].t_s <= keep_from:
            self._truth.popleft()


class StreamingScore:
    """Table I's scores in two passes over the same stream of estimates and truth (constant memory).

    Pass 1 (:meth:`fit_pass`) accumulates :func:`heading_sums` at every offset of the grid; pass 2
    (:meth:`error_pass`) the squared errors in the chosen frame. Each pass takes a
    :class:`TruthPairing`; feed it, ``finish()`` it, then start the next.
    """

    def __init__(self, offsets_s: np.ndarray = DEFAULT_OFFSETS_S, batch: int = 64) -> None:
        self.offsets_s = np.asarray(offsets_s, dtype=float)
        self.batch = batch
        self._sums = np.zeros((len(self.offsets_s), 4))
        self._err = np.zeros(4)   # sum d^2 over points, sum d_tip^2, sum angle^2, frames
        self._points = 0
        self._n_joints: int | None = None
        self.time_offset_s: float | None = None
        self.heading_rad: float | None = None

    def _joints(self, u_est: np.ndarray, track: TruthTrack) -> None:
        if u_est.shape[1] != track.directions_W.shape[1]:
            raise ValueError(f"metrics: expected {track.directions_W.shape[1]} joints as in the truth, got {u_est.shape[1]}")

    def fit_pass(self) -> TruthPairing:
        def on_batch(t, p_est, u_est, track):
            self._joints(u_est, track)
            for k, dt in enumerate(self.offsets_s):
                self._sums[k] += heading_sums(u_est, track.at(t + dt)[1])
        return TruthPairing(self.offsets_s, on_batch, self.batch)

    def error_pass(self) -> TruthPairing:
        k, self.heading_rad = best_offset(self._sums)
        self.time_offset_s = float(self.offsets_s[k])
        R = Rotation.from_euler("z", self.heading_rad)

        def on_batch(t, p_est, u_est, track):
            p_true, u_true = track.at(t + self.time_offset_s)
            p = R.apply(p_est.reshape(-1, 3)).reshape(p_est.shape)
            u = R.apply(u_est.reshape(-1, 3)).reshape(u_est.shape)
            d2 = np.sum((p[:, 1:] - p_true[:, 1:]) ** 2, axis=2)
            self._err += [np.sum(d2), np.sum(d2[:, -1]), np.sum(angle_between(u, u_true) ** 2), len(t)]
            self._points += d2.size
        return TruthPairing(np.array([self.time_offset_s]), on_batch, self.batch)

    def scores(self) -> Scores:
        frames = int(self._err[3])
        if frames == 0:
            raise ValueError("metrics: expected estimates, got none")
        return Scores(
            backbone_rmse_mm=float(1e3 * np.sqrt(self._err[0] / self._points)),
            tip_rmse_mm=float(1e3 * np.sqrt(self._err[1] / frames)),
            link_angle_rmse_deg=float(np.degrees(np.sqrt(self._err[2] / (self._points)))),
            heading_deg=float(np.degrees(self.heading_rad)),
            time_offset_ms=1e3 * self.time_offset_s,
            frames=frames,
        )


def score_stream(items: Callable[[], Iterable], *, offsets_s: np.ndarray = DEFAULT_OFFSETS_S, batch: int = 64) -> Scores:
    """Scores of a stream that ``items()`` yields afresh for each pass (Estimate and GroundTruth, other records
    ignored): backbone RMSE over all segment endpoints p_1..p_N and frames, tip RMSE (Euclidean), link
    angular RMSE, in the comparison frame of the module docstring."""
    sc = StreamingScore(offsets_s, batch)
    for make in (sc.fit_pass, sc.error_pass):
        pairing = make()
        for item in items():
            if isinstance(item, Estimate):
                pairing.estimate(item)
            elif isinstance(item, GroundTruth):
                pairing.truth(item)
        pairing.finish()
        if pairing.estimates == 0:
            raise ValueError("metrics: expected estimates, got none")
    return sc.scores()


def score(estimates: list[Estimate], truth: list[GroundTruth], *, offsets_s: np.ndarray = DEFAULT_OFFSETS_S) -> Scores:
    """:func:`score_stream` over lists of estimates and truth."""
    if not truth:
        raise ValueError("metrics: expected ground truth records, got none (a hardware recording has none)")
    if not estimates:
        raise ValueError("metrics: expected estimates, got none")
    return score_stream(lambda: [*truth, *estimates], offsets_s=offsets_s, batch=max(1, len(estimates)))


def align(estimates: list[Estimate], truth: list[GroundTruth], *, offsets_s: np.ndarray = DEFAULT_OFFSETS_S) -> Aligned:
    """The estimates in the truth's frame (for figures and per-fix errors): the offset and heading of
    :func:`score`, with every frame's arrays."""
    if not estimates:
        raise ValueError("metrics: expected estimates, got none")
    track = TruthTrack.of(truth)
    t = np.array([e.t_s for e in estimates])
    u_est = np.array([e.directions_W for e in estimates])
    p_est = np.array([e.backbone_W for e in estimates])
    if u_est.shape[1] != track.directions_W.shape[1]:
        raise ValueError(f"metrics: expected {track.directions_W.shape[1]} joints as in the truth, got {u_est.shape[1]}")
    k, psi = best_offset(np.array([heading_sums(u_est, track.at(t + dt)[1]) for dt in offsets_s]))
    dt = float(offsets_s[k])
    p_true, u_true = track.at(t + dt)
    R = Rotation.from_euler("z", psi)
    return Aligned(t, R.apply(p_est.reshape(-1, 3)).reshape(p_est.shape), R.apply(u_est.reshape(-1, 3)).reshape(u_est.shape),
                   p_true, u_true, psi, dt)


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
