"""System identification from measurements (``tdcr identify``): the MPC's reduced models from an excitation.

The excitation runs on any plant through the env (:func:`run_excitation`), or was recorded before:
either way the models come from the records alone (:func:`identify`), through the same observer the
controller will use, never from ground truth:

1. **rest**: hanging still (the env's trial start: q^0 and the spool reference);
2. **ramp**: the chosen tendon wound at RAMP_RAD_S (slow enough to be quasi-static) until the estimated
   tip height reaches RAMP_TOP_M and the pull RAMP_TOP_RAD, or RAMP_MAX_S pass;
3. **return** to the reference at the same speed, and REST_S still;
4. **step**: a fast pull (STEP_RAD_S) to half the ramp's height, held STEP_HOLD_S.

From the ramp: the static map g(s) (estimated height against spool position from the reference) and
the bend map (each joint's estimated bend against the pull). From the step: the lag tau and the dead
time d of h_dot = (g(s(t - d)) - h) / tau, fitted to the estimated height (``ctrl/height_model.py``).
The phases are found in the records from the commanded goal velocity, so a recording made by
another program identifies the same way if it follows the protocol.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tdcr.ctrl.height_model import HeightMap
from tdcr.ctrl.shape_model import BendMap
from tdcr.estimation.chain import joint_bends_rad
from tdcr.plants.files import is_npz_artifact, read_npz_artifact, require_file, write_atomically
from tdcr.plants.measurements import AttitudeFrame, SpoolState

RAMP_RAD_S = 0.3
RAMP_TOP_M = 0.120
RAMP_TOP_RAD = 5.0
RAMP_MAX_S = 40.0
REST_S = 3.0
STEP_RAD_S = 2.5
STEP_HOLD_S = 2.0
#: the grids of the fitted lag and dead time, s
LAG_GRID_S = np.arange(0.02, 0.6, 0.01)
DEAD_TIME_GRID_S = np.arange(0.0, 0.31, 0.02)
#: the identified model file (docs/control.md)
MODEL_KIND = "identified_model"
MODEL_FORMAT_VERSION = 1


@dataclass(frozen=True)
class IdentifiedModel:
    """The MPC's reduced models of one robot and tendon, and where they came from ("estimate" or "truth")."""

    height_map: HeightMap
    bend_map: BendMap
    tendon: int
    metadata: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> Path:
        meta = {**self.metadata, "kind": MODEL_KIND, "format_version": MODEL_FORMAT_VERSION, "tendon": self.tendon,
                "lag_s": self.height_map.lag_s, "dead_time_s": self.height_map.dead_time_s,
                "pivot_spacing_m": self.bend_map.pivot_spacing_m}
        hm, bm = self.height_map, self.bend_map
        return write_atomically(path, lambda f: np.savez(f, spool_rad=hm.spool_rad, height_m=hm.height_m,
                                                         pull_rad=bm.pull_rad, bend_rad=bm.bend_rad,
                                                         metadata=np.array(json.dumps(meta))),
                                replaces=is_npz_artifact(MODEL_KIND))

    @classmethod
    def load(cls, path: str | Path, n_modules: int | None = None) -> "IdentifiedModel":
        path = require_file(path, "identified model", "an .npz file written by tdcr identify")
        meta, z = read_npz_artifact(path, "identified model", MODEL_KIND, MODEL_FORMAT_VERSION,
                                    ("spool_rad", "height_m", "pull_rad", "bend_rad"))
        try:
            hm = HeightMap(z["spool_rad"], z["height_m"], float(meta["lag_s"]), float(meta.get("dead_time_s", 0.0)))
            bm = BendMap(z["pull_rad"], z["bend_rad"], float(meta["pivot_spacing_m"]))
            model = cls(hm, bm, int(meta["tendon"]), meta)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"identified model: expected a valid model in {path}, got {err}") from None
        if n_modules is not None and bm.n_joints != n_modules:
            raise ValueError(f"identified model: expected one for this robot's {n_modules} modules, got one for "
                             f"{bm.n_joints} in {path}")
        return model


