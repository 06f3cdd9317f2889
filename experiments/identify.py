"""``tdcr identify``: the MPC's reduced models from an excitation, run on a plant or read from a recording.

On a plant (``--plant sim``; the hardware plant when it exists) the excitation of ``ctrl/identify.py``
runs through the env with the robot's files (joint model, calibration), is recorded, and the models
are identified from its records through the fused observer. From an existing recording the same
identification runs on its records. On the simulated plant the same excitation is also identified
from ground truth, so the report shows what identifying from the estimate costs (scoring only).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.ctrl.identify import MODEL_KIND, IdentifiedModel, excitation_data, identify, run_excitation
from tdcr.estimation.calibration import RobotCalibration
from tdcr.estimation.fused import FusedObserver
from tdcr.estimation.joint_model import load_joint_model
from tdcr.experiments.calibrate import read_session
from tdcr.experiments.recording import RecordingWriter, ended_by
from tdcr.experiments.replay import recording_config
from tdcr.plants.checks import check_int, check_seed
from tdcr.plants.files import PNG_MAGIC, check_replaceable, is_npz_artifact, output_file
from tdcr.plants.factory import PLANT_KINDS
from tdcr.plants.robot import RobotConfig


def summarize(model: IdentifiedModel) -> dict:
    hm, bm = model.height_map, model.bend_map
    return {"lag_s": round(hm.lag_s, 3), "dead_time_s": round(hm.dead_time_s, 3),
            "spool_range_rad": round(float(hm.spool_rad[-1]), 3),
            "height_at_half_range_mm": round(1e3 * float(hm.height(0.5 * hm.spool_rad[-1])), 2),
            "height_at_range_mm": round(1e3 * float(hm.height_m[-1]), 2),
            "slack_rad": round(bm.slack_rad, 3), "tip_bend_at_max_pull_deg": round(float(np.degrees(bm.bend_rad[-1, -1])), 2)}


def compare(a: IdentifiedModel, b: IdentifiedModel) -> dict:
    """How far model ``a`` is from ``b``: the height map's RMS and largest gap over a's range, the bend map's."""
    s = a.height_map.spool_rad
    dh = a.height_map.height(s) - b.height_map.height(s)
    p = a.bend_map.pull_rad[a.bend_map.pull_rad <= b.bend_map.max_pull_rad]
    db = a.bend_map.bends(p) - b.bend_map.bends(p)
    return {"height_map_rms_mm": round(1e3 * float(np.sqrt(np.mean(dh**2))), 3),
            "height_map_max_mm": round(1e3 * float(np.max(np.abs(dh))), 3),
            "bend_map_rms_deg": round(float(np.degrees(np.sqrt(np.mean(db**2)))), 3),
            "lag_s": [round(a.height_map.lag_s, 3), round(b.height_map.lag_s, 3)],
            "dead_time_s": [round(a.height_map.dead_time_s, 3), round(b.height_map.dead_time_s, 3)]}


