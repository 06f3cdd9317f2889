"""Tip-height PID with conditional integration (paper, Closed-Loop Tip Height Control, eq:pid).

v = k_p e + k_i I_h - k_d h_dot_f, dI_h/dt = e 1{|e| < band}, e = h* - h, on the
one tendon chosen before the trial (bending either way raises the tip). h_dot
is the finite-difference derivative of the measured height through a
first-order low-pass filter; |v| is limited, and so is the rate at which |v|
grows (decreases are immediate); the spool never unwinds past its neutral
position (that would reverse the height response).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PIDGains:
    """Gains and limits; SI units (height in m, spool velocity in rad/s).

    Defaults: chosen on the simulated 8-module robot from a grid over k_p in {30..160},
    k_i in {20..60}, k_d in {3..60} (height hold, true height; docs/control.md): the largest
    k_p whose loop stays stable with the 500 g load, k_d small (larger k_d destabilizes the
    loaded chain's ~1 Hz swing through the estimate's delay).
    """

    kp: float = 80.0                 # rad/s per m of height error
    ki: float = 20.0                 # rad/s per m s
    kd: float = 10.0                 # rad/s per m/s
    band_m: float = 0.010            # integrate only while |e| < 10 mm (the paper)
    derivative_tau_s: float = 0.15   # low-pass time constant of h_dot
    v_max_rad_s: float = 3.0         # |v| limit
    accel_max_rad_s2: float = 15.0   # limit on the growth of |v|

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"PID: expected {name} >= 0, got {v!r}")
        for name in ("band_m", "derivative_tau_s", "v_max_rad_s", "accel_max_rad_s2"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"PID: expected {name} > 0, got {v!r}")


class HeightPID:
    """eq:pid on one tendon. State: the integral, the filtered derivative, the last height and command.

    Parameters
    ----------
    gains : PIDGains
    tendon : the tendon chosen before the trial (index into the action)
    n_tendons : length of the action
    target_m : h*, the target tip height above straight hanging
    """

    def __init__(self, gains: PIDGains | None = None, *, tendon: int = 0, n_tendons: int = 4,
                 target_m: float = 0.040) -> None:
        if not 0 <= tendon < n_tendons:
            raise ValueError(f"PID: expected a tendon index in 0..{n_tendons - 1}, got {tendon}")
        self.gains = gains or PIDGains()
        self.tendon, self.n_tendons, self.target_m = tendon, n_tendons, target_m
        self.neutral_rad = 0.0
        self.reset()

    def reset(self) -> None:
        self.integral_m_s = 0.0
        self.h_dot_m_s = 0.0
        self.v_rad_s = 0.0
        self._h_last: float | None = None
        self._t_last: float | None = None

    def command(self, t_s: float, h_m: float, spool_rad: float) -> float:
        """The spool velocity of the chosen tendon for a height ``h_m`` measured at ``t_s`` (eq:pid)."""
        if not (np.isfinite(t_s) and np.isfinite(h_m) and np.isfinite(spool_rad)):
            raise ValueError(f"PID: expected finite time, height and spool position, got {t_s!r}, {h_m!r}, {spool_rad!r}")
        g = self.gains
        dt = 0.0 if self._t_last is None else t_s - self._t_last
        if dt < 0:
            raise ValueError(f"PID: expected time to advance, got {t_s} s after {self._t_last} s")
        e = (self.target_m if np.isfinite(self.target_m) else 0.0) - h_m
        if dt > 0:
            raw = (h_m - self._h_last) / dt
            self.h_dot_m_s += dt / (g.derivative_tau_s + dt) * (raw - self.h_dot_m_s)
            if abs(e) < g.band_m:
                self.integral_m_s += e * dt
        self._h_last, self._t_last = h_m, t_s
        v = g.kp * e + g.ki * self.integral_m_s - g.kd * self.h_dot_m_s
        v = float(np.clip(v, -g.v_max_rad_s, g.v_max_rad_s))
        v = self._rate_limited(v, dt)
        if spool_rad <= self.neutral_rad and v < 0:  # no unwinding past neutral
            v = 0.0
        self.v_rad_s = v
        return v

    def _rate_limited(self, v: float, dt: float) -> float:
        """|v| may grow by at most accel_max dt per step; it may always shrink (through zero when it flips)."""
        prev = self.v_rad_s
        if np.sign(v) != np.sign(prev) and prev != 0.0:
            prev = 0.0  # a reversal passes through zero
        cap = abs(prev) + self.gains.accel_max_rad_s2 * dt
        return float(np.sign(v) * min(abs(v), cap))

    # --- the Policy protocol ---------------------------------------------
    def act(self, observation: dict) -> np.ndarray:
        """The action for an env observation (keys ``time_s``, ``tip_height_m``, ``spool_rad``, ``target_height_m``)."""
        self.target_m = float(np.asarray(observation["target_height_m"]).reshape(-1)[0])
        v = self.command(float(np.asarray(observation["time_s"]).reshape(-1)[0]),
                         float(np.asarray(observation["tip_height_m"]).reshape(-1)[0]),
                         float(np.asarray(observation["spool_rad"])[self.tendon]))
        action = np.zeros(self.n_tendons, dtype=np.float32)
        action[self.tendon] = v
        return action
