"""The simulated robot's files, made the way a real robot's are: from recordings of its sessions.

The env, the height hold, the tuner and the evaluation need a joint model, a calibration and (for
the MPC) an identified model. On the real robot those come from the rig, ``tdcr calibrate`` and
``tdcr identify``; here they come from the same functions run on simulated sessions, never from
the simulator's own parameters:

* :func:`sim_joint_model`: trained on the simulated rig (three sessions, one held out);
* :func:`sim_calibration`: simulated robot ``robot`` records an iron session, an initialization window
  and a loaded session (ordinary recordings, kept in the cache folder), then ``tdcr calibrate``'s
  function reads them;
* :func:`sim_identified_model`: the excitation of ``ctrl/identify.py`` runs on that robot through the
  fused observer with that calibration, and the model is identified from its records;
* :func:`truth_identified_model`: the same excitation identified from ground truth. Only for
  scoring what identifying from the estimate costs (docs/control.md); no controller uses it by default.

Each is cached under ``$TDCR_CACHE_DIR``, keyed by everything it was made from, so only the first use
pays. :func:`make_env` is the entry point of the registered ``tdcr/HeightHold-v0`` and
``tdcr/ShapeHold-v0``: it fills in whichever of these files were not given.
"""

from __future__ import annotations

import hashlib

import numpy as np

from tdcr.ctrl.identify import IdentifiedModel, excitation_data, identify, run_excitation
from tdcr.estimation.calibration import RobotCalibration
from tdcr.estimation.joint_model import JointModel, joint_geometry, load_joint_model
from tdcr.plants.files import cached_file
from tdcr.plants.robot import RobotConfig

#: the calibration sessions' lengths (s) and seeds (per robot: the hand's path and the power-up)
IRON_SESSION_S = 90.0
WINDOW_S = 46.0
LOADED_S = 48.0
#: bump when the sessions or their processing change, so that cached files are remade
SESSIONS_VERSION = 4
#: bump when the calibration's fit changes (the sessions stay), so that calibrations and what was identified
#: with them are remade (2: A_i's prior 10 deg where the heading offsets are known)
CALIBRATION_VERSION = 2


def _weights_digest(model: JointModel) -> str:
    return hashlib.sha256(b"".join(np.ascontiguousarray(w).tobytes() for w in model.weights)).hexdigest()[:16]


def sim_joint_model(config: RobotConfig, *, poses: int = 6000, epochs: int = 60, seed: int = 0,
                    use_cache: bool = True) -> JointModel:
    """A joint model trained on the simulated rig of this robot (3 sessions, one held out)."""
    path = cached_file("joint_model", config.robot_key(), poses, epochs, seed, 3)  # 3: every rig session spans the cap
    if use_cache and path.exists():
        return JointModel.load(path)
    try:
        from tdcr.estimation.training import train_joint_model
    except ImportError as err:  # pragma: no cover - depends on the install
        raise RuntimeError("the fused observer needs a joint model: install the 'train' extra "
                           "(pip install -e '.[train]') or pass a trained artifact (tdcr train-joint-model)") from err
    from tdcr.estimation.joint_data import JointDataset
    from tdcr.plants.sim.training_rig import collect

    data = JointDataset.from_rig(collect(config, poses, 3, seed))
    model, _ = train_joint_model(data, holdout_sessions=[2], epochs=epochs, seed=seed)
    model.metadata["rig_geometry"] = joint_geometry(config)
    if use_cache:
        model.save(path)
    return model


def record_session(scenario: str, config: RobotConfig, robot: int, seconds: float, seed: int, path) -> None:
    """Simulate a calibration session of robot ``robot`` into a recording at ``path`` (no plot)."""
    from tdcr.experiments.simulate import run

    run(scenario=scenario, seconds=seconds, seed=seed, out=path, config=config, progress=False, plot=False,
        robot_seed=robot)


