"""Height-hold metrics of one trace (the paper's Fig. 6(b)(iii) figures), defined once.

Times are seconds from the start of control; heights in m inside, mm in the
report. ``target_m`` is h*; the load attaches at ``load_s``.

* time_to_target_s: first time h >= h* - 0.5 mm (so that an approach without
  overshoot counts too);
* peak_mm, overshoot_pct: the highest h before the load, and (peak - h*)/h* in % (0 if below);
* settling_time_s: from when h stays within +-``band`` of h* until the load (None if never);
* hold_mean_mm, hold_std_mm: h over the ``hold_s`` before the load;
* load_min_mm: the lowest h after the load;
* recovery_time_s: from the load until h is back within +-``band`` and stays there (None if never);
* steady_state_mm, steady_state_error_mm: mean h over the last ``tail_s`` and its error.
"""

from __future__ import annotations

import numpy as np

REACHED_TOLERANCE_M = 0.0005


def _stays_within(t: np.ndarray, e: np.ndarray, band: float) -> float | None:
    """The first time from which |e| <= band holds to the end of the arrays, or None."""
    outside = np.flatnonzero(np.abs(e) > band)
    if len(outside) == 0:
        return float(t[0])
    last = outside[-1]
    return None if last + 1 >= len(t) else float(t[last + 1])


def height_hold_metrics(t_s: np.ndarray, h_m: np.ndarray, target_m: float, load_s: float | None, *,
                        band_m: float = 0.002, hold_s: float = 10.0, tail_s: float = 5.0) -> dict:
    """The metrics listed in the module docstring, with units in the names."""
    t, h = np.asarray(t_s, dtype=float), np.asarray(h_m, dtype=float)
    if t.ndim != 1 or t.shape != h.shape or len(t) < 3:
        raise ValueError(f"height hold: expected matching 1-d times and heights (>= 3), got {t.shape} and {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError("height hold: expected finite heights, got NaN or inf")
    before = t < (load_s if load_s is not None else np.inf)
    tb, hb = t[before], h[before]
    reached = np.flatnonzero(hb >= target_m - REACHED_TOLERANCE_M)
    peak = float(np.max(hb)) if len(hb) else float("nan")
    settle = _stays_within(tb, hb - target_m, band_m) if len(tb) else None
    hold = hb[tb >= (tb[-1] - hold_s)] if len(tb) else hb
    out = {
        "target_mm": 1e3 * target_m,
        "time_to_target_s": float(tb[reached[0]]) if len(reached) else None,
        "peak_mm": 1e3 * peak,
        "overshoot_pct": max(0.0, 100.0 * (peak - target_m) / target_m),
        "settling_time_s": settle,
        "hold_mean_mm": 1e3 * float(np.mean(hold)),
        "hold_std_mm": 1e3 * float(np.std(hold)),
    }
    if load_s is not None and np.any(~before):
        ta, ha = t[~before], h[~before]
        back = _stays_within(ta, ha - target_m, band_m)
        tail = ha[ta >= ta[-1] - tail_s]
        out.update({
            "load_min_mm": 1e3 * float(np.min(ha)),
            "recovery_time_s": None if back is None else back - load_s,
            "steady_state_mm": 1e3 * float(np.mean(tail)),
            "steady_state_error_mm": 1e3 * float(np.mean(tail) - target_m),
        })
    return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in out.items()}
