"""Model predictive control of the tip height (casadi), on the reduced model of ``ctrl/height_model.py``.

Each step solves one QP over a horizon of H frames (qpOASES through casadi's
Opti, warm-started from the previous solution shifted by one step):

    s_{k+1} = s_k + dt v_{k-1}   (v_{-1}: the command already sent: one frame of dead time)
    h_{k+1} = h_k + a (g(s_bar_{k+1}) + G_k (s_{k+1} - s_bar_{k+1}) + d - h_k),  a = dt / (tau + dt)

with s_bar the previous plan's spool trajectory (g linearized along it), d
the map's offset (a disturbance estimate, d <- d + beta (h - h_pred)), and

    min  sum q (h_k - h*)^2 + r v_k^2 + r_d (v_k - v_{k-1})^2 + w e_k^2 + w_1 e_k
    s.t. |v_k| <= v_max, |v_k - v_{k-1}| <= a_max dt, s_k >= 0 (no unwinding past neutral),
         h_k <= h* + overshoot_m + e_k, e_k >= 0 (a soft ceiling: the slack e).

Near the target a swing damping term (``swing_damping``) is added outside the QP.
A solve that fails is replaced by a safe command (the previous command decayed
toward zero, never unwinding past neutral) and counted in ``stats``. A solve
that takes longer than ``budget_s`` is counted as an overrun; what happens to
its result depends on whose clock the loop runs on (``deadline``):

* ``"wall"`` (a real plant): the control period is wall-clock time, so a late
  result is stale; it is discarded for the safe command.
* ``"count"`` (a simulated plant, the default of the simulation's runners): the
  plant waits for the policy, so a late result is still on time in simulated
  time; it is kept. A seeded simulated run then gives the same result however
  loaded the machine is.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections import deque

import numpy as np

from tdcr.plants.robot import RobotConfig


@contextlib.contextmanager
def _quiet_stdout():
    """Silence the C library's stdout (qpOASES prints its licence banner on its first solve)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def frame_period_s(config: RobotConfig) -> float:
    """The mean attitude-frame period: one sweep of all boards, stretched by the coil bursts (paper, Acquisition)."""
    b = config.bus
    return config.n_boards * (b.block_s + b.block_gap_s) / (1.0 - b.coil_on_s / b.pair_period_s)


DEADLINES = ("wall", "count")
#: solve times kept for the median and p99 in ``stats`` (the latest; counts cover every solve)
SOLVE_HISTORY = 4096


class _SolveLog:
    """What both MPCs keep about their solves: times, failures, overruns, and the timed call itself."""

    budget_s: float
    deadline: str

    def _check_deadline(self, deadline: str) -> str:
        if deadline not in DEADLINES:
            raise ValueError(f"MPC: expected deadline 'wall' (a real plant: late solves are discarded) or 'count' "
                             f"(a simulated plant: late solves are kept and counted), got {deadline!r}")
        return deadline

    def _clear_log(self) -> None:
        self.solve_ms: deque[float] = deque(maxlen=SOLVE_HISTORY)
        self.solves = 0
        self.failures = 0
        self.overruns = 0

    @property
    def stats(self) -> dict:
        t = np.array(self.solve_ms) if self.solve_ms else np.zeros(1)
        return {"solves": self.solves, "failures": self.failures, "overruns": self.overruns, "deadline": self.deadline,
                "solve_ms_median": round(float(np.median(t)), 3), "solve_ms_p99": round(float(np.percentile(t, 99)), 3)}

    def _decayed(self, v):
        """The safe command after a failed or late solve: the last one, shrunk within the acceleration limit."""
        return np.sign(v) * np.maximum(0.0, np.abs(v) - self.a_max * self.dt)

    def _timed_solve(self, solver, *args):
        """The solver's outputs as numpy arrays, or None if it failed, gave non-finite values or (with the
        wall-clock deadline) overran its budget."""
        t0 = time.perf_counter()
        try:
            with _quiet_stdout() if not self.solves else contextlib.nullcontext():
                out = [np.asarray(x) for x in solver(*args)]
            ok = bool(solver.stats().get("success", True)) and all(np.all(np.isfinite(x)) for x in out)
        except RuntimeError:
            ok, out = False, None
        elapsed = time.perf_counter() - t0
        self.solve_ms.append(1e3 * elapsed)
        self.solves += 1
        late = elapsed > self.budget_s
        self.failures += not ok
        self.overruns += ok and late
        if ok and (not late or self.deadline == "count"):
            return out
        return None


