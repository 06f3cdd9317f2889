"""Offline gain tuning: an optuna study over PID gains (or MPC weights) on many simulated robots at once.

Each trial runs the height-hold protocol (``ctrl/protocol.py``) on a vector of
robots from an env factory (``tdcr tune``: simulated robots, each with its own manufacturing spread),
and scores the heights its scorer reports (:func:`height_hold_cost`; ``tdcr tune``: the simulated robots'
true heights, passed in from experiments/), or the estimated heights without one. The study lives in a
local SQLite file by default (``runs/tune/NAME.db``); ``storage`` may instead be
a database URL (``postgresql://user@host/db``), so that workers on many
machines add trials to one study: start ``tdcr tune --storage URL --study NAME``
on each.

A worker that dies (SIGKILL, a lost machine) leaves its trial RUNNING. Every
database storage runs optuna's heartbeat: a worker beats every ``heartbeat_s``
while its trial runs, and the next worker to start a trial fails any trial
silent for three beats and queues it again with the same parameters (up to
``MAX_RETRIES`` times). A study kept in an older journal file (``NAME.journal``)
is still opened, without a heartbeat (optuna's journal storage has none).
"""

from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path

import numpy as np

from tdcr.ctrl.protocol import HeightHoldProtocol, Trace, run_height_hold
from tdcr.plants.checks import check_int, check_seed
from tdcr.plants.files import output_dir
from tdcr.ctrl.step_response import height_hold_metrics

CONTROLLERS = ("pid", "mpc")
#: heartbeat period of a running trial (s); a trial silent for GRACE_BEATS beats is failed and retried
HEARTBEAT_S = 10
GRACE_BEATS = 3
MAX_RETRIES = 3
#: the cost of a robot whose trial was rejected, terminated early, or never settled / recovered
FAILED_COST = 200.0


def height_hold_cost(trace: Trace, protocol: HeightHoldProtocol, *, on: str = "scored") -> float:
    """settling time + recovery time (s) + overshoot / 5 % + |steady-state error| / 1 mm, on the trace's scored
    height (``on="scored"``) or its estimated one (``on="estimated"``).

    A time that never comes (not settled, not recovered) counts as the whole trial; a rejected or terminated
    trial, or one without the height asked for, costs FAILED_COST.
    """
    if on not in ("scored", "estimated"):
        raise ValueError(f"tune: expected the cost on the 'scored' or the 'estimated' height, got {on!r}")
    h = trace.h_scored_m if on == "scored" else trace.h_est_m
    if trace.rejected or trace.terminated or len(trace.t_s) < 3 or not np.all(np.isfinite(h)):
        return FAILED_COST
    m = height_hold_metrics(trace.t_s, h, protocol.target_m, protocol.load_at_s)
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


def make_robots(n_robots: int, make_env, *, asynchronous: bool = True):
    """A vector of height-hold envs, robot k from ``make_env(k)`` (a picklable callable: each runs in its process)."""
    import functools

    import gymnasium as gym

    fns = [functools.partial(make_env, k) for k in range(n_robots)]
    cls = gym.vector.AsyncVectorEnv if asynchronous and n_robots > 1 else gym.vector.SyncVectorEnv
    return cls(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)


#: a study's name becomes a file name: letters, digits, "_", "-", "." (not first)
STUDY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")


def _driver_url(url: str) -> str:
    """A postgresql:// URL with the PostgreSQL driver that is installed (psycopg 3, else psycopg2) named."""
    if not url.startswith("postgresql://"):
        return url
    for module, dialect in (("psycopg", "psycopg"), ("psycopg2", "psycopg2")):
        try:
            __import__(module)
        except ImportError:
            continue
        return f"postgresql+{dialect}://" + url[len("postgresql://"):]
    raise ValueError("tune: expected a PostgreSQL driver for a postgresql:// storage, got none installed "
                     "(pip install -e '.[db]')")


def study_storage(study: str, storage: str | None, *, out_dir: str | Path = "runs/tune", heartbeat_s: int = HEARTBEAT_S):
    """(optuna storage, where): a database URL, else the local SQLite file (or an older journal, which has no
    heartbeat)."""
    from optuna.exceptions import ExperimentalWarning
    from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback

    if not isinstance(study, str) or not STUDY_NAME.fullmatch(study):
        raise ValueError(f"tune: study: expected a name of letters, digits, '_', '-' and '.' (not first), got {study!r}")
    if storage is None:
        out = output_dir(out_dir, "out")
        journal = out / f"{study}.journal"
        if journal.exists():  # a study begun before the heartbeat: keep it where it is
            from optuna.storages import JournalStorage
            from optuna.storages.journal import JournalFileBackend

            with open(journal, "rb") as f:  # each line one JSON log entry; refused before optuna appends to it
                for k, line in enumerate(f, start=1):
                    try:
                        json.loads(line)
                    except ValueError:
                        raise ValueError(f"tune: expected an optuna journal in {journal}, got line {k} that is not "
                                         "a JSON log entry (it is left as it is)") from None
            return JournalStorage(JournalFileBackend(str(journal))), str(journal)
        path = out / f"{study}.db"
        storage, where = f"sqlite:///{path.resolve()}", str(path)
    elif "://" not in storage:
        raise ValueError(f"tune: expected a database URL such as postgresql://user@host/db, got {storage!r}")
    else:
        where = storage.split("@")[-1]
    if isinstance(heartbeat_s, bool) or not isinstance(heartbeat_s, int) or heartbeat_s < 1:
        raise ValueError(f"tune: expected a heartbeat period of at least 1 s (an integer), got {heartbeat_s!r}")
    try:
        with warnings.catch_warnings():  # optuna marks its heartbeat experimental; it is what we rely on
            warnings.simplefilter("ignore", ExperimentalWarning)
            rdb = RDBStorage(_driver_url(storage), heartbeat_interval=heartbeat_s,
                             grace_period=GRACE_BEATS * heartbeat_s,
                             heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=MAX_RETRIES))
    except ValueError:
        raise
    except Exception as err:  # the database's own errors (unreachable, no such folder, bad URL, no driver)
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise ValueError(f"tune: expected a study storage that can be opened, got {where}: "
                         f"{type(err).__name__}: {first}") from None
    return rdb, where


