"""Metrics: heading fit, perfect estimates score zero, known errors score what they are."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr.estimation.chain import backbone_points, tip_height_m
from tdcr.estimation.estimate import Estimate
from tdcr.experiments.metrics import fit_heading_rad, score
from tdcr.plants.measurements import GroundTruth

L = 0.029


def truth_and_estimates(n=4, frames=50, heading=0.0, bend_gain=1.0):
    truth, est = [], []
    for k in range(frames):
        t = 0.06 * k
        bend = 0.1 * np.sin(0.5 * t) * np.arange(1, n + 1) / n
        R = Rotation.from_rotvec(np.column_stack([np.zeros(n), bend, np.zeros(n)]))
        quats = np.vstack([[0, 0, 0, 1.0], R.as_quat()])
        u = R.apply([0, 0, -1.0])
        truth.append(GroundTruth(t, backbone_points(u, L), quats, np.zeros(4)))
        R_est = Rotation.from_rotvec(np.column_stack([np.zeros(n), bend_gain * bend, np.zeros(n)]))
        u_est = Rotation.from_euler("z", heading).apply(R_est.apply([0, 0, -1.0]))
        est.append(Estimate(t, backbone_points(u_est, L), u_est, tip_height_m(u_est, L), np.zeros(n, dtype=np.int64),
                            np.zeros((n, 3, 3)), np.full(n, np.inf)))
    return truth, est


def test_fit_heading_recovers_a_rotation_about_z():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(100, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    rotated = Rotation.from_euler("z", 0.4).apply(u)
    assert fit_heading_rad(u, rotated) == pytest.approx(0.4, abs=1e-12)


def test_perfect_estimates_under_an_unknown_heading_score_zero():
    truth, est = truth_and_estimates(heading=-1.1)
    s = score(est, truth)
    assert s.backbone_rmse_mm < 1e-6 and s.tip_rmse_mm < 1e-6 and s.link_angle_rmse_deg < 1e-6
    assert s.heading_deg == pytest.approx(np.degrees(1.1), abs=1e-6) and s.time_offset_ms == pytest.approx(0.0, abs=1e-9)


def test_an_overestimated_bend_scores_its_angle_and_distances():
    truth, est = truth_and_estimates(bend_gain=1.2)
    s = score(est, truth, offsets_s=np.array([0.0]))  # no time offset to trade against the error
    bends = np.array([0.1 * np.sin(0.5 * 0.06 * k) * np.arange(1, 5) / 4 for k in range(50)])
    assert s.link_angle_rmse_deg == pytest.approx(np.degrees(np.sqrt(np.mean((0.2 * bends) ** 2))), rel=1e-6)
    d = np.array([np.linalg.norm(e.backbone_W[1:] - g.backbone_W[1:], axis=1) for e, g in zip(est, truth)])
    assert s.backbone_rmse_mm == pytest.approx(1e3 * np.sqrt(np.mean(d**2)), rel=1e-6)
    assert s.tip_rmse_mm == pytest.approx(1e3 * np.sqrt(np.mean(d[:, -1] ** 2)), rel=1e-6)
    assert s.tip_rmse_mm > s.backbone_rmse_mm  # errors accumulate toward the tip


def test_no_truth_is_a_clear_error():
    _, est = truth_and_estimates()
    with pytest.raises(ValueError, match="expected ground truth records"):
        score(est, [])


def _estimate(t, points):
    n = len(points) - 1
    u = np.diff(points, axis=0) / L
    return Estimate(t, points, u, tip_height_m(u, L), np.zeros(n, dtype=np.int64), np.zeros((n, 3, 3)),
                    np.full(n, np.inf))


def test_drift_is_the_tips_trend_per_50s_averaged_over_xyz():
    """A tip creeping (1, -2, 0.5) mm per 50 s under a 10 s cycle: the cycle averages out, the trend stays."""
    from tdcr.experiments.metrics import drift_mm_per_50s

    t = np.arange(0.0, 500.0, 0.06)
    trend = np.array([1.0, -2.0, 0.5]) * 1e-3 / 50.0
    est = []
    for tk in t:
        p = backbone_points(np.tile([0, 0, -1.0], (3, 1)), L)
        p[-1] = p[-1] + trend * tk + np.array([0.0, 0.0, 0.02]) * (1 - np.cos(2 * np.pi * tk / 10.0))
        est.append(_estimate(tk, p))
    assert drift_mm_per_50s(est) == pytest.approx((1.0 + 2.0 + 0.5) / 3, rel=0.02)
    with pytest.raises(ValueError, match="at least 2 estimates"):
        drift_mm_per_50s(est[:1])


def test_fix_errors_are_the_angles_to_the_truth_at_coil_activation():
    """Fixes equal to the truth (after the fitted heading) err by zero; one tilted by 5 deg errs by 5 deg."""
    from tdcr.experiments.metrics import align, fix_errors_deg, magnetic_errors

    truth, est = truth_and_estimates(heading=0.7)
    a = align(est, truth)
    fixes = []
    for k in (5, 17, 30):
        u_est = est[k].directions_W
        fixes += [(est[k].t_s, j, u_est[j]) for j in range(len(u_est))]
    tilted = Rotation.from_rotvec([np.radians(5.0), 0, 0]).apply(Rotation.from_euler("z", -a.heading_rad).apply(
        truth[40].joint_dir_W[2]))
    err = fix_errors_deg(fixes + [(truth[40].t_s, 2, tilted)], truth, a)
    np.testing.assert_allclose(err[:-1], 0.0, atol=1e-6)
    assert err[-1] == pytest.approx(5.0, abs=0.2)
    m = magnetic_errors(err)
    assert m.fixes == 13 and m.median_deg < 1e-6 and m.p95_deg > 0.0
    with pytest.raises(ValueError, match="expected magnetic fixes"):
        magnetic_errors(np.zeros(0))


def _interleaved(truth, est):
    """Truth at its rate and estimates in file order, as a recording holds them (each estimate after its truth)."""
    items = [(g.t_s, 0, g) for g in truth] + [(e.t_s, 1, e) for e in est]
    return [x for _, _, x in sorted(items, key=lambda x: (x[0], x[1]))]


def test_the_streaming_score_equals_the_whole_trial_score_and_holds_a_bounded_window():
    """Two passes over a stream, in small batches, give the scores of the lists; the pairing's window never grows
    with the trial (the truth 0.1 s ahead of the newest estimate is never enough to wait for)."""
    from tdcr.experiments.metrics import StreamingScore

    rng = np.random.default_rng(4)
    truth, est = truth_and_estimates(frames=3000, heading=0.7, bend_gain=1.1)
    # a small time lag and noise, so that the offset grid and the heading both matter
    est = [Estimate(e.t_s + 0.012, e.backbone_W + rng.normal(0, 1e-4, e.backbone_W.shape), e.directions_W,
                    e.tip_height_m, e.health, e.covariance, e.mag_fix_age_s) for e in est]
    whole = score(est, truth)
    stream = _interleaved(truth, est)
    sc = StreamingScore(batch=16)
    widest = 0
    for make in (sc.fit_pass, sc.error_pass):
        pairing = make()
        for item in stream:
            pairing.truth(item) if isinstance(item, GroundTruth) else pairing.estimate(item)
            widest = max(widest, len(pairing._truth), len(pairing._pending))
        pairing.finish()
    streamed = sc.scores()
    for name, value in whole.as_dict().items():
        assert streamed.as_dict()[name] == pytest.approx(value, rel=1e-9, abs=1e-9), name
    assert whole.time_offset_ms != 0.0 and abs(whole.heading_deg) > 30
    assert widest < 40  # 16 estimates and the truth a few frames around them, of 3000 frames


def test_truth_out_of_time_order_is_a_clear_error():
    truth, est = truth_and_estimates(frames=10)
    with pytest.raises(ValueError, match="strictly increasing time"):
        score(est, truth[:5] + truth[4:])


def test_non_finite_truth_is_a_clear_error_not_a_nan_score():
    truth, est = truth_and_estimates(frames=20)
    broken = GroundTruth(truth[5].t_s, np.full_like(truth[5].backbone_W, np.nan), truth[5].body_quat_xyzw,
                         truth[5].tendon_tension_N)
    with pytest.raises(ValueError, match="expected finite ground truth, got NaN or inf at t = 0.3"):
        score(est, truth[:5] + [broken] + truth[6:])


def test_records_whose_arrays_do_not_agree_are_refused():
    from tdcr.plants.measurements import AttitudeFrame, SpoolState

    n = 5
    with pytest.raises(ValueError, match=r"expected mag_S of shape \(5, 3\), got \(10, 3\)"):
        AttitudeFrame(0.0, np.zeros(n), np.zeros((n, 4)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((10, 3)))
    with pytest.raises(ValueError, match="expected a finite stamp"):
        AttitudeFrame(float("nan"), np.zeros(n), np.zeros((n, 4)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))
    with pytest.raises(ValueError, match=r"expected velocity_rad_s of shape \(4,\), got \(3,\)"):
        SpoolState(0.0, np.zeros(4), np.zeros(3), np.zeros(4), np.ones(4, bool), np.zeros(4))
    with pytest.raises(ValueError, match=r"expected body_quat_xyzw of shape \(3, 4\)"):
        GroundTruth(0.0, np.zeros((3, 3)), np.zeros((2, 4)), np.zeros(4))


def test_truth_of_another_body_count_or_without_unit_quaternions_is_refused_with_its_stamp():
    truth, est = truth_and_estimates(frames=20)
    g = truth[7]
    fewer = GroundTruth(g.t_s, g.backbone_W[:-1], g.body_quat_xyzw[:-1], g.tendon_tension_N)
    zero = GroundTruth(g.t_s, g.backbone_W, np.zeros_like(g.body_quat_xyzw), g.tendon_tension_N)
    for bad, match in ((fewer, "of 5 bodies throughout, got 4 at t = 0.42"), (zero, "expected unit body quaternions")):
        with pytest.raises(ValueError, match=match):
            score(est, truth[:7] + [bad] + truth[8:])
