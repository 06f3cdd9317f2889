"""Loop analysis against closed forms: an integrator under P control, with a lag, and the margins' meaning."""

import numpy as np
import pytest

from tdcr.ctrl.analysis import margins, pid_tf, plant_tf, reference_response
from tdcr.ctrl.pid import PIDGains


def test_p_control_of_an_integrator_has_90_deg_margin_and_a_first_order_step():
    import control

    K, kp = 0.02, 50.0                                  # 20 mm of height per spool rad; crossover at kp K = 1 rad/s
    G = plant_tf(K, lag_s=1e-9, dead_time_s=0.0)
    gains = PIDGains(kp=kp, ki=1e-9, kd=1e-9)
    m = margins(pid_tf(gains) * G)
    assert m["phase_margin_deg"] == pytest.approx(90.0, abs=0.5)
    assert m["gain_crossover_rad_s"] == pytest.approx(kp * K, rel=1e-3)
    info = control.step_info(reference_response(G, gains))
    assert info["RiseTime"] == pytest.approx(np.log(9.0) / (kp * K), rel=0.02)   # 10-90 % of 1 - exp(-t kp K)
    assert info["Overshoot"] < 0.5


def test_a_lag_costs_phase_as_atan_of_crossover_times_tau():
    K, kp, tau = 0.02, 100.0, 0.2
    G = plant_tf(K, lag_s=tau, dead_time_s=0.0)
    m = margins(pid_tf(PIDGains(kp=kp, ki=1e-9, kd=1e-9)) * G)
    w = m["gain_crossover_rad_s"]
    assert kp * K / (w * np.sqrt(1 + (w * tau) ** 2)) == pytest.approx(1.0, rel=1e-3)
    assert m["phase_margin_deg"] == pytest.approx(90.0 - np.degrees(np.arctan(w * tau)), abs=0.3)


def test_dead_time_brings_a_finite_gain_margin():
    """K/s with a delay T under P control: -180 deg at w = pi / (2 T), so GM = pi / (2 T kp K) (3rd-order Pade)."""
    K, kp, T = 0.02, 50.0, 0.054
    G = plant_tf(K, lag_s=1e-9, dead_time_s=T)
    m = margins(pid_tf(PIDGains(kp=kp, ki=1e-9, kd=1e-9)) * G)
    gm_exact = np.pi / (2 * T * kp * K)
    assert 10 ** (m["gain_margin_db"] / 20) == pytest.approx(gm_exact, rel=0.02)
