"""Offline gain tuning: an optuna study over PID gains (or MPC weights) on many simulated robots at once.

Each trial runs the height-hold protocol (``ctrl/protocol.py``) on a vector of
simulated robots, each with its own manufacturing spread (``robot_seed``),
and scores the true heights (:func:`height_hold_cost`). The study lives in a
local journal file by default; ``storage`` may instead be a database URL
(``postgresql://user@host/db``), so that workers on many machines add trials
to one study: start ``tdcr tune --storage URL --study NAME`` on each.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from tdcr.ctrl.protocol import HeightHoldProtocol, Trace, run_height_hold
from tdcr.ctrl.step_response import height_hold_metrics

CONTROLLERS = ("pid", "mpc")
#: the cost of a robot whose trial was rejected, terminated early, or never settled / recovered
FAILED_COST = 200.0


def height_hold_cost(trace: Trace, protocol: HeightHoldProtocol) -> float:
    """settling time + recovery time (s) + overshoot / 5 % + |steady-state error| / 1 mm, on the true height.

    A time that never comes (not settled, not recovered) counts as the whole trial; a
    rejected or terminated trial costs FAILED_COST.
    """
    if trace.rejected or trace.terminated or len(trace.t_s) < 3 or not np.all(np.isfinite(trace.h_true_m)):
        return FAILED_COST
    m = height_hold_metrics(trace.t_s, trace.h_true_m, protocol.target_m, protocol.load_at_s)
    settle = m["settling_time_s"] if m["settling_time_s"] is not None else protocol.seconds
    cost = settle + m["overshoot_pct"] / 5.0
    if protocol.load_at_s is not None:
        recover = m["recovery_time_s"] if m["recovery_time_s"] is not None else protocol.seconds
        cost += recover + abs(m["steady_state_error_mm"])
    return float(cost)


def suggest(trial, controller: str):
    """The search space: PID gains (log-uniform) or the MPC's tracking and smoothness weights."""
    if controller == "pid":
        from tdcr.ctrl.pid import PIDGains

        return PIDGains(kp=trial.suggest_float("kp", 20.0, 250.0, log=True),
                        ki=trial.suggest_float("ki", 2.0, 120.0, log=True),
                        kd=trial.suggest_float("kd", 0.5, 40.0, log=True))
    q_mm = trial.suggest_float("q_mm", 1.0, 20.0, log=True)
    return {"q": 1.0 / (1e-3 * q_mm) ** 2, "r_d": trial.suggest_float("r_d", 0.05, 10.0, log=True)}


def make_robots(n_robots: int, *, n_modules: int = 8, tendon: int = 0, asynchronous: bool = True):
    """A vector of HeightHold envs, one simulated robot each (robot_seed 0..n-1)."""
    import gymnasium as gym

    from tdcr.ctrl.env import TendonRobotEnv

    def factory(k: int):
        return lambda: TendonRobotEnv("height", n_modules=n_modules, robot_seed=k, active_tendons=(tendon,))

    fns = [factory(k) for k in range(n_robots)]
    cls = gym.vector.AsyncVectorEnv if asynchronous and n_robots > 1 else gym.vector.SyncVectorEnv
    return cls(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)


def open_study(study: str, storage: str | None, *, out_dir: str | Path = "runs/tune", seed: int = 0):
    """The study ``study`` in ``storage`` (a database URL), or in a local journal file; created if new."""
    import optuna

    if storage is None:
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        path = Path(out_dir) / f"{study}.journal"
        path.parent.mkdir(parents=True, exist_ok=True)
        backend = JournalStorage(JournalFileBackend(str(path)))
        where = str(path)
    else:
        if "://" not in storage:
            raise ValueError(f"tune: expected a database URL such as postgresql://user@host/db, got {storage!r}")
        backend, where = storage, storage.split("@")[-1]
    sampler = optuna.samplers.TPESampler(seed=seed + os.getpid())  # workers explore differently
    return optuna.create_study(study_name=study, storage=backend, direction="minimize", load_if_exists=True,
                               sampler=sampler), where


def tune(*, study: str = "height-hold-pid", storage: str | None = None, trials: int = 20, robots: int = 2,
         controller: str = "pid", seed: int = 0, out_dir: str | Path = "runs/tune", progress: bool = True,
         seconds: float = 40.0) -> dict:
    """Run ``trials`` trials of the study in this process; return the study's best so far and this worker's count."""
    if controller not in CONTROLLERS:
        raise ValueError(f"tune: expected a controller among {', '.join(CONTROLLERS)}, got {controller!r}")
    if trials < 1 or robots < 1:
        raise ValueError(f"tune: expected trials >= 1 and robots >= 1, got {trials} and {robots}")
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    protocol = HeightHoldProtocol(seconds=seconds)
    opened, where = open_study(study, storage, out_dir=out_dir, seed=seed)
    envs = make_robots(robots)
    configs = envs.get_attr("config")

    def objective(trial) -> float:
        params = suggest(trial, controller)
        if controller == "pid":
            from tdcr.ctrl.pid import HeightPID

            policies = [HeightPID(params, tendon=0, n_tendons=c.tendons.count, target_m=protocol.target_m)
                        for c in configs]
        else:
            from tdcr.ctrl.mpc import HeightMPC

            policies = [HeightMPC(c, tendon=0, target_m=protocol.target_m, robot_seed=k, **params)
                        for k, c in enumerate(configs)]
        traces = run_height_hold(envs, policies, protocol, seed=[seed + 1000 * trial.number + k for k in range(robots)])
        costs = [height_hold_cost(tr, protocol) for tr in traces]
        trial.set_user_attr("worker_pid", os.getpid())
        trial.set_user_attr("costs", costs)
        return float(np.mean(costs))

    try:
        opened.optimize(objective, n_trials=trials, show_progress_bar=progress)
    finally:
        envs.close()
    best = opened.best_trial
    return {"study": study, "storage": where, "controller": controller, "robots": robots,
            "trials_in_study": len(opened.trials), "trials_this_worker": trials,
            "best_value": round(best.value, 4), "best_params": {k: round(v, 4) for k, v in best.params.items()}}
