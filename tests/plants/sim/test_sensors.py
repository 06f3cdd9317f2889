"""IMU and magnetometer models: drift, noise, iron, conversions, coil field at the neighbour."""


import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr.plants.measurements import AttitudeFrame, MagRound
from tdcr.plants.sim.imu import GameRotationVector
from tdcr.plants.sim.magnetometer import MagnetometerBank, coil_fraction
from tdcr.plants.sim.plant import SimPlant
from tdcr.plants.sim.spread import sample_spread
from tests.plants.sim.helpers import quiet, wind


def test_heading_drift_is_proportional_to_angular_travel(config, rng):
    cfg = quiet(config, rest_heading_drift=False)
    spread = sample_spread(cfg, rng)
    imu = GameRotationVector(cfg.sensors, spread, rng)
    h0 = imu.heading_rad.copy()
    omega = np.linspace(0.1, 2.0, cfg.n_boards)
    for _ in range(1000):
        imu.advance(0.01, omega)
    travel = omega * 10.0
    np.testing.assert_allclose(imu.heading_rad - h0, spread.drift_per_rad * travel, rtol=1e-9)
    ratio = np.abs(imu.heading_rad - h0) / travel
    assert np.all((ratio > 0.7 * 0.0065) & (ratio < 1.3 * 0.0065))  # ~0.65 % of travel


def test_heading_drifts_at_rest_only_with_the_switch_on(config, rng):
    for on in (True, False):
        cfg = quiet(config, rest_heading_drift=on)
        spread = sample_spread(cfg, np.random.default_rng(1))
        imu = GameRotationVector(cfg.sensors, spread, rng)
        h0 = imu.heading_rad.copy()
        imu.advance(600.0, np.zeros(cfg.n_boards))
        moved = np.abs(imu.heading_rad - h0).max()
        assert (moved > 0) == on


def test_board_headings_share_one_world_heading_unless_powered_apart(config):
    same = sample_spread(config, np.random.default_rng(3))
    assert np.ptp(same.heading0_rad) == 0.0
    yaw = same.R_BS.as_euler("xyz")[:, 2]
    assert 0 < np.std(yaw[1:]) < np.radians(8)  # a few degrees of assembly yaw
    apart = sample_spread(quiet(config, independent_headings=True), np.random.default_rng(3))
    assert np.ptp(apart.heading0_rad) > np.radians(30)


def test_magnetometer_noise_bits_and_conversions(config):
    spread = sample_spread(config, np.random.default_rng(4))
    bank = MagnetometerBank(config.sensors, spread, np.random.default_rng(5))
    true = np.array([[20e-6, -5e-6, -45e-6]])
    readings = []
    t = 0.0
    period = 1.0 / config.sensors.mag_rate_hz
    for k in range(1, 4001):
        t = k * period + 0.5 * period
        fresh, _ = bank.latch(np.array([1]), t)
        assert len(fresh) == 1  # one read per period: always a new conversion
        bank.fill(fresh, true)
        readings.append(bank.values(np.array([1]))[0])
        # a second read inside the same conversion returns the same bits
        again, _ = bank.latch(np.array([1]), t + 0.1 * period)
        assert len(again) == 0
    readings = np.array(readings)
    expected_mean = spread.soft_iron[1] @ true[0] + spread.hard_iron_T[1]
    np.testing.assert_allclose(readings.mean(axis=0), expected_mean, atol=0.05e-6)
    np.testing.assert_allclose(readings.std(axis=0), config.sensors.mag_noise_T, rtol=0.08)
    lsb = config.sensors.mag_lsb_T
    np.testing.assert_allclose(readings / lsb, np.round(readings / lsb), atol=1e-6)


def test_coil_fraction_blends_a_conversion_across_a_switch(config):
    assert coil_fraction(1.0, 0.004, 0.998, np.inf) == pytest.approx(0.5)
    assert coil_fraction(1.0, 0.004, 0.5, 0.999) == pytest.approx(0.75)
    assert coil_fraction(1.0, 0.004, 1.5, np.inf) == 0.0
    assert coil_fraction(1.0, 0.004, 0.0, 0.5) == 0.0
    # the bank's vectorized fractions agree with the scalar definition
    bank = MagnetometerBank(config.sensors, sample_spread(config, np.random.default_rng(0)), np.random.default_rng(1))
    bank.coil_on(3, 1.0)
    bank.coil_off(1.04)
    t = np.linspace(0.99, 1.06, 71)
    expected = [coil_fraction(x, config.sensors.mag_integration_s, 1.0, 1.04) for x in t]
    np.testing.assert_allclose(bank.coil_fractions(t), expected, atol=1e-12)


