"""Replay throughput: a simulated 30-minute recording (MCAP) read back and run through the fused observer."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from tdcr.estimation.fused import FusedObserver
from tdcr.experiments.recording import RecordingReader, RecordingWriter
from tdcr.plants.measurements import AttitudeFrame
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim import scenarios


def replay_frames(quick: bool = False) -> list[dict]:
    """Needs torch (a small joint model is trained first, ~2 s); simulating the recording takes ~0.5 min."""
    from tdcr.estimation.joint_data import JointDataset
    from tdcr.estimation.training import train_joint_model
    from tdcr.plants.sim.training_rig import collect

    config = RobotConfig()
    seconds = 120.0 if quick else 1800.0
    data = JointDataset.from_rig(collect(config, 1500, 2, seed=0))
    model, _ = train_joint_model(data, holdout_sessions=[1], epochs=10)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "replay.mcap"
        sc = scenarios.build("3d-hand", config, 0)
        with RecordingWriter(path, {"robot_toml": config.to_toml(), "source": "sim"}) as writer:
            for frame in sc.frames(sc.make_plant(config, 0), seconds):
                writer.write_all(frame)
        obs = FusedObserver(config.n_boards, config.pivot_spacing_m, model)
        frames = 0
        t0 = time.perf_counter()
        with RecordingReader(path) as reader:
            for record in reader:
                obs.update(record)
                frames += isinstance(record, AttitudeFrame)
        wall = time.perf_counter() - t0
    return [{"name": "replay_frames_per_s", "value": frames / wall,
             "unit": f"attitude frames per wall s, reading the MCAP and the fused update ({seconds / 60:.0f} min, "
                     f"{frames} frames, {wall:.1f} s)"}]