def session_recordings(config: RobotConfig, robot: int, *, use_cache: bool = True):
    """(iron session, initialization window, loaded session) recordings of simulated robot ``robot``, made once
    and cached."""
    key = (config.robot_key(), robot, IRON_SESSION_S, WINDOW_S, LOADED_S, SESSIONS_VERSION)
    paths = []
    for k, (scenario, seconds) in enumerate((("iron-session", IRON_SESSION_S), ("init-window", WINDOW_S),
                                             ("loaded-session", LOADED_S))):
        path = cached_file(scenario.replace("-", "_"), *key, suffix=".mcap")
        if not (use_cache and path.exists()):
            record_session(scenario, config, robot, seconds, 10_000 * (k + 1) + robot, path)
        paths.append(path)
    return tuple(paths)


def sim_calibration(config: RobotConfig, model: JointModel, *, robot: int, use_cache: bool = True) -> RobotCalibration:
    """Robot ``robot``'s calibration: ``tdcr calibrate``'s function on its simulated sessions."""
    path = cached_file("calibration", config.robot_key(), _weights_digest(model), robot, SESSIONS_VERSION,
                       CALIBRATION_VERSION)
    if use_cache and path.exists():
        return RobotCalibration.load(path, config.n_boards)
    from tdcr.experiments.calibrate import run

    iron, window, loaded = session_recordings(config, robot, use_cache=use_cache)
    result = run(iron=iron, window=window, joint_model=model, config=config, loaded=loaded)
    cal = result["_calibration"]
    if use_cache:
        cal.save(path)
    return cal


def _excitation_env(config: RobotConfig, model: JointModel, calibration, robot: int, tendon: int):
    from tdcr.ctrl.env import TendonRobotEnv

    return TendonRobotEnv("height", config=config, joint_model=model, calibration=calibration, robot=robot,
                          active_tendons=(tendon,), target_height_m=None)


def excitation_records(config: RobotConfig, model: JointModel, calibration, *, robot: int, tendon: int,
                       seed: int = 0) -> list:
    """Every record of the excitation run on simulated robot ``robot`` (its ground truth included)."""
    env = _excitation_env(config, model, calibration, robot, tendon)
    try:
        return run_excitation(env, tendon=tendon, seed=seed)
    finally:
        env.close()


def _model_path(kind: str, config: RobotConfig, model: JointModel, robot: int, tendon: int):
    return cached_file(kind, config.robot_key(), _weights_digest(model), robot, tendon, SESSIONS_VERSION, CALIBRATION_VERSION, 1)


def _identified_models(config: RobotConfig, robot: int, tendon: int, model: JointModel | None,
                       calibration: RobotCalibration | None, use_cache: bool) -> dict[str, IdentifiedModel]:
    """Both models of robot ``robot`` and ``tendon`` from one excitation (cached): "estimate" (through the fused
    observer) and "truth" (its ground truth, for scoring only)."""
    model = model or sim_joint_model(config)
    paths = {kind: _model_path(f"{name}_model", config, model, robot, tendon)
             for kind, name in (("estimate", "identified"), ("truth", "truth"))}
    if use_cache and all(p.exists() for p in paths.values()):
        return {kind: IdentifiedModel.load(p, config.n_modules) for kind, p in paths.items()}
    calibration = calibration or sim_calibration(config, model, robot=robot, use_cache=use_cache)
    from tdcr.estimation.fused import FusedObserver

    records = excitation_records(config, model, calibration, robot=robot, tendon=tendon)
    observers = {"estimate": FusedObserver.from_calibration(config.n_boards, config.pivot_spacing_m, model,
                                                            calibration, headings="shared"),
                 "truth": TruthObserver(config)}
    out = {}
    for kind, observer in observers.items():
        ident = identify(excitation_data(records, observer, tendon), config.pivot_spacing_m, tendon, source=kind)
        ident.metadata.update({"robot": robot, "plant": "sim"})
        if use_cache:
            ident.save(paths[kind])
        out[kind] = ident
    return out


def sim_identified_model(config: RobotConfig, *, robot: int = 0, tendon: int = 0, model: JointModel | None = None,
                         calibration: RobotCalibration | None = None, use_cache: bool = True) -> IdentifiedModel:
    """The MPC's model of robot ``robot`` and ``tendon``, identified from its excitation's records (the estimate)."""
    return _identified_models(config, robot, tendon, model, calibration, use_cache)["estimate"]


