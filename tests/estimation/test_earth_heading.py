"""Heading origins read off the Earth field (estimation/earth_heading.py): R(q_i) W_i (m_i - h_i) = Rz(psi_i) B_W.

Synthetic boards turned through random attitudes in a dipped Earth field, each with its own Game Rotation
Vector origin (drifting linearly), its own soft and hard iron: the offsets psi_i - psi_0 come back exactly,
without lag on the drift; uncorrected iron or a field that turns with the board is caught as not usable.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr.estimation.earth_heading import EarthHeadings, HeadingDrift

B_W = 50e-6 * np.array([np.cos(np.radians(64.0)), 0.0, -np.sin(np.radians(64.0))])   # a 64 deg dip


def boards(n=4, seconds=20.0, rate_hz=16.0, drift_deg_s=(0.0, 0.5, -0.3, 1.0), seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / rate_hz)
    psi0 = rng.uniform(-np.pi, np.pi, n)
    drift = np.radians(np.asarray(drift_deg_s[:n]))
    W = np.array([np.eye(3) + 0.1 * rng.standard_normal((3, 3)) for _ in range(n)])
    h = 20e-6 * rng.standard_normal((n, 3))
    # slow random attitudes: tilts up to ~40 deg and turns about the vertical
    axes = rng.standard_normal((n, 3))
    frames = []
    for tk in t:
        R_WS = Rotation.from_rotvec(0.6 * np.sin(0.3 * tk + axes) * np.array([1.0, 1.0, 2.5]))
        psi = psi0 + drift * tk
        q = (Rotation.from_rotvec(psi[:, None] * np.array([0.0, 0.0, 1.0])) * R_WS).as_quat()
        m_true = R_WS.inv().apply(B_W)
        m_raw = np.einsum("nij,nj->ni", np.linalg.inv(W), m_true) + h
        frames.append((tk, q, m_raw, psi - psi[0], R_WS))
    return frames, W, h


def wrap_deg(a):
    return np.degrees(np.angle(np.exp(1j * np.asarray(a))))


def test_the_offsets_come_back_exactly_and_follow_a_drift_without_lag():
    frames, W, h = boards()
    eh = EarthHeadings(4, W, h)
    for tk, q, m, _, _ in frames:
        eh.update(tk, q, m)
    assert np.all(eh.usable())
    ts = np.array([f[0] for f in frames[20:-20:7]])
    want = np.array([f[3] for f in frames[20:-20:7]])
    # the centred mean of a linearly drifting phasor is its middle value (to second order)
    assert np.max(np.abs(wrap_deg(eh.offsets_at(ts) - want))) < 0.01
    assert np.max(np.abs(wrap_deg(eh.offsets_rad() - frames[-1][3]))) < 1.1   # 1 s back on a 1 deg/s drift
    assert np.max(np.abs(wrap_deg(eh.offsets_rad() - frames[-17][3]))) < 0.01


def test_uncorrected_iron_misreads_the_offsets():
    frames, W, h = boards()
    eh = EarthHeadings(4, np.tile(np.eye(3), (4, 1, 1)))             # no iron correction
    for tk, q, m, _, _ in frames:
        eh.update(tk, q, m)
    ts = np.array([f[0] for f in frames[20:-20:7]])
    want = np.array([f[3] for f in frames[20:-20:7]])
    assert np.max(np.abs(wrap_deg(eh.offsets_at(ts) - want))) > 5.0
    assert not np.all(eh.usable())                                  # and says so: its headings scatter


def test_a_field_that_turns_with_the_board_is_not_usable():
    frames, W, h = boards()
    eh = EarthHeadings(4, W, h)
    for tk, q, m, _, R_WS in frames:
        m = m.copy()
        m[2] += np.linalg.inv(W[2]) @ np.array([15e-6, 0.0, 0.0])    # a magnet on board 2, 15 uT in its frame
        eh.update(tk, q, m)
    usable = eh.usable()
    assert not usable[2] and usable[0] and usable[1] and usable[3]


def test_bad_readings_are_skipped_and_shapes_checked():
    frames, W, h = boards(seconds=2.0)
    eh = EarthHeadings(4, W, h)
    tk, q, m, _, _ = frames[0]
    eh.update(tk, q, np.full((4, 3), np.nan))
    assert eh.frames == 0 and np.all(np.isnan(eh.offsets_rad())) and not np.any(eh.usable())
    with pytest.raises(ValueError, match="hard-iron offsets of shape"):
        EarthHeadings(4, W, np.zeros((3, 3)))


def test_a_disturbance_that_keeps_the_magnitude_is_caught_by_its_scatter_on_its_own_board():
    """A field that swings the horizontal direction by +-20 deg at one board (steel near the base, a servo's
    magnet turning) leaves the magnitude alone: the heading's scatter about its smoothed value catches it, on
    that board (the base here) and on no other."""
    frames, W, h = boards()
    eh = EarthHeadings(4, W, h)
    for tk, q, m, _, R_WS in frames:
        m = m.copy()
        swing = Rotation.from_euler("z", np.radians(20.0) * np.sin(2 * np.pi * 1.3 * tk))
        m_true = R_WS[0].inv().apply(swing.apply(B_W))                # the base's field turned, not scaled
        m[0] = np.linalg.inv(W[0]) @ m_true + h[0]
        eh.update(tk, q, m)
    usable = eh.usable()
    assert not usable[0] and np.all(usable[1:]), usable
    assert np.degrees(eh.scatter_rad()[0]) > 6.0 > np.degrees(np.max(eh.scatter_rad()[1:]))


def test_a_board_that_reads_nothing_now_and_then_leaves_the_others_alone():
    frames, W, h = boards()
    eh = EarthHeadings(4, W, h)
    rng = np.random.default_rng(5)
    for tk, q, m, _, _ in frames:
        m = m.copy()
        if rng.random() < 0.3:
            m[3] = np.nan
        eh.update(tk, q, m)
    assert eh.frames == len(frames) and np.all(eh.usable())
    ts = np.array([f[0] for f in frames[20:-20:7]])
    want = np.array([f[3] for f in frames[20:-20:7]])
    err = np.abs(wrap_deg(eh.offsets_at(ts) - want))
    assert np.max(err[:, :3]) < 1e-6             # the other boards: exact, as with no gaps
    assert np.max(err[:, 3]) < 0.3               # its own 2 s means lean where its gaps fall (1 deg/s drift)
    with pytest.raises(ValueError, match="iron corrections of shape"):
        EarthHeadings(4, np.eye(3))


def test_the_fused_observer_refuses_earth_headings_it_cannot_read_naming_the_boards(config):
    """headings="earth": a joint takes the Earth field only where both its boards read it, the others are fitted;
    with no two neighbouring boards reading it (every other magnetometer dead) it is refused, naming them."""
    from tdcr.estimation.fused import FusedObserver
    from tdcr.experiments.sim_robot import sim_joint_model
    from tdcr.plants.measurements import AttitudeFrame

    n = config.n_boards
    model = sim_joint_model(config)

    def window(dead):
        obs = FusedObserver(n, config.pivot_spacing_m, model, init_s=np.inf, headings="earth")
        for k in range(40):
            mag = np.tile(B_W, (n, 1)) + 1e-7 * np.random.default_rng(k).standard_normal((n, 3))
            mag[list(dead)] = np.nan
            obs.update(AttitudeFrame(0.06 * k, np.full(n, 0.06 * k), np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
                                     np.tile([0.0, 0.0, 9.81], (n, 1)), np.zeros((n, 3)), mag))
        obs.finish_window()
        return obs

    assert window({2}).headings_found == "earth"
    every_other = set(range(0, n, 2))
    with pytest.raises(ValueError, match=r"board\(s\) " + ", ".join(map(str, sorted(every_other))) + " "):
        window(every_other)


def test_heading_drift_follows_each_origin_after_the_window_in_constant_memory():
    """A window's EarthHeadings, then HeadingDrift over the frames after it: each board's drift since the window's
    end comes back to within the exponential mean's lag (SMOOTHING_S on a 1 deg/s drift: ~2 deg), and its drift
    over the window (start to end, 2 s means) exactly; a board whose field is disturbed reads 0."""
    frames, W, h = boards(seconds=40.0)
    window, after = frames[:320], frames[320:]                     # 20 s of window at 16 Hz
    eh = EarthHeadings(4, W, h)
    for tk, q, m, _, _ in window:
        eh.update(tk, q, m)
    drift = HeadingDrift(eh)
    assert np.all(drift.measured) and np.allclose(drift.drift_rad(), 0.0, atol=1e-12)
    rates = np.array([0.0, 0.5, -0.3, 1.0])
    # over the window: from its first 2 s to its last 2 s (centres 1 s in from each end), psi_i itself drifts
    span = (window[-1][0] - 1.0) - (window[0][0] + 1.0)
    np.testing.assert_allclose(np.degrees(drift.window_drift_rad), rates * span, atol=0.05)
    seen = []
    for tk, q, m, _, _ in after:
        drift.update(tk, q, m)
        seen.append(np.degrees(drift.drift_rad()))
    seen = np.array(seen)
    # psi_i drifted by rate * (t - end) since the reference (1 s before the window's end): the mean lags by ~2 s
    lag_s = (np.array([f[0] for f in after]) - (window[-1][0] - 1.0))[:, None] * rates - seen
    assert np.all(np.abs(lag_s[-100:] - 2.0 * rates) < 0.3), lag_s[-1]
    assert len(vars(drift)) < 12                                   # no per-frame history
    # a field turning beside board 2 (a magnet near it): not usable, so its drift is not read
    disturbed = [(tk, q, m + (np.arange(4) == 2)[:, None] * 40e-6 * np.array(
        [np.cos(tk), np.sin(tk), 0.0]), a, b) for tk, q, m, a, b in window]
    eh2 = EarthHeadings(4, W, h)
    for tk, q, m, _, _ in disturbed:
        eh2.update(tk, q, m)
    d2 = HeadingDrift(eh2)
    assert not d2.measured[2] and d2.window_drift_rad[2] == 0.0
    for tk, q, m, _, _ in after:
        d2.update(tk, q, m)
    assert d2.drift_rad()[2] == 0.0 and abs(np.degrees(d2.drift_rad()[3]) - seen[-1][3]) < 1e-9
    # a board that stops reading (NaN) for longer than LOST_AFTER_S is no longer followed; without hard iron
    # (enabled=False) none is
    d3 = HeadingDrift(eh)
    for tk, q, m, _, _ in after:
        m = m.copy()
        m[1] = np.nan
        d3.update(tk, q, m)
    assert list(d3.measured) == [True, False, True, True]
    assert not np.any(HeadingDrift(eh, enabled=False).measured)
