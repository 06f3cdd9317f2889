"""Checks every observer applies to the records it is fed (one message shape: expected, got)."""

from __future__ import annotations

import numpy as np

from tdcr.plants.measurements import AttitudeFrame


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
