"""Memory over long runs: RSS growth over 30 simulated minutes of the env loop, and over a 30-minute replay.

Both loops must run in constant memory (nothing kept per frame): the figure is the resident set's growth
from the end of a warm-up to the end, in MB. The warm-up is the first quarter of the run (of its env time;
of the replay's wall time, i.e. half of its first pass): imports, compiled kernels, allocator pools and the
fused observer's initialization-window fit (at 45 s of the recording, ~60 MB of scipy and its workspace)
come before it. Read from /proc/self/statm (Linux).
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

WARMUP_SHARE = 0.25


def rss_mb() -> float:
    """This process's resident set size now, MB (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _env_loop_growth_mb(seconds: float) -> tuple[float, int]:
    """A PID height hold on the 8-module simulated robot through the fused observer for ``seconds`` of env time."""
    from tdcr.ctrl.pid import HeightPID
    from tdcr.experiments.sim_robot import height_hold_env

    env = height_hold_env(0, n_modules=8, target_height_m=0.040)
    obs, _ = env.reset(seed=0)
    pid = HeightPID(tendon=0)
    pid.reset()
    base, steps = None, 0
    while obs["time_s"][0] < seconds:
        obs, *_ = env.step(pid.act(obs))
        steps += 1
        if base is None and obs["time_s"][0] >= WARMUP_SHARE * seconds:
            base = rss_mb()
    return rss_mb() - base, steps


def _replay_growth_mb(seconds: float) -> tuple[float, float]:
    """A simulated static hold of ``seconds`` replayed through the fused observer (two streaming passes)."""
    from tdcr.experiments import replay
    from tdcr.experiments.sim_robot import sim_joint_model
    from tdcr.experiments.recording import RecordingWriter
    from tdcr.plants.robot import RobotConfig
    from tdcr.plants.sim import scenarios

    config = RobotConfig()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "hold.mcap"
        model_path = Path(tmp) / "joint_model.npz"
        sim_joint_model(config).save(model_path)
        sc = scenarios.build("hold", config, 0)
        with RecordingWriter(path, {"robot_toml": config.to_toml(), "source": "sim"}) as writer:
            for frame in sc.frames(sc.make_plant(config, 0), seconds):
                writer.write_all(frame)
        samples: list[tuple[float, float]] = []
        done = threading.Event()

        def sample():
            while not done.is_set():
                samples.append((time.perf_counter(), rss_mb()))
                done.wait(0.2)

        sampler = threading.Thread(target=sample, daemon=True)
        t0 = time.perf_counter()
        sampler.start()
        replay.run(recording=path, observer="fused", joint_model=model_path)
        done.set()
        sampler.join()
        wall = time.perf_counter() - t0
        samples.append((time.perf_counter(), rss_mb()))
    warm = next(r for t, r in samples if t - t0 >= WARMUP_SHARE * wall)
    return samples[-1][1] - warm, wall


def long_run_rss(quick: bool = False) -> list[dict]:
    """RSS growth of the env loop and of a replay over 30 simulated minutes (5 with --quick)."""
    seconds = 300.0 if quick else 1800.0
    env_mb, steps = _env_loop_growth_mb(seconds)
    replay_mb, wall = _replay_growth_mb(seconds)
    return [{"name": "long_run_rss_growth_mb_env", "value": env_mb,
             "unit": f"MB of RSS growth after a {WARMUP_SHARE:.0%} warm-up, env loop (PID, fused observer, N = 8), "
                     f"{seconds / 60:.0f} simulated min, {steps} steps"},
            {"name": "long_run_rss_growth_mb_replay", "value": replay_mb,
             "unit": f"MB of RSS growth after a {WARMUP_SHARE:.0%} warm-up, tdcr replay --observer fused of a "
                     f"{seconds / 60:.0f} min static hold (two streaming passes, {wall:.0f} s)"}]
