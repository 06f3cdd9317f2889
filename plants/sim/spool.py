"""A bank of Dynamixel XM540-W270-R servos in velocity mode, one per tendon spool.

The servo's own profile is kept here: Goal Velocity is clipped to the
Velocity Limit and the profile velocity moves toward it no faster than the
Profile Acceleration. The physics (``plants.sim.model``) winds the tendon at
that velocity with a current-limited loop, so a servo stalls when its
tendon pulls at ``stall_tension_N``. Present position counts 4096 ticks per
turn and present velocity 0.229 rev/min units, as the registers report
them. A servo with torque disabled turns freely when its tendon pulls past
the gearbox's backdrive friction, and never reels in by itself.
"""

from __future__ import annotations

import numpy as np

from tdcr.plants.robot import SpoolConfig


class SpoolBank:
    """Register-level state of ``n`` servos; angles positive when winding the tendon in.

    ``position_rad`` and ``velocity_rad_s`` are the true spool state, written by
    the plant from the physics after each step.
    """

    def __init__(self, config: SpoolConfig, n: int) -> None:
        self.config = config
        self.n = n
        self.position_rad = np.zeros(n)
        self.velocity_rad_s = np.zeros(n)
        self.goal_velocity_rad_s = np.zeros(n)
        self.profile_velocity_rad_s = np.zeros(n)
        self.torque_enabled = np.ones(n, dtype=bool)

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
        self.profile_velocity_rad_s[~e] = 0.0

    def profile_over_steps(self, n: int, dt_s: float) -> np.ndarray:
        """The profile velocity during each of the next n steps (n, n_servos); advances the profile."""
        dv = self.config.acceleration_limit_rad_s2 * dt_s * np.arange(1, n + 1)[:, None]
        target = self.goal_velocity_rad_s * self.torque_enabled
        p0 = self.profile_velocity_rad_s
        steps = p0 + np.clip(target - p0, -dv, dv)
        self.profile_velocity_rad_s = steps[-1].copy()
        return steps

    # --- register views ---------------------------------------------------
    def position_ticks(self, position_rad: np.ndarray) -> np.ndarray:
        """Present Position register (4096 ticks per turn) of a spool angle."""
        return np.round(np.asarray(position_rad) / (2 * np.pi) * self.config.ticks_per_rev).astype(np.int64)

    def velocity_units(self, velocity_rad_s: np.ndarray) -> np.ndarray:
        """Present Velocity register (0.229 rev/min units) of a spool speed."""
        rpm = np.asarray(velocity_rad_s) * 60.0 / (2 * np.pi)
        return np.round(rpm / self.config.velocity_unit_rev_per_min).astype(np.int64)

    def reported_position_rad(self, position_rad: np.ndarray | None = None) -> np.ndarray:
        """What the register reports, back in rad (of ``position_rad``, default the current state)."""
        ticks = self.position_ticks(self.position_rad if position_rad is None else position_rad)
        return ticks * self.config.tick_rad

    def reported_velocity_rad_s(self, velocity_rad_s: np.ndarray | None = None) -> np.ndarray:
        units = self.velocity_units(self.velocity_rad_s if velocity_rad_s is None else velocity_rad_s)
        return units * self.config.velocity_unit_rad_s
