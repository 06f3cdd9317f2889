"""The paper's height-hold protocol, run on one env or on a vector of envs (one policy per env).

Each env's reset does the trial start (q^0 while straight, 2 s at zero
command, the spool reference); a robot whose initial height exceeds straight
by ``reject_above_m`` is rejected; then ``seconds`` of control toward
``target_m`` with a tip load hung on at ``load_at_s`` (its weight taken over
in ``load_ramp_s``, as by hand). Used by the height-hold experiment (one env)
and by the gain tuner (many simulated robots at once).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HeightHoldProtocol:
    target_m: float = 0.040
    seconds: float = 40.0
    load_at_s: float | None = 24.0
    load_kg: float = 0.5
    load_ramp_s: float = 0.5
    reject_above_m: float = 0.005

    def __post_init__(self) -> None:
        if not np.isfinite(self.seconds) or self.seconds < 40.0:
            raise ValueError(f"height hold: expected at least 40 s of control (the paper's protocol), got {self.seconds!r}")
        if self.load_at_s is not None and not 0 < self.load_at_s < self.seconds:
            raise ValueError(f"height hold: expected the load within the trial (0..{self.seconds} s), got {self.load_at_s!r}")
        if not 0 < self.target_m < 0.5:
            raise ValueError(f"height hold: expected a target height in (0, 0.5) m, got {self.target_m!r}")
        if not (np.isfinite(self.load_kg) and np.isfinite(self.load_ramp_s)) or self.load_kg < 0 or self.load_ramp_s < 0:
            raise ValueError(f"height hold: expected a load >= 0 kg and a ramp >= 0 s, got {self.load_kg} and {self.load_ramp_s}")
        if not np.isfinite(self.reject_above_m) or self.reject_above_m <= 0:
            raise ValueError(f"height hold: expected a rejection limit > 0 m, got {self.reject_above_m!r}")


@dataclass
class Trace:
    """One env's trial: per control step, time (s), the estimated height and the height its scorer reports (m;
    NaN without one), command and spool (rad/s, rad)."""

    t_s: np.ndarray
    h_est_m: np.ndarray
    h_scored_m: np.ndarray
    v_rad_s: np.ndarray
    spool_rad: np.ndarray
    initial_height_m: float
    rejected: bool
    terminated: bool
    terminated_because: str | None


def _load_share(protocol: HeightHoldProtocol, t_s: float) -> float:
    if protocol.load_at_s is None or t_s < protocol.load_at_s:
        return 0.0
    return 1.0 if protocol.load_ramp_s <= 0 else min(1.0, (t_s - protocol.load_at_s) / protocol.load_ramp_s)


def run_height_hold(envs, policies: list, protocol: HeightHoldProtocol, *, seed: int | list[int] = 0,
                    tendon: int = 0, progress=None, scored_height=None) -> list[Trace]:
    """Run the protocol on a gymnasium vector env (SyncVectorEnv / AsyncVectorEnv of TendonRobotEnv).

    ``scored_height(info, i)``: the height env i is judged by after a step, from the step's info (the scoring
    code's, in experiments/: on the simulated plant its true height); None: not scored (NaN in the trace).
    The controller and this module see only the estimate.

    ``progress``: called with the control time after each step (e.g. a progress bar's update).
    An env that terminates keeps its trace up to there (the vector env's autoreset is ignored).
    """
    n = envs.num_envs
    if len(policies) != n:
        raise ValueError(f"height hold: expected one policy per env ({n}), got {len(policies)}")
    obs, _ = envs.reset(seed=seed, options={"target_height_m": protocol.target_m})
    h0 = obs["tip_height_m"][:, 0].astype(float)
    rejected = h0 > protocol.reject_above_m
    for p in policies:
        p.reset()
    rows: list[list[tuple]] = [[] for _ in range(n)]
    done = rejected.copy()
    why: list[str | None] = ["initial height over the rejection limit" if r else None for r in rejected]
    share_sent = 0.0
    t = 0.0
    while t < protocol.seconds and not np.all(done):
        actions = np.stack([policies[i].act({k: v[i] for k, v in obs.items()}) if not done[i]
                            else np.zeros(envs.single_action_space.shape, dtype=np.float32) for i in range(n)])
        obs, _, terminated, _, info = envs.step(actions)
        t = float(np.max(obs["time_s"][:, 0]))
        share = _load_share(protocol, t)
        if share > share_sent:
            envs.call("set_tip_load", max(share * protocol.load_kg, 1e-3))
            share_sent = share
        for i in range(n):
            if done[i]:
                continue
            scored = scored_height(info, i) if scored_height is not None else np.nan
            rows[i].append((float(obs["time_s"][i, 0]), float(obs["tip_height_m"][i, 0]), float(scored),
                            float(actions[i, tendon]), float(obs["spool_rad"][i, tendon])))
            if terminated[i]:
                done[i] = True
                why[i] = info["terminated_because"][i] if "terminated_because" in info else "terminated"
        if progress is not None:
            progress(t)
    traces = []
    for i in range(n):
        data = np.array(rows[i]) if rows[i] else np.zeros((0, 5))
        traces.append(Trace(*data.T, initial_height_m=float(h0[i]), rejected=bool(rejected[i]),
                            terminated=why[i] is not None and not rejected[i], terminated_because=why[i]))
    return traces
