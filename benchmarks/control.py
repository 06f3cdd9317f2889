"""Control-loop costs: MPC solve times per step (closed loop on the simulated robot), env steps per second."""

from __future__ import annotations

import time

import numpy as np


def mpc_height_solve(quick: bool = False) -> list[dict]:
    """The height MPC closed around the 9-module simulated robot's fused estimate: solve time per step."""
    from tdcr.ctrl.mpc import HeightMPC
    from tdcr.experiments.sim_robot import height_hold_env, sim_identified_model

    env = height_hold_env(0, n_modules=9, target_height_m=0.040)
    obs, _ = env.reset(seed=0)
    mpc = HeightMPC(env.config, tendon=0, target_m=0.040, height_map=sim_identified_model(env.config).height_map)
    steps = 150 if quick else 600
    act_ms = []
    for k in range(steps):
        if k == steps // 2:
            obs["target_height_m"][:] = 0.060  # a second step, so that the constraints engage again
        t0 = time.perf_counter()
        action = mpc.act(obs)
        act_ms.append(1e3 * (time.perf_counter() - t0))
        target = obs["target_height_m"].copy()
        obs, *_ = env.step(action)
        obs["target_height_m"][:] = target
    t = np.array(list(mpc.solve_ms)[1:])  # the first solve builds qpOASES' workspace
    return [{"name": "mpc_height_solve_ms_median", "value": float(np.median(t)), "unit": f"ms per step, N = 9, {len(t)} steps"},
            {"name": "mpc_height_solve_ms_p99", "value": float(np.percentile(t, 99)), "unit": "ms per step, N = 9"},
            {"name": "mpc_height_step_ms_median", "value": float(np.median(act_ms[1:])),
             "unit": "ms per step, N = 9, the whole act(): linearizing the map and the solve"}]


def env_steps(quick: bool = False) -> list[dict]:
    """One HeightHold env (fused observer) stepping with a constant pull, steps per wall second."""
    import gymnasium as gym

    import tdcr.ctrl  # noqa: F401

    env = gym.make("tdcr/HeightHold-v0", target_height_m=0.040)
    env.reset(seed=0)
    action = np.array([0.5, 0, 0, 0], dtype=np.float32)
    n = 100 if quick else 400
    t0 = time.perf_counter()
    for _ in range(n):
        env.step(action)
    rate = n / (time.perf_counter() - t0)
    env.close()
    return [{"name": "env_steps_per_s", "value": rate, "unit": "env steps per wall s (one env, fused observer, N = 8)"}]


def vector_env_steps(quick: bool = False) -> list[dict]:
    """16 HeightHold envs in an AsyncVectorEnv (one process each; this machine has 2 cores)."""
    import gymnasium as gym

    import tdcr.ctrl  # noqa: F401

    n_envs = 16
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make("tdcr/HeightHold-v0") for _ in range(n_envs)])
    envs.reset(seed=list(range(n_envs)))
    action = np.tile(np.array([0.5, 0, 0, 0], dtype=np.float32), (n_envs, 1))
    n = 20 if quick else 100
    t0 = time.perf_counter()
    for _ in range(n):
        envs.step(action)
    rate = n * n_envs / (time.perf_counter() - t0)
    envs.close()
    return [{"name": "vector_env_steps_per_s", "value": rate,
             "unit": f"sub-env steps per wall s ({n_envs} envs, AsyncVectorEnv)"}]


def mpc_shape_solve(quick: bool = False) -> list[dict]:
    """The shape MPC closed around the 9-module simulated robot (ShapeHold targets): solve time per step."""
    import gymnasium as gym

    import tdcr.ctrl  # noqa: F401
    from tdcr.ctrl.mpc import ShapeMPC

    from tdcr.experiments.sim_robot import sim_identified_model

    env = gym.make("tdcr/ShapeHold-v0")
    mpc = ShapeMPC(env.unwrapped.config, bend_map=sim_identified_model(env.unwrapped.config).bend_map)
    times: list[float] = []
    steps: list[float] = []
    for episode in range(1 if quick else 3):
        obs, _ = env.reset(seed=episode)
        mpc.reset()
        for _ in range(100 if quick else 200):
            t0 = time.perf_counter()
            action = mpc.act(obs)
            steps.append(1e3 * (time.perf_counter() - t0))
            obs, *_ = env.step(action)
        times.extend(list(mpc.solve_ms)[1:])
    env.close()
    t, s = np.array(times), np.array(steps[1:])
    return [{"name": "mpc_shape_solve_ms_median", "value": float(np.median(t)), "unit": f"ms per step, N = 9, {len(t)} steps"},
            {"name": "mpc_shape_solve_ms_p99", "value": float(np.percentile(t, 99)), "unit": "ms per step, N = 9"},
            {"name": "mpc_shape_step_ms_median", "value": float(np.median(s)),
             "unit": "ms per step, N = 9, the whole act(): linearizing the model and the solve"}]
