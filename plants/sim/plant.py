"""SimPlant: the MuJoCo chain, its spools and sensors, run on the firmware's schedule.

It takes spool velocity commands and emits exactly the records the hardware
stream delivers (``AttitudeFrame``, ``MagRound``, ``SpoolState``) with the
master's stamps, plus ``GroundTruth`` at 100 Hz for evaluation only.

How it runs: the physics advances in chunks (one attitude frame, ~60 ms),
stepping inside MuJoCo and keeping every step's sensor row (board poses,
specific force, rates, pivots, tendon lengths, spools). The bus events of the
chunk then read the row of the step they fall in (a 4 ms zero-order hold),
and the sensor models run vectorized per sweep and per magnetometer round.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from tdcr.plants.measurements import AttitudeFrame, GroundTruth, MagRound, Record, SpoolState
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim import model as _model
from tdcr.plants.sim import fast_sensors, schedule
from tdcr.plants.sim.coil import FastCoilField, fast_field_for, pulse_current_A
from tdcr.plants.sim.imu import GameRotationVector
from tdcr.plants.sim.magnetometer import MagnetometerBank
from tdcr.plants.sim.model import Box
from tdcr.plants.sim.spool import SpoolBank
from tdcr.plants.sim.spread import robot_spread_seed, sample_spread

#: servo gear ratio of the XM540-W270: the rotor magnet turns this much faster than the spool
MOTOR_GEAR_RATIO = 272.5
#: how far the servo's set point may lead its stalled spool (m of tendon)
SPOOL_WINDUP_M = 0.002


@dataclass(frozen=True)
class HandForce:
    """A hand disturbance on chosen modules (1..N).

    A constant world force and torque on each module's centre of mass
    (``force_W``, ``torque_W``) and, when ``target_W`` is given, a grip that
    pulls each module's centre of mass toward its target (a soft constraint
    with the model's ``HAND_TIMECONST_S``, like a hand guiding the pose).
    """

    modules: tuple[int, ...]
    force_W: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_W: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_W: tuple[tuple[float, float, float], ...] | None = None


class SimPlant:
    """A simulated robot, deterministic for a seed.

    Parameters
    ----------
    config : the robot
    seed : seeds every noise source and, unless ``robot_seed`` is given, the manufacturing spread
    robot_seed : seeds the manufacturing spread alone (one physical robot across many trials)
    planar : constrain bending to the x-z plane (scenario 2d-*)
    obstacles : boxes in the world the robot may touch
    truth_rate_hz : ground-truth rate (motion capture: 100 Hz)
    spool_rate_hz : servo state polling rate (the paper: 50 Hz)
    coil_field : a prebuilt fast coil model to share between plants
    """

    def __init__(self, config: RobotConfig | None = None, *, seed: int = 0, planar: bool = False,
                 obstacles: tuple[Box, ...] = (), truth_rate_hz: float = 100.0, spool_rate_hz: float = 50.0,
                 coil_field: FastCoilField | None = None, robot_seed: int | None = None) -> None:
        self.config = config or RobotConfig()
        self.robot_seed = robot_seed
        for name, rate in (("truth_rate_hz", truth_rate_hz), ("spool_rate_hz", spool_rate_hz)):
            if not np.isfinite(rate) or rate <= 0:
                raise ValueError(f"{name}: expected a positive rate in Hz, got {rate!r}")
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
        spread_seed, noise_seed, power_up_seed = np.random.SeedSequence(self.seed).spawn(3)
        if self.robot_seed is not None:
            spread_seed = robot_spread_seed(self.robot_seed)
        # the heading origins belong to this power-up of the boards, not to the robot
        self.spread = sample_spread(cfg, np.random.default_rng(spread_seed), np.random.default_rng(power_up_seed))
        self.rng = np.random.default_rng(noise_seed)
        self.model, self.index = _model.compile_model(cfg, self.spread, planar=self.planar, obstacles=self.obstacles)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.dt_s = float(self.model.opt.timestep)
        # each tendon's spring engages past its straight length plus the initial slack
        self.model.tendon_lengthspring[:, 1] = self.data.ten_length + cfg.tendons.initial_slack_m
        self.spools = SpoolBank(cfg.spool, cfg.tendons.count)
        # Coulomb friction (per dof: the bending hinges and the torque-off spools) as regularized damping
        self._friction_N = np.zeros(self.model.nv)
        self._friction_N[self.index.bend_dof[self.index.bend_dof >= 0]] = cfg.tendons.joint_friction_Nm
        self._base_damping = self.model.dof_damping.copy()
        self._spool_servo(self.spools.torque_enabled)
        self.imu = GameRotationVector(cfg.sensors, self.spread, self.rng)
        self.mags = MagnetometerBank(cfg.sensors, self.spread, self.rng)
        self.timing = schedule.Timing.from_bus(cfg.bus, cfg.n_boards)
        self._events = schedule.events(cfg.bus, cfg.n_boards)
        self._next_event = next(self._events)
        tick = self.timing.tick_s
        self._truth_period = max(1, int(round(1.0 / (self.truth_rate_hz * tick))))
        self._spool_period = max(1, int(round(1.0 / (self.spool_rate_hz * tick))))
        self._truth_tick = 0
        self._spool_tick = 0
        self.t_phys_s = 0.0
        self._last_row = self.data.sensordata.copy()
        self._last_row_t = 0.0
        n = cfg.n_boards
        self._sweep_rows = np.zeros((n, self.model.nsensordata))  # each block's sensor row
        self._sweep_t = np.zeros(n)
        self._last_block_t = np.zeros(n)
        self.hand: HandForce | None = None
        self.tip_load_kg = 0.0
        self.earth_W = cfg.sensors.earth_field_T * np.array(
            [np.cos(cfg.sensors.earth_inclination_rad), 0.0, -np.sin(cfg.sensors.earth_inclination_rad)])
        a = 2 * np.pi * np.arange(cfg.tendons.count) / cfg.tendons.count
        self.motor_pos_W = np.column_stack([cfg.motor_ring_radius_m * np.cos(a), cfg.motor_ring_radius_m * np.sin(a),
                                            np.full(len(a), cfg.motor_height_m)])
        self._motor_radial = np.column_stack([np.cos(a), np.sin(a), np.zeros(len(a))])
        self._R_SC = self.spread.R_SC.as_matrix()
        boards = np.arange(n)
        self._receivers = [boards[boards != c] for c in range(n)]

    @property
    def time_s(self) -> float:
        """Simulated time (the physics may run up to one step ahead of the last record)."""
        return self.t_phys_s

    # --- inputs ---------------------------------------------------------
    def command(self, spool_velocity_rad_s: np.ndarray) -> None:
        """Goal velocity of each spool (rad/s, winding positive), clipped to the servo limit."""
        self.spools.set_goal_velocity(spool_velocity_rad_s)

    def set_torque_enabled(self, enabled: np.ndarray) -> None:
        """Torque Enable per servo; a disabled spool is paid out freely by its tendon. Writing the value a servo
        holds already changes nothing (its set point is anchored only when its torque goes on)."""
        was = self.spools.torque_enabled.copy()
        self.spools.set_torque_enabled(enabled)
        self._spool_servo(self.spools.torque_enabled, switched_on=self.spools.torque_enabled & ~was)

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
        ix, d = self.index, self.data
        if hand is not None:
            bad = [m for m in hand.modules if not 1 <= m <= self.config.n_modules]
            if bad:
                raise ValueError(f"hand: expected modules in 1..{self.config.n_modules}, got {bad}")
            if hand.target_W is not None and len(hand.target_W) != len(hand.modules):
                raise ValueError(f"hand: expected one target per module ({len(hand.modules)}), got {len(hand.target_W)}")
        d.xfrc_applied[:] = 0.0
        d.eq_active[ix.hand_eq] = 0
        self.hand = hand
        if hand is None:
            return
        for j, mod in enumerate(hand.modules):
            b = ix.body_ids[mod]
            d.xfrc_applied[b, :3] = hand.force_W
            d.xfrc_applied[b, 3:] = hand.torque_W
            if hand.target_W is not None:
                d.mocap_pos[ix.hand_mocap[mod - 1]] = hand.target_W[j]
                d.eq_active[ix.hand_eq[mod - 1]] = 1

    # --- physics ----------------------------------------------------------
    def tendon_tension_N(self) -> np.ndarray:
        """Tension of each tendon now (its dead-band spring's pull)."""
        return self._tension(self.data.ten_length)

    def _tension(self, length_m: np.ndarray) -> np.ndarray:
        stretch = length_m - self.model.tendon_lengthspring[:, 1]
        return self.config.tendons.stiffness_N_per_m * np.maximum(stretch, 0.0)

    def _spool_servo(self, enabled: np.ndarray, switched_on: np.ndarray | None = None) -> None:
        """Torque Enable in the physics: the servo loop on, or off (then only backdrive friction); the servos
        ``switched_on`` (default: all) hold where their spools are."""
        a = self.index.spool_actuators
        on = enabled.astype(float)
        self.model.actuator_gainprm[a, 0] = _model.SPOOL_KP_N_PER_M * on
        self.model.actuator_biasprm[a, 1] = -_model.SPOOL_KP_N_PER_M * on
        self.model.actuator_biasprm[a, 2] = -_model.SPOOL_KV_N_S_PER_M * on
        self._base_damping[self.index.spool_dof] = _model.SPOOL_FREE_DAMPING_N_S_PER_M * (1.0 - on)
        self._friction_N[self.index.spool_dof] = _model.BACKDRIVE_TENSION_N * (1.0 - on)
        self.model.dof_damping[:] = self._base_damping
        # a servo switched on holds where its spool is
        anchor = np.ones(len(a), dtype=bool) if switched_on is None else np.asarray(switched_on, dtype=bool)
        self.data.act[self.model.actuator_actadr[a][anchor]] = self.data.qpos[self.index.spool_qpos][anchor]

    def _simulate(self, t_end_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Step past ``t_end_s``; the sensor rows and their times, the last row of the previous chunk first.

        A row holds what the sensors saw at the start of a step (MuJoCo
        evaluates them before it integrates).
        """
        n = int(np.floor((t_end_s - self.t_phys_s) / self.dt_s + 1e-9)) + 1
        if t_end_s < self.t_phys_s - 1e-12 or n <= 0:
            return self._last_row[None, :], np.array([self._last_row_t])
        d, m, ix = self.data, self.model, self.index
        sp, r = self.spools, self.config.spool.radius_m
        rows = np.empty((n + 1, m.nsensordata))
        rows[0] = self._last_row
        times = np.empty(n + 1)
        times[0] = self._last_row_t
        act = ix.spool_actuators
        profile = sp.profile_over_steps(n, self.dt_s)                  # (n, n_tendons)
        ramping = not np.array_equal(profile[0], profile[-1])
        d.ctrl[act] = r * profile[0]
        ctrl = r * profile
        base, friction, w0 = self._base_damping, self._friction_N, _model.FRICTION_REG_SPEED
        damping, qvel = m.dof_damping, d.qvel
        for j in range(1, n + 1):
            if ramping:
                d.ctrl[act] = ctrl[j - 1]
            # Coulomb friction F sign(w), regularized: implicit damping F / max(|w|, w0)
            np.abs(qvel, out=damping)
            np.maximum(damping, w0, out=damping)
            np.divide(friction, damping, out=damping)
            damping += base
            mujoco.mj_step(m, d)
            rows[j] = d.sensordata
        times[1:] = self.t_phys_s + np.arange(n) * self.dt_s
        self.t_phys_s += n * self.dt_s
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number or not np.all(np.isfinite(d.qpos)):
            raise FloatingPointError(f"simulation diverged at t = {self.t_phys_s:.3f} s (seed {self.seed}); "
                                     "MuJoCo reported an unstable acceleration")
        # the current limit stalls a servo; its set point may not run away from the spool
        adr = m.actuator_actadr[act]
        q = d.qpos[ix.spool_qpos]
        d.act[adr] = np.clip(d.act[adr], q - SPOOL_WINDUP_M, q + SPOOL_WINDUP_M)
        lay = ix.sensors
        sp.position_rad[:] = rows[-1, lay.spool_pos] / r
        sp.velocity_rad_s[:] = rows[-1, lay.spool_vel] / r
        self._last_row, self._last_row_t = rows[-1].copy(), times[-1]
        return rows, times

    # --- fields -------------------------------------------------------------
    def _true_fields_S(self, boards: np.ndarray, rows: np.ndarray, t_conv_s: np.ndarray) -> np.ndarray:
        """True field at the magnetometers of ``boards``, each in the state of its row (k, nsensor), (k, 3) T in S.

        Earth field, the servos' stray field at the rows' spool angles, and the
        latest pulse's coil weighted by how much of each conversion window
        ``t_conv_s`` it was on.
        """
        lay = self.index.sensors
        k = np.arange(len(boards))
        p_WS = rows[k[:, None], lay.board_pos[boards]]
        R_WS = rows[k[:, None, None], lay.board_R[boards]]
        spool = rows[:, lay.spool_pos] / self.config.spool.radius_m
        real = self.config.realism
        dipole = real.motor_dipole_A_m2 if real.motor_stray_field else 0.0
        field_S = fast_sensors.ambient_field_S(p_WS, R_WS, self.spread.mag_offset_S[boards], spool, self.motor_pos_W,
                                               self._motor_radial, MOTOR_GEAR_RATIO, dipole, self.earth_W)
        frac = self.mags.coil_fractions(t_conv_s)
        coil = self.mags.pulse[0]
        if coil >= 0 and np.any(frac > 0):
            p_WM = p_WS + np.einsum("kij,kj->ki", R_WS, self.spread.mag_offset_S[boards])
            R_WSc = rows[:, lay.board_R[coil]]
            p_WSc = rows[:, lay.board_pos[coil]]
            R_WC = R_WSc @ self._R_SC[coil]
            p_WC = p_WSc + R_WSc @ self.spread.coil_offset_S[coil]
            p_C = np.einsum("kji,kj->ki", R_WC, p_WM - p_WC)            # R_WC^T (p - c)
            B_W = np.einsum("kij,kj->ki", R_WC, self.coil_current_A * self.coil_field.field_C(p_C))
            B_W = np.where((boards != coil)[:, None], frac[:, None] * B_W, 0.0)
            field_S = field_S + np.einsum("kji,kj->ki", R_WS, B_W)
        return field_S

    def _read_magnetometers(self, boards: np.ndarray, t_read_s: np.ndarray, rows: np.ndarray,
                            times: np.ndarray) -> np.ndarray:
        """The bits each of ``boards`` returns when read at ``t_read_s`` (k,), (k, 3) T."""
        fresh, t_conv = self.mags.latch(boards, t_read_s)
        if len(fresh):
            at = np.clip(np.searchsorted(times, t_conv, side="right") - 1, 0, len(times) - 1)
            self.mags.fill(fresh, self._true_fields_S(fresh, rows[at], t_conv))
        return self.mags.values(boards)

    def _mag_rounds(self, polls: list, rows: np.ndarray, times: np.ndarray) -> list[MagRound]:
        """The rounds of one burst, their fresh conversions evaluated in one batch."""
        coil = polls[0].coil
        boards = self._receivers[coil]
        mags = self.mags
        tick_s = self.timing.tick_s
        fresh_b, fresh_t, fresh_pos, fresh_round = [], [], [], []
        for r, p in enumerate(polls):
            fb, tc = mags.latch(boards, p.tick * tick_s)
            fresh_b.append(fb)
            fresh_t.append(tc)
            fresh_pos.append(np.searchsorted(boards, fb))
            fresh_round.append(np.full(len(fb), r))
        fb, tc = np.concatenate(fresh_b), np.concatenate(fresh_t)
        values = np.empty((0, 3))
        if len(fb):
            at = np.clip(np.searchsorted(times, tc, side="right") - 1, 0, len(times) - 1)
            values = mags.measure(fb, self._true_fields_S(fb, rows[at], tc))
        current = mags.values(boards)
        out, start = [], 0
        for r, p in enumerate(polls):
            m = len(fresh_b[r])
            current[fresh_pos[r]] = values[start:start + m]
            start += m
            out.append(MagRound(p.tick * tick_s, coil, boards.copy(), current.copy()))
        mags.value_T[boards] = current
        return out

    # --- records ------------------------------------------------------------
    def _finish_sweep(self, t_s: float, rows: np.ndarray, times: np.ndarray) -> AttitudeFrame:
        """The frame of a sweep whose blocks latched their sensor rows in ``_sweep_rows``."""
        n, cfg, sp, lay = self.config.n_boards, self.config.sensors, self.spread, self.index.sensors
        b = np.arange(n)
        mine = self._sweep_rows                                          # (boards, nsensor)
        q_WS = mine[b[:, None], lay.board_quat][:, [1, 2, 3, 0]]     # MuJoCo's w x y z -> x y z w
        accel_true = mine[b[:, None], lay.accel]
        gyro_true = mine[b[:, None], lay.gyro]
        mag = self._read_magnetometers(b, self._sweep_t.copy(), rows, times)
        self.imu.advance(self._sweep_t - self._last_block_t, np.linalg.norm(gyro_true, axis=1))
        self._last_block_t = self._sweep_t.copy()
        accel = accel_true + sp.accel_bias_S + self.rng.normal(0.0, cfg.accel_noise_m_s2, (n, 3))
        gyro = gyro_true + sp.gyro_bias_S + self.rng.normal(0.0, cfg.gyro_noise_rad_s, (n, 3))
        return AttitudeFrame(t_s, self._sweep_t.copy(), self.imu.report(q_WS), accel, gyro, mag)

    def _truth(self, t_s: float, row: np.ndarray) -> GroundTruth:
        lay = self.index.sensors
        pivots = row[lay.pivots]
        quat = row[lay.body_quat][:, [1, 2, 3, 0]]
        return GroundTruth(t_s, pivots, quat, self._tension(row[lay.tendon_len]))

    def _spool_state(self, t_s: float, row: np.ndarray) -> SpoolState:
        lay, r = self.index.sensors, self.config.spool.radius_m
        sp = self.spools
        return SpoolState(t_s, sp.reported_position_rad(row[lay.spool_pos] / r), sp.reported_velocity_rad_s(row[lay.spool_vel] / r),
                          sp.goal_velocity_rad_s.copy(), sp.torque_enabled.copy(), self._present_current_A(row))

    def _present_current_A(self, row: np.ndarray) -> np.ndarray:
        """The servos' Present Current: the tendon's torque on the horn over the torque constant, with
        noise, in register units; a torque-off servo draws none."""
        c = self.config.spool
        current = self._tension(row[self.index.sensors.tendon_len]) * c.radius_m / c.torque_constant_Nm_per_A
        current = current + self.rng.normal(0.0, c.current_noise_A, current.shape)
        if c.current_unit_A > 0:
            current = np.round(current / c.current_unit_A) * c.current_unit_A
        return np.where(self.spools.torque_enabled, current, 0.0)

    def _run(self, events: list, end_tick: int) -> list[Record]:
        """Simulate through ``end_tick`` and turn these bus events (and truth/spool ticks) into records."""
        tick_s = self.timing.tick_s
        rows, times = self._simulate(end_tick * tick_s)

        t1, last, dt = times[1] if len(times) > 1 else np.inf, len(times) - 1, self.dt_s

        def row_at(t: float) -> int:
            """The row of the step that t falls in (row 0: the previous chunk's last step)."""
            return 0 if t < t1 else min(last, 1 + int((t - t1) / dt + 1e-9))

        timed: list[tuple[int, int, Record]] = []
        while self._truth_tick <= end_tick:
            t = self._truth_tick * tick_s
            timed.append((self._truth_tick, 0, self._truth(t, rows[row_at(t)])))
            self._truth_tick += self._truth_period
        while self._spool_tick <= end_tick:
            t = self._spool_tick * tick_s
            timed.append((self._spool_tick, 1, self._spool_state(t, rows[row_at(t)])))
            self._spool_tick += self._spool_period
        polls: list[schedule.MagPoll] = []
        for i, ev in enumerate(events):
            t = ev.tick * tick_s
            if isinstance(ev, schedule.BlockRead):
                self._sweep_rows[ev.board] = rows[row_at(t)]
                self._sweep_t[ev.board] = t
                if ev.last_in_sweep:
                    timed.append((ev.tick, 2, self._finish_sweep(t, rows, times)))
            elif isinstance(ev, schedule.MagPoll):
                polls.append(ev)
                if i + 1 == len(events) or not isinstance(events[i + 1], schedule.MagPoll):
                    timed.extend((p.tick, 2, r) for p, r in zip(polls, self._mag_rounds(polls, rows, times)))
                    polls = []
            elif ev.on:
                self.mags.coil_on(ev.coil, t)
            else:
                self.mags.coil_off(t)
        timed.sort(key=lambda x: (x[0], x[1]))
        return [r for _, _, r in timed]

    def run_until(self, t_s: float) -> list[Record]:
        """All records stamped up to and including ``t_s``, in time order."""
        end_tick = int(np.floor(t_s / self.timing.tick_s + 1e-9))
        out: list[Record] = []
        while True:
            events = []
            while self._next_event.tick <= end_tick and len(events) < 4 * self.config.n_boards:
                events.append(self._next_event)
                self._next_event = next(self._events)
            chunk_end = events[-1].tick if events and self._next_event.tick <= end_tick else end_tick
            out.extend(self._run(events, chunk_end))
            if chunk_end >= end_tick:
                return out

    def next_frame(self) -> list[Record]:
        """Records up to and including the next AttitudeFrame (one control step)."""
        events = []
        while len(events) < schedule.MAX_EVENTS_PER_FRAME:
            ev = self._next_event
            self._next_event = next(self._events)
            events.append(ev)
            if isinstance(ev, schedule.BlockRead) and ev.last_in_sweep:
                return self._run(events, ev.tick)
        raise schedule.ScheduleError(f"simulation: the bus schedule ran {len(events)} events without an attitude "
                                     f"frame (from t = {events[0].tick * self.timing.tick_s:.6f} s): it cannot advance")
