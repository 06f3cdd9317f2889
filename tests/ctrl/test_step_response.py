"""Height-hold metrics on traces whose answers are known in closed form."""

import numpy as np
import pytest

from tdcr.ctrl.step_response import height_hold_metrics

T = np.arange(0.0, 40.0, 0.05)
TARGET = 0.040


def second_order(t, zeta, wn):
    """The unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), zeta < 1."""
    wd = wn * np.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t))


def test_an_underdamped_step_has_its_textbook_overshoot_and_settling():
    zeta, wn = 0.5, 2.0
    h = TARGET * second_order(T, zeta, wn)
    m = height_hold_metrics(T, h, TARGET, load_s=None)
    assert m["overshoot_pct"] == pytest.approx(100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)), abs=0.2)
    # the envelope 1 - exp(-zeta wn t)/sqrt(1 - zeta^2) enters the 5 % band (2 mm of 40 mm) no later than this
    envelope = -np.log(0.05 * np.sqrt(1 - zeta**2)) / (zeta * wn)
    assert 0.5 * envelope < m["settling_time_s"] <= envelope + 0.05
    assert m["hold_std_mm"] < 0.01 and m["hold_mean_mm"] == pytest.approx(40.0, abs=0.01)


def test_a_load_drop_and_its_recovery():
    """First order to the target, then at 24 s a 9 mm drop that decays with 1 s: back within 2 mm at ln(4.5) s."""
    h = TARGET * (1 - np.exp(-T / 1.0))
    after = T >= 24.0
    h[after] -= 0.009 * np.exp(-(T[after] - 24.0) / 1.0)
    m = height_hold_metrics(T, h, TARGET, load_s=24.0)
    assert m["overshoot_pct"] == 0.0
    assert m["time_to_target_s"] == pytest.approx(np.log(TARGET / 0.0005), abs=0.06)
    assert m["settling_time_s"] == pytest.approx(np.log(40 / 2.0), abs=0.06)
    assert m["load_min_mm"] == pytest.approx(31.0, abs=0.01)
    assert m["recovery_time_s"] == pytest.approx(np.log(9 / 2.0), abs=0.06)
    assert m["steady_state_error_mm"] == pytest.approx(0.0, abs=0.01)


def test_never_settling_is_none_and_bad_traces_are_rejected():
    h = TARGET + 0.005 * np.sin(T)
    m = height_hold_metrics(T, h, TARGET, load_s=24.0)
    assert m["settling_time_s"] is None and m["recovery_time_s"] is None
    with pytest.raises(ValueError, match="expected finite heights"):
        height_hold_metrics(T, np.full_like(T, np.nan), TARGET, None)
    with pytest.raises(ValueError, match="matching 1-d"):
        height_hold_metrics(T, h[:-1], TARGET, None)
