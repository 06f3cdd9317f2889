"""The magnetic-only baseline: every joint from its latest magnetic fix, chained from the fixed base.

Each receiver's latest fix gives its joint's direction in its parent's frame,
v_i = M_e f(A_i W_i dB_i). Under the no-twist joint model the chain of those
swings fixes every module's attitude from the base: R_0 = I,
u_i = R_{i-1} v_i, R_i = R_{i-1} Swing(e -> v_i). No quaternion enters
after the initialization window (which, as for the fused observer, fits A_i
against the quaternion chain). A joint without a fix yet hangs straight in its parent's frame and is
flagged NO_MAGNETIC_FIX.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.estimation.chain import E_AXIS
from tdcr.estimation.coil_field import CoilPulse
from tdcr.estimation.eskf import log_between
from tdcr.estimation.fused import GATE_CAP_MARGIN_RAD, FusedObserver


class MagneticObserver(FusedObserver):
    """See the module docstring; calibration inputs as for :class:`FusedObserver`."""

    def reset(self) -> None:
        super().reset()
        self.name = "magnetic"
        self.v = np.tile(E_AXIS, (self.n_boards - 1, 1))
        self.fixes_past_cap = 0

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
        v = self.model.child_direction(self.align[i] @ (self.iron[i] @ pulse.dB_S))
        if self.training_cap_rad is not None and \
                np.arccos(np.clip(-v[2], -1.0, 1.0)) > self.training_cap_rad + GATE_CAP_MARGIN_RAD:
            # past what f learnt; with nothing to fall back on (a stale fix is worse than f's saturated
            # answer) it is counted, not refused
            self.fixes_past_cap += 1
        self.v[i - 1] = v
        self._fix_t[i - 1] = pulse.t_s
        self.fix_count += 1

    def _directions(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Chain the latest fixes from the base: u_i = R_{i-1} v_i, R_i = R_{i-1} Swing(e -> v_i)."""
        n = self.n_boards - 1
        u = np.empty((n, 3))
        R = Rotation.identity()
        for k in range(n):
            u[k] = R.apply(self.v[k])
            R = R * Rotation.from_rotvec(log_between(E_AXIS, self.v[k]))
        return u, np.tile((self.sigma_m**2 / 2) * np.eye(3), (n, 1, 1))