class HeightMPC(_SolveLog):
    """Tip-height MPC on one tendon (the Policy protocol: ``reset``, ``act``).

    Parameters
    ----------
    config : the robot
    tendon : the tendon chosen before the trial
    target_m : h*
    height_map : the reduced model (``ctrl/height_model.py``), identified from the robot's records (``tdcr identify``)
    horizon : H, frames
    dt_s : the control period (one attitude frame)
    budget_s : the time a solve may take before it counts as an overrun
    deadline : "wall" (a real plant: an overrun's result is discarded) or "count" (a simulated plant: it is kept;
        the run does not depend on the machine's load)
    swing_damping, swing_band_m : within ``swing_band_m`` of the target the command is reduced by
        ``swing_damping`` (rad/s per m/s) times the measured height rate. The reduced model has no swing
        mode; under the 500 g load the chain rings at ~1.7 Hz, and this damps it (3 seeds: recovery
        2.9-3.7 s instead of 4.6-6.1 s, rise unchanged). 0 turns it off.
    """

    def __init__(self, config: RobotConfig, *, tendon: int = 0, target_m: float = 0.040, height_map=None,
                 horizon: int = 20, dt_s: float | None = None, q: float = 1.0 / 0.005**2, r: float = 1e-3,
                 r_d: float = 1.0, overshoot_m: float = 0.0005, beta: float = 0.3, budget_s: float = 0.040,
                 swing_damping: float = 15.0, swing_band_m: float = 0.005, deadline: str = "wall") -> None:
        if not 0 <= tendon < config.tendons.count:
            raise ValueError(f"MPC: expected a tendon index in 0..{config.tendons.count - 1}, got {tendon}")
        if horizon < 2:
            raise ValueError(f"MPC: expected a horizon of at least 2 steps, got {horizon}")
        if height_map is None:
            raise ValueError("MPC: expected a height map (an identified model: tdcr identify, --model FILE), got none")
        self.config, self.tendon, self.target_m, self.map = config, tendon, target_m, height_map
        self.n_tendons = config.tendons.count
        self.H = horizon
        self.dt = dt_s if dt_s is not None else frame_period_s(config)
        self.v_max = config.spool.velocity_limit_rad_s
        self.a_max = config.spool.acceleration_limit_rad_s2
        self.beta, self.budget_s = beta, budget_s
        self.deadline = self._check_deadline(deadline)
        self.swing_damping, self.swing_band_m = swing_damping, swing_band_m
        with _quiet_stdout():
            self._solver = self._build(q, r, r_d, overshoot_m)
        self.reset()

    def _build(self, q: float, r: float, r_d: float, overshoot_m: float):
        import casadi as ca

        H, dt = self.H, self.dt
        a = dt / (self.map.lag_s + dt)
        opti = ca.Opti("conic")
        v = opti.variable(H)
        s = opti.variable(H + 1)
        h = opti.variable(H + 1)
        e = opti.variable(H)
        p_s0, p_h0, p_v0 = opti.parameter(), opti.parameter(), opti.parameter()
        p_g, p_G, p_sbar = opti.parameter(H), opti.parameter(H), opti.parameter(H)
        p_d, p_target = opti.parameter(), opti.parameter()
        opti.subject_to(s[0] == p_s0)
        opti.subject_to(h[0] == p_h0)
        cost = 0
        for k in range(H):
            # one frame of dead time: the command sent now acts from the next frame on
            prev = p_v0 if k == 0 else v[k - 1]
            opti.subject_to(s[k + 1] == s[k] + dt * prev)
            h_ss = p_g[k] + p_G[k] * (s[k + 1] - p_sbar[k]) + p_d
            opti.subject_to(h[k + 1] == h[k] + a * (h_ss - h[k]))
            opti.subject_to(opti.bounded(-self.a_max * dt, v[k] - prev, self.a_max * dt))
            opti.subject_to(h[k + 1] <= p_target + overshoot_m + e[k])
            cost += q * (h[k + 1] - p_target) ** 2 + r * v[k] ** 2 + r_d * (v[k] - prev) ** 2
            cost += 1e6 * e[k] ** 2 + 1e4 * e[k]
        opti.subject_to(opti.bounded(-self.v_max, v, self.v_max))
        opti.subject_to(s[1:] >= 0.0)
        opti.subject_to(e >= 0.0)
        opti.minimize(cost)
        opti.solver("qpoases", {"printLevel": "none", "error_on_fail": False, "sparse": True})
        return opti.to_function("height_mpc", [p_s0, p_h0, p_v0, p_g, p_G, p_sbar, p_d, p_target, v, s, h, e],
                                [v, s, h, e])

    def reset(self) -> None:
        self.d_m = None
        self.v_rad_s = 0.0
        self._plan_v = np.zeros(self.H)
        self._plan_s: np.ndarray | None = None
        self._pred_h: float | None = None
        self._h_last: float | None = None
        self._clear_log()

    def command(self, h_m: float, spool_rad: float) -> float:
        """The spool velocity for a measured height and spool position (relative to the reference)."""
        if not (np.isfinite(h_m) and np.isfinite(spool_rad)):
            raise ValueError(f"MPC: expected a finite height and spool position, got {h_m!r} and {spool_rad!r}")
        g_now = float(self.map.height(spool_rad))
        if self.d_m is None:
            self.d_m = h_m - g_now
        elif self._pred_h is not None:
            self.d_m += self.beta * (h_m - self._pred_h)
        if self._plan_s is None:
            self._plan_s = np.full(self.H + 1, spool_rad)
        s_bar = np.concatenate([self._plan_s[2:], [self._plan_s[-1]]])  # the previous plan, one step on
        s_bar = np.maximum(s_bar, 0.0)
        v0 = np.concatenate([self._plan_v[1:], [self._plan_v[-1]]])
        s_init = spool_rad + self.dt * np.concatenate([[0.0], np.cumsum(np.concatenate([[self.v_rad_s], v0[:-1]]))])
        out = self._timed_solve(self._solver, spool_rad, h_m, self.v_rad_s, self.map.height(s_bar),
                                self.map.slope(s_bar), s_bar, self.d_m, self.target_m, v0, s_init,
                                np.full(self.H + 1, h_m), np.zeros(self.H))
        if out is not None:
            v, s, h = (x.reshape(-1) for x in out[:3])
            self._plan_v, self._plan_s = v, s
            cmd = float(v[0])
            self._pred_h = float(h[1])
        else:
            cmd = self._safe(spool_rad)
            self._plan_v = np.full(self.H, cmd)
            self._plan_s = np.full(self.H + 1, spool_rad)
            self._pred_h = None
        if self.swing_damping > 0 and self._h_last is not None and abs(h_m - self.target_m) < self.swing_band_m:
            damped = cmd - self.swing_damping * (h_m - self._h_last) / self.dt
            step = self.a_max * self.dt
            # within the acceleration limit, and never planning past neutral (the command in flight first)
            floor = max(self.v_rad_s - step, -(spool_rad + self.dt * self.v_rad_s) / self.dt)
            cmd = float(np.clip(damped, min(floor, cmd), max(self.v_rad_s + step, cmd)))
        self._h_last = h_m
        cmd = float(np.clip(cmd, -self.v_max, self.v_max))
        if spool_rad <= 0.0 and cmd < 0.0:  # the guard the QP holds up to its tolerance
            cmd = 0.0
        self.v_rad_s = cmd
        return cmd

    def _safe(self, spool_rad: float) -> float:
        """Decay the last command toward zero within the acceleration limit; never unwind past neutral."""
        v = float(self._decayed(self.v_rad_s))
        return 0.0 if (spool_rad <= 0.0 and v < 0) else v

    def act(self, observation: dict) -> np.ndarray:
        """The action for an env observation (``tip_height_m``, ``spool_rad``, ``target_height_m``)."""
        self.target_m = float(np.asarray(observation["target_height_m"]).reshape(-1)[0])
        v = self.command(float(np.asarray(observation["tip_height_m"]).reshape(-1)[0]),
                         float(np.asarray(observation["spool_rad"])[self.tendon]))
        action = np.zeros(self.n_tendons, dtype=np.float32)
        action[self.tendon] = v
        return action