def run(*, out: str | Path, plant: str | None = "sim", recording: str | Path | None = None, tendon: int = 0,
        robot: int = 0, n_modules: int = 8, seed: int = 0, joint_model=None, calibration=None,
        record: str | Path | None = None, plot: bool = True, config: RobotConfig | None = None) -> dict:
    """Identify the models; write them at ``out`` (and a figure beside it); return their summary.

    ``plant``: run the excitation on this plant ("sim": simulated robot ``robot`` of ``n_modules``), recorded
    at ``record`` if given; or ``recording``: identify from an existing excitation recording (needs
    ``joint_model`` and ``calibration``).
    """
    tendon = check_int(tendon, "tendon", 0, 3)
    robot, seed = check_seed(robot, "robot"), check_seed(seed)
    out_path = output_file(out, "out")
    check_replaceable(out_path, is_npz_artifact(MODEL_KIND))
    png = out_path.with_suffix(".png") if plot else None
    if png is not None:
        check_replaceable(output_file(png, "out"), PNG_MAGIC)
    record_path = output_file(record, "record", suffix=".mcap") if record is not None else None
    model = load_joint_model(joint_model) if isinstance(joint_model, (str, Path)) else joint_model
    truth_model = None
    warnings: list[str] = []
    if recording is not None:
        if model is None or calibration is None:
            raise ValueError("identify: expected --joint-model and --calibration with a recording, got "
                             + " and ".join(n for n, v in (("no joint model", model), ("no calibration", calibration))
                                            if v is None))
        records, metadata = read_session(recording, "excitation recording", warnings)
        config = config or recording_config(metadata, recording)
        source = str(recording)
    else:
        if plant not in PLANT_KINDS:
            raise ValueError(f"identify: expected plant one of {', '.join(PLANT_KINDS)}, got {plant!r}")
        config = config or RobotConfig(n_modules=n_modules)
        if plant == "hardware":
            from tdcr.plants.factory import make_plant

            make_plant(plant, config)  # refused, naming what is missing
        from tdcr.experiments import sim_robot

        model = model or sim_robot.sim_joint_model(config)
        calibration = calibration or sim_robot.sim_calibration(config, model, robot=robot)
        from tdcr.ctrl.env import TendonRobotEnv

        env = TendonRobotEnv("height", config=config, joint_model=model, calibration=calibration, robot=robot,
                             active_tendons=(tendon,), target_height_m=None)
        writer = None
        if record_path is not None:
            writer = RecordingWriter(record_path, {"experiment": "identify", "tendon": tendon, "robot": robot,
                                                   "robot_toml": config.to_toml(), "source": plant, "seed": seed})
            env.record_sink = writer.write
        ended = "completed"
        try:
            records = run_excitation(env, tendon=tendon, seed=seed)
        except BaseException as err:
            ended = ended_by(err)
            raise
        finally:
            if writer is not None:
                writer.close(ended)
            env.close()
        source = f"{plant} robot {robot}"
        if plant == "sim":
            truth_model = identify(excitation_data(records, sim_robot.TruthObserver(config), tendon),
                                   config.pivot_spacing_m, tendon, source="truth")
    if isinstance(calibration, (str, Path)):
        calibration = RobotCalibration.load(calibration, config.n_boards)
    model.check_robot(config)
    observer = FusedObserver.from_calibration(config.n_boards, config.pivot_spacing_m, model, calibration,
                                              headings="shared")
    ident = identify(excitation_data(records, observer, tendon), config.pivot_spacing_m, tendon)
    ident.metadata.update({"from": source, "robot_toml": config.to_toml()})
    ident.save(out_path)
    result = {"model": str(out_path), "tendon": tendon, "n_modules": config.n_modules, "source": source,
              "identified": summarize(ident), "warnings": warnings}
    from tdcr.ctrl.identify import DEAD_TIME_GRID_S, LAG_GRID_S

    hm = ident.height_map
    if hm.lag_s <= LAG_GRID_S[0] + 1e-9 or hm.dead_time_s <= DEAD_TIME_GRID_S[0] + 1e-9:
        result["warnings"].append(f"the step response is faster than the fit resolves: lag {hm.lag_s:g} s and dead time "
                                  f"{hm.dead_time_s:g} s sit at the grid's lower ends: the estimated height follows "
                                  "the spool within a frame, faster than this frame rate resolves")
    if truth_model is not None:
        result["truth_identified"] = summarize(truth_model)
        result["identified_vs_truth"] = compare(ident, truth_model)
    if png is not None:
        from tdcr.experiments.plots import plot_identified_models

        models = {"from the estimate": ident} | ({"from truth": truth_model} if truth_model is not None else {})
        result["plot"] = str(plot_identified_models(png, models))
    if record_path is not None:
        result["recording"] = str(record_path)
    result["_model"], result["_truth_model"] = ident, truth_model
    return result
