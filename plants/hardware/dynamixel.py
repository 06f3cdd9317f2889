"""The tendon drive: four XM540-W270-R in velocity mode on one Protocol 2.0 bus, through dynamixel-sdk.

Start-up (:meth:`TendonDrive.open`): the port at its baud rate (the FTDI latency timer and the baud rate
checked, a warning saying how to fix either), every ID pinged and its Model Number checked; with torque
off, Operating Mode 1 (velocity), the Velocity and Current Limits from the robot's ``spool`` table,
Return Delay Time 0, the Bus Watchdog, and an indirect map that puts Hardware Error Status (70), Present
Current (126), Present Velocity (128) and Present Position (132) side by side, so that one sync read
gets all four; then Goal Velocity 0 and torque on, every write retried.

Each cycle is one GroupSyncWrite of Goal Velocity (104) (:meth:`TendonDrive.command`) and one
GroupSyncRead of the indirect block (:meth:`TendonDrive.poll`; the fast sync read where the firmware has
it). The spools' multi-turn position is tracked on the host, so that a servo's reboot (which re-references
its Present Position into one turn) does not move the spool. A hardware-error bit, or
``fault_after_failed_exchanges`` failed exchanges in a row, is a FAULT: the servos are commanded to zero
with torque off, the event is kept (:attr:`TendonDrive.events`) and every later call raises
:class:`ServoFault`. :meth:`TendonDrive.close` commands zero, then torque off (configurable), retried.
"""

from __future__ import annotations

import math
import termios
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdcr.plants.hardware import xm540
from tdcr.plants.measurements import SpoolState
from tdcr.plants.robot import HardwareConfig, SpoolConfig

#: the registers each cycle reads, in the order the indirect map lays them out from Indirect Data 1 (the Bus
#: Watchdog among them: a servo whose watchdog fired refuses Goal Velocity until it is re-armed; Torque Enable: a
#: servo that switched its torque off by itself has shut down or rebooted; and Goal Velocity: a sync write has
#: no reply, so a goal lost on the wire (a stop among them) is seen here and sent again)
CYCLE_REGISTERS = (xm540.HARDWARE_ERROR_STATUS, xm540.BUS_WATCHDOG, xm540.TORQUE_ENABLE, xm540.GOAL_VELOCITY,
                   xm540.PRESENT_CURRENT, xm540.PRESENT_VELOCITY, xm540.PRESENT_POSITION)
#: X-series firmware from which the Fast Sync Read instruction exists (ROBOTIS e-manual, Protocol 2.0)
FAST_SYNC_READ_FIRMWARE = 45
#: events of one kind kept (a bus watchdog that fires every cycle is counted, not listed)
MAX_EVENTS_PER_KIND = 100
#: where Linux shows each USB-serial adapter's settings
USB_SERIAL_SYSFS = Path("/sys/bus/usb-serial/devices")
#: an FTDI adapter's latency timer above this many ms delays every status packet (the default is 16)
MAX_LATENCY_TIMER_MS = 1
#: the Protocol 2.0 baud rates an XM540 can be set to (Baud Rate register codes 0..7)
BAUD_RATES = tuple(xm540.BAUD_RATES.values())
#: what ``tdcr servos`` reports of each servo (keys ending in an SI suffix are converted)
SCAN_REGISTERS = {
    "firmware_version": xm540.FIRMWARE_VERSION, "operating_mode": xm540.OPERATING_MODE,
    "torque_enable": xm540.TORQUE_ENABLE, "velocity_limit_rad_s": xm540.VELOCITY_LIMIT,
    "current_limit_A": xm540.CURRENT_LIMIT, "hardware_error_status": xm540.HARDWARE_ERROR_STATUS,
    "bus_watchdog": xm540.BUS_WATCHDOG, "present_position_rad": xm540.PRESENT_POSITION,
    "present_input_voltage_V": xm540.PRESENT_INPUT_VOLTAGE, "present_temperature_C": xm540.PRESENT_TEMPERATURE,
    "temperature_limit_C": xm540.TEMPERATURE_LIMIT,
}
SI_SUFFIXES = ("_rad_s", "_A", "_rad", "_V", "_C")


