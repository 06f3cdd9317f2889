"""The paper's closed-loop height hold (Demonstrations, Closed-Loop Height Hold) on the simulated robot.

Protocol: 8 modules; the env's reset (q^0 while hanging straight, then 2 s at
zero command whose median spool position is the reference); the trial is
rejected if the initial height exceeds straight by 5 mm; target 40 mm; a
500 g tip load attached at 24 s of control (hung on by hand: its weight is
taken over linearly in ``load_ramp_s``); ``seconds`` (>= 40) of control.
The controller sees only the fused estimate; the metrics
(:func:`experiments.step_response.height_hold_metrics`) are computed on both
the estimated and the true height. Writes the recording (MCAP) and a figure
like the paper's Fig. 6(b)(iii).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.recording import RecordingWriter
from experiments.step_response import height_hold_metrics
from plants.robot import RobotConfig

CONTROLLERS = ("pid", "mpc")
#: the paper: reject a trial whose initial height exceeds the straight configuration by 5 mm
REJECT_ABOVE_M = 0.005


class TrialRejected(RuntimeError):
    """The robot did not start straight enough for a trial (the paper's rejection rule)."""


def make_controller(name: str, config: RobotConfig, tendon: int, target_m: float, gains=None):
    """The policy ``name`` for this robot (``gains``: a PIDGains, or None for the defaults)."""
    if name not in CONTROLLERS:
        raise ValueError(f"height hold: expected a controller among {', '.join(CONTROLLERS)}, got {name!r}")
    if name == "pid":
        from ctrl.pid import HeightPID

        return HeightPID(gains, tendon=tendon, n_tendons=config.tendons.count, target_m=target_m)
    from ctrl.mpc import HeightMPC

    return HeightMPC(config, tendon=tendon, target_m=target_m)


def run(*, controller: str = "pid", plant: str = "sim", seconds: float = 40.0, target_m: float = 0.040,
        load_at_s: float | None = 24.0, load_kg: float = 0.5, load_ramp_s: float = 0.5, tendon: int = 0, n_modules: int = 8, seed: int = 0,
        robot_seed: int = 0, gains=None, out: str | Path | None = "runs/height-hold.mcap", plot: bool = True,
        progress: bool = False, env=None) -> dict:
    """Run one trial; return {"estimated": metrics, "true": metrics, ...} (units in the key names).

    ``env``: an existing TendonRobotEnv to reuse (the tuner's workers do); otherwise one is made.
    """
    if plant != "sim":
        raise ValueError(f"height hold: expected plant 'sim', got {plant!r} (the hardware plant is not built yet)")
    if not np.isfinite(seconds) or seconds < 40.0:
        raise ValueError(f"height hold: expected at least 40 s of control (the paper's protocol), got {seconds!r}")
    if load_at_s is not None and not 0 < load_at_s < seconds:
        raise ValueError(f"height hold: expected the load within the trial (0..{seconds} s), got {load_at_s!r}")
    from ctrl.env import TendonRobotEnv

    writer = None
    out_path = Path(out) if out is not None else None
    if env is None:
        env = TendonRobotEnv("height", n_modules=n_modules, target_height_m=target_m, robot_seed=robot_seed,
                             active_tendons=(tendon,))
    config = env.config
    if out_path is not None:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        writer = RecordingWriter(out_path, {"experiment": "height-hold", "controller": controller, "seed": seed,
                                            "robot_toml": config.to_toml(), "source": plant,
                                            "target_height_m": target_m, "load_at_s": load_at_s})
        env.record_sink = writer.write
    bar = None
    try:
        obs, info = env.reset(seed=seed, options={"target_height_m": target_m})
        h0_m = float(obs["tip_height_m"][0])
        if h0_m > REJECT_ABOVE_M:
            raise TrialRejected(f"height hold: expected the initial height within {1e3 * REJECT_ABOVE_M:.0f} mm of "
                                f"straight, got {1e3 * h0_m:.1f} mm (trial rejected)")
        policy = make_controller(controller, config, tendon, target_m, gains)
        policy.reset()
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=round(seconds, 1), unit="s", desc=f"height hold ({controller})", leave=False)
        rows = []
        t = 0.0
        while t < seconds:
            action = policy.act(obs)
            obs, _, terminated, _, info = env.step(action)
            t = float(obs["time_s"][0])
            if load_at_s is not None and t >= load_at_s and env.plant.tip_load_kg < load_kg:
                share = 1.0 if load_ramp_s <= 0 else min(1.0, (t - load_at_s) / load_ramp_s)
                env.plant.attach_tip_load(max(share * load_kg, 1e-3))
            rows.append((t, float(obs["tip_height_m"][0]), info.get("true_tip_height_m", np.nan),
                         float(action[tendon]), float(obs["spool_rad"][tendon])))
            if bar is not None:
                bar.update(round(t, 1) - bar.n)
            if terminated:
                break
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
            env.record_sink = None
    data = np.array(rows)
    t_s, h_est, h_true, v, spool = data.T
    result = {
        "controller": controller, "plant": plant, "seed": seed, "n_modules": config.n_modules, "tendon": tendon,
        "target_mm": 1e3 * target_m, "load_at_s": load_at_s, "load_kg": load_kg,
        "initial_height_mm": round(1e3 * h0_m, 3), "seconds": round(float(t_s[-1]), 3),
        "terminated": bool(terminated), "terminated_because": info.get("terminated_because"),
        "estimated": height_hold_metrics(t_s, h_est, target_m, load_at_s),
        "true": height_hold_metrics(t_s, h_true, target_m, load_at_s) if np.all(np.isfinite(h_true)) else None,
        "solver": getattr(policy, "stats", None),
    }
    outputs = []
    if out_path is not None:
        outputs.append(str(out_path))
        if plot:
            from experiments.plots import plot_height_hold

            outputs.append(str(plot_height_hold(out_path.with_suffix(".png"), t_s, h_est, h_true, v, target_m,
                                                load_at_s, title=f"height hold, {controller}")))
    result["outputs"] = outputs
    return result
