"""Observer cost per attitude frame: the quaternion chain and the fused observer (median of frame updates)."""

from __future__ import annotations

import statistics
import time

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.estimation.quaternion import QuaternionObserver
from tdcr.plants.measurements import AttitudeFrame


def _frames(n_boards: int, count: int, seed: int = 0) -> list[AttitudeFrame]:
    rng = np.random.default_rng(seed)
    base = Rotation.random(n_boards, random_state=seed)
    out = []
    for k in range(count):
        q = (Rotation.from_rotvec(rng.normal(0, 0.05, (n_boards, 3))) * base).as_quat()
        z = np.zeros((n_boards, 3))
        out.append(AttitudeFrame(0.06 * k, np.full(n_boards, 0.06 * k), q, z, z, z))
    return out


def _update_us(n_modules: int, frames: int, model=None) -> float:
    q0 = _frames(n_modules + 1, 1)[0].quat_xyzw
    if model is None:
        obs = QuaternionObserver(n_modules + 1, 0.029, q0_xyzw=q0)
    else:
        from tdcr.estimation.fused import FusedObserver

        obs = FusedObserver(n_modules + 1, 0.029, model)
        obs.chain = QuaternionObserver(n_modules + 1, 0.029, q0_xyzw=q0)
    stream = _frames(n_modules + 1, frames, seed=1)
    times = []
    for f in stream:
        t0 = time.perf_counter()
        obs.update(f)
        times.append(time.perf_counter() - t0)
    return 1e6 * statistics.median(times)


def quaternion_update(quick: bool = False) -> list[dict]:
    frames = 100 if quick else 400
    return [{"name": f"quaternion_update_us_n{n}", "value": _update_us(n, frames),
             "unit": "us per attitude frame, median (quaternion variant)"} for n in (9, 100, 1000)]


def fused_update(quick: bool = False) -> list[dict]:
    """Needs torch (a small joint model is trained first, ~2 s)."""
    from tdcr.estimation.joint_data import JointDataset
    from tdcr.estimation.training import train_joint_model
    from tdcr.plants.robot import RobotConfig
    from tdcr.plants.sim.training_rig import collect

    data = JointDataset.from_rig(collect(RobotConfig(), 1500, 2, seed=0))
    model, _ = train_joint_model(data, holdout_sessions=[1], epochs=10)
    frames = 100 if quick else 400
    return [{"name": f"observer_update_us_n{n}", "value": _update_us(n, frames, model),
             "unit": "us per attitude frame, median (fused observer)"} for n in (9, 100, 1000)]
