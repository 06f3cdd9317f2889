"""RobotPlant: the real robot behind the plant protocol of SimPlant.

The tendon servos (:class:`~tdcr.plants.hardware.dynamixel.TendonDrive`) and the sensing boards' stream
(the binary sensor bus, or the predecessor robot's text rows) behind the same methods as the simulated
plant (``reset``, ``next_frame``, ``command``, ``set_torque_enabled``), emitting the same records, so that
the env, the observers, the recorder and every experiment take it unchanged::

    plant = RobotPlant(RobotConfig(n_modules=8), servo_port="/dev/ttyUSB0", sensor_port="/dev/ttyACM0")
    env = gym.make("tdcr/HeightHold-v0", plant=plant, joint_model=..., calibration=...)

Two threads keep the robot safe while the caller computes: one reads the sensor stream into a bounded
queue (a disconnect is queued as the error it is), one polls the servos at ``hardware.poll_rate_hz`` and
runs the host watchdog (no command for ``hardware.host_watchdog_periods`` control periods: zero
velocity). :meth:`command` writes at once, from the caller's thread. Every record carries master time:
the servos' states are stamped by the host clock moved onto the master's by the stream's clock-offset
estimate. A fault (a servo's hardware error, lost servos, the stream gone) stops the servos (zero, torque
off) and is raised from :meth:`next_frame` as a RuntimeError, which ends the env's episode.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from tdcr.plants.hardware.dynamixel import ServoEvent, ServoFault, TendonDrive
from tdcr.plants.measurements import AttitudeFrame, Record
from tdcr.plants.robot import RobotConfig

#: the predecessor's controller prints a cycle (every joint's coil once, ~1 s) before its rows: a longer silence
MODTENV1_SILENCE_S = 5.0
#: ... and its control period (the host watchdog's unit): one cycle
MODTENV1_PERIOD_S = 1.0
#: records the sensor queue holds before the oldest are dropped (counted): ~60 s of a 9-module stream
QUEUE_RECORDS = 8192


class PlantFault(RuntimeError):
    """The robot stopped: what happened, which part, and that the servos were commanded to zero."""


def open_sensor_stream(protocol: str, port: str, baud: int, config: RobotConfig, silence_s: float):
    """The sensing boards' stream on ``port``: ``tdcr-bus`` (docs/sensor-bus.md) or ``modtenv1``."""
    if protocol == "tdcr-bus":
        from tdcr.plants.hardware.sensor_bus import SensorBusReader

        return SensorBusReader(port, baud=baud, n_boards=config.n_boards, silence_s=silence_s)
    if protocol == "modtenv1":
        from tdcr.plants.hardware.modtenv1 import ModTenV1Reader

        return ModTenV1Reader(port, baud=baud, n_modules=config.n_modules, stall_s=max(silence_s, MODTENV1_SILENCE_S),
                              timeout_s=0.05)
    raise ValueError(f"sensor stream: expected protocol tdcr-bus or modtenv1, got {protocol!r}")


