"""eq:pid against analytic responses: a P loop around an integrator, conditional integration, the filter,
the limits and the neutral stop."""

import numpy as np
import pytest

from tdcr.ctrl.pid import HeightPID, PIDGains

DT = 0.054  # the paper's control period


def _loop(pid, gain_m_per_rad, steps, h0=0.0, spool0=1.0):
    """The tip as an integrator of spool velocity, dh/dt = g v, closed through the PID."""
    h, spool, hs, vs = h0, spool0, [], []
    for k in range(steps):
        v = pid.command(k * DT, h, spool)
        hs.append(h)
        vs.append(v)
        h += gain_m_per_rad * v * DT
        spool += v * DT
    return np.array(hs), np.array(vs)


def test_proportional_loop_around_an_integrator_decays_geometrically():
    """e_{k+1} = (1 - g k_p dt) e_k: the discrete form of e(t) = e0 exp(-g k_p t)."""
    g, kp = 0.005, 40.0  # 5 mm of height per spool rad
    pid = HeightPID(PIDGains(kp=kp, ki=0.0, kd=0.0, v_max_rad_s=1e3, accel_max_rad_s2=1e6), target_m=0.04)
    h, _ = _loop(pid, g, 200)
    k = np.maximum(np.arange(200) - 1, 0)  # the first call has no elapsed time: the rate limit holds it at 0
    np.testing.assert_allclose(0.04 - h, 0.04 * (1 - g * kp * DT) ** k, atol=1e-12)
    t = 198 * DT
    assert 0.04 - h[-1] == pytest.approx(0.04 * np.exp(-g * kp * t), rel=0.05)  # near the continuous response


def test_integral_accumulates_only_inside_the_band():
    """dI_h/dt = e 1{|e| < 10 mm} (eq:pid; PIDGains.band_m): pinned 0.5 mm either side of the edge, both signs."""
    assert PIDGains().band_m == 0.010
    pid = HeightPID(PIDGains(kp=0.0, ki=1.0, kd=0.0), target_m=0.040)
    for k in range(10):
        pid.command(k * DT, 0.0, 1.0)       # e = 40 mm: far outside
    assert pid.integral_m_s == 0.0
    for k in range(10, 20):
        pid.command(k * DT, 0.0295, 1.0)    # e = +10.5 mm: just outside
    for k in range(20, 30):
        pid.command(k * DT, 0.0505, 1.0)    # e = -10.5 mm (overshoot): just outside
    assert pid.integral_m_s == 0.0
    for k in range(30, 50):
        pid.command(k * DT, 0.0305, 1.0)    # e = +9.5 mm: just inside
    assert pid.integral_m_s == pytest.approx(0.0095 * 20 * DT, rel=1e-9)  # rectangle rule: e at each step times its dt
    for k in range(50, 60):
        pid.command(k * DT, 0.0495, 1.0)    # e = -9.5 mm: just inside, integrates down
    assert pid.integral_m_s == pytest.approx(0.0095 * 10 * DT, rel=1e-9)


def test_the_integration_band_is_the_gains_band():
    pid = HeightPID(PIDGains(kp=0.0, ki=1.0, kd=0.0, band_m=0.020), target_m=0.040)
    for k in range(11):
        pid.command(k * DT, 0.025, 1.0)     # e = 15 mm: inside a 20 mm band
    assert pid.integral_m_s == pytest.approx(0.015 * 10 * DT, rel=1e-9)
    pid.command(11 * DT, 0.0195, 1.0)       # e = 20.5 mm: outside it
    assert pid.integral_m_s == pytest.approx(0.015 * 10 * DT, rel=1e-9)


def test_filtered_derivative_of_a_ramp_approaches_its_slope():
    """h = c t through the first-order filter: h_dot_f,k = c (1 - a^k), a = tau / (tau + dt)."""
    tau, c = 0.15, 0.02
    pid = HeightPID(PIDGains(kp=0.0, ki=0.0, kd=1.0, derivative_tau_s=tau), target_m=1.0)
    a = tau / (tau + DT)
    for k in range(30):
        pid.command(k * DT, c * k * DT, 1.0)
        assert pid.h_dot_m_s == pytest.approx(c * (1 - a**k), rel=1e-9, abs=1e-15)


def test_velocity_magnitude_and_its_growth_are_limited_and_it_never_unwinds_past_neutral():
    gains = PIDGains(kp=1e4, ki=0.0, kd=0.0, v_max_rad_s=2.0, accel_max_rad_s2=10.0)
    pid = HeightPID(gains, target_m=0.04)
    v = [pid.command(k * DT, 0.0, 1.0) for k in range(10)]
    np.testing.assert_allclose(v[:4], [0.0, 10 * DT, 20 * DT, 30 * DT])  # ramps at accel_max
    assert max(v) == pytest.approx(2.0)
    # overshoot: the command reverses at once (decreases are not limited) ...
    down = pid.command(10 * DT, 0.2, 1.0)
    assert down == pytest.approx(-10 * DT)  # through zero, then growing at the limit again
    # ... but never below neutral
    pid.reset()
    assert pid.command(0.0, 0.2, 0.0) == 0.0 and pid.command(DT, 0.2, -0.1) == 0.0


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="expected kp >= 0"):
        PIDGains(kp=-1.0)
    with pytest.raises(ValueError, match="expected a tendon index in 0..3"):
        HeightPID(tendon=4)
    pid = HeightPID()
    pid.command(1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="expected time to advance"):
        pid.command(0.5, 0.0, 0.0)
    with pytest.raises(ValueError, match="expected finite"):
        pid.command(2.0, float("nan"), 0.0)
