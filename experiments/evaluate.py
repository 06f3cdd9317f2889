"""The paper's Table I in simulation: four scenarios x trials x every observer variant on one robot.

Per run: one simulated robot (its manufacturing spread fixed by ``seed``); the
joint model trained on the simulated rig; the calibration sessions of that robot,
recorded and read as on the real robot (``tdcr calibrate``): an iron session
(the boards turned by hand, ellipsoid fits W_i) and an initialization window
of eight bends (A_i, noise densities), saved as calibration.npz.
Then each trial simulates ``init_s`` of its scenario (q^0 capture and the
observers' heading check) followed by the scored ``seconds``: the calibration
never sees a scored trial, as in the paper. Each trial's records go through
every variant. Every trial is also filmed by a simulated Motive, written out as
a Motive CSV (mocap/ beside the table) and read back through the importer that
scores a real robot (experiments/motive.py); every figure is reported against
exact truth and against that reference, with the reference's own floor.
Writes table.json, table.md and figure.png (like the paper's Fig. 5:
backbones and RMSE over time of each scenario's first trial).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.estimation.calibration import CALIBRATION_KIND, RobotCalibration
from tdcr.plants.checks import check_int, check_seconds, check_seed
from tdcr.plants.files import PNG_MAGIC, check_replaceable, is_npz_artifact, output_dir, output_file, write_text_atomically
from tdcr.estimation.fused import FusedObserver
from tdcr.estimation.joint_data import JointDataset
from tdcr.estimation.observers import VARIANTS, make_observer
from tdcr.estimation.training import train_joint_model
from tdcr.experiments.metrics import align, drift_mm_per_50s, fix_errors_deg, magnetic_errors, score
from tdcr.experiments.reference import PAPER_FLOOR_MM, mocap_reference
from tdcr.experiments.sim_robot import sim_calibration
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim import scenarios
from tdcr.plants.sim.training_rig import collect


def _mean_std(values: list[float]) -> list[float] | None:
    """[mean, std] rounded; None for no values (a scenario whose references all lost the tip)."""
    if not values:
        return None
    return [round(float(np.mean(values)), 2), round(float(np.std(values)), 2)]


def markdown_table(result: dict, metric: str) -> str:
    """Rows of variants, columns of scenarios and the pooled figure: 'mean +- std'."""
    names = list(result["scenarios"])
    head = "| Method | " + " | ".join(names) + " | Avg. |\n|---" * 1 + "|---" * (len(names) + 1) + "|\n"
    rows = []
    for v in result["pooled"]:
        cells = [result["scenarios"][n][v][metric] for n in names] + [result["pooled"][v][metric]]
        rows.append(f"| {v} | " + " | ".join("n/a" if c is None else f"{c[0]:.1f} +- {c[1]:.1f}" for c in cells) + " |")
    return head + "\n".join(rows) + "\n"


def tables(per: dict) -> dict:
    """{"scenarios": {name: {variant: {metric: [mean, std]}}}, "pooled": {variant: {metric: [mean, std]}}}."""
    return {"scenarios": {n: {v: {m: _mean_std(x) for m, x in d.items()} for v, d in per[n].items()} for n in per},
            "pooled": {v: {m: _mean_std([x for n in per for x in per[n][v][m]]) for m in ("backbone_rmse_mm", "tip_rmse_mm")}
                       for v in VARIANTS}}


def _fix_summary(errors: list[np.ndarray]) -> dict | None:
    return magnetic_errors(np.concatenate(errors)).as_dict() if sum(len(f) for f in errors) else None


def floor_table(floors: dict[str, list]) -> dict:
    """Per scenario, the reference against exact truth over its trials: backbone and tip RMSE, the share of
    frames with a reconstructed interior segment and of frames dropped (tip lost); and the best trial."""
    out = {}
    for name, all_refs in floors.items():
        rec = [r.reconstruction for r in all_refs]
        refs = [r for r in all_refs if r.floor is not None]
        out[name] = {"backbone_rmse_mm": _mean_std([r.floor.backbone_rmse_mm for r in refs]),
                     "tip_rmse_mm": _mean_std([r.floor.tip_rmse_mm for r in refs]),
                     "reconstructed_share": _mean_std([x.reconstructed_share for x in rec]),
                     "dropped_share": _mean_std([x.dropped_frames / x.frames for x in rec]),
                     "trials_unscored": len(all_refs) - len(refs)}
    every = [r.floor.backbone_rmse_mm for refs in floors.values() for r in refs if r.floor is not None]
    out["best_trial_backbone_rmse_mm"] = round(float(min(every)), 2) if every else None
    return out


def mocap_markdown(mocap: dict) -> str:
    """The tables against the reference, and the reference's floor beside the paper's."""
    lines = ["### Backbone RMSE (mm)\n", markdown_table(mocap, "backbone_rmse_mm"), "### Tip RMSE (mm)\n",
             markdown_table(mocap, "tip_rmse_mm"), "### The reference against exact truth (its floor)\n",
             "| Scenario | Backbone (mm) | Tip (mm) | Frames reconstructed | Frames dropped |", "|---|---|---|---|---|"]
    for name, f in mocap["floor"].items():
        if name == "best_trial_backbone_rmse_mm":
            continue
        cell = lambda c: "n/a" if c is None else f"{c[0]:.1f} +- {c[1]:.1f}"
        lines.append(f"| {name} | {cell(f['backbone_rmse_mm'])} | {cell(f['tip_rmse_mm'])} | "
                     f"{100 * f['reconstructed_share'][0]:.0f} % | {100 * f['dropped_share'][0]:.0f} % |"
                     + (f" (trials whose take lost the tip throughout: {f['trials_unscored']})" if f["trials_unscored"] else ""))
    p = mocap["paper_floor_mm"]
    lines.append(f"\nBest trial {mocap['floor']['best_trial_backbone_rmse_mm']} mm. The paper's floor: "
                 f"{p['without_contact']} mm without contact, {p['with_contact']} mm with contact, {p['best_trial']} mm "
                 f"in its best trial.\n")
    m = mocap["magnetic_fix_error_deg"]
    if m is not None:
        lines.append(f"Magnetic fixes against the reference ({m['fixes']}): median {m['median_deg']:.1f} deg, "
                     f"RMS {m['rms_deg']:.1f} deg, p95 {m['p95_deg']:.1f} deg\n")
    return "\n".join(lines)


def observe(variant: str, config: RobotConfig, model, calibration: RobotCalibration, records: list, init_s: float):
    """The observer ``variant`` fed every record (its window ending with the lead-in); its estimates and its
    magnetic fixes (t_s, joint, u_m) after ``init_s``."""
    obs = make_observer(variant, config, joint_model=model, calibration=calibration, init_s=max(0.0, init_s - 1.0))
    fixes: list = []
    if isinstance(obs, FusedObserver):  # every fix, however long the trial (obs.fixes keeps only the latest)
        obs.on_fix = fixes.append
    estimates = [e for r in records if (e := obs.update(r)) is not None and e.t_s >= init_s]
    return estimates, [f for f in fixes if f[0] >= init_s]


def drift_runs(config: RobotConfig, model, calibration: RobotCalibration, seed: int, init_s: float,
               durations_s: dict[str, float], bar=None) -> dict[str, dict[str, float]]:
    """The paper's drift columns: each variant's tip drift per 50 s (:func:`drift_mm_per_50s`) on the
    ``cyclic`` and ``hold`` recordings, after the initialization window; {variant: {name: mm}}."""
    out: dict[str, dict[str, float]] = {v: {} for v in VARIANTS}
    for name, seconds in durations_s.items():
        if seconds <= 0:
            continue
        sc = scenarios.build(name, config, 7000 + seed)
        plant = sc.make_plant(config, 7000 + seed, robot_seed=seed)
        records = [r for frame in sc.frames(plant, init_s + seconds) for r in frame]
        for v in VARIANTS:
            est, _ = observe(v, config, model, calibration, records, init_s)
            out[v][name] = round(drift_mm_per_50s(est), 2)
        if bar is not None:
            bar.update(1)
    return out


def drift_table(result: dict) -> str:
    """Rows of variants, columns Cyclic and Hold (absent runs left blank), with the magnetic fix errors."""
    rows = ["| Method | Cyclic | Hold |", "|---|---|---|"]
    for v, d in result["drift_mm_per_50s"].items():
        rows.append(f"| {v} | " + " | ".join(f"{d[k]:.1f}" if k in d else "" for k in ("cyclic", "hold")) + " |")
    m = result["magnetic_fix_error_deg"]
    if m is None:
        return "\n".join(rows) + "\n\nMagnetic fixes at coil activation: none in the scored trials\n"
    return ("\n".join(rows) + f"\n\nMagnetic fixes at coil activation ({m['fixes']}): median {m['median_deg']:.1f} deg, "
            f"RMS {m['rms_deg']:.1f} deg, p95 {m['p95_deg']:.1f} deg\n")


def run(*, trials: int = 5, seed: int = 0, seconds: float = 20.0, init_s: float = 45.0, poses: int = 6000,
        cyclic_s: float = 500.0, hold_s: float = 300.0,
        out_dir: str | Path | None = "runs/evaluate", config: RobotConfig | None = None, progress: bool = True) -> dict:
    """Simulate, replay and score; return {"scenarios": {...}, "pooled": {...}, "drift_mm_per_50s": {...}} (mm).

    ``cyclic_s`` and ``hold_s``: lengths of the two drift recordings (the paper: 500 s and 30 min); 0 skips one.
    """
    check_int(trials, "trials", 1, 1000)
    seed = check_seed(seed)
    check_seconds(seconds)
    check_seconds(init_s, "init_s", lo=1.0)
    check_seconds(cyclic_s, "cyclic_s", allow_zero=True)
    check_seconds(hold_s, "hold_s", allow_zero=True)
    check_int(poses, "poses", 100, 10_000_000)
    outputs = None
    if out_dir is not None:  # every output checked before the work
        out = output_dir(out_dir, "out")
        outputs = {name: output_file(out / name, "out") for name in ("table.json", "table.md", "calibration.npz",
                                                                     "figure.png")}
        check_replaceable(outputs["calibration.npz"], is_npz_artifact(CALIBRATION_KIND))
        check_replaceable(outputs["figure.png"], PNG_MAGIC)
    config = config or RobotConfig()
    data = JointDataset.from_rig(collect(config, poses, 3, seed))
    model, report = train_joint_model(data, holdout_sessions=[2], epochs=60, seed=seed)
    calibration = sim_calibration(config, model, robot=seed, use_cache=False)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(scenarios.NAMES) * trials + (cyclic_s > 0) + (hold_s > 0), unit="run", desc="evaluate",
                   leave=False)
    per: dict[str, dict[str, dict[str, list[float]]]] = {}
    per_ref: dict[str, dict[str, dict[str, list[float]]]] = {}
    floors: dict[str, list] = {}
    fix_errors: dict[str, list[np.ndarray]] = {"truth": [], "mocap": []}
    figure_trials: dict[str, dict] = {}
    scratch = None
    if outputs is None:
        import tempfile

        scratch = tempfile.TemporaryDirectory(prefix="tdcr-mocap-")
        mocap_dir = Path(scratch.name)
    else:
        mocap_dir = out / "mocap"
    try:
        for name in scenarios.NAMES:
            per[name] = {v: {"backbone_rmse_mm": [], "tip_rmse_mm": []} for v in VARIANTS}
            per_ref[name] = {v: {"backbone_rmse_mm": [], "tip_rmse_mm": []} for v in VARIANTS}
            floors[name] = []
            for k in range(trials):
                trial_seed = 1000 * (1 + scenarios.NAMES.index(name)) + k + seed
                sc = scenarios.build(name, config, trial_seed)
                plant = sc.make_plant(config, trial_seed, robot_seed=seed)
                records = [r for frame in sc.frames(plant, init_s + seconds) for r in frame]
                all_truth = [r for r in records if isinstance(r, GroundTruth)]
                truth = [r for r in all_truth if r.t_s >= init_s]
                ref = mocap_reference(all_truth, config, planar=sc.planar, seed=trial_seed, folder=mocap_dir,
                                      stem=f"{name}-{k}", from_s=init_s, obstacles=sc.obstacles,
                                      held_modules=sc.hand.modules if sc.hand is not None else ())
                floors[name].append(ref)
                for v in VARIANTS:
                    est, fixes = observe(v, config, model, calibration, records, init_s)
                    sides = [("truth", truth, per, (est, fixes))]
                    if ref.floor is not None:   # a take that lost the tip throughout scores nothing
                        seen = (ref.coverage.keep(est), ref.coverage.keep(fixes, time_of=lambda f: f[0]))
                        if seen[0]:
                            sides.append(("mocap", ref.truth, per_ref, seen))
                    for against, tr, table, (e, f) in sides:
                        s = score(e, tr)
                        if v == "fused":
                            fix_errors[against].append(fix_errors_deg(f, tr, align(e, tr)))
                        if k == 0 and against == "truth":
                            figure_trials.setdefault(name, {})[v] = align(est, tr)
                        table[name][v]["backbone_rmse_mm"].append(s.backbone_rmse_mm)
                        table[name][v]["tip_rmse_mm"].append(s.tip_rmse_mm)
                if bar is not None:
                    bar.update(1)
        drift = drift_runs(config, model, calibration, seed, init_s, {"cyclic": cyclic_s, "hold": hold_s}, bar)
    finally:
        if bar is not None:
            bar.close()
        if scratch is not None:
            scratch.cleanup()
    result = {
        **tables(per),
        "drift_mm_per_50s": drift,
        "magnetic_fix_error_deg": _fix_summary(fix_errors["truth"]),
        "mocap": {**tables(per_ref), "magnetic_fix_error_deg": _fix_summary(fix_errors["mocap"]),
                  "floor": floor_table(floors), "paper_floor_mm": PAPER_FLOOR_MM,
                  "files": None if outputs is None else str(mocap_dir)},
        "joint_model_holdout_median_deg": round(report.holdout_median_deg, 3),
        "trials": trials, "seconds": seconds, "init_s": init_s, "seed": seed, "cyclic_s": cyclic_s, "hold_s": hold_s,
    }
    if outputs is not None:
        import json

        write_text_atomically(outputs["table.json"], json.dumps(result, indent=1))
        calibration.save(outputs["calibration.npz"])
        write_text_atomically(outputs["table.md"], "## Backbone RMSE (mm)\n\n" + markdown_table(result, "backbone_rmse_mm")
                              + "\n## Tip RMSE (mm)\n\n" + markdown_table(result, "tip_rmse_mm")
                              + "\n## Drift (mm / 50 s)\n\n" + drift_table(result)
                              + "\n## Against the motion-capture reference\n\n" + mocap_markdown(result["mocap"]))
        from tdcr.experiments.plots import plot_evaluation

        plot_evaluation(outputs["figure.png"], figure_trials)
        result["outputs"] = [str(p) for p in outputs.values()]
    return result