def truth_identified_model(config: RobotConfig, *, robot: int = 0, tendon: int = 0, model: JointModel | None = None,
                           use_cache: bool = True) -> IdentifiedModel:
    """The same excitation identified from ground truth (scoring only: what identifying from the estimate costs)."""
    return _identified_models(config, robot, tendon, model, None, use_cache)["truth"]


class TruthObserver:
    """Ground truth dressed as an observer, for scoring only: an estimate at every attitude frame from the
    latest truth record (the true joint directions, backbone and height)."""

    name = "truth"

    def __init__(self, config: RobotConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self._truth = None

    def update(self, record):
        from tdcr.estimation.estimate import Estimate
        from tdcr.plants.measurements import AttitudeFrame, GroundTruth

        if isinstance(record, GroundTruth):
            self._truth = record
            return None
        if not isinstance(record, AttitudeFrame) or self._truth is None:
            return None
        g, n = self._truth, self.config.n_modules
        return Estimate(record.t_s, g.backbone_W, g.joint_dir_W, g.tip_height_m(self.config.pivot_spacing_m),
                        np.zeros(n, dtype=np.int64), np.zeros((n, 3, 3)), np.zeros(n))


def sim_files(config: RobotConfig, robot: int, *, need_model: bool = False, tendon: int = 0) -> dict:
    """The env's files for simulated robot ``robot``: joint model, calibration and (if asked) identified model."""
    model = sim_joint_model(config)
    calibration = sim_calibration(config, model, robot=robot)
    out = {"joint_model": model, "calibration": calibration}
    if need_model:
        out["model"] = sim_identified_model(config, robot=robot, tendon=tendon, model=model, calibration=calibration)
    return out


def make_env(**kwargs):
    """The registered envs' entry point: a TendonRobotEnv with the simulated robot's files filled in.

    Files given (``joint_model``, ``calibration``, ``model``) are used as they are; a plant object or
    ``plant="hardware"`` gets no simulated files.
    """
    from tdcr.ctrl.env import TendonRobotEnv

    from pathlib import Path

    plant = kwargs.get("plant", "sim")
    observer = kwargs.get("observer", "fused")
    if isinstance(kwargs.get("joint_model"), (str, Path)):  # files given as paths: loaded here, as the env would
        kwargs["joint_model"] = load_joint_model(kwargs["joint_model"])
    if plant == "sim":
        config = kwargs.get("config") or RobotConfig(**({"n_modules": kwargs["n_modules"]} if kwargs.get("n_modules") else {}))
        robot = kwargs.get("robot", 0)
        needs_observer_files = isinstance(observer, str) and observer in ("fused", "magnetic")
        needs_model = kwargs.get("task") == "shape" and kwargs.get("shape_targets", "reachable") == "reachable"
        if needs_observer_files or needs_model:
            model = kwargs.get("joint_model") or sim_joint_model(config)
            if kwargs.get("calibration") is None:
                kwargs["calibration"] = sim_calibration(config, model, robot=robot)
            kwargs["joint_model"] = model
            if needs_model and kwargs.get("model") is None:
                kwargs["model"] = sim_identified_model(config, robot=robot, tendon=0, model=model,
                                                       calibration=kwargs["calibration"])
    return TendonRobotEnv(**kwargs)


def height_hold_env(robot: int, *, n_modules: int = 8, tendon: int = 0, **kwargs):
    """Simulated robot ``robot``'s height-hold env (the tuner's robots)."""
    return make_env(task="height", n_modules=n_modules, robot=robot, active_tendons=(tendon,), **kwargs)


def height_map_of(config: RobotConfig, robot: int, tendon: int = 0):
    """Simulated robot ``robot``'s identified height map (the MPC's model in the tuner)."""
    return sim_identified_model(config, robot=robot, tendon=tendon).height_map


def true_tip_height(info: dict, i: int) -> float:
    """Env i's true tip height from a vector env's step info: the simulated plant's scoring height, for the
    height-hold protocol and the tuner (``ctrl/protocol.run_height_hold``'s ``scored_height``). NaN where the
    plant reports no truth (a real robot)."""
    return float(info["true_tip_height_m"][i]) if "true_tip_height_m" in info else float("nan")