def excitation_command(phase: str, t_in_phase_s: float) -> float:
    """The tendon's goal velocity in each phase (rad/s)."""
    return {"rest": 0.0, "ramp": RAMP_RAD_S, "return": -RAMP_RAD_S, "still": 0.0, "step": STEP_RAD_S,
            "hold": 0.0}[phase]


def run_excitation(env, *, tendon: int, seed: int = 0, progress=None) -> list:
    """Run the excitation on ``env`` (a height-task TendonRobotEnv with ``tendon`` active); return every record.

    The env's own safety stays on: a termination ends the excitation early, and what was run is returned.
    """
    records: list = []
    sink = env.record_sink
    env.record_sink = records.append if sink is None else (lambda r: (records.append(r), sink(r)))
    try:
        obs, _ = env.reset(seed=seed)
        k = env.action_space.shape[0]

        def step(v: float) -> tuple[dict, bool]:
            a = np.zeros(k, dtype=np.float32)
            a[tendon] = v
            o, _, terminated, truncated, _ = env.step(a)
            if progress is not None:
                progress(float(o["time_s"][0]))
            return o, terminated or truncated

        t0 = float(obs["time_s"][0])
        done = False
        while not done:  # ramp
            obs, done = step(RAMP_RAD_S)
            s, h, t = float(obs["spool_rad"][tendon]), float(obs["tip_height_m"][0]), float(obs["time_s"][0]) - t0
            if (h >= RAMP_TOP_M and s >= RAMP_TOP_RAD) or t >= RAMP_MAX_S:
                break
        s_top = float(obs["spool_rad"][tendon])
        while not done and obs["spool_rad"][tendon] > 0.05:  # return
            obs, done = step(-RAMP_RAD_S)
        t1 = float(obs["time_s"][0])
        while not done and float(obs["time_s"][0]) - t1 < REST_S:
            obs, done = step(0.0)
        half = 0.5 * s_top
        while not done and obs["spool_rad"][tendon] < half:  # step
            obs, done = step(STEP_RAD_S)
        t2 = float(obs["time_s"][0])
        while not done and float(obs["time_s"][0]) - t2 < STEP_HOLD_S:
            obs, done = step(0.0)
    finally:
        env.record_sink = sink
    return records


@dataclass(frozen=True)
class ExcitationData:
    """Per estimate: time, spool position from the reference (rad), commanded goal velocity (rad/s), estimated tip
    height (m) and joint bends (rad)."""

    t_s: np.ndarray
    spool_rad: np.ndarray
    goal_rad_s: np.ndarray
    height_m: np.ndarray
    bends_rad: np.ndarray


def excitation_data(records, observer, tendon: int) -> ExcitationData:
    """The excitation's rows from its records, through ``observer`` (a fresh one: the estimates are its own)."""
    observer.reset()
    rows, spool, goal = [], None, 0.0
    for r in records:
        if isinstance(r, SpoolState):
            spool, goal = float(r.position_rad[tendon]), float(r.goal_velocity_rad_s[tendon])
        e = observer.update(r)
        if e is not None and spool is not None and isinstance(r, AttitudeFrame):
            rows.append((e.t_s, spool, goal, e.tip_height_m, *joint_bends_rad(e.directions_W)))
    if len(rows) < 20:
        raise ValueError(f"identify: expected an excitation recording with spool states and attitude frames, got "
                         f"{len(rows)} estimates")
    a = np.array(rows)
    still = np.flatnonzero(np.abs(a[:, 2]) > 1e-6)
    if len(still) == 0:
        raise ValueError("identify: expected the excitation's commands in the recording (goal velocities), got none "
                         f"on tendon {tendon}")
    reference = float(np.median(a[: max(1, still[0]), 1]))
    return ExcitationData(a[:, 0], a[:, 1] - reference, a[:, 2], a[:, 3], a[:, 4:])


