"""Coil-field extraction: online per burst, and the training rule with a drifting ambient."""

import numpy as np
import pytest

from tdcr.estimation.coil_field import CoilFieldExtractor, training_field
from tdcr.plants.sim.plant import SimPlant


def true_coil_field_S(plant, coil):
    """The coil's full-on field at the receiver's magnetometer, as its raw reading sees it (soft iron applied)."""
    r = coil + 1
    ix, d, sp = plant.index, plant.data, plant.spread
    R = lambda b: d.site_xmat[ix.board_site_ids[b]].reshape(3, 3)  # noqa: E731
    p = lambda b: d.site_xpos[ix.board_site_ids[b]]  # noqa: E731
    R_WC = R(coil) @ sp.R_SC[coil].as_matrix()
    p_WC = p(coil) + R(coil) @ sp.coil_offset_S[coil]
    p_WM = p(r) + R(r) @ sp.mag_offset_S[r]
    B_W = R_WC @ (plant.coil_current_A * plant.coil_field.field_C((R_WC.T @ (p_WM - p_WC))[None, :])[0])
    return sp.soft_iron[r] @ (R(r).T @ B_W)


def test_online_dB_is_the_coil_field_at_rest(config):
    plant = SimPlant(config, seed=31)
    ex = CoilFieldExtractor(config.n_boards)
    pulses = [p for r in plant.run_until(6.0) if (p := ex.update(r)) is not None]
    ok = [p for p in pulses if p.ok]
    # the first burst of each coil may precede its receiver's first confirmed baseline
    assert len(ok) >= len(pulses) - config.n_modules and len(ok) >= config.n_modules
    for p in ok:
        expected = true_coil_field_S(plant, p.coil)
        assert 2 <= p.samples <= 4  # ~3 fresh conversions at 90 Hz in 40 ms, after settling
        # noise 0.6 uT / sqrt(samples) and the baseline's own 0.6 uT
        np.testing.assert_allclose(p.dB_S, expected, atol=3e-6)
        assert np.linalg.norm(p.dB_S) == pytest.approx(np.linalg.norm(expected), rel=0.03)


def test_unsettled_and_dead_pulses_are_flagged(config):
    plant = SimPlant(config, seed=32)
    ex = CoilFieldExtractor(config.n_boards, settle_s=1.0)  # never settles within a 40 ms burst
    pulses = [p for r in plant.run_until(1.0) if (p := ex.update(r)) is not None]
    assert pulses and not any(p.ok for p in pulses)
    assert all(np.all(np.isnan(p.dB_S)) for p in pulses)
    assert {p.reason for p in pulses} <= {"no settled coil-on sample", "no confirmed coil-off baseline yet"}


def test_training_field_removes_a_linear_ambient_drift():
    rng = np.random.default_rng(0)
    coil = np.array([30e-6, -10e-6, 95e-6])
    ambient = lambda t: np.array([20e-6, 5e-6, -45e-6]) + np.outer(t, [2e-6, -1e-6, 0.5e-6])  # noqa: E731  T/s drift
    t_off = np.array([-0.20, -0.10, 0.25, 0.35])
    t_on = np.array([0.02, 0.03, 0.05, 0.06, 0.08, 0.09])
    m_off = ambient(t_off) + rng.normal(0, 1e-9, (4, 3))
    m_on = ambient(t_on) + coil + rng.normal(0, 1e-9, (6, 3))
    np.testing.assert_allclose(training_field(t_on, m_on, t_off, m_off), coil, atol=5e-9)
    with pytest.raises(ValueError, match="at least 2 coil-off samples"):
        training_field(t_on, m_on, t_off[:1], m_off[:1])
