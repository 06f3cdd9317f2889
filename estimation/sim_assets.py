"""The simulated robot's estimator assets, made once and cached: a rig-trained joint model and a calibration.

Anything that runs the fused observer on the simulated robot (the env, the
height-hold experiment, the tuner) needs both, as the real robot would. They
are cached under the package's cache folder (``$TDCR_CACHE_DIR``), keyed by
the robot's configuration and the parameters, so that only the first use pays
for them (training needs torch: the ``train`` extra).
"""

from __future__ import annotations

import hashlib

import numpy as np

from tdcr.estimation.calibration import RobotCalibration, fit_ellipsoid
from tdcr.estimation.joint_model import JointModel, joint_geometry
from tdcr.plants.files import cached_file
from tdcr.plants.robot import RobotConfig


def sim_joint_model(config: RobotConfig, *, poses: int = 6000, epochs: int = 60, seed: int = 0,
                    use_cache: bool = True) -> JointModel:
    """A joint model trained on the simulated rig of this robot (3 sessions, one held out)."""
    path = cached_file("joint_model", config.to_toml(), poses, epochs, seed, 1)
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


def sim_calibration(config: RobotConfig, model: JointModel, *, robot_seed: int, init_s: float = 45.0,
                    use_cache: bool = True) -> RobotCalibration:
    """The robot's calibration session in simulation: W_i from an iron session (each board turned in the
    Earth field), A_i from the initialization window of a 3d curl with all boards powered together."""
    weights = hashlib.sha256(b"".join(np.ascontiguousarray(w).tobytes() for w in model.weights)).hexdigest()[:16]
    path = cached_file("calibration", config.to_toml(), weights, robot_seed, init_s, 1)
    if use_cache and path.exists():
        return RobotCalibration.load(path, config.n_boards)
    from tdcr.estimation.fused import FusedObserver
    from tdcr.plants.sim import scenarios
    from tdcr.plants.sim.iron_rig import rotation_samples
    from tdcr.plants.sim.spread import sample_spread

    spread = sample_spread(config, np.random.default_rng(np.random.SeedSequence([robot_seed, 1])))
    rng = np.random.default_rng(robot_seed)
    fits = [fit_ellipsoid(rotation_samples(config, spread, b, 400, rng), config.sensors.earth_field_T)
            for b in range(config.n_boards)]
    iron = np.array([f.W for f in fits])
    sc = scenarios.build("3d-curl", config, 99 + robot_seed)
    plant = sc.make_plant(config, 99 + robot_seed, robot_seed=robot_seed)
    obs = FusedObserver(config.n_boards, config.pivot_spacing_m, model, iron=iron, init_s=init_s, headings="shared")
    for frame in sc.frames(plant, init_s + 1.5):  # the window counts from q^0 capture (0.5 s)
        for r in frame:
            obs.update(r)
    if obs.headings_found is None:  # pragma: no cover - the loop above outlasts the window
        raise RuntimeError("calibration: the session ended before the alignment fit")
    cal = RobotCalibration(iron, np.array([f.hard_iron_T for f in fits]), obs.align.copy(),
                           {"source": "sim", "robot_seed": robot_seed, "window_s": init_s,
                            "alignment_rms_deg": np.degrees(np.nan_to_num(obs.alignment_rms_rad)).round(2).tolist()})
    if use_cache:
        cal.save(path)
    return cal
