"""The paper's four estimation scenarios (Experimental Setup), deterministic for a seed.

* ``2d-curl``: slow single-tendon curls with bending held in a plane.
* ``2d-obstacle``: the same against a box the estimator does not know of.
* ``3d-curl``: single-tendon curls, freely suspended, in 3D.
* ``3d-hand``: tendons slack (servos torque-off), a hand bending the chain in
  3D past the actuated workspace, with some twist.

and the paper's two drift recordings (Drift and Hysteresis):

* ``cyclic``: one tendon, pull-release cycles of half a spool turn, 10 s each.
* ``hold``: one tendon curls the robot in 5 s and holds it there.

and the two calibration sessions (docs/calibration.md), ordinary recordings that ``tdcr calibrate`` reads:

* ``iron-session``: the boards turned by hand in the Earth field, coils off (``plants/sim/iron_rig.py``).
* ``init-window``: hanging still and straight for q^0, then eight bends in eight directions (each
  tendon alone, then each adjacent pair together), ~5 s each, with the coils pulsing.
* ``loaded-session``: every tendon wound together in steps (co-contraction: the chain stays straight
  and is squeezed by their summed tension), each level held while the coils pulse, then released.

A scenario builds its plant and then drives it once per attitude frame, as
the paper's operator did: the active spool tracks
p*(t) = p_0 + A/2 [1 - cos(2 pi t / T)] on its encoder (the paper's cyclic
profile), the other servos are torque-off so their tendons pay out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from tdcr.plants.measurements import Record, SpoolState
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.iron_rig import IronSession
from tdcr.plants.sim.model import Box
from tdcr.plants.sim.plant import HandForce, SimPlant

NAMES = ("2d-curl", "2d-obstacle", "3d-curl", "3d-hand")
#: the paper's drift recordings (no ground truth there): 50 pull-release cycles of half a spool turn, 10 s each;
#: one curled configuration held still
DRIFT_NAMES = ("cyclic", "hold")
#: the calibration sessions
SESSION_NAMES = ("iron-session", "init-window", "loaded-session")
#: every scenario by name
ALL_NAMES = NAMES + DRIFT_NAMES + SESSION_NAMES
#: the initialization window: still this long (q^0), then each stroke this long
WINDOW_STILL_S = 3.0
WINDOW_STROKE_S = 5.0


@dataclass(frozen=True)
class CurlProgram:
    """Encoder tracking of p*(t) on one spool; the others torque-off."""

    tendon: int
    amplitude_rad: float
    period_s: float
    start_s: float = 1.0
    gain_per_s: float = 4.0
    hold: bool = False  # stop at the top of the first stroke and stay there

    def _tau(self, t_s: float) -> float:
        tau = max(0.0, t_s - self.start_s)
        return min(tau, 0.5 * self.period_s) if self.hold else tau

    def target_rad(self, t_s: float) -> float:
        tau = self._tau(t_s)
        return 0.5 * self.amplitude_rad * (1.0 - np.cos(2 * np.pi * tau / self.period_s))

    def target_rate_rad_s(self, t_s: float) -> float:
        if t_s < self.start_s or (self.hold and t_s - self.start_s >= 0.5 * self.period_s):
            return 0.0
        tau = t_s - self.start_s
        return 0.5 * self.amplitude_rad * (2 * np.pi / self.period_s) * np.sin(2 * np.pi * tau / self.period_s)


class WindowProgram:
    """The initialization window's bends: each stroke pulls its tendons by A/2 [1 - cos(2 pi tau / T)] from where
    their spools were at the stroke's start and pays their antagonists out by as much (all servos on, as an
    operator drives the pairs mirrored); the chain is straight again at each stroke's end."""

    def __init__(self, strokes: tuple[tuple[int, ...], ...], amplitude_rad: tuple[float, ...],
                 still_s: float = WINDOW_STILL_S, stroke_s: float = WINDOW_STROKE_S) -> None:
        if len(amplitude_rad) != len(strokes):
            raise ValueError(f"window: expected one amplitude per stroke ({len(strokes)}), got {len(amplitude_rad)}")
        self.strokes, self.amplitude_rad, self.still_s, self.stroke_s = strokes, amplitude_rad, still_s, stroke_s
        self.reset()

    def reset(self) -> None:
        self._stroke = -1
        self._start_rad: np.ndarray | None = None

    @property
    def seconds(self) -> float:
        return self.still_s + len(self.strokes) * self.stroke_s

    def stroke_at(self, t_s: float) -> int:
        """The stroke under way at t (-1 while still or after the last)."""
        k = int(np.floor((t_s - self.still_s) / self.stroke_s))
        return k if t_s >= self.still_s and k < len(self.strokes) else -1

    def drive(self, plant, t_s: float, spool_position_rad: np.ndarray) -> None:
        n = plant.config.tendons.count
        k = self.stroke_at(t_s)
        if k != self._stroke:
            self._stroke, self._start_rad = k, np.array(spool_position_rad, dtype=float)
            plant.set_torque_enabled(np.ones(n, dtype=bool))
        v = np.zeros(n)
        if k >= 0:
            tau = t_s - self.still_s - k * self.stroke_s
            w, a = 2 * np.pi / self.stroke_s, self.amplitude_rad[k]
            sign = np.zeros(n)
            for i in self.strokes[k]:
                sign[i], sign[(i + n // 2) % n] = 1.0, -1.0
            target = self._start_rad + sign * 0.5 * a * (1.0 - np.cos(w * tau))
            v = sign * 0.5 * a * w * np.sin(w * tau) + 4.0 * (target - spool_position_rad)
        plant.command(v)


class CoContractionProgram:
    """Every spool wound together to each level (rad from where it started), ramped at ``ramp_rad_s``, held
    ``hold_s``; then unwound to the start. The antagonists' pulls cancel: the chain stays straight."""

    def __init__(self, levels_rad: tuple[float, ...], still_s: float = 3.0, hold_s: float = 8.0,
                 ramp_rad_s: float = 0.3) -> None:
        self.levels_rad, self.still_s, self.hold_s, self.ramp_rad_s = levels_rad, still_s, hold_s, ramp_rad_s
        self.reset()

    def reset(self) -> None:
        self._start_rad: np.ndarray | None = None

    def target_rad(self, t_s: float) -> float:
        """The common winding (rad) at time t: a staircase of ramps and holds, then back to 0."""
        t, level = t_s - self.still_s, 0.0
        if t <= 0:
            return 0.0
        for target in (*self.levels_rad, 0.0):
            ramp = abs(target - level) / self.ramp_rad_s
            if t < ramp:
                return level + np.sign(target - level) * self.ramp_rad_s * t
            t -= ramp
            level = target
            if t < self.hold_s:
                return level
            t -= self.hold_s
        return 0.0

    def drive(self, plant, t_s: float, spool_position_rad: np.ndarray) -> None:
        n = plant.config.tendons.count
        if self._start_rad is None:
            self._start_rad = np.array(spool_position_rad, dtype=float)
            plant.set_torque_enabled(np.ones(n, dtype=bool))
        rate = (self.target_rad(t_s + 0.05) - self.target_rad(t_s)) / 0.05
        plant.command(rate + 4.0 * (self._start_rad + self.target_rad(t_s) - spool_position_rad))


@dataclass(frozen=True)
class IronSessionScenario:
    """The iron session: no physics of the chain, the boards in a hand (``plants/sim/iron_rig.py``)."""

    name: str = "iron-session"

    def make_plant(self, config: RobotConfig, seed: int, robot_seed: int | None = None, **kwargs) -> IronSession:
        return IronSession(config, seed=seed, robot_seed=robot_seed, **kwargs)

    def frames(self, plant: IronSession, until_s: float) -> Iterator[list[Record]]:
        while plant.time_s < until_s:
            yield plant.next_frame()


@dataclass(frozen=True)
class HandProgram:
    """Smooth random hand paths: each held module's target moves on a Lissajous curve."""

    modules: tuple[int, ...]
    rest_W: tuple[tuple[float, float, float], ...]
    amplitude_m: tuple[float, float, float]
    frequency_hz: tuple[float, float, float]
    phase_rad: tuple[float, float, float]
    twist_Nm: float
    start_s: float = 1.0

    def hand_at(self, t_s: float) -> HandForce | None:
        if t_s < self.start_s:
            return None
        tau = t_s - self.start_s
        ramp = min(1.0, tau / 2.0)
        a, f, ph = (np.asarray(v) for v in (self.amplitude_m, self.frequency_hz, self.phase_rad))
        offset = ramp * a * np.sin(2 * np.pi * f * tau + ph)
        targets = tuple(tuple(np.asarray(r) + offset * (k + 1) / len(self.modules)) for k, r in enumerate(self.rest_W))
        twist = ramp * self.twist_Nm * np.sin(2 * np.pi * 0.07 * tau)
        # the twist torque acts about the chain's hanging axis
        return HandForce(self.modules, torque_W=(0.0, 0.0, float(twist)), target_W=targets)


@dataclass(frozen=True)
class Scenario:
    """A named plant setup and the program that drives it."""

    name: str
    planar: bool
    obstacles: tuple[Box, ...]
    curl: CurlProgram | None
    hand: HandProgram | None
    window: WindowProgram | CoContractionProgram | None = None

    def make_plant(self, config: RobotConfig, seed: int, **kwargs) -> SimPlant:
        plant = SimPlant(config, seed=seed, planar=self.planar, obstacles=self.obstacles, **kwargs)
        self.start(plant)
        return plant

    def start(self, plant: SimPlant) -> None:
        n = plant.config.tendons.count
        if self.curl is not None:
            enabled = np.zeros(n, dtype=bool)
            enabled[self.curl.tendon] = True
        else:
            enabled = np.zeros(n, dtype=bool)
        if self.window is not None:
            self.window.reset()
        plant.set_torque_enabled(enabled)

    def frames(self, plant: SimPlant, until_s: float) -> Iterator[list[Record]]:
        """Drive ``plant`` frame by frame until ``until_s``; yield each frame's records."""
        spool = np.zeros(plant.config.tendons.count)
        while plant.time_s < until_s:
            self.drive(plant, plant.time_s, spool)
            records = plant.next_frame()
            for r in records:
                if isinstance(r, SpoolState):
                    spool = r.position_rad
            yield records

    def drive(self, plant: SimPlant, t_s: float, spool_position_rad: np.ndarray) -> None:
        """Set the commands for the next frame from the encoder reading (called every frame)."""
        n = plant.config.tendons.count
        v = np.zeros(n)
        if self.window is not None:
            self.window.drive(plant, t_s, spool_position_rad)
            return
        if self.curl is not None:
            c = self.curl
            err = c.target_rad(t_s) - spool_position_rad[c.tendon]
            v[c.tendon] = c.target_rate_rad_s(t_s) + c.gain_per_s * err
        plant.command(v)
        if self.hand is not None:
            plant.set_hand(self.hand.hand_at(t_s))


def build(name: str, config: RobotConfig, seed: int) -> Scenario | IronSessionScenario:
    """The scenario ``name`` for this robot, its free parameters drawn from ``seed``."""
    every = ALL_NAMES
    if name not in every:
        raise ValueError(f"scenario: expected one of {', '.join(every)}, got {name!r}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, every.index(name)]))
    L, N = config.pivot_spacing_m, config.n_modules
    # tendon travel that bends every joint ~20 deg: N * r_t * 0.35 rad, on the spool radius
    full = N * config.tendons.routing_radius_m * 0.35 / config.spool.radius_m
    if name in ("2d-curl", "2d-obstacle"):
        tendon = int(rng.choice([0, 2]))
        curl = CurlProgram(tendon, amplitude_rad=float(full * rng.uniform(0.8, 1.0)), period_s=float(rng.uniform(12, 16)))
        obstacles: tuple[Box, ...] = ()
        if name == "2d-obstacle":
            side = 1.0 if tendon == 0 else -1.0
            x = side * float(rng.uniform(0.055, 0.07))
            obstacles = (Box((x + side * 0.04, 0.0, -0.6 * N * L), (0.04, 0.08, 0.3 * N * L)),)
        return Scenario(name, True, obstacles, curl, None)
    if name == "iron-session":
        return IronSessionScenario()
    if name == "loaded-session":
        # the slack taken up, then 4, 8, 12 and 16 mm of tendon wound in (~3-12 N per tendon here)
        slack_rad = config.tendons.initial_slack_m / config.spool.radius_m
        levels = tuple(float(slack_rad + w / config.spool.radius_m) for w in (0.004, 0.008, 0.012, 0.016))
        return Scenario(name, False, (), None, None, CoContractionProgram(levels))
    if name == "init-window":
        k = config.tendons.count
        strokes = tuple((i,) for i in range(k)) + tuple((i, (i + 1) % k) for i in range(k))
        # two tendons together bend ~1.4x as far: the pairs pull 0.7 of a single stroke
        amplitude = tuple(float(0.6 * full * (1.0 if len(st) == 1 else 0.7)) for st in strokes)
        return Scenario(name, False, (), None, None, WindowProgram(strokes, amplitude))
    if name in DRIFT_NAMES:
        tendon = int(rng.integers(0, config.tendons.count))
        # half a spool turn (the paper), or the stroke that bends every joint ~20 deg if that is shorter
        stroke = float(min(np.pi, 1.2 * full))
        if name == "cyclic":
            return Scenario(name, False, (), CurlProgram(tendon, stroke, 10.0), None)
        return Scenario(name, False, (), CurlProgram(tendon, stroke, 10.0, hold=True), None)
    if name == "3d-curl":
        curl = CurlProgram(int(rng.integers(0, config.tendons.count)), amplitude_rad=float(full * rng.uniform(1.0, 1.3)),
                           period_s=float(rng.uniform(10, 14)))
        return Scenario(name, False, (), curl, None)
    # 3d-hand: hold a middle and the tip module
    mods = (max(1, N // 2), N)
    rest = tuple((0.0, 0.0, -(m - 0.5) * L) for m in mods)
    amp = tuple(float(a) for a in rng.uniform(0.5, 0.8, 3) * np.array([0.5, 0.5, 0.25]) * N * L)
    freq = tuple(float(f) for f in rng.uniform(0.04, 0.09, 3))
    phase = tuple(float(p) for p in rng.uniform(-np.pi, np.pi, 3))
    hand = HandProgram(mods, rest, amp, freq, phase, twist_Nm=float(rng.uniform(0.01, 0.03)))
    return Scenario(name, False, (), None, hand)
