"""An emulated robot: a SimPlant behind both device emulators, advanced in real time (``tdcr emulate``).

The servo-bus emulator's registers are the simulated spools (Goal Velocity and Torque Enable drive the
SimPlant's servos; Present Position, Velocity and Current are its spool states, as the Dynamixels
report them), and the sensor-stream emulator sends the SimPlant's attitude frames and magnetometer
rounds on the firmware's timing. The simulation advances in short chunks paced by the wall clock, each
chunk with the goals the servos hold when it starts, so a command reaches the physics within a chunk
(and the lead) of being written, as it would reach the real spools within a servo period.

The robot is powered up (its simulated time starts) when the host first talks to the servos, with every
servo's torque off. The tip load of the height-hold protocol is hung by the emulator, as a person would
hang it on the robot: ``load_at_s`` after the first non-zero Goal Velocity (the start of control).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from typing import Callable

import numpy as np

from tdcr.plants.hardware import xm540
from tdcr.plants.hardware.emulators.sensor_stream import SensorStreamEmulator
from tdcr.plants.hardware.emulators.servo_bus import ServoBusEmulator
from tdcr.plants.measurements import GroundTruth, SpoolState
from tdcr.plants.robot import RobotConfig


def _drain(records: queue.Queue):
    """The records put on ``records`` (lists of them), one by one, until None."""
    while (batch := records.get()) is not None:
        yield from batch


class SimServos:
    """The servo emulator's backend over a SimPlant's spools (register units <-> the spools' SI state).

    Each servo powers up at its own position within one turn (``initial_ticks``): the host must track
    positions relative to where it found them.
    """

    def __init__(self, config: RobotConfig, initial_ticks: np.ndarray) -> None:
        hw, sp = config.hardware, config.spool
        self.ids = tuple(hw.servo_ids)
        self.directions = np.array(hw.servo_directions, dtype=float)
        self._velocity_unit = sp.velocity_unit_rad_s
        self._tick_rad = sp.tick_rad
        self._current_unit = sp.current_unit_A
        self._initial = np.asarray(initial_ticks, dtype=np.int64)
        self._lock = threading.Lock()
        self._goal_units = np.zeros(len(self.ids), dtype=np.int64)
        self._torque = np.zeros(len(self.ids), dtype=bool)
        self._state: SpoolState | None = None
        self.changed = True
        self.first_motion_s: float | None = None  # sim time of the first non-zero goal

    def goal(self, servo_id: int, goal_velocity_units: int, torque_enabled: bool) -> None:
        k = self.ids.index(servo_id)
        with self._lock:
            self._goal_units[k] = goal_velocity_units
            self._torque[k] = torque_enabled
            self.changed = True

    def present(self, ids) -> dict[int, tuple[int, int, int]]:
        with self._lock:
            s = self._state
        out = {}
        for sid in ids:
            k = self.ids.index(sid)
            if s is None:
                out[sid] = (int(self._initial[k]), 0, 0)
                continue
            d = self.directions[k]
            out[sid] = (int(self._initial[k] + round(d * s.position_rad[k] / self._tick_rad)),
                        int(round(d * s.velocity_rad_s[k] / self._velocity_unit)),
                        int(round(d * s.current_A[k] / self._current_unit)))
        return out

    def update(self, state: SpoolState) -> None:
        with self._lock:
            self._state = state

    def apply(self, plant, t_s: float) -> None:
        """Hand the goals to the simulated spools (the sim thread, between chunks)."""
        with self._lock:
            if not self.changed:
                return
            self.changed = False
            goal = self._goal_units * self._velocity_unit * self.directions
            torque = self._torque.copy()
        plant.set_torque_enabled(torque)
        plant.command(np.where(torque, goal, 0.0))
        if self.first_motion_s is None and np.any(goal[torque] != 0):
            self.first_motion_s = t_s


class EmulatedRobot:
    """Both device emulators on ptys over one SimPlant (see the module docstring).

    Parameters
    ----------
    config : the robot (its ``[hardware]`` IDs, directions and baud rate are the emulated servos')
    seed, robot : the SimPlant's trial seed and robot (manufacturing spread)
    speed : wall-clock speed-up of the simulation (1: real time)
    sensor_protocol : "tdcr-bus" (docs/sensor-bus.md) or "modtenv1" (the predecessor's text rows)
    load_at_s, load_kg, load_ramp_s : the tip load hung ``load_at_s`` after the first non-zero goal (None: never)
    chunk_s : simulation chunk; lead_s : how far the simulation runs ahead of the wall clock
    truth_sink : called with every GroundTruth record (the emulator's ground truth, for scoring afterwards)
    start_on_connect : hold the simulation at t = 0 until the host's first servo packet
    stream_options : passed to the sensor-stream emulator (fault injection: ``corrupt_probability``, ...)
    """

    def __init__(self, config: RobotConfig, *, seed: int = 0, robot: int = 0, speed: float = 1.0,
                 sensor_protocol: str = "tdcr-bus", load_at_s: float | None = None, load_kg: float | None = None,
                 load_ramp_s: float = 0.5, chunk_s: float = 0.01, lead_s: float = 0.01,
                 truth_sink: Callable[[GroundTruth], None] | None = None, start_on_connect: bool = True,
                 stream_options: dict | None = None) -> None:
        from tdcr.plants.sim.plant import SimPlant

        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"emulator: expected a positive speed, got {speed!r}")
        if load_at_s is not None and not (math.isfinite(load_at_s) and load_at_s >= 0):
            raise ValueError(f"emulator: expected load_at_s >= 0 s or None, got {load_at_s!r}")
        self.config = config
        self.plant = SimPlant(config, seed=seed, robot_seed=robot)
        self.plant.run_until(0.1)  # the first chunk compiles and loads the sensor kernels (~0.2 s, holding the GIL):
        self.plant.reset()         # done before the servos answer, then the robot starts afresh from its seed
        rng = np.random.default_rng(np.random.SeedSequence([seed, robot, 0x5E]))
        self.servos = SimServos(config, rng.integers(0, config.spool.ticks_per_rev, config.tendons.count))
        self.plant.set_torque_enabled(np.zeros(config.tendons.count, dtype=bool))  # servos power up torque-off
        self.servo_bus = ServoBusEmulator(config.hardware.servo_ids, baud=config.hardware.servo_baud,
                                          backend=self.servos)
        self._records: queue.Queue = queue.Queue(maxsize=4096)
        if sensor_protocol == "tdcr-bus":
            self.stream = SensorStreamEmulator(self._records, speed=speed, start=False, **(stream_options or {}))
        elif sensor_protocol == "modtenv1":
            from tdcr.plants.hardware.emulators.modtenv1_stream import ModTenV1Emulator

            self.stream = ModTenV1Emulator(_drain(self._records), hang_up=False, **(stream_options or {}))
        else:
            raise ValueError(f"emulator: expected sensor protocol tdcr-bus or modtenv1, got {sensor_protocol!r}")
        self.sensor_protocol = sensor_protocol
        self.speed, self.chunk_s, self.lead_s = float(speed), float(chunk_s), float(lead_s)
        self.load_at_s, self.load_ramp_s = load_at_s, float(load_ramp_s)
        self.load_kg = config.tip_load_kg if load_kg is None else float(load_kg)
        self.truth_sink = truth_sink
        self.start_on_connect = start_on_connect
        self.error: BaseException | None = None
        self.sim_time_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulated-robot", daemon=True)
        self._load_share = 0.0

    @property
    def servo_port(self) -> str:
        return self.servo_bus.port

    @property
    def sensor_port(self) -> str:
        return self.stream.port

    def start(self) -> "EmulatedRobot":
        self.servo_bus.start()
        self.stream.start()
        self._thread.start()
        return self

    def inject_servo_error(self, tendon: int, bit: int = xm540.OVERLOAD_BIT) -> None:
        """A hardware error on tendon ``tendon``'s servo (default: overload)."""
        self.servo_bus.inject_hardware_error(self.config.hardware.servo_ids[tendon], bit)

    def unplug_sensors(self) -> None:
        """The sensor line disappears (a cable pulled)."""
        self.stream.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        try:
            self._records.put_nowait(None)  # the end of the stream
        except queue.Full:
            pass
        self.stream.close()
        self.servo_bus.close()

    def __enter__(self) -> "EmulatedRobot":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- the simulation thread -----------------------------------------------------------------
    def _run(self) -> None:
        try:
            while self.start_on_connect and self.servo_bus.packets_seen == 0:
                if self._stop.wait(0.005):
                    return
            t0 = time.monotonic()
            while not self._stop.is_set():
                ahead = self.sim_time_s - ((time.monotonic() - t0) * self.speed + self.lead_s)
                if ahead > 0:
                    self._stop.wait(min(ahead / self.speed, self.chunk_s))
                    continue
                self.servos.apply(self.plant, self.sim_time_s)
                self._hang_load()
                self.sim_time_s += self.chunk_s
                records = self.plant.run_until(self.sim_time_s)
                out = []
                for r in records:
                    if isinstance(r, SpoolState):
                        self.servos.update(r)
                    elif isinstance(r, GroundTruth):
                        if self.truth_sink is not None:
                            self.truth_sink(r)
                    else:
                        out.append(r)
                if out:
                    self._records.put(out, timeout=5.0)
        except BaseException as err:  # noqa: BLE001 (the host sees the robot go silent; the cause is kept)
            self.error = err
            self.stream.close()

    def _hang_load(self) -> None:
        start = self.servos.first_motion_s
        if self.load_at_s is None or start is None or self._load_share >= 1.0:
            return
        t = self.sim_time_s - start - self.load_at_s
        if t < 0:
            return
        share = 1.0 if self.load_ramp_s <= 0 else min(1.0, t / self.load_ramp_s)
        if share > self._load_share:
            self.plant.attach_tip_load(max(share * self.load_kg, 1e-3))
            self._load_share = share
