"""A bank of Dynamixel XM540-W270-R servos in velocity mode, one per tendon spool.

A servo at its current limit stalls (see ``SpoolConfig.stall_tension_N``).

Goal Velocity is clipped to the Velocity Limit; the present velocity moves
toward it no faster than the profile acceleration; present position counts
4096 ticks per turn and present velocity 0.229 rev/min units, as the
registers report them. A servo with torque disabled turns freely: the plant
lets the tendon pay it out (it never reels in by itself).
"""

from __future__ import annotations

import numpy as np

from plants.robot import SpoolConfig


class SpoolBank:
    """State of ``n`` spools; angles positive when winding the tendon in."""

    def __init__(self, config: SpoolConfig, n: int) -> None:
        self.config = config
        self.n = n
        self.position_rad = np.zeros(n)
        self.velocity_rad_s = np.zeros(n)
        self.goal_velocity_rad_s = np.zeros(n)
        self.torque_enabled = np.ones(n, dtype=bool)

    def reset(self) -> None:
        self.position_rad[:] = 0.0
        self.velocity_rad_s[:] = 0.0
        self.goal_velocity_rad_s[:] = 0.0
        self.torque_enabled[:] = True

    def set_goal_velocity(self, velocity_rad_s: np.ndarray) -> None:
        """Write Goal Velocity (rad/s) to every servo, clipped to the limit like the firmware."""
        v = np.asarray(velocity_rad_s, dtype=float).reshape(-1)
        if v.shape != (self.n,):
            raise ValueError(f"spool velocity: expected {self.n} values (one per tendon), got shape {np.shape(velocity_rad_s)}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"spool velocity: expected finite values in rad/s, got {v.tolist()}")
        lim = self.config.velocity_limit_rad_s
        self.goal_velocity_rad_s[:] = np.clip(v, -lim, lim)

    def set_torque_enabled(self, enabled: np.ndarray) -> None:
        e = np.asarray(enabled, dtype=bool).reshape(-1)
        if e.shape != (self.n,):
            raise ValueError(f"torque enable: expected {self.n} flags, got shape {np.shape(enabled)}")
        self.torque_enabled[:] = e
        self.velocity_rad_s[~e] = 0.0

    def advance(self, dt_s: float, tension_N: np.ndarray | None = None) -> None:
        """Integrate velocity (acceleration-limited) and position over dt for enabled servos.

        A servo whose tendon pulls at or above ``stall_tension_N`` stalls: it
        cannot wind further (its current limit), though it can still pay out.
        """
        dv_max = self.config.acceleration_limit_rad_s2 * dt_s
        target = np.where(self.torque_enabled, self.goal_velocity_rad_s, 0.0)
        if tension_N is not None:
            stalled = tension_N >= self.config.stall_tension_N
            target = np.where(stalled, np.minimum(target, 0.0), target)
            self.velocity_rad_s[:] = np.where(stalled, np.minimum(self.velocity_rad_s, 0.0), self.velocity_rad_s)
        v_new = self.velocity_rad_s + np.clip(target - self.velocity_rad_s, -dv_max, dv_max)
        on = self.torque_enabled
        self.position_rad[on] += 0.5 * (self.velocity_rad_s[on] + v_new[on]) * dt_s
        self.velocity_rad_s[:] = np.where(on, v_new, 0.0)

    # --- register views ---------------------------------------------------
    def present_position_ticks(self) -> np.ndarray:
        return np.round(self.position_rad / (2 * np.pi) * self.config.ticks_per_rev).astype(np.int64)

    def present_velocity_units(self) -> np.ndarray:
        rpm = self.velocity_rad_s * 60.0 / (2 * np.pi)
        return np.round(rpm / self.config.velocity_unit_rev_per_min).astype(np.int64)

    def reported_position_rad(self) -> np.ndarray:
        return self.present_position_ticks() * (2 * np.pi / self.config.ticks_per_rev)

    def reported_velocity_rad_s(self) -> np.ndarray:
        return self.present_velocity_units() * (self.config.velocity_unit_rev_per_min * 2 * np.pi / 60.0)