def _phases(d: ExcitationData) -> tuple[np.ndarray, np.ndarray]:
    """Index masks of the ramp and of the step with its hold."""
    ramp = np.isclose(d.goal_rad_s, RAMP_RAD_S, atol=1e-3)
    fast = np.flatnonzero(np.isclose(d.goal_rad_s, STEP_RAD_S, atol=1e-2))
    if ramp.sum() < 10 or len(fast) == 0:
        raise ValueError(f"identify: expected the excitation's ramp ({RAMP_RAD_S} rad/s) and step ({STEP_RAD_S} rad/s) "
                         f"in the recording, got {int(ramp.sum())} ramp and {len(fast)} step estimates")
    step = np.zeros(len(d.t_s), dtype=bool)
    start = max(0, fast[0] - 10)
    step[start:] = True
    return ramp, step


def _increasing(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(x, kind="stable")
    x, y = x[order], y[order]
    keep = np.concatenate([[True], np.diff(x) > 1e-6])
    return x[keep], y[keep]


def fit_lag(t_s: np.ndarray, spool_rad: np.ndarray, height_m: np.ndarray, table: HeightMap) -> tuple[float, float]:
    """(tau, d) minimizing the squared error of h_dot = (g(s(t - d)) - h) / tau against the step's heights."""
    best = None
    for d in DEAD_TIME_GRID_S:
        target = table.height(np.interp(t_s - d, t_s, spool_rad))
        for tau in LAG_GRID_S:
            model = np.empty_like(height_m)
            model[0] = height_m[0]
            for k in range(1, len(height_m)):
                dt = t_s[k] - t_s[k - 1]
                model[k] = model[k - 1] + dt / (tau + dt) * (target[k - 1] - model[k - 1])
            err = float(np.mean((model - height_m) ** 2))
            if best is None or err < best[0]:
                best = (err, float(tau), float(d))
    return best[1], best[2]


def identify(data: ExcitationData, pivot_spacing_m: float, tendon: int, *, source: str = "estimate") -> IdentifiedModel:
    """The height map (table, lag, dead time) and the bend map from one excitation's rows."""
    ramp, step = _phases(data)
    s, h = _increasing(data.spool_rad[ramp], data.height_m[ramp])
    top = np.flatnonzero(h >= RAMP_TOP_M)
    s_h, h_h = (s[: top[0] + 1], h[: top[0] + 1]) if len(top) else (s, h)
    if len(s_h) < 5 or s_h[-1] <= 0.1:
        raise ValueError(f"identify: expected a ramp that winds the tendon, got one of {s_h[-1] if len(s_h) else 0:.2f} rad")
    grid = np.linspace(0.0, s_h[-1], 41)
    # the ramp's own lag is removed by a tiny shift: at 0.3 rad/s, tau ~ 0.15 s is 0.05 rad
    heights = np.maximum.accumulate(np.maximum(np.interp(grid, s_h, h_h), 0.0))
    table = HeightMap(grid, heights, 0.15)
    tau, dead = fit_lag(data.t_s[step], data.spool_rad[step], data.height_m[step], table)
    hm = HeightMap(grid, heights, tau, dead)
    pulls = data.spool_rad[ramp]
    within = pulls <= RAMP_TOP_RAD
    pull_grid = np.linspace(0.0, float(np.max(pulls[within])), 51)
    bends = np.column_stack([np.interp(pull_grid, *_increasing(pulls[within], data.bends_rad[ramp][within][:, j]))
                             for j in range(data.bends_rad.shape[1])])
    # the estimate's bends at rest (its alignment and tilt errors, ~1 deg) are the bend map's zero
    rest = np.median(data.bends_rad[: max(1, np.flatnonzero(np.abs(data.goal_rad_s) > 1e-6)[0])], axis=0)
    bm = BendMap(pull_grid, np.maximum(bends - rest, 0.0), pivot_spacing_m)
    return IdentifiedModel(hm, bm, tendon, {"source": source, "ramp_estimates": int(ramp.sum()),
                                            "step_estimates": int(step.sum())})
