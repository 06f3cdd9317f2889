"""Checks every observer applies to the records it is fed (one message shape: expected, got)."""

from __future__ import annotations

import numpy as np

from tdcr.plants.measurements import NO_COIL, AttitudeFrame, MagRound


def check_quaternions(q_xyzw: np.ndarray) -> np.ndarray:
    """(n,) True where a reported quaternion is usable (finite, norm within 10 % of 1)."""
    norm = np.linalg.norm(q_xyzw, axis=1)
    return np.all(np.isfinite(q_xyzw), axis=1) & (np.abs(norm - 1.0) < 0.1)


def check_frame(frame: AttitudeFrame, n_boards: int, last_t_s: float) -> float:
    """Reject a frame from the past or of another robot; return its stamp (the new ``last_t_s``)."""
    if frame.t_s < last_t_s:
        raise ValueError(f"observer: expected non-decreasing stamps, got {frame.t_s} after {last_t_s}")
    if frame.n_boards != n_boards:
        raise ValueError(f"observer: expected {n_boards} boards in a frame, got {frame.n_boards}")
    return frame.t_s


def check_round(rnd: MagRound, n_boards: int) -> None:
    """Reject a magnetometer round of another robot: a coil among 0..N-1 (or none), receivers among 0..N."""
    if not (rnd.coil == NO_COIL or 0 <= rnd.coil < n_boards - 1):
        raise ValueError(f"observer: expected a round's coil among 0..{n_boards - 2} (or {NO_COIL}: none), got "
                         f"{rnd.coil} at t = {rnd.t_s} s")
    if len(rnd.boards) and (np.min(rnd.boards) < 0 or np.max(rnd.boards) >= n_boards):
        raise ValueError(f"observer: expected a round's receivers among boards 0..{n_boards - 1}, got "
                         f"{np.asarray(rnd.boards).tolist()} at t = {rnd.t_s} s")
