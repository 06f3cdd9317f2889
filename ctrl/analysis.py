"""Linear analysis of the height loop (python-control): the plant linearized at operating points, the PID's
margins and its step response.

The plant from spool velocity v to tip height h, linearized at spool position
s0 of the identified map (``ctrl/height_model.py``), is

    G(s) = g'(s0) / s * 1 / (tau s + 1) * exp(-T s)

(the spool integrates v; the height follows the static map with the lag tau;
T is one control frame of dead time, as a third-order Pade approximant). The
PID of eq:pid acts on the measurement; its loop transfer function is
L = (k_p + k_i / s + k_d s / (tau_d s + 1)) G, and the reference reaches h
through (k_p + k_i / s) G / (1 + L) (the derivative acts on h only). The
conditional integration and the limits are left out: this is the small-signal
loop around an operating point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OperatingPoint:
    name: str
    spool_rad: float
    height_m: float
    slope_m_per_rad: float


def plant_tf(slope_m_per_rad: float, lag_s: float, dead_time_s: float):
    """G(s) = g' / (s (tau s + 1)) times a third-order Pade approximant of the dead time."""
    import control

    G = control.tf([slope_m_per_rad], [lag_s, 1.0, 0.0])
    if dead_time_s > 0:
        num, den = control.pade(dead_time_s, 3)
        G = G * control.tf(num, den)
    return G


def pid_tf(gains):
    """The PID's small-signal transfer function from height error to spool velocity (derivative filtered)."""
    import control

    s = control.tf("s")
    return gains.kp + gains.ki / s + gains.kd * s / (gains.derivative_tau_s * s + 1)


def margins(L) -> dict:
    """Gain margin (dB), phase margin (deg) and their frequencies (rad/s) of the loop L."""
    import control

    gm, pm, wcg, wcp = control.margin(L)
    return {"gain_margin_db": float(20 * np.log10(gm)) if np.isfinite(gm) and gm > 0 else float("inf"),
            "phase_margin_deg": float(pm), "phase_crossover_rad_s": float(wcg), "gain_crossover_rad_s": float(wcp)}


def reference_response(G, gains):
    """h / h* with the derivative on the measurement: (k_p + k_i/s) G / (1 + C G)."""
    import control

    s = control.tf("s")
    C = pid_tf(gains)
    return control.minreal((gains.kp + gains.ki / s) * G / (1 + C * G), verbose=False)


def operating_points(height_map, heights_m=(0.0, 0.040)) -> list[OperatingPoint]:
    """Hanging (the end of the slack, where the tendon first lifts) and curled (at the given heights)."""
    out = []
    for h in heights_m:
        if h <= 0.0:
            # hanging: the first spool position where the map rises 1 mm (the slack taken up)
            s0 = float(np.interp(0.001, height_map.height_m, height_map.spool_rad))
            name = "hanging"
        else:
            s0 = float(np.interp(h, height_map.height_m, height_map.spool_rad))
            name = f"curled {1e3 * h:.0f} mm"
        out.append(OperatingPoint(name, s0, float(height_map.height(s0)), float(height_map.slope(s0))))
    return out


def analyze(height_map, gains, dead_time_s: float) -> list[dict]:
    """Margins, closed-loop bandwidth and step-response figures at each operating point."""
    import control

    rows = []
    for op in operating_points(height_map):
        G = plant_tf(op.slope_m_per_rad, height_map.lag_s, dead_time_s)
        L = pid_tf(gains) * G
        T = reference_response(G, gains)
        info = control.step_info(T)
        poles = control.poles(control.feedback(L, 1))
        rows.append({"operating_point": op.name, "spool_rad": round(op.spool_rad, 3),
                     "height_mm": round(1e3 * op.height_m, 2), "slope_mm_per_rad": round(1e3 * op.slope_m_per_rad, 3),
                     **{k: round(v, 3) for k, v in margins(L).items()},
                     "stable": bool(np.all(np.real(poles) < 0)),
                     "rise_time_s": round(float(info["RiseTime"]), 3), "settling_time_s": round(float(info["SettlingTime"]), 3),
                     "overshoot_pct": round(float(info["Overshoot"]), 2)})
    return rows