class ServoFault(RuntimeError):
    """The tendon servos stopped: a hardware error, lost communication, or a refused start-up.

    Attributes
    ----------
    servo_id : the servo at fault (None: the bus as a whole)
    error_bits : its Hardware Error Status byte (0 where none was read)
    """

    def __init__(self, message: str, servo_id: int | None = None, error_bits: int = 0) -> None:
        super().__init__(message)
        self.servo_id = servo_id
        self.error_bits = error_bits


@dataclass(frozen=True)
class ServoEvent:
    """Something the drive did on its own: a fault, a watchdog stop, a re-reference (host monotonic time)."""

    t_host_s: float
    kind: str
    message: str


def latency_timer_ms(port: str) -> int | None:
    """An FTDI USB-serial adapter's latency timer in ms, or None where the port has none (a pty, a CDC device)."""
    name = Path(port).resolve().name
    path = USB_SERIAL_SYSFS / name / "latency_timer"
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


class TendonDrive:
    """The tendon servos of one robot (see the module docstring).

    Parameters
    ----------
    hardware : the ``[hardware]`` table: port, baud rate, IDs (tendon order), directions, watchdogs, retries
    spool : the ``spool`` table: register units, the velocity limit, the stall tension that sets the Current Limit
    port : overrides ``hardware.servo_port``
    baud : overrides ``hardware.servo_baud``
    control_period_s : the control loop's period, for the host watchdog
    port_handler : a dynamixel-sdk PortHandler to use instead of opening ``port`` (tests)
    """

    def __init__(self, hardware: HardwareConfig, spool: SpoolConfig, *, port: str | None = None,
                 baud: int | None = None, control_period_s: float = 0.06, port_handler=None) -> None:
        import dynamixel_sdk as sdk
        import serial

        self._sdk = sdk
        self._serial_error = serial.SerialException
        self.hw, self.spool = hardware, spool
        self.port = port or hardware.servo_port
        self.baud = int(baud or hardware.servo_baud)
        if not self.port and port_handler is None:
            raise ValueError("servos: expected a serial port (--servo-port, or servo_port in the robot TOML's "
                             "[hardware] table), got none")
        if self.baud not in BAUD_RATES:
            raise ValueError(f"servos: expected a baud rate an XM540 takes ({', '.join(map(str, BAUD_RATES))}), "
                             f"got {self.baud}")
        if not (math.isfinite(control_period_s) and control_period_s > 0):
            raise ValueError(f"servos: expected a positive control period in s, got {control_period_s!r}")
        self.ids = tuple(int(i) for i in hardware.servo_ids)
        self.directions = np.array(hardware.servo_directions, dtype=float)
        self.control_period_s = control_period_s
        self._velocity_unit_rad_s = spool.velocity_unit_rad_s
        self._tick_rad = spool.tick_rad
        self.velocity_limit_units = int(spool.velocity_limit_rad_s / self._velocity_unit_rad_s + 1e-9)
        self.velocity_limit_rad_s = self.velocity_limit_units * self._velocity_unit_rad_s
        stall_A = spool.stall_tension_N * spool.radius_m / spool.torque_constant_Nm_per_A
        self.current_limit_units = max(1, min(xm540.CURRENT_LIMIT.high, round(stall_A / spool.current_unit_A)))
        self._port = port_handler
        self._ph = sdk.PacketHandler(2.0)
        self._lock = threading.RLock()
        self.events: list[ServoEvent] = []
        self.event_counts: dict[str, int] = {}
        self.stop_report: str | None = None  # what the last stop achieved
        self.fault: ServoFault | None = None
        self.fast_sync_read = False
        self.answers_at_baud: int | None = None  # where no servo answered: the baud rate they answer at, if any
        self.firmware: dict[int, int] = {}
        self._failed = 0
        self._goal_misses = 0
        self._goal_units = np.zeros(len(self.ids), dtype=np.int64)
        self._torque = np.zeros(len(self.ids), dtype=bool)
        self._last_command_s = -math.inf
        self._watchdog_stopped = False
        self._raw_ticks: np.ndarray | None = None
        self._ticks = np.zeros(len(self.ids), dtype=np.int64)
        self.opened = False

    # --- life cycle ------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port at the baud rate and check the adapter's latency timer (nothing is written to a servo)."""
        sdk = self._sdk
        if self._port is None:
            self._port = sdk.PortHandler(self.port)
            try:
                opened = self._port.openPort()
            except Exception as err:  # pyserial's SerialException, OSError
                self._port = None
                raise ServoFault(f"servos: expected to open {self.port}, got {err}") from None
            if not opened:
                self._port = None
                raise ServoFault(f"servos: expected to open {self.port}, got a refusal from the port")
        if not self._port.setBaudRate(self.baud):
            raise ServoFault(f"servos: expected {self.port} to take {self.baud} baud, got a refusal")
        self._check_latency_timer()

    def scan(self) -> list[dict]:
        """Each servo's identity and state, read without writing anything (``tdcr servos``): None for one that
        does not answer."""
        self.connect()
        out = []
        for k, sid in enumerate(self.ids):
            model, result, _ = self._ping_retried(sid)
            if result != self._sdk.COMM_SUCCESS:
                out.append({"id": sid, "tendon": k, "found": False})
                continue
            row = {"id": sid, "tendon": k, "found": True, "model_number": model}
            for key, reg in SCAN_REGISTERS.items():
                count = self._read(sid, reg)
                row[key] = reg.to_si(count) if reg.unit is not None and key.endswith(SI_SUFFIXES) else count
            row["operating_mode_name"] = xm540.OPERATING_MODES.get(row["operating_mode"], "unknown")
            row["hardware_error"] = xm540.error_bits_text(row["hardware_error_status"])
            out.append(row)
        if not any(r["found"] for r in out):
            self.answers_at_baud = self._answering_baud()
        return out

    def open(self, torque: np.ndarray | None = None) -> None:
        """Open the port, check and configure every servo, Goal Velocity 0, then torque on (``torque``: which)."""
        sdk = self._sdk
        self.connect()
        missing = self._ping_all()
        if missing:
            self._port.closePort()
            raise ServoFault(self._missing_message(missing))
        self.opened = True
        for sid in self.ids:
            self._configure(sid)
        self.fast_sync_read = all(v >= FAST_SYNC_READ_FIRMWARE for v in self.firmware.values())
        block = sum(r.size for r in CYCLE_REGISTERS)
        self._reader = sdk.GroupSyncRead(self._port, self._ph, xm540.INDIRECT_DATA_1, block)
        for sid in self.ids:
            self._reader.addParam(sid)
        self._writer = sdk.GroupSyncWrite(self._port, self._ph, xm540.GOAL_VELOCITY.address, xm540.GOAL_VELOCITY.size)
        self._watchdog_units = max(1, min(127, round(self.hw.bus_watchdog_s / xm540.BUS_WATCHDOG_UNIT_S)))
        self.set_torque(np.ones(len(self.ids), dtype=bool) if torque is None else torque)
        for sid in self.ids:
            self._write(sid, xm540.BUS_WATCHDOG, self._watchdog_units)
        self._raw_ticks = None
        if self.poll() is None:
            raise ServoFault(f"servos: expected the first sync read on {self.port} to succeed, got none")

    def close(self) -> None:
        """Goal Velocity 0, then torque off (``hardware.torque_off_on_shutdown``), each retried; close the port."""
        if self._port is None:
            return
        with self._lock:
            report = None
            try:
                if self.opened:
                    report = self._stop(torque_off=self.hw.torque_off_on_shutdown)
            finally:
                self.opened = False
                try:
                    self._port.closePort()
                except Exception:
                    pass
                self._port = None
            if report is not None and report.startswith("THE STOP") and self.fault is None:
                raise ServoFault(f"servos: shutting down on {self.port}: {report}")

    def __enter__(self) -> "TendonDrive":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- each cycle ------------------------------------------------------------------------
    def command(self, velocity_rad_s: np.ndarray) -> None:
        """Goal Velocity of every spool (rad/s, winding positive) in one sync write; clamped to the Velocity
        Limit. A NaN or infinite value is refused (ValueError) and nothing is sent."""
        v = np.asarray(velocity_rad_s, dtype=float).reshape(-1)
        if v.shape != (len(self.ids),) or not np.all(np.isfinite(v)):
            raise ValueError(f"servos: expected {len(self.ids)} finite spool velocities in rad/s, got {velocity_rad_s!r}")
        units = np.clip(np.round(v * self.directions / self._velocity_unit_rad_s), -self.velocity_limit_units,
                        self.velocity_limit_units).astype(np.int64)
        with self._lock:
            self._raise_fault()
            self._last_command_s = time.monotonic()
            self._watchdog_stopped = False
            self._send_goals(np.where(self._torque, units, 0))

    def set_torque(self, enabled: np.ndarray) -> None:
        """Torque Enable of each servo (a torque-off spool turns freely: its tendon pays out)."""
        on = np.asarray(enabled, dtype=bool).reshape(-1)
        if on.shape != (len(self.ids),):
            raise ValueError(f"servos: expected {len(self.ids)} torque flags, got {enabled!r}")
        with self._lock:
            self._raise_fault()
            for sid, flag, was in zip(self.ids, on, self._torque):
                if flag and not was:
                    self._write(sid, xm540.GOAL_VELOCITY, 0)
                if flag != was:
                    self._write(sid, xm540.TORQUE_ENABLE, int(flag))
            self._torque = on.copy()
            self._goal_units = np.where(on, self._goal_units, 0)

    def poll(self, t_s: float | None = None) -> SpoolState | None:
        """One sync read: the spools' state (``t_s``: its stamp; default host monotonic time), None when the
        exchange failed. Runs the host watchdog first and re-arms a Bus Watchdog that fired; a hardware-error
        bit or ``fault_after_failed_exchanges`` failed exchanges in a row raise :class:`ServoFault`."""
        with self._lock:
            self._raise_fault()
            now = time.monotonic()
            if (np.any(self._goal_units != 0) and not self._watchdog_stopped
                    and now - self._last_command_s > self.hw.host_watchdog_periods * self.control_period_s):
                self._watchdog_stopped = True
                self._event("host-watchdog", f"no command for {now - self._last_command_s:.3f} s "
                            f"(> {self.hw.host_watchdog_periods} control periods): Goal Velocity 0")
                self._send_goals(np.zeros(len(self.ids), dtype=np.int64))
            values = self._read_cycle()
            if values is None:
                return None
            errors, watchdog, torque, goal_held, current, velocity, position = values.T
            if np.any(errors):
                k = int(np.flatnonzero(errors)[0])
                sid, bits = self.ids[k], int(errors[k])
                self._trip(f"servo {sid} (tendon {k}) reports a hardware error: {xm540.error_bits_text(bits)} "
                           f"(Hardware Error Status 0x{bits:02x})", sid, bits)
            lost = np.flatnonzero(self._torque & (torque == 0))
            if len(lost):
                k = int(lost[0])
                self._trip(f"servo {self.ids[k]} (tendon {k}) switched its torque off by itself (Torque Enable 0): "
                           "it shut down or rebooted", self.ids[k], 0)
            for k in np.flatnonzero(watchdog == xm540.BUS_WATCHDOG_TRIPPED):
                self._event("bus-watchdog", f"servo {self.ids[k]}'s Bus Watchdog fired (no instruction for "
                            f"{self._watchdog_units * xm540.BUS_WATCHDOG_UNIT_S:.2f} s): it stopped; re-armed")
                self._write(self.ids[k], xm540.BUS_WATCHDOG, 0)
                self._write(self.ids[k], xm540.BUS_WATCHDOG, self._watchdog_units)
            self._check_goals(goal_held, watchdog == xm540.BUS_WATCHDOG_TRIPPED)
            current = current * self.spool.current_unit_A * self.directions
            velocity = velocity * self._velocity_unit_rad_s * self.directions
            position = self._track(position) * self._tick_rad * self.directions
            goal = self._goal_units * self._velocity_unit_rad_s * self.directions
            return SpoolState(now if t_s is None else t_s, position, velocity, goal, self._torque.copy(), current)

    def _check_goals(self, held: np.ndarray, rearmed: np.ndarray) -> None:
        """Each servo's Goal Velocity register against the host's last goal: a goal lost on the wire (a sync
        write has no reply), or dropped by a watchdog that fired, is sent again; a servo that keeps another goal
        for ``fault_after_failed_exchanges`` cycles in a row is a FAULT."""
        differ = held != self._goal_units
        if not np.any(differ):
            self._goal_misses = 0
            return
        self._goal_misses = 0 if np.all(rearmed[differ]) else self._goal_misses + 1
        k = int(np.flatnonzero(differ)[0])
        if self._goal_misses >= self.hw.fault_after_failed_exchanges:
            self._trip(f"servo {self.ids[k]} (tendon {k}) does not take its Goal Velocity: it holds {int(held[k])}, the "
                       f"host sent {int(self._goal_units[k])}, {self._goal_misses} cycles in a row", self.ids[k], 0)
        if not rearmed[k]:
            self._event("goal-resent", f"servo {self.ids[k]} held Goal Velocity {int(held[k])}, not the host's "
                        f"{int(self._goal_units[k])} (a write lost on the bus): sent again")
        self._send_goals(self._goal_units)

    def stop(self, *, torque_off: bool = True) -> str | None:
        """Zero velocity (and torque off) now, whatever else is going on (a fault elsewhere in the plant); returns
        what the stop achieved (None: the drive was not open, nothing was driven)."""
        with self._lock:
            return self._stop(torque_off=torque_off) if self.opened else None

    def reboot(self, tendon: int) -> None:
        """Reboot tendon ``tendon``'s servo (it clears a hardware error; nothing else does) and configure it again.
        Its Present Position comes back within one turn: the host's count carries on from where it was."""
        sid = self.ids[tendon]
        with self._lock:
            result, _ = self._io(self._ph.reboot, self._port, sid)
            if result != self._sdk.COMM_SUCCESS:
                raise ServoFault(f"servos: expected servo {sid} to reboot, got {self._ph.getTxRxResult(result).strip()}", sid)
            for _ in range(50):  # the servo is deaf while it boots (~0.5 s on an XM540)
                if self._ping_retried(sid)[1] == self._sdk.COMM_SUCCESS:
                    break
                time.sleep(0.02)
            self._configure(sid)
            self._write(sid, xm540.BUS_WATCHDOG, self._watchdog_units)
            if self._torque[tendon]:
                self._write(sid, xm540.TORQUE_ENABLE, 1)
            self._goal_units[tendon] = 0
            if self.fault is not None and self.fault.servo_id == sid:
                self.fault = None
            self._event("reboot", f"servo {sid} (tendon {tendon}) rebooted and configured again")

    # --- internals ---------------------------------------------------------------------------
    def _configure(self, sid: int) -> None:
        """With torque off: velocity mode, the limits, no return delay, the watchdog cleared, the indirect map."""
        self._write(sid, xm540.TORQUE_ENABLE, 0)
        self._write(sid, xm540.OPERATING_MODE, xm540.VELOCITY_MODE)
        self._write(sid, xm540.VELOCITY_LIMIT, self.velocity_limit_units)
        self._write(sid, xm540.CURRENT_LIMIT, self.current_limit_units)
        self._write(sid, xm540.RETURN_DELAY_TIME, 0)
        self._write(sid, xm540.BUS_WATCHDOG, 0)  # clears a watchdog that fired before
        for k, address in enumerate(self._indirect_addresses()):
            self._write(sid, xm540.INDIRECT_ADDRESSES[k], address)
        self._write(sid, xm540.GOAL_VELOCITY, 0)

    def _indirect_addresses(self) -> list[int]:
        return [r.address + i for r in CYCLE_REGISTERS for i in range(r.size)]

    def _check_latency_timer(self) -> None:
        ms = latency_timer_ms(self.port) if self.port else None
        if ms is not None and ms > MAX_LATENCY_TIMER_MS:
            name = Path(self.port).resolve().name
            warnings.warn(f"servos: {self.port}'s USB latency timer is {ms} ms (expected {MAX_LATENCY_TIMER_MS}): every "
                          f"status packet waits that long; fix with `echo 1 | sudo tee "
                          f"{USB_SERIAL_SYSFS / name / 'latency_timer'}`", RuntimeWarning, stacklevel=3)

    def _ping_all(self) -> list[int]:
        """Ping every ID (retried); fill the firmware versions; the IDs that did not answer as an XM540-W270."""
        missing = []
        for sid in self.ids:
            model, result, _ = self._ping_retried(sid)
            if result != self._sdk.COMM_SUCCESS:
                missing.append(sid)
                continue
            if model != self.hw.servo_model_number:
                self._port.closePort()
                raise ServoFault(f"servos: expected servo {sid} to be model {self.hw.servo_model_number} "
                                 f"(XM540-W270), got model number {model}", sid)
            self.firmware[sid] = self._read(sid, xm540.FIRMWARE_VERSION)
        if len(missing) == len(self.ids):
            found = self._answering_baud()
            if found is not None:
                warnings.warn(f"servos: none answered at {self.baud} baud but they answer at {found}: use {found} "
                              "(--baud, --servo-baud, or servo_baud in the robot TOML)", RuntimeWarning, stacklevel=3)
                self._port.setBaudRate(self.baud)
        return missing

    def _ping_retried(self, sid: int) -> tuple[int, int, int]:
        for _ in range(self.hw.retries):
            model, result, error = self._io(self._ph.ping, self._port, sid)
            if result == self._sdk.COMM_SUCCESS:
                break
        return model, result, error

    def _answering_baud(self) -> int | None:
        for baud in BAUD_RATES:
            if baud != self.baud and self._port.setBaudRate(baud):
                _, result, _ = self._ph.ping(self._port, self.ids[0])
                if result == self._sdk.COMM_SUCCESS:
                    return baud
        return None

    def _missing_message(self, missing: list[int]) -> str:
        tendons = ", ".join(f"{sid} (tendon {self.ids.index(sid)})" for sid in missing)
        return (f"servos: expected IDs {', '.join(map(str, self.ids))} on {self.port} at {self.baud} baud, got no "
                f"answer from {tendons}")

    def _write(self, sid: int, register, value: int) -> None:
        """One register write, retried; a servo that refuses it is a start-up fault naming the register."""
        ph, port = self._ph, self._port
        data = int(value) & ((1 << (8 * register.size)) - 1)
        write = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}[register.size]
        for _ in range(self.hw.retries):
            result, error = self._io(write, port, sid, register.address, data)
            if result == self._sdk.COMM_SUCCESS and not (error & 0x7F):
                return
        why = ph.getTxRxResult(result) if result != self._sdk.COMM_SUCCESS else ph.getRxPacketError(error)
        raise ServoFault(f"servos: expected servo {sid} to take {register.name} = {value}, got {why.strip()}", sid)

    def _read(self, sid: int, register) -> int:
        ph = self._ph
        read = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[register.size]
        for _ in range(self.hw.retries):
            value, result, _ = self._io(read, self._port, sid, register.address)
            if result == self._sdk.COMM_SUCCESS:
                return register.count(value)
        raise ServoFault(f"servos: expected servo {sid} to answer a read of {register.name}, got "
                         f"{ph.getTxRxResult(result).strip()}", sid)

    def _io(self, exchange, *args):
        """One exchange through the SDK; the port going away under it (pyserial's SerialException, an OSError, or
        termios.error from a vanished tty) is a FAULT at once: nothing more can be sent."""
        try:
            return exchange(*args)
        except (OSError, termios.error, self._serial_error) as err:
            if self.fault is None:
                self.fault = ServoFault(f"servos: lost the port {self.port} ({type(err).__name__}: {err})")
                self._event("fault", str(self.fault))
            raise self.fault from None
        finally:  # an exchange cut short (Ctrl-C while the SDK waited for a reply) must not leave the SDK's port
            if self._port is not None:  # marked busy: every later write, the stop among them, would be refused
                self._port.is_using = False

    def _send_goals(self, units: np.ndarray) -> None:
        """One sync write of Goal Velocity; the goals are the host's from now on, so that the next cycle's read
        can tell whether the servos took them (a failed write counts toward FAULT and is sent again then)."""
        self._goal_units = np.array(units, dtype=np.int64)
        w = self._writer
        w.clearParam()
        for sid, u in zip(self.ids, self._goal_units):
            w.addParam(sid, list(int(u & 0xFFFFFFFF).to_bytes(4, "little")))
        result = self._io(w.txPacket)
        if result != self._sdk.COMM_SUCCESS:
            self._exchange_failed(f"sync write of Goal Velocity: {self._ph.getTxRxResult(result).strip()}")

    def _read_cycle(self) -> np.ndarray | None:
        """(n_servos, len(CYCLE_REGISTERS)) the cycle's registers in raw units, None when the exchange failed."""
        r = self._reader
        result = self._io(r.fastSyncRead if self.fast_sync_read else r.txRxPacket)
        if result != self._sdk.COMM_SUCCESS:
            self._exchange_failed(f"sync read: {self._ph.getTxRxResult(result).strip()}")
            return None
        self._failed = 0
        out = np.zeros((len(self.ids), len(CYCLE_REGISTERS)), dtype=np.int64)
        for i, sid in enumerate(self.ids):
            address = xm540.INDIRECT_DATA_1
            for j, reg in enumerate(CYCLE_REGISTERS):
                raw = r.getData(sid, address, reg.size)
                out[i, j] = reg.count(raw)
                address += reg.size
        return out

    def _exchange_failed(self, what: str) -> None:
        self._failed += 1
        if self._failed >= self.hw.fault_after_failed_exchanges:
            self._trip(f"servos: {self._failed} failed exchanges in a row on {self.port} (last: {what})", None, 0)

    def _track(self, raw: np.ndarray) -> np.ndarray:
        """The host's multi-turn count: each read's step added to the total; a step too large for the spool to
        have turned since the last read is a re-reference (a reboot puts Present Position back into one turn):
        only its part within one turn is a motion."""
        if self._raw_ticks is None:
            self._raw_ticks = raw.copy()
            self._ticks = raw.copy()
            return self._ticks.astype(float)
        per_rev = self.spool.ticks_per_rev
        step = raw - self._raw_ticks
        within = (step + per_rev // 2) % per_rev - per_rev // 2
        jumped = np.abs(step) > per_rev // 2
        for k in np.flatnonzero(jumped):
            self._event("re-reference", f"servo {self.ids[k]}: Present Position jumped by {int(step[k])} ticks "
                        "(a reboot or a register reset): tracked on within one turn")
        self._ticks = self._ticks + np.where(jumped, within, step)
        self._raw_ticks = raw.copy()
        return self._ticks.astype(float)

    def _trip(self, message: str, sid: int | None, bits: int) -> None:
        """FAULT: stop the servos, keep the event, and raise it (now and on every later call)."""
        self._event("fault", message)
        self.fault = ServoFault(f"{message}; {self._stop(torque_off=True)}", sid, bits)
        raise self.fault

    def _raise_fault(self) -> None:
        if self.fault is not None:
            raise self.fault
        if not self.opened:
            raise ServoFault("servos: expected an open drive (TendonDrive.open), got a closed one")

    def _stop(self, *, torque_off: bool) -> str:
        """Goal Velocity 0 to every servo, then (``torque_off``) Torque Enable 0, each write retried; what could
        not be written is kept as an event rather than raised (the stop must reach every servo it can). Returns
        what the stop achieved, for the fault's message (:attr:`stop_report`)."""
        failed = []  # servos still able to drive: the last write of their stop did not go through
        for sid in self.ids:
            for register, value in ((xm540.GOAL_VELOCITY, 0), (xm540.TORQUE_ENABLE, 0))[: 2 if torque_off else 1]:
                try:
                    self._write(sid, register, value)
                    if register is xm540.TORQUE_ENABLE and failed[-1:] == [sid]:
                        failed.pop()  # its goal was refused (a watchdog that fired), but with torque off it is stopped
                except ServoFault as err:
                    self._event("stop-failed", str(err))
                    failed.append(sid)
        self._goal_units = np.zeros(len(self.ids), dtype=np.int64)
        if torque_off:
            self._torque = np.zeros(len(self.ids), dtype=bool)
        done = "commanded to zero with torque off" if torque_off else "commanded to zero"
        self.stop_report = (f"every servo {done}" if not failed else
                            f"THE STOP DID NOT REACH servo(s) {', '.join(map(str, sorted(set(failed))))}: cut their power")
        return self.stop_report

    def _event(self, kind: str, message: str) -> None:
        """Keep an event (the first MAX_EVENTS_PER_KIND of each kind; the rest are counted in event_counts)."""
        self.event_counts[kind] = self.event_counts.get(kind, 0) + 1
        if self.event_counts[kind] <= MAX_EVENTS_PER_KIND:
            self.events.append(ServoEvent(time.monotonic(), kind, message))
