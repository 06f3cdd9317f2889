"""tdcr replay: a simulated recording through an observer, scored against its ground truth."""

import json
import subprocess
import sys

from tdcr.experiments.simulate import run as simulate


def test_replay_scores_the_variants_and_needs_a_model_for_the_fused_one(tmp_path):
    path = tmp_path / "curl.mcap"
    simulate(scenario="3d-curl", seconds=4.0, seed=2, out=path, progress=False, plot=False)
    proc = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "replay", str(path), "--observer", "quaternion",
                           "--json"], capture_output=True, text=True, check=True)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["complete"] and summary["estimates"] > 50
    assert 0 < summary["backbone_rmse_mm"] < 5.0 and summary["tip_rmse_mm"] < 8.0
    inertial = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "replay", str(path), "--observer", "accel",
                               "--json"], capture_output=True, text=True, check=True)
    assert json.loads(inertial.stdout.strip().splitlines()[-1])["backbone_rmse_mm"] > 20.0  # it saturates
    no_model = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "replay", str(path), "--observer", "fused"],
                              capture_output=True, text=True)
    assert no_model.returncode == 2 and "expected a joint model" in no_model.stderr
    missing = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "replay", str(tmp_path / "none.mcap")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "does not exist" in missing.stderr
