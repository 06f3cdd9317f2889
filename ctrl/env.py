"""TendonRobotEnv: a Gymnasium environment over a plant and an observer, with a height or a shape task.

One step is one attitude frame (about 60 ms): the action's spool velocities
go to the plant, the frame's records go through the observer, and the
observation is the observer's output (backbone points, joint directions,
tip height), the spool positions relative to the trial's reference and the
task's target. The env sees only what a real robot produces (the boundary,
DESIGN.md): the plant comes by name from ``plants.factory.make_plant`` and the
observer is built from files made from records (a joint model, a calibration,
an identified model). Ground truth reaches the env through one path,
``_truth_for_info``, and leaves it only in ``info`` (sim only), keys prefixed
``true_``, for scoring.

``reset`` runs the paper's trial start: the observer captures q^0 while the
robot hangs straight (its first 0.5 s), then ``settle_s`` at zero command;
the median spool position over the settle is the reference (spool_rad = 0
there, and the PID never unwinds past it).

Safety (``terminated``), from measurements only: a joint estimated pressed into
its stop (past its bend limit by STOP_MARGIN_DEG) for longer than
``limit_hold_s``; a tendon whose tension, from its servo's Present Current
(T = I k_t / r_spool, smoothed over ~0.1 s), exceeds ``max_tension_N``; or a plant fault. In sim the
true tension is checked beside it, only to report in ``info`` whether the
measured limit fired in time (``true_tension_N``, ``true_over_tension_unflagged_s``).
Time limits come from the TimeLimit wrapper (``max_episode_steps`` at registration).
"""

from __future__ import annotations

from numbers import Integral
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from scipy.spatial.transform import Rotation

from tdcr.estimation.chain import joint_bends_rad
from tdcr.estimation.compression import smoothed_current, tension_from_current_N
from tdcr.estimation.estimate import Estimate
from tdcr.plants.checks import check_real, check_seed
from tdcr.plants.factory import PLANT_KINDS, PLANT_METHODS, make_plant
from tdcr.plants.measurements import GroundTruth, SpoolState
from tdcr.plants.robot import RobotConfig

TASKS = ("height", "shape")
#: what ``reset(options=...)`` takes, per task
RESET_OPTIONS = {"height": {"target_height_m"}, "shape": {"target_backbone_m"}}
#: the reward's error scale: an error of this size costs 1 per step
REWARD_SCALE_M = 0.010
#: a joint this far past its bend limit is pressed into its stop
STOP_MARGIN_DEG = 2.5
#: the default tension limit, as a share of the servos' stall tension (the current limit): the height hold's
#: 500 g load pulls ~21 N, the stall is 30 N
TENSION_SHARE_OF_STALL = 0.9
#: the observation's clock saturates here (a day)
MAX_TIME_S = 86400.0


def _check_number(name: str, value, lo: float, hi: float, unit: str, *, lo_open: bool = False) -> None:
    try:
        check_real(value, name, lo, hi, lo_open=lo_open, unit=unit)
    except ValueError as err:
        raise ValueError(f"env: {err}") from None


def episode_plant_seed(seed: int) -> int:
    """The plant seed ``reset(seed=seed)`` draws for the episode: the simulated robot a device emulator must run
    (``tdcr emulate --seed``) to be the one the direct simulation of that seed drives."""
    rng, _ = gym.utils.seeding.np_random(seed)
    return int(rng.integers(0, 2**31 - 1))


def height_reward(achieved_m: float | np.ndarray, desired_m: float | np.ndarray) -> float | np.ndarray:
    """The height task's reward: minus the height error in units of 10 mm (a pure function of the two)."""
    return -np.abs(np.asarray(achieved_m) - np.asarray(desired_m)) / REWARD_SCALE_M


