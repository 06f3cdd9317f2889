"""SimPlant: the MuJoCo chain, its spools and sensors, run on the firmware's schedule.

It takes spool velocity commands and emits exactly the records the hardware
stream delivers (``AttitudeFrame``, ``MagRound``, ``SpoolState``) with the
master's stamps, plus ``GroundTruth`` at 100 Hz for evaluation only.
"""

from __future__ import annotations

from dataclasses import dataclass
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from plants.measurements import AttitudeFrame, GroundTruth, MagRound, Record, SpoolState
from plants.robot import RobotConfig
from plants.sim import schedule
from plants.sim.coil import FastCoilField, fast_field_for, pulse_current_A
from plants.sim.imu import GameRotationVector
from plants.sim.magnetometer import MagnetometerBank
from plants.sim import model as _model
from plants.sim.model import Box
from plants.sim.spool import SpoolBank
from plants.sim.spread import sample_spread

#: how far the servo's set point may lead its stalled spool (m of tendon)
SPOOL_WINDUP_M = 0.002

#: servo gear ratio of the XM540-W270: the rotor magnet turns this much faster than the spool
MOTOR_GEAR_RATIO = 272.5


@dataclass(frozen=True)
class HandForce:
    """A hand disturbance on chosen modules (1..N).

    Either a constant world force/torque (``force_W``, ``torque_W``) or, when
    ``target_W`` is given, a spring-damper pulling each module's centre of
    mass toward its target (a hand guiding the pose).
    """

    modules: tuple[int, ...]
    force_W: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_W: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_W: tuple[tuple[float, float, float], ...] | None = None
    stiffness_N_per_m: float = 200.0
    damping_N_s_per_m: float = 4.0