def open_study(study: str, storage: str | None, *, out_dir: str | Path = "runs/tune", seed: int = 0,
               heartbeat_s: int = HEARTBEAT_S, controller: str | None = None, seconds: float | None = None):
    """The study ``study`` in ``storage`` (:func:`study_storage`), created if new; and where it lives.

    A study is for one controller and one trial length (its user attributes, set when it is made): a worker
    asking for another is refused rather than mixing their scores.
    """
    import optuna

    backend, where = study_storage(study, storage, out_dir=out_dir, heartbeat_s=heartbeat_s)
    try:
        opened = optuna.create_study(study_name=study, storage=backend, direction="minimize", load_if_exists=True)
    except ValueError as err:  # e.g. a journal file that is not one
        raise ValueError(f"tune: expected a readable study in {where}, got {type(err).__name__}: {err}") from None
    trials = opened.get_trials(deepcopy=False)
    # workers explore differently, and a study resumed in the same process does not re-propose its first trials
    opened.sampler = optuna.samplers.TPESampler(seed=(seed + os.getpid() + 7919 * len(trials)) % 2**32)
    inferred = {"controller": next((c for c, name in (("pid", "kp"), ("mpc", "q_mm")) if any(name in t.params
                                                                                          for t in trials)), None)}
    for key, want in (("controller", controller), ("seconds", seconds)):
        if want is None:
            continue
        have = opened.user_attrs.get(key, inferred.get(key))  # a study made before the attributes: its trials
        if have is not None and have != want:
            raise ValueError(f"tune: study {study!r} ({where}) holds trials of {key} {have!r}, got {want!r}: "
                             "give this run another --study")
        if key not in opened.user_attrs:
            opened.set_user_attr(key, want)
    return opened, where


def tune(*, study: str = "height-hold-pid", storage: str | None = None, trials: int = 20, robots: int = 2,
         controller: str = "pid", seed: int = 0, out_dir: str | Path = "runs/tune", progress: bool = True,
         seconds: float = 40.0, heartbeat_s: int = HEARTBEAT_S, make_env=None, height_map_of=None,
         scored_height=None) -> dict:
    """Run ``trials`` trials of the study in this process; return the study's best so far and this worker's count.

    ``make_env(k)``: robot k's height-hold env (a picklable callable; tendon 0 active); ``height_map_of(config, k)``:
    robot k's identified height map, for the MPC; ``scored_height(info, i)``: the height a trial is scored on
    (:func:`~tdcr.ctrl.protocol.run_height_hold`; None: the estimate, all a robot without a reference has).
    ``tdcr tune`` passes the simulated robots' (``tdcr.experiments.sim_robot``), scored on their true heights.
    """
    if make_env is None or (controller == "mpc" and height_map_of is None):
        raise ValueError("tune: expected the robots' env factory (and, for the MPC, their identified height maps), "
                         "got none (tdcr tune passes the simulated robots')")
    if controller not in CONTROLLERS:
        raise ValueError(f"tune: expected a controller among {', '.join(CONTROLLERS)}, got {controller!r}")
    check_int(trials, "trials", 1, 100_000)
    check_int(robots, "robots", 1, 256)
    seed = check_seed(seed)
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    protocol = HeightHoldProtocol(seconds=seconds)
    opened, where = open_study(study, storage, out_dir=out_dir, seed=seed, heartbeat_s=heartbeat_s,
                               controller=controller, seconds=float(seconds))
    envs = make_robots(robots, make_env)
    configs = envs.get_attr("config")
    maps = [height_map_of(c, k) for k, c in enumerate(configs)] if controller == "mpc" else None

    def objective(trial) -> float:
        trial.set_user_attr("worker_pid", os.getpid())  # at the start: a killed worker's trial names it
        params = suggest(trial, controller)
        if controller == "pid":
            from tdcr.ctrl.pid import HeightPID

            policies = [HeightPID(params, tendon=0, n_tendons=c.tendons.count, target_m=protocol.target_m)
                        for c in configs]
        else:
            from tdcr.ctrl.mpc import HeightMPC

            policies = [HeightMPC(c, tendon=0, target_m=protocol.target_m, height_map=maps[k], deadline="count",
                                  **params) for k, c in enumerate(configs)]
        traces = run_height_hold(envs, policies, protocol, seed=[seed + 1000 * trial.number + k for k in range(robots)],
                                 scored_height=scored_height)
        costs = [height_hold_cost(tr, protocol, on="scored" if scored_height is not None else "estimated")
                 for tr in traces]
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
