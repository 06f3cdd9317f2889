"""The paper's Table I in simulation: four scenarios x trials x every observer variant on one robot.

Per run: one simulated robot (its manufacturing spread fixed by ``seed``); the
joint model trained on the simulated rig; a calibration session of that robot:
an iron session (each board turned in the Earth field, ellipsoid fit W_i) and
a 45 s initialization window of a 3d curl (A_i), saved as calibration.npz.
Then each trial simulates ``init_s`` of its scenario (q^0 capture and the
observers' heading check) followed by the scored ``seconds``: the calibration
never sees a scored trial, as in the paper. Each trial's records go through
every variant. Writes table.json, table.md and figure.png (like the
paper's Fig. 5: backbones and RMSE over time of each scenario's first trial).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from estimation.calibration import RobotCalibration, fit_ellipsoid
from estimation.fused import FusedObserver
from estimation.joint_data import JointDataset
from estimation.observers import VARIANTS, make_observer
from estimation.training import train_joint_model
from experiments.metrics import align, score
from plants.measurements import GroundTruth
from plants.robot import RobotConfig
from plants.sim import scenarios
from plants.sim.iron_rig import rotation_samples
from plants.sim.spread import sample_spread
from plants.sim.training_rig import collect


def _mean_std(values: list[float]) -> list[float]:
    return [round(float(np.mean(values)), 2), round(float(np.std(values)), 2)]


def markdown_table(result: dict, metric: str) -> str:
    """Rows of variants, columns of scenarios and the pooled figure: 'mean +- std'."""
    names = list(result["scenarios"])
    head = "| Method | " + " | ".join(names) + " | Avg. |\n|---" * 1 + "|---" * (len(names) + 1) + "|\n"
    rows = []
    for v in result["pooled"]:
        cells = [result["scenarios"][n][v][metric] for n in names] + [result["pooled"][v][metric]]
        rows.append(f"| {v} | " + " | ".join(f"{m:.1f} +- {s:.1f}" for m, s in cells) + " |")
    return head + "\n".join(rows) + "\n"


def calibrate(config: RobotConfig, model, spread, seed: int, rng: np.random.Generator, *,
              init_s: float = 45.0) -> RobotCalibration:
    """The robot's calibration session: W_i from an iron session, A_i from a 3d curl's initialization window."""
    fits = [fit_ellipsoid(rotation_samples(config, spread, b, 400, rng), config.sensors.earth_field_T)
            for b in range(config.n_boards)]
    iron = np.array([f.W for f in fits])
    sc = scenarios.build("3d-curl", config, 99 + seed)
    plant = sc.make_plant(config, 99 + seed, robot_seed=seed)
    obs = FusedObserver(config.n_boards, config.pivot_spacing_m, model, iron=iron, init_s=init_s, headings="shared")
    for frame in sc.frames(plant, init_s + 1.5):  # the window counts from q^0 capture (0.5 s)
        for r in frame:
            obs.update(r)
    if obs.headings_found is None:
        raise RuntimeError("evaluate: the calibration window ended before the alignment fit")  # pragma: no cover
    return RobotCalibration(iron, np.array([f.hard_iron_T for f in fits]), obs.align.copy(),
                            {"source": "sim", "robot_seed": seed, "window_s": init_s,
                             "alignment_rms_deg": np.degrees(np.nan_to_num(obs.alignment_rms_rad)).round(2).tolist()})


def run(*, trials: int = 5, seed: int = 0, seconds: float = 20.0, init_s: float = 45.0, poses: int = 6000,
        out_dir: str | Path | None = "runs/evaluate", config: RobotConfig | None = None, progress: bool = True) -> dict:
    """Simulate, replay and score; return {"scenarios": {...}, "pooled": {...}} (mm, mean and std)."""
    if trials < 1 or seconds <= 0:
        raise ValueError(f"evaluate: expected trials >= 1 and seconds > 0, got {trials} and {seconds}")
    config = config or RobotConfig()
    rng = np.random.default_rng(seed)
    spread = sample_spread(config, np.random.default_rng(np.random.SeedSequence([seed, 1])))
    data = JointDataset.from_rig(collect(config, poses, 3, seed))
    model, report = train_joint_model(data, holdout_sessions=[2], epochs=60, seed=seed)
    calibration = calibrate(config, model, spread, seed, rng, init_s=init_s)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(scenarios.NAMES) * trials, unit="trial", desc="evaluate", leave=False)
    per: dict[str, dict[str, dict[str, list[float]]]] = {}
    figure_trials: dict[str, dict] = {}
    try:
        for name in scenarios.NAMES:
            per[name] = {v: {"backbone_rmse_mm": [], "tip_rmse_mm": []} for v in VARIANTS}
            for k in range(trials):
                trial_seed = 1000 * (1 + scenarios.NAMES.index(name)) + k + seed
                sc = scenarios.build(name, config, trial_seed)
                plant = sc.make_plant(config, trial_seed, robot_seed=seed)
                records = [r for frame in sc.frames(plant, init_s + seconds) for r in frame]
                truth = [r for r in records if isinstance(r, GroundTruth) and r.t_s >= init_s]
                for v in VARIANTS:
                    obs = make_observer(v, config, joint_model=model, calibration=calibration)
                    est = [e for r in records if (e := obs.update(r)) is not None and e.t_s >= init_s]
                    s = score(est, truth)
                    if k == 0:
                        figure_trials.setdefault(name, {})[v] = align(est, truth)
                    per[name][v]["backbone_rmse_mm"].append(s.backbone_rmse_mm)
                    per[name][v]["tip_rmse_mm"].append(s.tip_rmse_mm)
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    result = {
        "scenarios": {n: {v: {m: _mean_std(x) for m, x in d.items()} for v, d in per[n].items()} for n in per},
        "pooled": {v: {m: _mean_std([x for n in per for x in per[n][v][m]]) for m in ("backbone_rmse_mm", "tip_rmse_mm")}
                   for v in VARIANTS},
        "joint_model_holdout_median_deg": round(report.holdout_median_deg, 3),
        "trials": trials, "seconds": seconds, "init_s": init_s, "seed": seed,
    }
    if out_dir is not None:
        import json

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "table.json").write_text(json.dumps(result, indent=1))
        calibration.save(out / "calibration.npz")
        (out / "table.md").write_text("## Backbone RMSE (mm)\n\n" + markdown_table(result, "backbone_rmse_mm")
                                      + "\n## Tip RMSE (mm)\n\n" + markdown_table(result, "tip_rmse_mm"))
        from experiments.plots import plot_evaluation

        png = plot_evaluation(out / "figure.png", figure_trials)
        result["outputs"] = [str(out / "table.json"), str(out / "table.md"), str(out / "calibration.npz"), str(png)]
    return result