class SimPlant:
    """A simulated robot, deterministic for a seed.

    Parameters
    ----------
    config : the robot
    seed : seeds the manufacturing spread and every noise source
    planar : constrain bending to the x-z plane (scenario 2d-*)
    obstacles : boxes in the world the robot may touch
    truth_rate_hz : ground-truth rate (motion capture: 100 Hz)
    spool_rate_hz : servo state polling rate (the paper: 50 Hz)
    """

    def __init__(self, config: RobotConfig | None = None, *, seed: int = 0, planar: bool = False,
                 obstacles: tuple[Box, ...] = (), truth_rate_hz: float = 100.0, spool_rate_hz: float = 50.0,
                 coil_field: FastCoilField | None = None) -> None:
        self.config = config or RobotConfig()
        self.seed = seed
        self.planar = planar
        self.obstacles = tuple(obstacles)
        self.truth_rate_hz = truth_rate_hz
        self.spool_rate_hz = spool_rate_hz
        self.coil_field = coil_field or fast_field_for(self.config)
        self.coil_current_A = pulse_current_A(self.config, self.coil_field)
        self.reset(seed)

    # --- life cycle -----------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Rebuild the robot from its seed: spread, model, sensors, schedule, t = 0."""
        if seed is not None:
            self.seed = seed
        cfg = self.config
        root = np.random.SeedSequence(self.seed)
        spread_seed, noise_seed = root.spawn(2)
        self.spread = sample_spread(cfg, np.random.default_rng(spread_seed))
        self.rng = np.random.default_rng(noise_seed)
        self.model, self.index = _model.compile_model(cfg, self.spread, planar=self.planar, obstacles=self.obstacles)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.dt_s = float(self.model.opt.timestep)
        # each tendon's spring engages past its straight length plus the initial slack
        self.model.tendon_lengthspring[:, 1] = self.data.ten_length + cfg.tendons.initial_slack_m
        self.spools = SpoolBank(cfg.spool, cfg.tendons.count)
        self._spool_servo(self.spools.torque_enabled)
        self.imu = GameRotationVector(cfg.sensors, self.spread, self.rng)
        self.mags = MagnetometerBank(cfg.sensors, self.spread, self.rng)
        self.timing = schedule.Timing.from_bus(cfg.bus, cfg.n_boards)
        self._events = schedule.events(cfg.bus, cfg.n_boards)
        self._next_event = next(self._events)
        self.t_phys_s = 0.0
        tick = self.timing.tick_s
        self._truth_period = max(1, int(round(1.0 / (self.truth_rate_hz * tick))))
        self._spool_period = max(1, int(round(1.0 / (self.spool_rate_hz * tick))))
        self._truth_tick = 0
        self._spool_tick = 0
        self._frame = self._empty_frame()
        self._pending: list = []
        self._last_block_t = np.zeros(cfg.n_boards)
        self.hand: HandForce | None = None
        self.tip_load_kg = 0.0
        self._active_coil = -1
        self.earth_W = cfg.sensors.earth_field_T * np.array(
            [np.cos(cfg.sensors.earth_inclination_rad), 0.0, -np.sin(cfg.sensors.earth_inclination_rad)])
        a = 2 * np.pi * np.arange(cfg.tendons.count) / cfg.tendons.count
        self.motor_pos_W = np.column_stack([cfg.motor_ring_radius_m * np.cos(a), cfg.motor_ring_radius_m * np.sin(a),
                                            np.full(len(a), cfg.motor_height_m)])
        self._motor_radial = np.column_stack([np.cos(a), np.sin(a), np.zeros(len(a))])
        self._R_SC = self.spread.R_SC.as_matrix()
        boards = np.arange(cfg.n_boards)
        self._receivers = [boards[boards != c] for c in range(cfg.n_boards)]

    def _empty_frame(self) -> dict:
        n = self.config.n_boards
        return {"t": np.zeros(n), "R": np.tile(np.eye(3), (n, 1, 1)), "a": np.zeros((n, 3)), "g": np.zeros((n, 3)),
                "m": np.zeros((n, 3))}

    @property
    def time_s(self) -> float:
        return self.t_phys_s

    # --- inputs ---------------------------------------------------------
    def command(self, spool_velocity_rad_s: np.ndarray) -> None:
        """Goal velocity of each spool (rad/s, winding positive), clipped to the servo limit."""
        self.spools.set_goal_velocity(spool_velocity_rad_s)

    def set_torque_enabled(self, enabled: np.ndarray) -> None:
        """Torque Enable per servo; a disabled spool is paid out freely by its tendon."""
        self.spools.set_torque_enabled(enabled)
        self._spool_servo(self.spools.torque_enabled)

    def attach_tip_load(self, mass_kg: float | None = None) -> None:
        """Hang a load (default ``config.tip_load_kg``, 500 g) on the tip, at run time."""
        mass = self.config.tip_load_kg if mass_kg is None else float(mass_kg)
        if not np.isfinite(mass) or mass < 0:
            raise ValueError(f"tip load: expected a mass >= 0 kg, got {mass_kg!r}")
        b = self.index.payload_body
        self.model.body_mass[b] = max(mass, 1e-6)
        self.model.body_inertia[b] = max(mass, 1e-6) * 1e-4 * np.ones(3)
        self.tip_load_kg = mass

    def detach_tip_load(self) -> None:
        self.attach_tip_load(0.0)

    def set_hand(self, hand: HandForce | None) -> None:
        """Apply (or with None, release) a hand disturbance."""
        if hand is not None:
            bad = [m for m in hand.modules if not 1 <= m <= self.config.n_modules]
            if bad:
                raise ValueError(f"hand: expected modules in 1..{self.config.n_modules}, got {bad}")
            if hand.target_W is not None and len(hand.target_W) != len(hand.modules):
                raise ValueError(f"hand: expected one target per module ({len(hand.modules)}), got {len(hand.target_W)}")
        self.hand = hand
        self.data.xfrc_applied[:] = 0.0

    # --- physics ----------------------------------------------------------
    def tendon_tension_N(self) -> np.ndarray:
        stretch = self.data.ten_length - self.model.tendon_lengthspring[:, 1]
        return self.config.tendons.stiffness_N_per_m * np.maximum(stretch, 0.0)

    def _spool_servo(self, enabled: np.ndarray) -> None:
        """Torque Enable in the physics: the servo loop on or off (then only backdrive friction)."""
        a = self.index.spool_actuators
        on = enabled.astype(float)
        self.model.actuator_gainprm[a, 0] = _model.SPOOL_KP_N_PER_M * on
        self.model.actuator_biasprm[a, 1] = -_model.SPOOL_KP_N_PER_M * on
        self.model.actuator_biasprm[a, 2] = -_model.SPOOL_KV_N_S_PER_M * on
        self.model.dof_damping[self.index.spool_dof] = _model.SPOOL_FREE_DAMPING_N_S_PER_M * (1.0 - on)
        # a servo switched on holds where its spool is
        self.data.act[self.model.actuator_actadr[a]] = self.data.qpos[self.index.spool_qpos]

    def _drive_spools(self, dt_s: float) -> None:
        """Per event: the servos' velocity profile into the physics, and their true state out."""
        d, ix, r = self.data, self.index, self.config.spool.radius_m
        sp = self.spools
        if sp.goal_velocity_rad_s.any() or sp.profile_velocity_rad_s.any():
            d.ctrl[ix.spool_actuators] = r * sp.advance_profile(dt_s)
            # the current limit stalls the servo; its set point may not run away from the spool
            adr = self.model.actuator_actadr[ix.spool_actuators]
            q = d.qpos[ix.spool_qpos]
            d.act[adr] = np.clip(d.act[adr], q - SPOOL_WINDUP_M, q + SPOOL_WINDUP_M)

    def _read_spools(self) -> None:
        r = self.config.spool.radius_m
        self.spools.position_rad[:] = self.data.qpos[self.index.spool_qpos] / r
        self.spools.velocity_rad_s[:] = self.data.qvel[self.index.spool_dof] / r

    def _apply_hand(self) -> None:
        h = self.hand
        if h is None:
            return
        d = self.data
        for j, mod in enumerate(h.modules):
            b = self.index.body_ids[mod]
            if h.target_W is not None:
                vel = np.empty(6)
                mujoco.mj_objectVelocity(self.model, d, mujoco.mjtObj.mjOBJ_BODY, b, vel, 0)
                f = h.stiffness_N_per_m * (np.asarray(h.target_W[j]) - d.xipos[b]) - h.damping_N_s_per_m * vel[3:]
            else:
                f = np.asarray(h.force_W)
            d.xfrc_applied[b, :3] = f
            d.xfrc_applied[b, 3:] = h.torque_W

    def _step_physics_to(self, t_s: float) -> None:
        n = int((t_s - self.t_phys_s) / self.dt_s + 1e-9)
        if n <= 0:
            return
        self._drive_spools(n * self.dt_s)
        if self.hand is not None:
            self._apply_hand()
        mujoco.mj_step(self.model, self.data, nstep=n)
        self.t_phys_s += n * self.dt_s
        self._read_spools()
        if self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number or not np.all(np.isfinite(self.data.qpos)):
            raise FloatingPointError(f"simulation diverged at t = {self.t_phys_s:.3f} s (seed {self.seed}); "
                                     "MuJoCo reported an unstable acceleration")

    # --- fields -------------------------------------------------------------
    def _site_poses(self, boards: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Board positions (k, 3) and attitudes R_WS (k, 3, 3) in the world."""
        s = self.index.board_site_ids[boards]
        return self.data.site_xpos[s], self.data.site_xmat[s].reshape(-1, 3, 3)

    def _motor_field_W(self, p_W: np.ndarray, spool_rad: np.ndarray) -> np.ndarray:
        """Stray field of the servo rotor magnets at points (k, 3) for spool angles (k, n), (k, 3) T."""
        if not self.config.realism.motor_stray_field:
            return np.zeros_like(p_W)
        angle = MOTOR_GEAR_RATIO * spool_rad                              # (k, motors)
        m = self.config.realism.motor_dipole_A_m2 * (np.cos(angle)[..., None] * self._motor_radial[None]
                                                     + np.sin(angle)[..., None] * np.array([0.0, 0.0, 1.0]))
        r = p_W[:, None, :] - self.motor_pos_W[None, :, :]                # (k, motors, 3)
        rn = np.linalg.norm(r, axis=2, keepdims=True)
        rhat = r / rn
        b = 1e-7 * (3.0 * rhat * np.sum(rhat * m, axis=2, keepdims=True) - m) / rn**3
        return b.sum(axis=1)

    def _true_fields_S(self, boards: np.ndarray, p_WS: np.ndarray, R_WS: np.ndarray, spool_rad: np.ndarray,
                       t_conv_s: np.ndarray) -> np.ndarray:
        """True field at the magnetometers of ``boards`` posed at (p_WS, R_WS), (k, 3) T in S.

        Earth field, the servos' stray field at their spool angles ``spool_rad``
        (k, n_tendons), and the latest pulse's coil weighted by how much of each
        conversion window ``t_conv_s`` it was on.
        """
        p_WM = p_WS + np.einsum("kij,kj->ki", R_WS, self.spread.mag_offset_S[boards])
        field_W = self.earth_W[None, :] + self._motor_field_W(p_WM, spool_rad)
        frac = self.mags.coil_fractions(t_conv_s)
        coil = self.mags.pulse[0]
        if coil >= 0 and np.any(frac > 0):
            (p_WSc,), (R_WSc,) = self._site_poses(np.array([coil]))
            R_WC = R_WSc @ self._R_SC[coil]
            p_WC = p_WSc + R_WSc @ self.spread.coil_offset_S[coil]
            p_C = (p_WM - p_WC) @ R_WC                                # rows: R_WC^T (p - c)
            B_W = (self.coil_current_A * self.coil_field.field_C(p_C)) @ R_WC.T
            field_W = field_W + np.where((boards != coil)[:, None], frac[:, None] * B_W, 0.0)
        return np.einsum("kji,kj->ki", R_WS, field_W)

    # --- records ------------------------------------------------------------
    def _block(self, ev: schedule.BlockRead, t_s: float) -> AttitudeFrame | None:
        """Latch one board's block; at the sweep's last block, finish the frame in one batch.

        A block stores what the board's sensors see at its own read time (true
        attitude, specific force, rate, and the inputs of a fresh magnetometer
        conversion); the sensor models then run once per sweep, vectorized.
        """
        b = ev.board
        f = self._frame
        s = self.index.board_site_ids[b]
        d = self.data
        f["t"][b] = t_s
        f["R"][b] = d.site_xmat[s].reshape(3, 3)
        a0, g0 = self.index.accel_adr[b], self.index.gyro_adr[b]
        f["a"][b] = d.sensordata[a0:a0 + 3]
        f["g"][b] = d.sensordata[g0:g0 + 3]
        k = self.mags.conversion_index(b, t_s)
        if k != self.mags.conversion[b]:  # a fresh conversion: keep its inputs
            self.mags.conversion[b] = k
            self._pending.append((b, self.mags.conversion_end_s(b, k), d.site_xpos[s].copy(), f["R"][b].copy(),
                                  self.spools.position_rad.copy()))
        if not ev.last_in_sweep:
            return None
        if self._pending:
            boards = np.array([p[0] for p in self._pending])
            true_S = self._true_fields_S(boards, np.array([p[2] for p in self._pending]), np.array([p[3] for p in self._pending]),
                                         np.array([p[4] for p in self._pending]), np.array([p[1] for p in self._pending]))
            self.mags.fill(boards, true_S)
            self._pending.clear()
        n, cfg, sp = self.config.n_boards, self.config.sensors, self.spread
        self.imu.advance(f["t"] - self._last_block_t, np.linalg.norm(f["g"], axis=1))
        self._last_block_t = f["t"].copy()
        accel = f["a"] + sp.accel_bias_S + self.rng.normal(0.0, cfg.accel_noise_m_s2, (n, 3))
        gyro = f["g"] + sp.gyro_bias_S + self.rng.normal(0.0, cfg.gyro_noise_rad_s, (n, 3))
        quat = Rotation.from_matrix(self.imu.report_matrices(f["R"])).as_quat()
        return AttitudeFrame(t_s, f["t"].copy(), quat, accel, gyro, self.mags.values(np.arange(n)))

    def _mag_round(self, ev: schedule.MagPoll, t_s: float) -> MagRound:
        boards = self._receivers[ev.coil]
        fresh, t_conv = self.mags.latch(boards, t_s)
        if len(fresh):
            p_WS, R_WS = self._site_poses(fresh)
            spool = np.broadcast_to(self.spools.position_rad, (len(fresh), len(self.spools.position_rad)))
            self.mags.fill(fresh, self._true_fields_S(fresh, p_WS, R_WS, spool, t_conv))
        return MagRound(t_s, ev.coil, boards.copy(), self.mags.values(boards))

    def _truth(self, t_s: float) -> GroundTruth:
        d, ix = self.data, self.index
        pivots = np.vstack([d.xpos[ix.body_ids[1:]], d.xpos[ix.payload_body][None, :]])
        quat_wxyz = d.xquat[ix.body_ids]
        return GroundTruth(t_s, pivots.copy(), quat_wxyz[:, [1, 2, 3, 0]].copy(), self.tendon_tension_N())

    def _spool_state(self, t_s: float) -> SpoolState:
        sp = self.spools
        return SpoolState(t_s, sp.reported_position_rad(), sp.reported_velocity_rad_s(),
                          sp.goal_velocity_rad_s.copy(), sp.torque_enabled.copy())

    def _peek_tick(self) -> int:
        return min(self._next_event.tick, self._truth_tick, self._spool_tick)

    def _process_next(self) -> Record | None:
        """Advance to the next event of any kind and handle it; its record, if it makes one."""
        tick = self._peek_tick()
        t = tick * self.timing.tick_s
        self._step_physics_to(t)
        if tick == self._truth_tick:
            self._truth_tick += self._truth_period
            return self._truth(t)
        if tick == self._spool_tick:
            self._spool_tick += self._spool_period
            return self._spool_state(t)
        ev = self._next_event
        self._next_event = next(self._events)
        if isinstance(ev, schedule.BlockRead):
            return self._block(ev, t)
        if isinstance(ev, schedule.MagPoll):
            return self._mag_round(ev, t)
        if ev.on:
            self.mags.coil_on(ev.coil, t)
        else:
            self.mags.coil_off(t)
        return None

    def run_until(self, t_s: float) -> list[Record]:
        """All records stamped up to and including ``t_s``, in time order."""
        out: list[Record] = []
        while self._peek_tick() * self.timing.tick_s <= t_s:
            r = self._process_next()
            if r is not None:
                out.append(r)
        self._step_physics_to(t_s)
        return out

    def next_frame(self) -> list[Record]:
        """Records up to and including the next AttitudeFrame (one control step)."""
        out: list[Record] = []
        while True:
            r = self._process_next()
            if r is not None:
                out.append(r)
                if isinstance(r, AttitudeFrame):
                    return out