def shape_reward(achieved_W: np.ndarray, desired_W: np.ndarray) -> float:
    """The shape task's reward: minus the RMS distance of the backbone points p_1..p_N, in units of 10 mm."""
    d = np.linalg.norm(np.asarray(achieved_W)[1:] - np.asarray(desired_W)[1:], axis=-1)
    return -float(np.sqrt(np.mean(d**2))) / REWARD_SCALE_M


def arc_backbone(config: RobotConfig, bend_per_joint_rad: float, azimuth_rad: float) -> np.ndarray:
    """Backbone points (N + 1, 3) of a constant-curvature bend: every joint turned by the same angle
    in the plane at ``azimuth_rad`` (toward +x at 0)."""
    n, L = config.n_modules, config.pivot_spacing_m
    tilt = bend_per_joint_rad * np.arange(1, n + 1)
    u = np.column_stack([np.sin(tilt) * np.cos(azimuth_rad), np.sin(tilt) * np.sin(azimuth_rad), -np.cos(tilt)])
    return np.vstack([np.zeros(3), L * np.cumsum(u, axis=0)])


class TendonRobotEnv(gym.Env):
    """See the module docstring.

    Parameters
    ----------
    task : "height" or "shape"
    config : the robot (default: the paper's, with ``n_modules`` if given)
    n_modules : shorthand for a robot of that many modules (the height-hold demo used 8)
    plant : a plant kind for ``plants.factory.make_plant`` ("sim", default) or a plant object with its methods
    observer : an observer variant name ("fused" by default) or an observer object
    joint_model, calibration : the fused and magnetic observers' files (objects or paths): a joint model and a
        calibration made by ``tdcr calibrate``. ``gym.make("tdcr/HeightHold-v0")`` makes both for the simulated
        robot (``tdcr.experiments.sim_robot``); a TendonRobotEnv built directly needs them given.
    model : an identified model (``tdcr identify``; object or path), for the shape task's reachable targets
    target_height_m : the height task's target (None: drawn per episode in [10, 60] mm)
    robot : which robot the plant factory builds (sim: its manufacturing spread; fixed across episodes)
    active_tendons : the servos with torque on (None: all); the others are torque-off, their tendons
        pay out freely and their entries of the action are ignored. The height task uses one tendon,
        chosen before the trial (the paper); holding an antagonist would buckle the chain into a zig-zag.
    max_tension_N : the measured tension limit (default: 90 % of ``config.spool.stall_tension_N``, 27 N)
    record_sink : called with every measurement record the plant emits (e.g. a RecordingWriter's write)
    compensate_compression : the fused observer shortens its links by the tendons' tension (servo
        current; estimation/compression.py); False keeps the paper's fixed link length
    shape_targets : the shape task's targets when none is given: "reachable" (a shape of the identified
        two-pair model, ``ctrl/shape_model.py``, both pairs within 70 % of their range) or "arc" (constant
        curvature, 1-4 deg per joint toward a tendon; not all of it reachable by tendons)
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 16}

    def __init__(self, task: str = "height", *, config: RobotConfig | None = None, n_modules: int | None = None,
                 plant: Any = "sim", observer: Any = "fused", joint_model=None, calibration=None, model=None,
                 target_height_m: float | None = 0.040, robot: int = 0, settle_s: float = 2.0,
                 limit_hold_s: float = 5.0, max_tension_N: float | None = None,
                 active_tendons: tuple[int, ...] | None = None,
                 render_mode: str | None = None, record_sink=None, shape_targets: str = "reachable",
                 compensate_compression: bool = True) -> None:
        if task not in TASKS:
            raise ValueError(f"env: expected task one of {', '.join(TASKS)}, got {task!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"env: expected render_mode one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if config is None:
            config = RobotConfig() if n_modules is None else RobotConfig(n_modules=n_modules)
        elif n_modules is not None and n_modules != config.n_modules:
            raise ValueError(f"env: expected n_modules to match the config ({config.n_modules}), got {n_modules}")
        if shape_targets not in ("reachable", "arc"):
            raise ValueError(f"env: expected shape_targets 'reachable' or 'arc', got {shape_targets!r}")
        reach = config.n_modules * config.pivot_spacing_m
        if target_height_m is not None:
            _check_number("target_height_m", target_height_m, 0.0, 2 * reach, "m")
        _check_number("settle_s", settle_s, 0.0, MAX_TIME_S, "s")
        _check_number("limit_hold_s", limit_hold_s, 0.0, MAX_TIME_S, "s", lo_open=True)
        if max_tension_N is None:  # below the servos' stall: a limit that fires before the current limit does
            max_tension_N = TENSION_SHARE_OF_STALL * config.spool.stall_tension_N
        _check_number("max_tension_N", max_tension_N, 0.0, 1e6, "N", lo_open=True)
        try:
            check_seed(robot, "robot")
        except ValueError as err:
            raise ValueError(f"env: {err}") from None
        if not isinstance(compensate_compression, bool):
            raise ValueError(f"env: compensate_compression: expected True or False, got {compensate_compression!r}")
        if isinstance(plant, str) and plant not in PLANT_KINDS:
            raise ValueError(f"env: expected plant one of {', '.join(PLANT_KINDS)} or a plant object, got {plant!r}")
        if plant == "hardware":
            missing = [k for k in ("servo_port", "sensor_port") if not getattr(config.hardware, k)]
            if missing:
                raise ValueError(f"env: plant 'hardware' expects the robot TOML's [hardware] {' and '.join(missing)}, "
                                 "got none (or pass a RobotPlant object)")
        missing = [m for m in PLANT_METHODS if not callable(getattr(plant, m, None))]
        if not isinstance(plant, str) and missing:
            raise ValueError(f"env: expected plant 'sim' or a plant object with {', '.join(PLANT_METHODS)}, got "
                             f"{type(plant).__name__} without {', '.join(missing)}")
        self.task, self.config, self.render_mode = task, config, render_mode
        self.shape_targets = shape_targets
        self.compensate_compression = compensate_compression
        self.robot, self.settle_s = robot, settle_s
        self.limit_hold_s, self.max_tension_N = limit_hold_s, max_tension_N
        self.fixed_target_m = target_height_m
        self._plant_spec, self._observer_spec = plant, observer
        self.record_sink = record_sink
        self.plant = None
        self.observer = None
        n, L, k = config.n_modules, config.pivot_spacing_m, config.tendons.count
        try:
            active = tuple(range(k)) if active_tendons is None else tuple(active_tendons)
        except TypeError:
            raise ValueError(f"env: expected active tendons as a sequence among 0..{k - 1}, got {active_tendons!r}") from None
        if not active or any(isinstance(i, bool) or not isinstance(i, Integral) or not 0 <= i < k for i in active):
            raise ValueError(f"env: expected active tendons among 0..{k - 1} (integers), got {active_tendons!r}")
        active = tuple(int(i) for i in active)
        self.active = np.zeros(k, dtype=bool)
        self.active[list(active)] = True
        v = config.spool.velocity_limit_rad_s
        self.action_space = spaces.Box(-v, v, shape=(k,), dtype=np.float32)
        reach = n * L
        obs = {
            "backbone_m": spaces.Box(-reach, reach, shape=(n + 1, 3), dtype=np.float32),
            "directions": spaces.Box(-1.0, 1.0, shape=(n, 3), dtype=np.float32),
            "tip_height_m": spaces.Box(0.0, 2 * reach, shape=(1,), dtype=np.float32),
            "spool_rad": spaces.Box(-1e3, 1e3, shape=(k,), dtype=np.float32),
            "time_s": spaces.Box(0.0, MAX_TIME_S, shape=(1,), dtype=np.float32),
        }
        if task == "height":
            obs["target_height_m"] = spaces.Box(0.0, 2 * reach, shape=(1,), dtype=np.float32)
        else:
            obs["target_backbone_m"] = spaces.Box(-reach, reach, shape=(n + 1, 3), dtype=np.float32)
        self.observation_space = spaces.Dict(obs)
        self._joint_model, self._calibration, self._model = self._load_files(joint_model, calibration, model)
        if isinstance(observer, str) and observer in ("fused", "magnetic") and (
                self._joint_model is None or self._calibration is None):
            raise ValueError(f"env: the {observer} observer expects a joint model and a calibration (tdcr calibrate), "
                             "got " + " and ".join(n for n, v in (("no joint model", self._joint_model),
                                                                   ("no calibration", self._calibration)) if v is None)
                             + "; gym.make('tdcr/HeightHold-v0') makes both for the simulated robot")
        if task == "shape" and shape_targets == "reachable" and self._model is None:
            raise ValueError("env: the shape task's reachable targets expect an identified model (tdcr identify; "
                             "model=PATH), got none; or use shape_targets='arc'")
        self._fig = None

    # --- construction of the stateful parts ------------------------------------
    def _load_files(self, joint_model, calibration, model):
        """The observer's and the planner's files: objects as given, paths loaded and checked against the robot."""
        from pathlib import Path

        if isinstance(joint_model, (str, Path)):
            from tdcr.estimation.joint_model import load_joint_model

            joint_model = load_joint_model(joint_model)
        if isinstance(calibration, (str, Path)):
            from tdcr.estimation.calibration import RobotCalibration

            calibration = RobotCalibration.load(calibration, self.config.n_boards)
        if isinstance(model, (str, Path)):
            from tdcr.ctrl.identify import IdentifiedModel

            model = IdentifiedModel.load(model, self.config.n_modules)
        if joint_model is not None:
            joint_model.check_robot(self.config)
        if calibration is not None:
            calibration.check_robot(self.config.n_boards)
        return joint_model, calibration, model

    def _make_plant(self, seed: int):
        if isinstance(self._plant_spec, str):
            if self.plant is None:
                self.plant = make_plant(self._plant_spec, self.config, robot=self.robot, seed=seed)
                if self._plant_spec == "hardware":
                    self.plant.reset(seed)  # connects
            else:
                self.plant.reset(seed)
        else:
            self.plant = self._plant_spec
            self.plant.reset(seed)
        self.plant.set_torque_enabled(self.active)
        self.plant.command(np.zeros(self.config.tendons.count))

    def _make_observer(self):
        spec = self._observer_spec
        if not isinstance(spec, str):
            spec.reset()
            return spec
        if spec in ("fused", "magnetic"):
            from tdcr.estimation.fused import FusedObserver
            from tdcr.estimation.magnetic import MagneticObserver

            cal = self._calibration
            quality = cal.metadata.get("quality")
            found = quality.get("headings", "shared") if isinstance(quality, dict) else "shared"
            if found != "shared":
                raise ValueError(f"env: expected a calibration whose boards share one heading origin (powered together), "
                                 f"got one that found them {found}: the env fits no per-episode heading origins")
            cls = FusedObserver if spec == "fused" else MagneticObserver
            # boards powered together at each reset: the saved A_i, one shared origin, q^0 captured hanging straight;
            # the links shortened by the tendons' tension (the servos' current) when the calibration measured
            # the joints' axial stiffness (a loaded session)
            return cls.from_calibration(self.config.n_boards, self.config.pivot_spacing_m, self._joint_model, cal,
                                        headings="shared",
                                        spool=self.config.spool if self.compensate_compression else None)
        from tdcr.estimation.observers import make_observer

        return make_observer(spec, self.config)

    # --- the Gymnasium API -------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"env: expected reset options as a dict, got {type(options).__name__}")
        unknown = sorted(set(options or {}) - RESET_OPTIONS[self.task])
        if unknown:
            raise ValueError(f"env: expected reset options among {', '.join(sorted(RESET_OPTIONS[self.task]))}, "
                             f"got {', '.join(map(str, unknown))}")
        super().reset(seed=seed)
        plant_seed = int(self.np_random.integers(0, 2**31 - 1))
        self._make_plant(plant_seed)
        if self.observer is None or not isinstance(self._observer_spec, str):
            self.observer = self._make_observer()
        else:
            self.observer.reset()
        self._estimate: Estimate | None = None
        self.terminated = False
        self._spool = np.zeros(self.config.tendons.count)
        self._truth: GroundTruth | None = None
        self._current_A = np.zeros(self.config.tendons.count)
        self._true_unflagged_s = 0.0
        self.spool_reference_rad = np.zeros(self.config.tendons.count)
        self._at_limit_s = np.zeros(self.config.n_modules)
        self.faults = 0
        self.t0_s = 0.0
        self._to_base = Rotation.identity()
        self.target = self._draw_target(options or {})  # checked before the settle's work
        # q^0 capture (the observer's first frames) and the settle at zero command
        settle: list[np.ndarray] = []
        while self._estimate is None or self._estimate.t_s < self.settle_s:
            self._advance()
            if self._estimate is not None:
                settle.append(self._spool.copy())
        self.spool_reference_rad = np.median(settle, axis=0)
        self.t0_s = self._estimate.t_s
        # the robot's base frame (tendon 0 toward +x): the observer's world turned by the base's heading at q^0
        self._to_base = Rotation.from_rotvec([0.0, 0.0, -self._base_heading_rad()])
        return self._observation(), self._info()

    def step(self, action):
        if self.plant is None or getattr(self, "_estimate", None) is None:
            raise ResetNeeded("env: expected reset() before step()")
        if self.terminated:
            raise ResetNeeded("env: expected reset() after the episode terminated "
                               f"({self._terminated_because}); the spools were commanded to zero when it did")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != self.action_space.shape or not np.all(np.isfinite(a)):
            raise ValueError(f"env: expected a finite action of shape {self.action_space.shape}, got {np.shape(action)}")
        a = np.where(self.active, np.clip(a, self.action_space.low, self.action_space.high), 0.0)
        t_before = self._estimate.t_s
        fault = None
        try:
            self.plant.command(a)
            self._advance()
        except (RuntimeError, ValueError) as err:  # a plant or sensor fault ends the episode
            fault = str(err)
            self.faults += 1
        dt = self._estimate.t_s - t_before
        terminated, why = self._safety(dt, fault)
        if terminated:  # stop driving at once: on a real plant nothing else would
            self.terminated, self._terminated_because = True, why
            self.plant.command(np.zeros(self.config.tendons.count))
        reward = self._reward()
        info = self._info()
        if why:
            info["terminated_because"] = why
        return self._observation(), reward, terminated, False, info

    # --- internals -----------------------------------------------------------------
    def _advance(self) -> None:
        """One attitude frame of records through the observer (until it gives an estimate)."""
        while True:
            for r in self.plant.next_frame():
                if self.record_sink is not None:
                    self.record_sink(r)
                if isinstance(r, SpoolState):
                    self._spool = np.asarray(r.position_rad, dtype=float)
                    current = np.asarray(r.current_A, dtype=float)
                    if not np.all(np.isfinite(current)):  # fail closed: a tension limit that cannot be read is a fault
                        raise ValueError(f"a servo reported a non-finite Present Current at t = {r.t_s:.3f} s "
                                         f"({current.tolist()}): the tension limit cannot be checked")
                    # the servos' current smoothed over ~0.1 s (5 readings): one reading's noise is ~1 N of tension
                    self._current_A = smoothed_current(self._current_A, current)
                elif isinstance(r, GroundTruth):
                    self._truth_for_info(r)
                    continue  # the one path of ground truth: into info, never to the observer
                e = self.observer.update(r)
                if e is not None:
                    self._estimate = e
            if self._estimate is not None:
                return

    def _draw_target(self, options: dict):
        reach = self.config.n_modules * self.config.pivot_spacing_m
        if self.task == "height":
            if "target_height_m" in options:
                _check_number("target_height_m", options["target_height_m"], 0.0, 2 * reach, "m")
                return float(options["target_height_m"])
            if self.fixed_target_m is not None:
                return float(self.fixed_target_m)
            return float(self.np_random.uniform(0.010, 0.060))
        if "target_backbone_m" in options:
            t = np.asarray(options["target_backbone_m"], dtype=float)
            if t.shape != (self.config.n_modules + 1, 3):
                raise ValueError(f"env: expected target_backbone_m of shape {(self.config.n_modules + 1, 3)}, got {t.shape}")
            if not np.all(np.isfinite(t)) or np.any(np.abs(t) > reach):
                raise ValueError(f"env: target_backbone_m: expected finite points within the robot's reach "
                                 f"({reach:.3f} m), got {t.tolist()}")
            return t
        if self.shape_targets == "arc":
            bend = float(self.np_random.uniform(np.radians(1.0), np.radians(4.0)))
            tendon = int(self.np_random.integers(0, self.config.tendons.count))
            return arc_backbone(self.config, bend, 2 * np.pi * tendon / self.config.tendons.count)
        # a shape the tendons can make: both pairs pulled within 70 % of the identified range
        bend_map = self._model.bend_map
        a = self.np_random.uniform(-0.7, 0.7, 2) * bend_map.max_pull_rad
        return bend_map.backbone(float(a[0]), float(a[1]))

    def _base_heading_rad(self) -> float:
        """The base board's heading at q^0 in the observer's world (0 if the observer has no q^0)."""
        chain = getattr(self.observer, "chain", self.observer)
        q0 = getattr(chain, "q0", None)
        if q0 is None:
            return 0.0
        x_axis = Rotation.from_quat(q0[0]).apply([1.0, 0.0, 0.0])
        return float(np.arctan2(x_axis[1], x_axis[0]))

    def _observation(self) -> dict:
        e = self._estimate
        reach = self.config.n_modules * self.config.pivot_spacing_m
        obs = {
            "backbone_m": np.clip(self._backbone_base_m(), -reach, reach).astype(np.float32),
            "directions": np.clip(self._to_base.apply(np.array(e.directions_W)), -1.0, 1.0).astype(np.float32),
            "tip_height_m": np.array([np.clip(e.tip_height_m, 0.0, 2 * reach)], dtype=np.float32),
            "spool_rad": np.clip(self._spool - self.spool_reference_rad, -1e3, 1e3).astype(np.float32),
            "time_s": np.array([np.clip(e.t_s - self.t0_s, 0.0, MAX_TIME_S)], dtype=np.float32),
        }
        if self.task == "height":
            obs["target_height_m"] = np.array([self.target], dtype=np.float32)
        else:
            obs["target_backbone_m"] = np.clip(self.target, -reach, reach).astype(np.float32)
        return obs

    def _backbone_base_m(self) -> np.ndarray:
        """The estimated backbone in the robot's base frame (where the shape targets live)."""
        return self._to_base.apply(np.array(self._estimate.backbone_W))

    def _reward(self) -> float:
        if self.task == "height":
            return float(height_reward(self._estimate.tip_height_m, self.target))
        return shape_reward(self._backbone_base_m(), self.target)

    def _safety(self, dt_s: float, fault: str | None) -> tuple[bool, str | None]:
        if fault is not None:
            return True, f"plant fault: {fault}"
        bends = joint_bends_rad(self._estimate.directions_W)
        # a joint pressed into its stop: past the per-axis limit by the margin the stop only yields under
        # force (it holds within ~1 deg when merely reached; ~4 deg with the servo stalled)
        at_limit = bends >= self.config.bend_limit_rad + np.radians(STOP_MARGIN_DEG)
        self._at_limit_s = np.where(at_limit, self._at_limit_s + dt_s, 0.0)
        if np.any(self._at_limit_s > self.limit_hold_s):
            return True, f"joint pressed into its stop for over {self.limit_hold_s} s"
        sp = self.config.spool
        tension = tension_from_current_N(self._current_A, sp.radius_m, sp.torque_constant_Nm_per_A)
        over = np.max(tension) > self.max_tension_N
        if self._truth is not None:  # sim only: did the measured limit see what the physics did?
            truly_over = np.max(self._truth.tendon_tension_N) > self.max_tension_N
            self._true_unflagged_s = self._true_unflagged_s + dt_s if truly_over and not over else self._true_unflagged_s
        if over:
            return True, (f"tendon tension over {self.max_tension_N} N (tendon {int(np.argmax(tension))}: "
                          f"{np.max(tension):.1f} N from its servo's Present Current)")
        return False, None

    def _truth_for_info(self, truth: GroundTruth) -> None:
        """The one path of ground truth into the env: kept for ``info`` (scoring) and the sim-only safety check."""
        self._truth = truth

    def _info(self) -> dict:
        e = self._estimate
        info: dict[str, Any] = {"t_s": e.t_s, "health": e.health.copy(), "mag_fix_age_s": e.mag_fix_age_s.copy()}
        sp = self.config.spool
        info["tendon_tension_N"] = tension_from_current_N(self._current_A, sp.radius_m, sp.torque_constant_Nm_per_A)
        if self._truth is not None:  # sim only, for scoring
            L = self.config.pivot_spacing_m
            info["true_tip_height_m"] = float(self._truth.tip_height_m(L))
            info["true_backbone_m"] = self._truth.backbone_W.copy()
            info["true_tendon_tension_N"] = self._truth.tendon_tension_N.copy()
            info["true_over_tension_unflagged_s"] = float(self._true_unflagged_s)
        return info

    def set_tip_load(self, mass_kg: float) -> None:
        """Hang a tip load of ``mass_kg`` (sim only: on the robot a person hangs it)."""
        attach = getattr(self.plant, "attach_tip_load", None)
        if attach is None:
            raise ValueError("env: expected a simulated plant to set a tip load, got one without attach_tip_load")
        attach(mass_kg)

    # --- rendering -------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            return None
        import matplotlib

        if self.render_mode == "rgb_array":
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=(4, 4), dpi=80)
            FigureCanvasAgg(fig)
        else:
            import matplotlib.pyplot as plt

            if self._fig is None:
                self._fig = plt.figure(figsize=(4, 4))
            fig = self._fig
            fig.clf()
        ax = fig.add_subplot(projection="3d")
        self._draw(ax)
        if self.render_mode == "rgb_array":
            fig.canvas.draw()
            return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        matplotlib.pyplot.pause(0.001)
        return None

    def _draw(self, ax) -> None:
        reach = self.config.n_modules * self.config.pivot_spacing_m
        p = self._estimate.backbone_W
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "o-", color="tab:orange", label="estimate")
        if self._truth is not None:
            t = self._truth.backbone_W
            ax.plot(t[:, 0], t[:, 1], t[:, 2], "-", color="black", label="truth")
        if self.task == "shape":
            ax.plot(self.target[:, 0], self.target[:, 1], self.target[:, 2], "--", color="tab:blue", label="target")
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_zlim(-reach, 0.2 * reach)
        ax.set_title(f"t = {self._estimate.t_s - self.t0_s:.1f} s, h = {1e3 * self._estimate.tip_height_m:.1f} mm")
        ax.legend(loc="upper right", fontsize=7)

    def close(self) -> None:
        close = getattr(self.plant, "close", None)
        if callable(close):  # a real robot: zero, torque off, ports closed
            close()
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None
