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


def test_broken_quaternions_and_an_interrupted_run_are_named_not_hidden(tmp_path):
    """Records the observer can only hold through (NaN quaternions) are counted and warned about, and so is a run
    that did not complete; the streaming score equals the score of the lists."""
    import numpy as np

    from tdcr.estimation.observers import make_observer
    from tdcr.experiments.metrics import score
    from tdcr.experiments.recording import RecordingWriter
    from tdcr.experiments.replay import run
    from tdcr.plants.measurements import AttitudeFrame, GroundTruth
    from tdcr.plants.robot import RobotConfig
    from tdcr.plants.sim.plant import SimPlant
    from tests.plants.sim.helpers import wind

    config = RobotConfig()
    plant = SimPlant(config, seed=4)
    records = plant.run_until(1.0) + wind(plant, 0, 1.0, 3.0)
    broken = []
    for k, r in enumerate(records):
        if isinstance(r, AttitudeFrame) and k % 7 == 0 and r.t_s > 1.0:
            q = r.quat_xyzw.copy()
            q[3] = np.nan
            r = AttitudeFrame(r.t_s, r.board_t_s, q, r.accel_S, r.gyro_S, r.mag_S)
        broken.append(r)
    path = tmp_path / "broken.mcap"
    with RecordingWriter(path, {"robot_toml": config.to_toml()}) as w:
        w.write_all(broken)
        w.close("interrupted")
    summary = run(recording=path)
    assert summary["estimates_flagged"]["BAD_QUATERNION"] > 5
    assert any("held a board's last good attitude" in w for w in summary["warnings"])
    assert any("ended interrupted" in w for w in summary["warnings"])
    obs = make_observer("quaternion", config)
    est = [e for r in broken if (e := obs.update(r)) is not None]
    whole = score(est, [r for r in broken if isinstance(r, GroundTruth)])
    assert summary["backbone_rmse_mm"] == round(whole.backbone_rmse_mm, 4)


def test_replay_scores_against_a_motive_take_as_a_real_run_would_be(tmp_path):
    """The recording's truth filmed by the simulated Motive, written as a CSV with its marker map: replay scores
    the quaternion chain against the take within the reference's own floor of its score against the truth, and
    a take started at the wrong time is named, not scored as if it fitted."""
    from tdcr.experiments.recording import read_recording
    from tdcr.experiments.reference import mocap_reference
    from tdcr.plants.measurements import GroundTruth
    from tdcr.plants.robot import RobotConfig

    path = tmp_path / "curl.mcap"
    simulate(scenario="3d-curl", seconds=6.0, seed=2, out=path, progress=False, plot=False)
    truth = [r for r in read_recording(path).records if isinstance(r, GroundTruth)]
    ref = mocap_reference(truth, RobotConfig(), planar=False, seed=4, folder=tmp_path, stem="take",
                          from_s=truth[0].t_s + 1.0)
    t_take0 = truth[0].t_s    # the take starts LEAD_S before from_s: at the first truth record

    def replay(*extra):
        proc = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "replay", str(path), "--observer",
                               "quaternion", "--json", *extra], capture_output=True, text=True, check=True)
        return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr

    own, _ = replay("--score-from-s", "1.0")
    take, _ = replay("--score-from-s", "1.0", "--mocap", str(ref.csv_path), "--markers", str(ref.map_path),
                     "--mocap-start-s", str(t_take0))
    assert take["mocap"]["frames"] > 400 and take["mocap"]["rows_malformed"] == 0
    assert abs(take["backbone_rmse_mm"] - own["backbone_rmse_mm"]) <= ref.floor.backbone_rmse_mm + 0.5
    assert take["backbone_rmse_mm"] != own["backbone_rmse_mm"]
    late, err = replay("--score-from-s", "1.0", "--mocap", str(ref.csv_path), "--markers", str(ref.map_path),
                       "--mocap-start-s", str(t_take0 + 0.5))
    assert any("time offset sits at the end" in w for w in late["warnings"])
    alone = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "replay", str(path), "--mocap",
                            str(ref.csv_path)], capture_output=True, text=True)
    assert alone.returncode == 2 and "marker map" in alone.stderr
