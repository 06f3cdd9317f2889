"""Train the joint direction model f on the simulated rig (or a CSV from the real rig) and save the artifact."""

from __future__ import annotations

from pathlib import Path

from tdcr.estimation.joint_data import JointDataset
from tdcr.plants.checks import check_int, check_seed
from tdcr.estimation.joint_model import KIND
from tdcr.plants.files import check_replaceable, is_npz_artifact, output_file
from tdcr.estimation.joint_model import joint_geometry
from tdcr.estimation.training import train_joint_model
from tdcr.plants.robot import RobotConfig


def run(*, out: str | Path, poses: int = 15000, sessions: int = 5, holdout: int = 1, epochs: int = 200,
        seed: int = 0, csv: str | Path | None = None, config: RobotConfig | None = None, progress: bool = True) -> dict:
    """Collect (or load) rig data, train with the cosine loss, evaluate on the last ``holdout`` whole sessions;
    the artifact is written at exactly ``out``."""
    out = check_replaceable(output_file(out, "out"), is_npz_artifact(KIND))  # before the training, not after
    check_int(epochs, "epochs", 1, 100_000)
    check_int(poses, "poses", 100, 10_000_000)
    check_int(sessions, "sessions", 2, 1000)
    seed = check_seed(seed)
    geometry = None
    if csv is not None:
        data = JointDataset.from_csv(csv)
        source = str(csv)
    else:
        from tdcr.plants.sim.training_rig import collect

        config = config or RobotConfig()
        data = JointDataset.from_rig(collect(config, poses, sessions, seed))
        source = f"simulated rig, {poses} poses, {sessions} sessions, seed {seed}"
        geometry = joint_geometry(config)
    all_sessions = sorted(set(int(s) for s in data.session))
    if not 1 <= holdout < len(all_sessions):
        raise ValueError(f"holdout: expected 1 to {len(all_sessions) - 1} whole sessions held out, got {holdout}")
    held = all_sessions[-holdout:]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=epochs, unit="epoch", desc="train joint model", leave=False)
    try:
        model, report = train_joint_model(data, holdout_sessions=held, epochs=epochs, seed=seed,
                                          progress=(lambda e, loss: bar.update(1)) if bar else None)
    finally:
        if bar is not None:
            bar.close()
    model.metadata["source"] = source
    if geometry is not None:
        model.metadata["rig_geometry"] = geometry
    path = model.save(out)
    return {"artifact": str(path), "source": source, **report.as_dict()}
