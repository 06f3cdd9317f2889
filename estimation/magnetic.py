"""The magnetic-only baseline: every joint from its latest magnetic fix, chained from the fixed base.

Each receiver's latest fix gives its joint's direction in its parent's frame,
v_i = M_e f(A_i W_i dB_i). Under the no-twist joint model the chain of those
swings fixes every module's attitude from the base: R_0 = I,
u_i = R_{i-1} v_i, R_i = R_{i-1} Swing(e -> v_i). No quaternion enters
after the initialization window (which, as for the fused observer, fits A_i
against the quaternion chain). A joint without a fix yet hangs straight in
its parent's frame and is flagged NO_MAGNETIC_FIX.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from estimation.chain import E_AXIS, backbone_points, tip_height_m
from estimation.eskf import log_between
from estimation.estimate import Estimate, Health
from estimation.fused import STALE_AFTER_S, FusedObserver
from estimation.coil_field import CoilPulse
from plants.measurements import AttitudeFrame, Record


class MagneticObserver(FusedObserver):
    """See the module docstring; calibration inputs as for :class:`FusedObserver`."""

    def reset(self) -> None:
        super().reset()
        self.name = "magnetic"
        self.v = np.tile(E_AXIS, (self.n_boards - 1, 1))

    def _on_pulse(self, pulse: CoilPulse) -> None:
        i = pulse.receiver
        if not self._aligned:
            super()._on_pulse(pulse)  # collects the alignment pairs
            return
        if not 1 <= i < self.n_boards:
            return
        if not pulse.ok:
            self._bad_field[i - 1] = True
            return
        self._bad_field[i - 1] = False
        self.v[i - 1] = self.model.child_direction(self.align[i] @ (self.iron[i] @ pulse.dB_S))
        self._fix_t[i - 1] = pulse.t_s

    def update(self, record: Record) -> Estimate | None:
        pulse = self.coil.update(record)
        if pulse is not None:
            self._on_pulse(pulse)
        if not isinstance(record, AttitudeFrame):
            return None
        est = self.chain.update(record)  # the quaternion chain only serves the initialization window
        if est is None:
            return None
        if self._t_start is None:
            self._t_start = record.t_s
        self._u_q = np.array(est.directions_W)
        if not self._aligned and record.t_s - self._t_start >= self.init_s:
            self._fit_alignments()
        n = self.n_boards - 1
        u = np.empty((n, 3))
        R = Rotation.identity()
        for k in range(n):
            u[k] = R.apply(self.v[k])
            R = R * Rotation.from_rotvec(log_between(E_AXIS, self.v[k]))
        age = record.t_s - self._fix_t
        health = np.zeros(n, dtype=np.int64)
        health = np.where(np.isinf(age), health | int(Health.NO_MAGNETIC_FIX), health)
        health = np.where(np.isfinite(age) & (age > STALE_AFTER_S), health | int(Health.STALE_MAGNETIC_FIX), health)
        health = np.where(self._bad_field, health | int(Health.BAD_FIELD), health)
        return Estimate(record.t_s, backbone_points(u, self.L), u, tip_height_m(u, self.L), health,
                        np.full((n, 3, 3), self.sigma_m**2 / 2) * np.eye(3), age)
