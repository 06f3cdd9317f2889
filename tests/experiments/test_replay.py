"""tdcr replay: a simulated recording through an observer, scored against its ground truth."""

import json
import subprocess
import sys

from experiments.simulate import run as simulate


def test_replay_scores_the_quaternion_chain_and_refuses_unbuilt_variants(tmp_path):
    path = tmp_path / "curl.mcap"
    simulate(scenario="3d-curl", seconds=4.0, seed=2, out=path, progress=False, plot=False)
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", "replay", str(path), "--observer", "quaternion",
                           "--json"], capture_output=True, text=True, check=True)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["complete"] and summary["estimates"] > 50
    assert 0 < summary["backbone_rmse_mm"] < 5.0 and summary["tip_rmse_mm"] < 8.0
    bad = subprocess.run([sys.executable, "-m", "experiments.cli", "replay", str(path), "--observer", "accel"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "not implemented yet" in bad.stderr
    no_model = subprocess.run([sys.executable, "-m", "experiments.cli", "replay", str(path), "--observer", "fused"],
                              capture_output=True, text=True)
    assert no_model.returncode == 2 and "expected a joint model" in no_model.stderr
    missing = subprocess.run([sys.executable, "-m", "experiments.cli", "replay", str(tmp_path / "none.mcap")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "does not exist" in missing.stderr