def test_accelerometer_reads_specific_force_at_rest(config):
    plant = SimPlant(config, seed=8)
    frames = [r for r in plant.run_until(6.0) if isinstance(r, AttitudeFrame)][20:]
    acc = np.array([f.accel_S for f in frames])       # (frames, boards, 3)
    R_WS = Rotation.from_matrix(plant.data.site_xmat[plant.index.board_site_ids].reshape(-1, 3, 3))
    expected = R_WS.inv().apply([0.0, 0.0, 9.81]) + plant.spread.accel_bias_S  # +g along world +z
    np.testing.assert_allclose(acc.mean(axis=0), expected, atol=0.01)
    np.testing.assert_allclose(acc.std(axis=0).mean(), config.sensors.accel_noise_m_s2, rtol=0.15)


def test_neighbour_sees_about_100_uT_when_its_parent_coil_pulses(config):
    plant = SimPlant(config, seed=9)
    recs = plant.run_until(6.0)
    frames = [r for r in recs if isinstance(r, AttitudeFrame)]
    for coil in range(config.n_modules):
        rounds = [r for r in recs if isinstance(r, MagRound) and r.coil == coil][-13:]  # its last burst
        first_on = rounds[0].t_s
        assert rounds[-1].t_s - first_on < config.bus.coil_on_s
        baseline = [f for f in frames if f.t_s < first_on][-1].mag_S[coil + 1]  # latest coil-off reading
        late = rounds[-1]  # settled: the whole conversion window inside the pulse
        on = late.mag_S[list(late.boards).index(coil + 1)]
        # iron distortion and spread move it by a few percent around the calibrated 100 uT
        assert np.linalg.norm(on - baseline) == pytest.approx(100e-6, rel=0.15)


def test_quaternions_are_unit_and_tilt_follows_the_body(config):
    plant = SimPlant(config, seed=10)
    wind(plant, 0, 1.0, 2.0)
    frame = [r for r in plant.run_until(plant.time_s + 0.5) if isinstance(r, AttitudeFrame)][-1]
    np.testing.assert_allclose(np.linalg.norm(frame.quat_xyzw, axis=1), 1.0, atol=1e-12)
    # heading is arbitrary but the tilt (where the board's z points in the world) is right
    R_rep = frame.rotations()
    R_true = Rotation.from_matrix(plant.data.site_xmat[plant.index.board_site_ids].reshape(-1, 3, 3))
    z_rep = R_rep.apply([0, 0, 1.0])[:, 2]
    z_true = R_true.apply([0, 0, 1.0])[:, 2]
    np.testing.assert_allclose(z_rep, z_true, atol=np.radians(2.0))


def test_off_coil_readings_are_the_earth_field_through_the_iron(config):
    """With the servos' stray field off, a resting board reads soft @ R_WS^T B_earth + hard (+ noise)."""
    cfg = quiet(config, motor_stray_field=False)
    plant = SimPlant(cfg, seed=12)
    frames = [r for r in plant.run_until(4.0) if isinstance(r, AttitudeFrame)][10:]
    # median: the few sweep reads whose conversion straddled a neighbour's pulse carry part of its field
    mag = np.median(np.array([f.mag_S for f in frames]), axis=0)  # (boards, 3)
    R_WS = plant.data.site_xmat[plant.index.board_site_ids].reshape(-1, 3, 3)
    s = cfg.sensors
    earth_W = s.earth_field_T * np.array([np.cos(s.earth_inclination_rad), 0.0, -np.sin(s.earth_inclination_rad)])
    expected = np.einsum("bij,bj->bi", plant.spread.soft_iron, np.einsum("bji,j->bi", R_WS, earth_W)) + plant.spread.hard_iron_T
    np.testing.assert_allclose(mag, expected, atol=0.4e-6)  # 0.6 uT noise, median of ~60 frames


def test_conversions_straddling_a_coil_switch_are_blends(config):
    plant = SimPlant(config, seed=13)
    recs = plant.run_until(6.0)
    frames = [r for r in recs if isinstance(r, AttitudeFrame)]
    blends = 0
    for coil in range(config.n_modules):
        rounds = [r for r in recs if isinstance(r, MagRound) and r.coil == coil][-13:]
        baseline = [f for f in frames if f.t_s < rounds[0].t_s][-1].mag_S[coil + 1]
        seen = np.array([r.mag_S[list(r.boards).index(coil + 1)] for r in rounds])
        full = np.linalg.norm(seen[-1] - baseline)
        steps = np.linalg.norm(seen - baseline, axis=1) / full
        # each value is the old field, a blend, or the settled field, in that order
        assert np.all(np.diff(steps) > -0.05)
        blends += int(np.any((steps > 0.05) & (steps < 0.95)))
    assert blends >= 2  # a 4 ms window at 90 Hz straddles the switch about a third of the time
