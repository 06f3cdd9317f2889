"""Run a scenario on the simulated robot: a recording, a summary and a plot."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.checks import check_seconds, check_seed
from tdcr.experiments.recording import RecordingWriter, plot_path
from tdcr.plants.files import output_file
from tdcr.plants.measurements import AttitudeFrame, GroundTruth, MagRound, SpoolState
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim import scenarios
from tdcr.plants.sim.model import TIMESTEP_S


def max_bend_rad(truth: GroundTruth) -> float:
    """Largest relative rotation between neighbouring bodies (a joint's bend plus twist)."""
    R = Rotation.from_quat(truth.body_quat_xyzw)
    return float(np.max((R[:-1].inv() * R[1:]).magnitude()))


def run(*, scenario: str, seconds: float, seed: int, out: str | Path | None = None,
        config: RobotConfig | None = None, progress: bool = True, plot: bool = True,
        robot_seed: int | None = None) -> dict:
    """Simulate ``scenario`` for ``seconds`` and write its recording (MCAP) and a plot (PNG).

    ``robot_seed``: which simulated robot (its manufacturing spread; default: drawn from ``seed``).
    Record a robot's calibration sessions and its trials with one ``robot_seed``.
    Returns the run summary (units in the key names).
    """
    check_seconds(seconds)
    seed = check_seed(seed)
    if robot_seed is not None:
        robot_seed = check_seed(robot_seed, "robot_seed")
    config = config or RobotConfig()
    sc = scenarios.build(scenario, config, seed)
    plant = sc.make_plant(config, seed, robot_seed=robot_seed)
    L = config.pivot_spacing_m
    out_path = output_file(out, "out", suffix=".mcap") if out is not None else None
    png = plot_path(out_path) if plot and out_path is not None else None
    writer = RecordingWriter(out_path, {"scenario": scenario, "seed": seed, "seconds": seconds, "robot_seed": robot_seed,
                                        "robot_toml": config.to_toml(), "source": "sim",
                                        "timestep_s": TIMESTEP_S}) if out_path else None
    counts = {"frames": 0, "mag_rounds": 0, "spool_states": 0, "truth": 0}
    tip_h, tip_xyz, times, bends, tension = [], [], [], [], []
    snapshots: list[np.ndarray] = []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=round(seconds, 1), unit="sim s", desc=f"simulate {scenario}", leave=False)
    wall0 = time.perf_counter()
    last_bar = 0.0
    ended = "completed"
    try:
        for frame in sc.frames(plant, seconds):
            for r in frame:
                if writer:
                    writer.write(r)
                if isinstance(r, AttitudeFrame):
                    counts["frames"] += 1
                elif isinstance(r, MagRound):
                    counts["mag_rounds"] += 1
                elif isinstance(r, SpoolState):
                    counts["spool_states"] += 1
                elif isinstance(r, GroundTruth):
                    counts["truth"] += 1
                    if counts["truth"] % 10 == 1:
                        times.append(r.t_s)
                        tip_h.append(r.tip_height_m(L))
                        tip_xyz.append(r.backbone_W[-1].copy())
                        bends.append(max_bend_rad(r))
                        tension.append(r.tendon_tension_N.copy())
                    if counts["truth"] % 500 == 1:
                        snapshots.append(r.backbone_W.copy())
            if bar is not None and plant.time_s - last_bar >= 0.5:
                bar.update(round(plant.time_s - last_bar, 1))
                last_bar = plant.time_s
    except KeyboardInterrupt as err:
        ended = "interrupted"
        if writer and writer.count:
            err.add_note(f"the recording so far ({plant.time_s:.1f} s) is in {writer.path}")
        raise
    except FloatingPointError as err:
        ended = f"error: {err}"
        if writer and writer.count:
            err.add_note(f"the recording up to the divergence is in {writer.path}")
        raise
    finally:
        if bar is not None:
            bar.close()
        if writer:
            writer.close(ended)
            if ended != "completed" and png is not None:
                png.unlink(missing_ok=True)  # the figure of the recording this run replaced
    wall = time.perf_counter() - wall0
    tip_xyz_a = np.array(tip_xyz).reshape(-1, 3)
    has_truth = len(tip_h) > 0
    summary = {
        "scenario": scenario,
        "seed": seed,
        "n_modules": config.n_modules,
        "sim_time_s": round(plant.time_s, 3),
        "wall_time_s": round(wall, 3),
        "real_time_factor": round(plant.time_s / wall, 2),
        "attitude_frames": counts["frames"],
        "frame_rate_hz": round(counts["frames"] / plant.time_s, 3),
        "mag_rounds": counts["mag_rounds"],
        "tip_height_max_mm": round(1e3 * max(tip_h), 2) if has_truth else None,
        "tip_travel_max_mm": (round(1e3 * float(np.max(np.linalg.norm(tip_xyz_a - tip_xyz_a[0], axis=1))), 2)
                              if has_truth else None),
        "joint_bend_max_deg": round(float(np.degrees(max(bends))), 2) if has_truth else None,
        "tendon_tension_max_N": round(float(np.max(tension)), 3) if has_truth else None,
        "recording": str(out_path) if out_path else None,
    }
    if png is not None and not has_truth:  # a calibration session (the boards in a hand): no robot to draw
        png.unlink(missing_ok=True)
        png = None
    if png is not None:
        from tdcr.experiments.plots import plot_run
        plot_run(png, np.array(times), np.array(tip_h), tip_xyz_a, np.array(tension), snapshots,
                 title=f"{scenario}, seed {seed}, N = {config.n_modules}")
        summary["plot"] = str(png)
    return summary
