"""The quaternion-chain observer: joint directions from the boards' Game Rotation Vectors alone.

q^0 is captured as the mean attitude of each board over the first
``capture_s`` of frames, while the robot hangs straight (eq:directions);
``capture`` then says how still and straight it was (``estimation/capture.py``).
"""

from __future__ import annotations

import numpy as np

from tdcr.estimation.capture import check_capture
from tdcr.estimation.chain import backbone_points, mean_rotation, relative_rotations, tip_height_m
from tdcr.estimation.fast_chain import directions_from_quaternions
from tdcr.estimation.inputs import check_frame, check_quaternions
from tdcr.estimation.estimate import Estimate, Health
from tdcr.plants.measurements import AttitudeFrame, Record


class QuaternionObserver:
    """u_i = R_i e from each board's attitude change since the straight reference.

    Parameters
    ----------
    n_boards : N + 1
    pivot_spacing_m : L
    capture_s : length of the straight-hanging window that defines q^0
    q0_xyzw : (n_boards, 4) a known straight reference (skips the capture)
    """

    name = "quaternion"

    def __init__(self, n_boards: int, pivot_spacing_m: float, *, capture_s: float = 0.5,
                 q0_xyzw: np.ndarray | None = None) -> None:
        if n_boards < 2:
            raise ValueError(f"observer: expected at least 2 boards (a base and one module), got {n_boards}")
        self.n_boards = n_boards
        self.L = pivot_spacing_m
        self.capture_s = capture_s
        self._q0_given = None if q0_xyzw is None else np.asarray(q0_xyzw, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.q0 = self._q0_given
        #: how still and straight the robot was while q^0 was captured (None until captured, or when given)
        self.capture = None
        self._window: list[np.ndarray] = []
        self._capture_frames: list[AttitudeFrame] = []
        self._t0: float | None = None
        self._last_t = -np.inf
        self._last_good = None
        self._last_q = None

    @property
    def last_rotations(self):
        """R_i = R(q_i) R(q_i^0)^T of every board at the latest frame (scipy Rotation), or None."""
        return None if self._last_q is None else relative_rotations(self._last_q, self.q0)

    @property
    def last_quaternions(self):
        """R(q_i) of every board at the latest frame, unit xyzw (n_boards, 4), or None."""
        return self._last_q

    def update(self, record: Record) -> Estimate | None:
        """Take one record; return an Estimate for an attitude frame once q^0 is known."""
        if not isinstance(record, AttitudeFrame):
            return None
        self._last_t = check_frame(record, self.n_boards, self._last_t)
        q = np.array(record.quat_xyzw, dtype=float)
        good = check_quaternions(q)
        if self._last_good is None:
            self._last_good = np.where(good[:, None], q, np.array([0.0, 0.0, 0.0, 1.0]))
        q = np.where(good[:, None], q, self._last_good)
        self._last_good = q
        if self.q0 is None:
            if self._t0 is None:
                self._t0 = record.t_s
            if good.all():
                self._window.append(q)
                self._capture_frames.append(record)
            if record.t_s - self._t0 < self.capture_s or not self._window:
                return None
            self.q0 = mean_rotation(np.array(self._window))
            self.capture = check_capture(self._capture_frames)
            self._capture_frames = []
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        self._last_q = q
        u = directions_from_quaternions(q, self.q0)
        n = self.n_boards - 1
        health = np.full(n, int(Health.NO_MAGNETIC_FIX), dtype=np.int64)
        health[~good[1:]] |= int(Health.BAD_QUATERNION)
        return Estimate(record.t_s, backbone_points(u, self.L), u, tip_height_m(u, self.L), health,
                        np.zeros((n, 3, 3)), np.full(n, np.inf))
