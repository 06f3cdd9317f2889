"""The paper's closed-loop height hold (Demonstrations, Closed-Loop Height Hold) on the simulated robot.

Protocol: 8 modules; the env's reset (q^0 while hanging straight, then 2 s at
zero command whose median spool position is the reference); the trial is
rejected if the initial height exceeds straight by 5 mm; target 40 mm; a
500 g tip load attached at 24 s of control (hung on by hand: its weight is
taken over linearly in ``load_ramp_s``); ``seconds`` (>= 40) of control.
The controller sees only the fused estimate; the metrics
(:func:`ctrl.step_response.height_hold_metrics`) are computed on the
estimated height, the true height, and the height a simulated motion-capture
reference reports (``mocap``: the take written beside the recording as a
Motive CSV and read back through the importer, experiments/motive.py). Writes the recording (MCAP) and a figure
like the paper's Fig. 6(b)(iii).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.plants.checks import check_int, check_seed
from tdcr.experiments.recording import RecordingWriter, ended_by, plot_path
from tdcr.plants.files import output_file
from tdcr.ctrl.protocol import HeightHoldProtocol, run_height_hold
from tdcr.ctrl.step_response import height_hold_metrics
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.robot import RobotConfig

CONTROLLERS = ("pid", "mpc")
#: a live robot's recording finishes a chunk at least this often (wall time): a kill loses at most this long
LIVE_FLUSH_S = 0.5


class TrialRejected(RuntimeError):
    """The robot did not start straight enough for a trial (the paper's rejection rule)."""


def make_controller(name: str, config: RobotConfig, tendon: int, target_m: float, gains=None, height_map=None,
                    deadline: str = "count"):
    """The policy ``name`` for this robot (``gains``: PIDGains for the PID, a dict of HeightMPC weights for MPC;
    ``height_map``: the MPC's identified model; ``deadline``: the MPC's, "count" on the simulated plant, "wall"
    on a real one)."""
    if name not in CONTROLLERS:
        raise ValueError(f"height hold: expected a controller among {', '.join(CONTROLLERS)}, got {name!r}")
    if name == "pid":
        from tdcr.ctrl.pid import HeightPID

        return HeightPID(gains, tendon=tendon, n_tendons=config.tendons.count, target_m=target_m)
    from tdcr.ctrl.mpc import HeightMPC

    return HeightMPC(config, tendon=tendon, target_m=target_m, height_map=height_map, deadline=deadline, **(gains or {}))


def robot_log(plant) -> dict:
    """A RobotPlant's events (faults, watchdog stops, prompts) and its stream's counters and clock offset."""
    return {"events": [f"{e.kind}: {e.message}" for e in plant.events], **plant.counters()}


def hardware_env(config: RobotConfig, *, tendon: int, target_m: float, joint_model, calibration,
                 hardware: dict | None = None, on_event=None, controller: str = "pid", model=None):
    """The height-hold env on the real robot: a RobotPlant on the configured ports and the robot's own files."""
    from tdcr.ctrl.env import TendonRobotEnv
    from tdcr.plants.hardware.plant import RobotPlant

    missing = [name for name, v in (("a joint model (--joint-model)", joint_model),
                                    ("a calibration (--calibration)", calibration)) if v is None]
    if controller == "mpc" and model is None:
        missing.append("an identified model for the MPC (--model, tdcr identify)")
    if missing:
        raise ValueError(f"height hold: the hardware plant expects the robot's own files, got none of: {', '.join(missing)}")
    plant = RobotPlant(config, on_event=on_event, **(hardware or {}))
    return TendonRobotEnv("height", config=config, plant=plant, joint_model=joint_model, calibration=calibration,
                          target_height_m=target_m, active_tendons=(tendon,))


def _against_mocap(trace, truths: list, env, config: RobotConfig, seed: int, target_m: float, load_at_s,
                   out_path: Path | None) -> tuple[dict, np.ndarray]:
    """The trial's metrics against a simulated motion-capture reference (experiments/reference.py): the take is
    written beside the recording (``<stem>-mocap.csv`` and its marker map) and read back through the importer;
    its time offset is fitted to the estimated height over the scoring's grid. Returns (metrics, the reference's
    height at the control steps, NaN where it did not see the tip)."""
    import tempfile

    from tdcr.experiments.metrics import DEFAULT_OFFSETS_S
    from tdcr.experiments.reference import mocap_reference

    with tempfile.TemporaryDirectory(prefix="tdcr-mocap-") as scratch:
        folder = out_path.parent if out_path is not None else Path(scratch)
        stem = (out_path.stem if out_path is not None else "height-hold") + "-mocap"
        ref = mocap_reference(truths, config, planar=False, seed=seed, folder=folder, stem=stem, from_s=env.t0_s)
    L = config.pivot_spacing_m
    if len(ref.truth) < 3:
        raise ValueError(f"height hold: the simulated reference kept {len(ref.truth)} frames of "
                         f"{ref.reconstruction.frames}: it lost the tip throughout")
    t_ref = np.array([g.t_s for g in ref.truth]) - env.t0_s
    h_ref = np.array([g.tip_height_m(L) for g in ref.truth])
    seen = ref.coverage(trace.t_s + env.t0_s)
    if np.sum(seen) < 3:
        raise ValueError("height hold: the simulated reference saw the tip at fewer than 3 control steps")
    cost = [np.mean((np.interp(trace.t_s[seen] + dt, t_ref, h_ref) - trace.h_est_m[seen]) ** 2) for dt in DEFAULT_OFFSETS_S]
    dt = float(DEFAULT_OFFSETS_S[int(np.argmin(cost))])
    h = np.where(seen, np.interp(trace.t_s + dt, t_ref, h_ref), np.nan)
    metrics = height_hold_metrics(trace.t_s[seen], h[seen], target_m, load_at_s)
    metrics["time_offset_ms"] = round(1e3 * dt, 1)
    finite = seen & np.isfinite(trace.h_scored_m)
    metrics["reference_height_rmse_mm"] = round(float(1e3 * np.sqrt(np.mean((h[finite] - trace.h_scored_m[finite]) ** 2))), 3)
    metrics["files"] = [str(ref.csv_path), str(ref.map_path)] if out_path is not None else []
    return metrics, h


def run(*, controller: str = "pid", plant: str = "sim", seconds: float = 40.0, target_m: float = 0.040,
        load_at_s: float | None = 24.0, load_kg: float = 0.5, load_ramp_s: float = 0.5, tendon: int = 0,
        n_modules: int = 8, seed: int = 0, robot: int = 0, gains=None, model=None,
        out: str | Path | None = "runs/height-hold.mcap", plot: bool = True, progress: bool = False, env=None,
        config: RobotConfig | None = None, hardware: dict | None = None, joint_model=None, calibration=None,
        on_event=None) -> dict:
    """Run one trial; return {"estimated": metrics, "true": metrics, ...} (units in the key names).

    ``env``: an existing TendonRobotEnv to reuse; otherwise simulated robot ``robot``'s is made, or on
    ``plant="hardware"`` the real robot's: ``config`` (its ``[hardware]`` table, overridden by ``hardware``:
    ``servo_port``, ``sensor_port``, ``sensor_protocol``, ...), its ``joint_model`` and ``calibration``
    (files made by ``tdcr train-joint-model`` / ``tdcr calibrate``); ``on_event`` is told the robot's
    events (faults, watchdog stops, the prompt to hang the load).
    ``model``: the MPC's identified model (an IdentifiedModel or its file, ``tdcr identify``); default: the
    simulated robot's, identified from its excitation through the fused observer (on hardware: required).
    """
    from tdcr.plants.factory import PLANT_KINDS

    if plant not in PLANT_KINDS:
        raise ValueError(f"height hold: expected plant one of {', '.join(PLANT_KINDS)}, got {plant!r}")
    seed = check_seed(seed)
    robot = check_seed(robot, "robot")
    if controller != "mpc" and model is not None:
        raise ValueError(f"height hold: expected a model only for the MPC (it plans with it), got one for {controller!r}")
    tendon = check_int(tendon, "tendon", 0, 3)
    n_modules = check_int(n_modules, "n_modules", 1, 64)
    protocol = HeightHoldProtocol(target_m=target_m, seconds=seconds, load_at_s=load_at_s, load_kg=load_kg,
                                  load_ramp_s=load_ramp_s)
    if plant == "hardware" and env is None:
        env = hardware_env(config or RobotConfig(n_modules=n_modules), tendon=tendon, target_m=target_m,
                           joint_model=joint_model, calibration=calibration, hardware=hardware, on_event=on_event,
                           controller=controller, model=model)
    import gymnasium as gym

    from tdcr.ctrl.identify import IdentifiedModel
    from tdcr.experiments.sim_robot import height_hold_env, sim_identified_model, true_tip_height

    if env is None:
        env = height_hold_env(robot, n_modules=n_modules, tendon=tendon, target_height_m=target_m)
    config = env.config
    height_map = None
    if controller == "mpc":
        if model is None:  # (on hardware, hardware_env refused this already)
            model = sim_identified_model(config, robot=env.robot, tendon=tendon)
        elif not isinstance(model, IdentifiedModel):
            model = IdentifiedModel.load(model, config.n_modules)
        if model.tendon != tendon:
            raise ValueError(f"height hold: expected a model identified on tendon {tendon}, got one of tendon {model.tendon}")
        height_map = model.height_map
    # the simulated plant waits for the policy: an MPC solve that overruns its budget is kept (and counted),
    # so that a seeded run does not depend on the machine's load (docs/control.md)
    policy = make_controller(controller, config, tendon, target_m, gains, height_map=height_map,
                             deadline="wall" if plant == "hardware" else "count")
    out_path = output_file(out, "out", suffix=".mcap") if out is not None else None
    png = plot_path(out_path) if plot and out_path is not None else None
    writer = None
    truths: list = []          # the simulator's truth, filmed afterwards by the simulated Motive

    def sink(record) -> None:
        if isinstance(record, GroundTruth):
            truths.append(record)
        if writer is not None:
            writer.write(record)

    if out_path is not None:
        writer = RecordingWriter(out_path, {"experiment": "height-hold", "controller": controller, "seed": seed,
                                            "robot_toml": config.to_toml(), "source": plant,
                                            "target_height_m": target_m, "load_at_s": load_at_s},
                                 flush_every_s=LIVE_FLUSH_S if plant == "hardware" else None)
    env.record_sink = sink
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(seconds, 1), unit="s", desc=f"height hold ({controller})", leave=False)
    envs = gym.vector.SyncVectorEnv([lambda: env], autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    ended = "completed"
    try:
        (trace,) = run_height_hold(envs, [policy], protocol, seed=seed, tendon=tendon, scored_height=true_tip_height,
                                   progress=(lambda t: bar.update(round(t, 1) - bar.n)) if bar else None)
        if trace.terminated and str(trace.terminated_because).startswith("plant fault"):
            ended = trace.terminated_because  # the recording says the robot stopped the trial, and why
    except BaseException as err:
        ended = ended_by(err, writer)
        raise
    finally:
        if bar is not None:
            bar.close()
        env.record_sink = None
        if plant == "hardware":
            env.close()  # zero, torque off, ports closed: before anything else can go wrong
        if writer is not None:
            writer.close(ended, robot_log(env.plant) if plant == "hardware" else None)
            if ended != "completed" and not ended.startswith("plant fault") and png is not None:
                png.unlink(missing_ok=True)  # the figure of the recording this run replaced
    if trace.rejected:
        raise TrialRejected(f"height hold: expected the initial height within {1e3 * protocol.reject_above_m:.0f} mm "
                            f"of straight, got {1e3 * trace.initial_height_m:.1f} mm (trial rejected)")
    result = {
        "controller": controller, "plant": plant, "seed": seed, "n_modules": config.n_modules, "tendon": tendon,
        "target_mm": 1e3 * target_m, "load_at_s": load_at_s, "load_kg": load_kg,
        "initial_height_mm": round(1e3 * trace.initial_height_m, 3), "seconds": round(float(trace.t_s[-1]), 3),
        "terminated": trace.terminated, "terminated_because": trace.terminated_because,
        "estimated": height_hold_metrics(trace.t_s, trace.h_est_m, target_m, load_at_s),
        "true": (height_hold_metrics(trace.t_s, trace.h_scored_m, target_m, load_at_s)
                 if np.all(np.isfinite(trace.h_scored_m)) else None),
        "solver": getattr(policy, "stats", None),
    }
    if plant == "hardware":
        result["robot"] = robot_log(env.plant)
    result["mocap"] = None
    if truths and len(trace.t_s) >= 3:
        result["mocap"], h_mocap = _against_mocap(trace, truths, env, config, seed, target_m, load_at_s, out_path)
    else:
        h_mocap = None
    outputs = []
    if out_path is not None:
        outputs.append(str(out_path))
        if png is not None:
            from tdcr.experiments.plots import plot_height_hold

            outputs.append(str(plot_height_hold(png, trace.t_s, trace.h_est_m,
                                                trace.h_scored_m, trace.v_rad_s, target_m, load_at_s,
                                                title=f"height hold, {controller}", h_mocap_m=h_mocap)))
        if result["mocap"] is not None:
            outputs += result["mocap"].pop("files")
    result["outputs"] = outputs
    return result
