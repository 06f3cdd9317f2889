"""The joints' axial stiffness from a loaded session: servo current against the shortening the coil field shows.

In the loaded session (``tdcr simulate --scenario loaded-session``; on the robot: every tendon wound
together in steps, so that the chain stays straight while their summed tension squeezes it) each
joint shortens by delta = T / k_axial, T the summed tension from the servos' Present Current. The
joint carries the coil of its parent board and the magnetometer of its child, so delta brings the two
closer and the coil's field at the receiver grows: |dB| = |dB|_0 exp(g delta), with g the field's
relative growth per metre of approach at the straight pose, from the coil's design
(:func:`field_growth_per_m`, Biot-Savart of eq:coil's trace). A line of ln|dB| against T per joint
gives g / k_axial; the robot's k_axial is the median over the joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.estimation.calibrate import CalibrationRefused
from tdcr.estimation.coil_field import CoilFieldExtractor
from tdcr.estimation.compression import smoothed_current, tension_from_current_N
from tdcr.plants.coil import neighbour_rest_point_C, reference_field_C
from scipy.spatial.transform import Rotation

from tdcr.plants.measurements import AttitudeFrame, SpoolState
from tdcr.plants.robot import RobotConfig

#: the loaded session must span this much summed tension, and give each fitted joint this many pulses
MIN_TENSION_SPAN_N = 10.0
MIN_PULSES = 6
#: the chain must stay this straight (every board's tilt from the vertical), and the joints' fitted
#: stiffness agree within this factor between its quartiles
MAX_TILT_RAD = np.radians(5.0)
MAX_SCATTER = 2.0


def field_growth_per_m(config: RobotConfig, step_m: float = 1e-4) -> float:
    """g = d ln|B| / d delta: the coil field's relative growth per metre its receiver moves toward it (straight)."""
    p = neighbour_rest_point_C(config)
    near = p + np.array([0.0, 0.0, step_m])  # the receiver below the coil (z < 0) moves up toward it
    b0, b1 = (float(np.linalg.norm(reference_field_C(q[None, :], config.coil)[0])) for q in (p, near))
    return (np.log(b1) - np.log(b0)) / step_m


@dataclass(frozen=True)
class AxialFit:
    """The fitted axial stiffness and its evidence."""

    stiffness_N_per_m: float
    per_joint_N_per_m: np.ndarray   # (N,), NaN where a joint had too few pulses
    tension_span_N: float
    pulses: int
    growth_per_m: float

    def as_dict(self) -> dict:
        return {"axial_stiffness_N_per_m": round(self.stiffness_N_per_m, 1),
                "per_joint_N_per_m": [None if not np.isfinite(k) else round(float(k), 1) for k in self.per_joint_N_per_m],
                "tension_span_N": round(self.tension_span_N, 2), "pulses": self.pulses,
                "field_growth_per_mm": round(1e-3 * self.growth_per_m, 4)}


def fit_axial_stiffness(records, config: RobotConfig, iron_W: np.ndarray | None = None) -> AxialFit:
    """k_axial from a loaded session's records (see the module docstring); refused when the session cannot show it."""
    n = config.n_boards
    W = np.tile(np.eye(3), (n, 1, 1)) if iron_W is None else np.asarray(iron_W, dtype=float)
    coil = CoilFieldExtractor(n)
    sp = config.spool
    current = None
    max_tilt, tilted = 0.0, (0, 0.0)
    rows: list[tuple[int, float, float]] = []
    for r in records:
        if isinstance(r, SpoolState):
            c = np.asarray(r.current_A, dtype=float)
            if not np.all(np.isfinite(c)):  # an unreadable current: this reading is skipped
                continue
            current = smoothed_current(current, c)
        if isinstance(r, AttitudeFrame):  # the chain must stay straight: each board's tilt from the vertical
            z = Rotation.from_quat(r.quat_xyzw).apply([0.0, 0.0, 1.0])
            tilt = np.arccos(np.clip(np.abs(z[:, 2]), -1.0, 1.0))
            if np.all(np.isfinite(tilt)) and np.max(tilt) > max_tilt:
                max_tilt, tilted = float(np.max(tilt)), (int(np.argmax(tilt)), r.t_s)
        pulse = coil.update(r)
        if pulse is not None and pulse.ok and current is not None and 1 <= pulse.receiver < n:
            tension = float(np.sum(tension_from_current_N(current, sp.radius_m, sp.torque_constant_Nm_per_A)))
            rows.append((pulse.receiver, tension, float(np.log(np.linalg.norm(W[pulse.receiver] @ pulse.dB_S)))))
    if not rows:
        raise CalibrationRefused("loaded session: expected coil pulses and spool states with Present Current, got none")
    if max_tilt > MAX_TILT_RAD:
        raise CalibrationRefused(f"loaded session: expected the chain straight throughout (every tendon wound together), "
                                 f"got board {tilted[0]} tilted {np.degrees(max_tilt):.1f} deg from the vertical at "
                                 f"t = {tilted[1]:.2f} s: bending changes the coil field too")
    a = np.array(rows)
    span = float(np.ptp(a[:, 1]))
    if span < MIN_TENSION_SPAN_N:
        raise CalibrationRefused(f"loaded session: the tendons' summed tension spans {span:.1f} N, expected >= "
                                 f"{MIN_TENSION_SPAN_N:.0f} N (wind every tendon together, further)")
    g = field_growth_per_m(config)
    k = np.full(n - 1, np.nan)
    for i in range(1, n):
        rows_i = a[a[:, 0] == i]
        if len(rows_i) < MIN_PULSES or np.ptp(rows_i[:, 1]) < 0.5 * span:
            continue
        slope = np.polyfit(rows_i[:, 1], rows_i[:, 2], 1)[0]   # d ln|B| / dT = g / k
        if slope > 0:
            k[i - 1] = g / slope
    good = k[np.isfinite(k)]
    if len(good) < max(1, (n - 1) // 2):
        raise CalibrationRefused(f"loaded session: the coil field grew with the tension on {len(good)} of {n - 1} joints, "
                                 "expected most: was the chain straight and every tendon wound together?")
    q25, q75 = np.percentile(good, [25, 75])
    if q75 > MAX_SCATTER * q25:
        raise CalibrationRefused(f"loaded session: the joints' stiffness disagrees (quartiles {q25:.0f} and {q75:.0f} N/m, "
                                 f"expected within a factor {MAX_SCATTER:g}): the session did not squeeze them alike")
    return AxialFit(float(np.median(good)), k, span, len(a), g)