class RobotPlant:
    """The real robot (see the module docstring).

    Parameters
    ----------
    config : the robot; its ``[hardware]`` table gives ports, baud rates, IDs, directions and watchdogs
    servo_port, sensor_port : override the table's ports
    servo_baud, sensor_baud, sensor_protocol : override the table's
    drive : a TendonDrive to use instead of opening ``servo_port`` (tests)
    stream : a sensor stream (``records(timeout_s) -> list[Record]``, ``clock_offset_s``, ``counters()``,
        ``close()``) to use instead of opening ``sensor_port``
    on_event : called with each event's one-line text as it happens (faults, watchdog stops, prompts)
    """

    def __init__(self, config: RobotConfig, *, servo_port: str | None = None, sensor_port: str | None = None,
                 servo_baud: int | None = None, sensor_baud: int | None = None, sensor_protocol: str | None = None,
                 drive: TendonDrive | None = None, stream=None, on_event: Callable[[str], None] | None = None) -> None:
        hw = config.hardware
        self.config = config
        self.sensor_port = sensor_port or hw.sensor_port
        self.sensor_protocol = sensor_protocol or hw.sensor_protocol
        self.sensor_baud = int(sensor_baud or hw.sensor_baud)
        if stream is None and not self.sensor_port:
            raise ValueError("robot: expected a sensor port (--sensor-port, or sensor_port in the robot TOML's "
                             "[hardware] table), got none")
        frame_s = config.n_boards * (config.bus.block_s + config.bus.block_gap_s)
        if self.sensor_protocol == "modtenv1":  # its frames come in bursts, a cycle of the controller apart
            frame_s = MODTENV1_PERIOD_S
        self.control_period_s = frame_s
        self.drive = drive or TendonDrive(hw, config.spool, port=servo_port, baud=servo_baud, control_period_s=frame_s)
        self._stream = stream
        self.on_event = on_event
        self._forwarded = 0
        self._event_lock = threading.Lock()
        self.fault: PlantFault | None = None
        self._torque = np.ones(config.tendons.count, dtype=bool)
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_RECORDS)
        self._put_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.dropped_records = 0
        self.frames = 0
        self._last_frame_s = time.monotonic()
        self.closed = False
        self._tip_load_prompted = False
        self._frame_arrival_s: float | None = None
        #: per control step, from the arrival of a frame's last packet to the command that followed it, written, s
        self.latencies_s: deque[float] = deque(maxlen=100_000)

    # --- the plant protocol ---------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Connect on the first call (servos configured, torque on, the stream opened); later calls command
        zero and drop what the stream queued. ``seed`` is ignored: a real robot has none."""
        if self.fault is not None:
            raise self.fault
        if self.closed:
            raise PlantFault("robot: expected an open plant, got one closed (RobotPlant.close): make a new RobotPlant")
        if not self._threads:
            opened_here = self._stream is None
            if opened_here:
                self._stream = open_sensor_stream(self.sensor_protocol, self.sensor_port, self.sensor_baud,
                                                  self.config, self.config.hardware.sensor_silence_s)
            try:
                self.drive.open(self._torque)
            except BaseException:
                self.drive.close()  # what start-up switched on goes off again
                if opened_here:
                    self._stream.close()
                    self._stream = None
                raise
            self._stop.clear()
            self._threads = [threading.Thread(target=self._read_stream, name="tdcr-sensor-stream", daemon=True),
                             threading.Thread(target=self._poll_servos, name="tdcr-servo-poll", daemon=True)]
            for t in self._threads:
                t.start()
        else:
            self.command(np.zeros(self.config.tendons.count))
        self._last_frame_s = time.monotonic()  # the first frame is due within the silence limit from now
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, BaseException):
                self._fail(item)

    def next_frame(self) -> list[Record]:
        """The records up to and including the next attitude frame, in master time."""
        limit_s = self._silence_s()
        out: list[Record] = []
        deadline = time.monotonic() + limit_s  # the servos' states keep coming: the frame's deadline is the call's
        while True:
            record = self._next_record(deadline)
            if record is None:
                self._fail(PlantFault(f"robot: expected an attitude frame within {limit_s} s, got "
                                      f"{'nothing' if not out else f'{len(out)} records and no frame'}"))
            out.append(record)
            if isinstance(record, AttitudeFrame):
                out.sort(key=lambda r: r.t_s)
                return out

    def arrived(self, timeout_s: float) -> list[Record]:
        """Whatever records have arrived, waiting up to ``timeout_s`` for the first (a recorder's read: it keeps
        the servos' states and a stream's rounds as they come, not only at each frame). A stream silent for its
        silence limit is a fault, as in :meth:`next_frame`."""
        out: list[Record] = []
        record = self._next_record(time.monotonic() + timeout_s)
        while record is not None:
            out.append(record)
            record = self._next_record(0.0)
        if any(isinstance(r, AttitudeFrame) for r in out):
            self._last_frame_s = time.monotonic()
        elif time.monotonic() - self._last_frame_s > self._silence_s():
            self._fail(PlantFault(f"robot: expected an attitude frame within {self._silence_s()} s, got none"))
        out.sort(key=lambda r: r.t_s)
        return out

    def _silence_s(self) -> float:
        limit_s = self.config.hardware.sensor_silence_s
        return max(limit_s, MODTENV1_SILENCE_S) if self.sensor_protocol == "modtenv1" else limit_s

    def _next_record(self, deadline: float) -> Record | None:
        """The next queued record (None when none came by ``deadline``, host monotonic time); a queued error, or
        a fault before, is raised."""
        if self.fault is not None:
            raise self.fault
        if self.closed:
            raise PlantFault("robot: expected an open plant, got one closed (RobotPlant.close): make a new RobotPlant")
        try:
            item = self._queue.get(timeout=max(0.0, deadline - time.monotonic())) if deadline > 0 else \
                self._queue.get_nowait()
        except queue.Empty:
            return None
        if isinstance(item, BaseException):
            self._fail(item)
        arrival_s, record = item
        if isinstance(record, AttitudeFrame):
            self.frames += 1
            self._frame_arrival_s = arrival_s
        return record

    def command(self, spool_velocity_rad_s: np.ndarray) -> None:
        """Goal Velocity of every spool, rad/s, written at once. After a fault, zero is accepted (the servos are
        stopped already) and anything else raises the fault."""
        v = np.asarray(spool_velocity_rad_s, dtype=float)
        if self.closed:
            raise PlantFault("robot: expected an open plant to command, got one closed (RobotPlant.close)")
        if self.fault is not None:
            if v.shape == (self.config.tendons.count,) and np.all(v == 0):
                return
            raise self.fault
        try:
            self.drive.command(v)
        except ServoFault as err:
            self._fail(err)
        if self._frame_arrival_s is not None:  # the first command since the last frame arrived
            self.latencies_s.append(time.monotonic() - self._frame_arrival_s)
            self._frame_arrival_s = None

    def set_torque_enabled(self, enabled: np.ndarray) -> None:
        on = np.asarray(enabled, dtype=bool).reshape(-1)
        if on.shape != (self.config.tendons.count,):
            raise ValueError(f"robot: expected {self.config.tendons.count} torque flags, got {enabled!r}")
        self._torque = on.copy()
        if self.drive.opened and self.fault is None:
            try:
                self.drive.set_torque(on)
            except ServoFault as err:
                self._fail(err)

    def attach_tip_load(self, mass_kg: float | None = None) -> None:
        """On the robot a person hangs the load: say so once, when the protocol asks for it."""
        if not self._tip_load_prompted:
            self._tip_load_prompted = True
            self._note("prompt", "hang the tip load now")

    def close(self) -> None:
        """Stop the threads, command zero and torque off (``hardware.torque_off_on_shutdown``), close both ports."""
        self.closed = True
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        try:
            self.drive.close()
        finally:
            if self._stream is not None:
                self._stream.close()

    def __enter__(self) -> "RobotPlant":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- reports -------------------------------------------------------------------------------
    def counters(self) -> dict:
        """The stream's error counters, the records the queue dropped, frames delivered, servo events."""
        stream = self._stream.counters() if self._stream is not None else {}
        return {**stream, "records_dropped": self.dropped_records, "frames": self.frames,
                "servo_events": len(self.drive.events), "clock_offset_s": self.clock_offset_s}

    @property
    def clock_offset_s(self) -> float:
        """Host monotonic time minus master time, as the stream estimates it (NaN before its first packet)."""
        off = getattr(self._stream, "clock_offset_s", None)
        return math.nan if off is None else float(off)

    # --- internals -------------------------------------------------------------------------------
    def _put(self, item) -> None:
        with self._put_lock:  # two producers (the stream, the servos): drop-and-put is one step
            try:
                self._queue.put_nowait(item)
            except queue.Full:  # the caller stopped reading: keep the newest
                try:
                    self._queue.get_nowait()
                    self.dropped_records += 1
                except queue.Empty:
                    pass
                self._queue.put_nowait(item)

    def _read_stream(self) -> None:
        restarts = 0
        while not self._stop.is_set():
            try:
                records = self._stream.records(0.05)
            except Exception as err:  # the stream is gone: the caller learns it from next_frame
                self._put(err)
                return
            if self._stream.counters().get("seq_restarts", 0) > restarts:
                self._put(PlantFault(f"robot: the bus master on {self.sensor_port} restarted (its packet sequence "
                                     "began again): the boards' stamps, heading origins and q^0 of this trial are gone; "
                                     "start a new trial"))
                return
            now = time.monotonic()
            for r in records:
                self._put((now, r))

    def _poll_servos(self) -> None:
        period = 1.0 / self.config.hardware.poll_rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                host_s = time.monotonic()
                offset = self.clock_offset_s
                state = self.drive.poll(t_s=host_s - offset if math.isfinite(offset) else None)
                if state is not None and math.isfinite(offset):
                    self._put((host_s, state))
                self._forward_events()
            except Exception as err:
                self._forward_events()
                self._put(err)
                return
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    @property
    def events(self) -> list[ServoEvent]:
        """What the drive and the plant did on their own, in order (faults, watchdog stops, prompts)."""
        return self.drive.events

    def _forward_events(self) -> None:
        with self._event_lock:
            new = self.drive.events[self._forwarded:]
            self._forwarded += len(new)
        if self.on_event is not None:
            for e in new:
                self.on_event(f"{e.kind}: {e.message}")

    def _note(self, kind: str, message: str) -> None:
        self.drive.events.append(ServoEvent(time.monotonic(), kind, message))
        self._forward_events()

    def _fail(self, err: BaseException):
        """FAULT: every servo to zero with torque off (again, for the drive's own faults: whatever raised, the
        servos stop), the fault kept with what the stop achieved, and raised."""
        if self.fault is None:
            text = str(err) if isinstance(err, PlantFault) else f"robot fault: {err}"
            report = self._emergency_stop()
            if report and report not in text:
                text += f"; {report}"
            self.fault = PlantFault(text)
            self.fault.__cause__ = err if err is not self.fault else None
            self._note("fault", text)
        raise self.fault

    def _emergency_stop(self) -> str | None:
        try:
            return self.drive.stop(torque_off=True)
        except Exception as err:  # the stop must not hide the fault
            self._note("stop-failed", str(err))
            return f"THE STOP FAILED ({err}): cut the servos' power"
