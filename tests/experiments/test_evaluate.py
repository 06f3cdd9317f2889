"""tdcr evaluate: the Table I shape on a tiny run (two trials per scenario, short windows)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tdcr.estimation.observers import VARIANTS
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.scenarios import NAMES


def test_evaluate_writes_a_table_of_every_variant_and_scenario(tmp_path):
    trials, seconds = 2, 3.0
    proc = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "evaluate", "--trials", str(trials),
                           "--seconds", str(seconds), "--init-seconds", "6", "--poses", "1500",
                           "--cyclic-seconds", "12", "--hold-seconds", "8", "--out", str(tmp_path), "--json"],
                          capture_output=True, text=True, check=True)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(result["scenarios"]) == set(NAMES)
    for name in NAMES:
        assert set(result["scenarios"][name]) == set(VARIANTS)
        for v in VARIANTS:
            mean, std = result["scenarios"][name][v]["backbone_rmse_mm"]
            assert mean > 0
        # the two trials are two runs (their own seeds), not one run scored twice: they spread
        assert max(result["scenarios"][name][v]["backbone_rmse_mm"][1] for v in VARIANTS) > 0.0
    pooled = result["pooled"]
    # Avg. pools every trial (the paper's 20): with equal trials per scenario its mean is the mean of the scenario
    # means and its (population) variance the mean of each scenario's variance plus its mean's squared offset;
    # recomposed from the rounded scenario figures (0.005 mm each)
    for v in VARIANTS:
        for metric in ("backbone_rmse_mm", "tip_rmse_mm"):
            means, stds = np.array([result["scenarios"][n][v][metric] for n in NAMES]).T
            mean = means.mean()
            std = np.sqrt(np.mean(stds**2 + (means - mean) ** 2))
            assert pooled[v][metric][0] == pytest.approx(mean, abs=0.011), (v, metric)
            assert pooled[v][metric][1] == pytest.approx(std, abs=0.03), (v, metric)
    assert pooled["quaternion"]["backbone_rmse_mm"][0] < 10.0
    assert min(pooled["accel"]["backbone_rmse_mm"][0], pooled["accel-quat"]["backbone_rmse_mm"][0]) > 50.0
    assert (tmp_path / "table.md").read_text().count("| fused |") == 5  # backbone, tip, drift; both against mocap
    assert json.loads((tmp_path / "table.json").read_text())["pooled"] == pooled
    assert (tmp_path / "figure.png").stat().st_size > 10_000
    # the drift columns and the fixes' errors; the calibration it used, saved
    drift = result["drift_mm_per_50s"]
    assert set(drift) == set(VARIANTS) and all(set(d) == {"cyclic", "hold"} for d in drift.values())
    # holding a curl, the fused tip's trend stays under 20 mm / 50 s (3 mm over the 8 s window; the paper's hold:
    # 1.2 mm / 50 s), below the magnetic-only and the constrained inertial estimates (the paper's 3.3 and 17.1)
    assert 0 < drift["fused"]["hold"] < 20.0
    assert drift["fused"]["hold"] < min(drift["magnetic"]["hold"], drift["accel-quat"]["hold"])
    assert drift["accel-quat"]["hold"] > 10.0  # the constrained inertial estimate wanders (mm, not m)
    # the fixes at coil activation: one burst per T_pair (0.3 s), at least half of them fixes; errors near the
    # paper's (median 5.4 deg, RMS 9.7 deg, p95 17.8 deg; 31.7 deg p95 in free 3D curling)
    fixes = result["magnetic_fix_error_deg"]
    bursts = len(NAMES) * trials * seconds / RobotConfig().bus.pair_period_s
    assert fixes["fixes"] >= 0.5 * bursts
    assert 0 < fixes["median_deg"] < 8.0 and fixes["rms_deg"] < 15.0 and fixes["p95_deg"] < 35.0
    from tdcr.estimation.calibration import RobotCalibration

    assert RobotCalibration.load(tmp_path / "calibration.npz").n_boards == 10
    # every figure again against the simulated motion-capture reference, read back from its Motive CSV files
    mocap = result["mocap"]
    assert set(mocap["scenarios"]) == set(NAMES) and set(mocap["pooled"]) == set(VARIANTS)
    assert len(list((tmp_path / "mocap").glob("*.csv"))) == len(NAMES) * trials
    assert {p.name for p in (tmp_path / "mocap").glob("*.toml")} == {"markers-planar.toml", "markers-3d.toml"}
    scored = []
    for name in NAMES:
        if mocap["floor"][name]["backbone_rmse_mm"] is None:
            # every take of these short trials lost the tip (pressed into the box throughout): said, not scored
            assert name == "2d-obstacle" and mocap["floor"][name]["trials_unscored"] == trials
            assert mocap["scenarios"][name]["fused"]["backbone_rmse_mm"] is None
            continue
        scored.append(name)
        floor = mocap["floor"][name]["backbone_rmse_mm"][0]
        # the reference's own error (placement 1 mm, jitter, reconstruction, its fitted frame): near the paper's
        # 2.0 mm without contact, never zero
        assert 0.3 < floor < 10.0, (name, floor)
        for v in ("fused", "quaternion"):
            true = result["scenarios"][name][v]["backbone_rmse_mm"][0]
            ref = mocap["scenarios"][name][v]["backbone_rmse_mm"][0]
            # the triangle inequality in RMS, with slack for the two comparisons' own fitted frames (and for
            # the frames the reference lost): a reference scored across its gaps breaks it
            assert abs(ref - true) <= floor + 2.0, (name, v, ref, true, floor)
    assert len(scored) >= 3
    assert mocap["floor"]["best_trial_backbone_rmse_mm"] <= min(mocap["floor"][n]["backbone_rmse_mm"][0] for n in scored)
    assert mocap["magnetic_fix_error_deg"]["fixes"] > 0
    assert "Against the motion-capture reference" in (tmp_path / "table.md").read_text()