class ShapeMPC(_SolveLog):
    """Backbone-shape MPC with all four tendons, as two mirrored pairs (``ctrl/shape_model.py``).

    Each step one QP over H frames (qpOASES via casadi's Opti, warm-started):

        a_{k+1} = a_k + dt w_{k-1}             (a: the pairs' pulls, w: their velocities; one frame dead time)
        p_k ~ P(a_bar_k) + J(a_bar_k) (a_k - a_bar_k) + d     (linearized along the previous plan)
        min sum |p_k - p*|^2 / sigma^2 + r |w_k|^2 + r_d |w_k - w_{k-1}|^2
        s.t. |w_k| <= v_max, |w_k - w_{k-1}| <= a_max dt   (and no pull beyond the identified range:
                                                           the command is held there)

    over the points p_1..p_N; d corrects the model's offset from the estimate
    (d <- d + beta (p - p_pred)). The tendons get (w_x, w_y, -w_x, -w_y): each
    antagonist pays out what its agonist winds. Failed solves (and, with the
    wall-clock ``deadline``, late ones) fall back to a decaying command and are
    counted, as in :class:`HeightMPC`.
    """

    def __init__(self, config: RobotConfig, *, bend_map=None, horizon: int = 15, dt_s: float | None = None,
                 sigma_m: float = 0.005, r: float = 1e-3, r_d: float = 0.5, beta: float = 0.3,
                 budget_s: float = 0.050, deadline: str = "wall") -> None:
        if config.tendons.count != 4:
            raise ValueError(f"shape MPC: expected 4 tendons (two antagonistic pairs), got {config.tendons.count}")
        if bend_map is None:
            raise ValueError("shape MPC: expected a bend map (an identified model: tdcr identify, --model FILE), got none")
        if bend_map.n_joints != config.n_modules:
            raise ValueError(f"shape MPC: expected a bend map of {config.n_modules} joints, got {bend_map.n_joints}")
        self.config, self.map, self.H = config, bend_map, horizon
        self.dt = dt_s if dt_s is not None else frame_period_s(config)
        self.v_max = config.spool.velocity_limit_rad_s
        self.a_max = config.spool.acceleration_limit_rad_s2
        self.beta, self.budget_s = beta, budget_s
        self.deadline = self._check_deadline(deadline)
        self.M = 3 * config.n_modules
        with _quiet_stdout():
            self._solver = self._build(1.0 / sigma_m**2, r, r_d)
        self.target_W = np.zeros((config.n_modules + 1, 3))
        self.reset()

    def _build(self, q: float, r: float, r_d: float):
        import casadi as ca

        H, dt, M = self.H, self.dt, self.M
        opti = ca.Opti("conic")
        w = opti.variable(2, H)
        a = opti.variable(2, H + 1)
        p_a0, p_w0 = opti.parameter(2), opti.parameter(2)
        p_P, p_abar = opti.parameter(M, H), opti.parameter(2, H)
        p_J = [opti.parameter(M, 2) for _ in range(H)]
        p_d, p_target = opti.parameter(M), opti.parameter(M)
        opti.subject_to(a[:, 0] == p_a0)
        cost = 0
        for k in range(H):
            prev = p_w0 if k == 0 else w[:, k - 1]   # one frame of dead time, as in the height MPC
            opti.subject_to(a[:, k + 1] == a[:, k] + dt * prev)
            opti.subject_to(opti.bounded(-self.a_max * dt, w[:, k] - prev, self.a_max * dt))
            p = p_P[:, k] + p_J[k] @ (a[:, k + 1] - p_abar[:, k]) + p_d
            cost += q * ca.sumsqr(p - p_target) + r * ca.sumsqr(w[:, k]) + r_d * ca.sumsqr(w[:, k] - prev)
        opti.subject_to(opti.bounded(-self.v_max, ca.vec(w), self.v_max))
        opti.minimize(cost)
        opti.solver("qpoases", {"printLevel": "none", "error_on_fail": False, "sparse": True})
        return opti.to_function("shape_mpc", [p_a0, p_w0, p_P, p_abar, *p_J, p_d, p_target, w, a], [w, a])

    def reset(self) -> None:
        self.d = None
        self.w = np.zeros(2)
        self._plan_w = np.zeros((2, self.H))
        self._plan_a: np.ndarray | None = None
        self._pred: np.ndarray | None = None
        self._clear_log()

    @staticmethod
    def pulls(spool_rad: np.ndarray) -> np.ndarray:
        """The two pairs' pulls from the four spool positions (relative to their references)."""
        s = np.asarray(spool_rad, dtype=float)
        return np.array([0.5 * (s[0] - s[2]), 0.5 * (s[1] - s[3])])

    def command(self, backbone_W: np.ndarray, spool_rad: np.ndarray) -> np.ndarray:
        """The four spool velocities for the estimated backbone (N + 1, 3) and the spool positions (4,)."""
        p_meas = np.asarray(backbone_W, dtype=float)[1:].reshape(-1)
        if p_meas.shape != (self.M,) or not np.all(np.isfinite(p_meas)):
            raise ValueError(f"shape MPC: expected a finite backbone of shape {(self.config.n_modules + 1, 3)}, "
                             f"got {np.shape(backbone_W)}")
        a_now = self.pulls(spool_rad)
        model_now = self.map.backbone(*a_now)[1:].reshape(-1)
        if self.d is None:
            self.d = p_meas - model_now
        elif self._pred is not None:
            self.d = self.d + self.beta * (p_meas - self._pred)
        if self._plan_a is None:
            self._plan_a = np.tile(a_now[:, None], (1, self.H + 1))
        a_bar = np.concatenate([self._plan_a[:, 2:], self._plan_a[:, -1:]], axis=1)
        P = self.map.backbones(a_bar[0], a_bar[1])[:, 1:].reshape(self.H, self.M).T
        J = list(self.map.jacobians(a_bar[0], a_bar[1])[:, 1:].reshape(self.H, self.M, 2))
        w0 = np.concatenate([self._plan_w[:, 1:], self._plan_w[:, -1:]], axis=1)
        a_init = np.concatenate([a_now[:, None], a_bar], axis=1)
        out = self._timed_solve(self._solver, a_now, self.w, P, a_bar, *J, self.d, self.target_W[1:].reshape(-1),
                                w0, a_init)
        if out is not None:
            w, a = out
            self._plan_w, self._plan_a = w, a
            cmd = w[:, 0]
            self._pred = P[:, 0] + J[0] @ (a[:, 1] - a_bar[:, 0]) + self.d
        else:
            cmd = self._decayed(self.w)
            self._plan_w = np.tile(cmd[:, None], (1, self.H))
            self._plan_a = None
            self._pred = None
        cmd = np.clip(cmd, -self.v_max, self.v_max)
        # past the identified range the model knows nothing: never pull further there
        cmd = np.where((np.abs(a_now) >= self.map.max_pull_rad) & (np.sign(cmd) == np.sign(a_now)), 0.0, cmd)
        self.w = cmd
        return np.array([self.w[0], self.w[1], -self.w[0], -self.w[1]])

    def act(self, observation: dict) -> np.ndarray:
        """The action for a ShapeHold observation (``backbone_m``, ``spool_rad``, ``target_backbone_m``)."""
        self.target_W = np.asarray(observation["target_backbone_m"], dtype=float)
        return self.command(observation["backbone_m"], observation["spool_rad"]).astype(np.float32)
