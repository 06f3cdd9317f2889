"""tdcr evaluate: the Table I shape on a tiny run (one trial per scenario, short windows)."""

import json
import subprocess
import sys

from tdcr.estimation.observers import VARIANTS
from tdcr.plants.sim.scenarios import NAMES


def test_evaluate_writes_a_table_of_every_variant_and_scenario(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "evaluate", "--trials", "1", "--seconds", "3",
                           "--init-seconds", "6", "--poses", "1500", "--cyclic-seconds", "12", "--hold-seconds", "8",
                           "--out", str(tmp_path), "--json"],
                          capture_output=True, text=True, check=True)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(result["scenarios"]) == set(NAMES)
    for name in NAMES:
        assert set(result["scenarios"][name]) == set(VARIANTS)
        for v in VARIANTS:
            mean, std = result["scenarios"][name][v]["backbone_rmse_mm"]
            assert mean > 0 and std == 0.0  # one trial: no spread
    pooled = result["pooled"]
    assert pooled["quaternion"]["backbone_rmse_mm"][0] < 10.0
    assert min(pooled["accel"]["backbone_rmse_mm"][0], pooled["accel-quat"]["backbone_rmse_mm"][0]) > 50.0
    assert (tmp_path / "table.md").read_text().count("| fused |") == 3  # backbone, tip, drift
    assert json.loads((tmp_path / "table.json").read_text())["pooled"] == pooled
    assert (tmp_path / "figure.png").stat().st_size > 10_000
    # the drift columns and the fixes' errors; the calibration it used, saved
    assert set(result["drift_mm_per_50s"]) == set(VARIANTS)
    assert all(set(d) == {"cyclic", "hold"} and min(d.values()) >= 0 for d in result["drift_mm_per_50s"].values())
    fixes = result["magnetic_fix_error_deg"]
    assert fixes["fixes"] > 0 and 0 < fixes["median_deg"] <= fixes["p95_deg"] < 90
    from tdcr.estimation.calibration import RobotCalibration

    assert RobotCalibration.load(tmp_path / "calibration.npz").n_boards == 10
