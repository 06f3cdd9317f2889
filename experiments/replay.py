"""Replay a recording through an observer variant, with metrics when it has ground truth."""

from __future__ import annotations

from pathlib import Path

import tomllib

from tdcr.estimation.observers import make_observer
from tdcr.experiments.metrics import score
from tdcr.experiments.recording import read_recording
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.robot import RobotConfig


def run(*, recording: str | Path, observer: str = "quaternion", joint_model: str | Path | None = None,
        calibration: str | Path | None = None) -> dict:
    """Feed every record of ``recording`` to ``observer``; return a summary and, with truth, the scores.

    ``joint_model`` is the artifact the ``fused`` variant needs; ``calibration`` a saved
    robot calibration (W_i, A_i). Without one W_i is the identity and A_i is fitted in
    the recording's first 45 s.
    """
    rec = read_recording(recording)
    toml = rec.metadata.get("robot_toml")
    config = RobotConfig.from_dict(tomllib.loads(toml)) if toml else RobotConfig()
    model = None
    if joint_model is not None:
        from tdcr.estimation.joint_model import JointModel

        model = JointModel.load(joint_model)
    cal = None
    if calibration is not None:
        from tdcr.estimation.calibration import RobotCalibration

        cal = RobotCalibration.load(calibration, config.n_boards)
    obs = make_observer(observer, config, joint_model=model, calibration=cal)
    estimates = [e for r in rec.records if (e := obs.update(r)) is not None]
    truth = rec.of_type(GroundTruth)
    out = {"recording": str(recording), "observer": observer, "complete": rec.complete,
           "estimates": len(estimates), "n_modules": config.n_modules}
    if truth and estimates:
        out.update(score(estimates, truth).as_dict())
    return out
