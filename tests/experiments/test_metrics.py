"""Metrics: heading fit, perfect estimates score zero, known errors score what they are."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estimation.chain import backbone_points, tip_height_m
from estimation.estimate import Estimate
from experiments.metrics import fit_heading_rad, score
from plants.measurements import GroundTruth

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
