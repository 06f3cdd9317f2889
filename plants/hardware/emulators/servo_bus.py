"""A bus of emulated XM540-W270 servos behind one pseudo-terminal, speaking Protocol 2.0.

dynamixel-sdk (or anything else) opens :attr:`ServoBusEmulator.port` as it would the U2D2's
``/dev/ttyUSB0``. A background thread parses the instruction packets and answers as the servos
do: PING, READ, WRITE, SYNC_WRITE, SYNC_READ (one status packet per servo, in the order the
instruction lists them), FAST_SYNC_READ (one combined packet from ID 0xFE), REBOOT. What it
models of the servo, after the e-manual's XM540-W270 page:

- access rules: writes to the EEPROM area (< 64) are refused with the access error while Torque
  Enable is 1, as are writes to read-only or undefined addresses; a write that covers part of an
  item gets the data length error, a value out of an item's range the data range error, a Goal
  Velocity beyond +-Velocity Limit(44) the data limit error;
- the Bus Watchdog(98): with it non-zero and the torque on, no instruction for that servo for
  98 x 20 ms sets Goal Velocity to 0 and 98 to 0xFF (-1); while it reads 0xFF, writes of Goal
  Velocity are refused with the data range error until 98 is written 0;
- hardware errors (injected): Hardware Error Status(70) gets the bit; if Shutdown(63) has it (the
  default 52 has overheating, electrical shock and overload) the torque goes off and Goal Velocity
  to 0, and writing Torque Enable 1 leaves it 0; every status packet carries the alert bit 0x80
  while 70 is non-zero; both until a REBOOT;
- REBOOT: the status packet goes out first (with the alert bit if it was set); then the RAM area
  returns to its initial values (torque off, watchdog 0, error cleared) and Present Position is
  re-referenced into one turn, [0, 4096), as a power-up does;
- Status Return Level(68): 0 answers PING only, 1 PING and reads, 2 everything;
- Indirect Address/Data 1..28 (168.., 224..).

Not modelled: changing a servo's ID or the line's baud rate (a pty has none; Baud Rate(8) is only
stored), the servo being unreachable while it reboots, Return Delay Time (replies go out at once),
REG_WRITE/ACTION/BULK_READ/BULK_WRITE (the instruction error), operating modes other than velocity
(the backend gets goal velocity 0 in them).

The physics behind Present Position/Velocity/Current is a backend (see :class:`ServoBackend`);
:class:`KinematicServos`, the default, makes the position follow the goal velocity exactly in
wall time.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterable, Sequence
from typing import Protocol

import numpy as np

from tdcr.plants.hardware import protocol2 as p2
from tdcr.plants.hardware import xm540
from tdcr.plants.hardware.emulators.pty import PseudoTerminal

TICKS_PER_S_PER_VELOCITY_UNIT = xm540.RPM_PER_VELOCITY_UNIT / 60.0 * xm540.TICKS_PER_REV
"""Present Position ticks per second at one Goal Velocity count (0.229 rev/min)."""


class ServoBackend(Protocol):
    """What makes the present registers move. Called with the emulator's lock held, from the emulator's
    thread or from the thread calling its fault-injection methods: it must not call back into the emulator."""

    def present(self, ids: Sequence[int]) -> dict[int, tuple[int, int, int]]:
        """Per servo ``(position_ticks, velocity_units, current_units)``: multi-turn ticks (4096 a turn),
        0.229 rev/min counts, 2.69 mA counts."""

    def goal(self, servo_id: int, goal_velocity_units: int, torque_enabled: bool) -> None:
        """The servo's goal changed (every write of Goal Velocity or Torque Enable, the watchdog, a fault)."""


class KinematicServos:
    """Default backend: each output turns at exactly its goal velocity while its torque is on.

    Parameters
    ----------
    initial_ticks : multi-turn position per servo at start (0 for those not named)
    clock : seconds, monotonic (a test may pass its own)
    """

    def __init__(self, initial_ticks: dict[int, int] | None = None, clock=time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._position = {int(k): float(v) for k, v in (initial_ticks or {}).items()}
        self._velocity: dict[int, int] = {}
        self._t = clock()

    def _advance(self) -> None:
        now = self._clock()
        dt = now - self._t
        self._t = now
        for i, v in self._velocity.items():
            self._position[i] = self._position.get(i, 0.0) + v * TICKS_PER_S_PER_VELOCITY_UNIT * dt

    def present(self, ids: Sequence[int]) -> dict[int, tuple[int, int, int]]:
        with self._lock:
            self._advance()
            return {i: (int(math.floor(self._position.get(i, 0.0) + 0.5)), self._velocity.get(i, 0), 0) for i in ids}

    def goal(self, servo_id: int, goal_velocity_units: int, torque_enabled: bool) -> None:
        with self._lock:
            self._advance()
            self._velocity[servo_id] = int(goal_velocity_units) if torque_enabled else 0


_OWNER: list[xm540.Register | None] = [None] * xm540.TABLE_SIZE
for _reg in xm540.REGISTERS:
    for _a in range(_reg.address, _reg.end):
        _OWNER[_a] = _reg
_INDIRECT_END = xm540.INDIRECT_DATA_1 + xm540.INDIRECT_COUNT
_PRESENT = (xm540.PRESENT_CURRENT, xm540.PRESENT_VELOCITY, xm540.PRESENT_POSITION)


def _fit(reg: xm540.Register, value: int) -> bytes:
    """``value`` into ``reg``'s bytes, wrapping as the servo's counter does."""
    bits = 8 * reg.size
    return (int(value) & ((1 << bits) - 1)).to_bytes(reg.size, "little")


class _Servo:
    def __init__(self, servo_id: int, baud: int, firmware: int) -> None:
        self.id = servo_id
        self.table = bytearray(xm540.TABLE_SIZE)
        for reg in xm540.REGISTERS:
            self.table[reg.address : reg.end] = _fit(reg, reg.initial)
        self._set(xm540.ID, servo_id)
        self._set(xm540.BAUD_RATE, xm540.baud_code(baud))
        self._set(xm540.FIRMWARE_VERSION, firmware)
        self.offset_ticks = 0
        self.last_instruction_s = time.monotonic()

    def get(self, reg: xm540.Register) -> int:
        return reg.decode(self.table[reg.address : reg.end])

    def _set(self, reg: xm540.Register, value: int) -> None:
        self.table[reg.address : reg.end] = _fit(reg, value)

    def reset_ram(self) -> None:
        for reg in xm540.REGISTERS:
            if not reg.eeprom:
                self._set(reg, reg.initial)


class ServoBusEmulator:
    """N XM540-W270 servos on one pseudo-terminal.

    Parameters
    ----------
    ids : the servos' IDs (0..252, distinct)
    baud : the bit rate they are configured for (Baud Rate(8)); a client whose line is set to another rate is
        not answered (the pty keeps the client's setting, though it carries no bits)
    backend : the physics (:class:`ServoBackend`); :class:`KinematicServos` by default
    firmware : Firmware Version(6) reported by PING and READ

    Attributes
    ----------
    port : the path for the client to open
    packets_seen, crc_errors, replies_sent, replies_dropped, replies_corrupted : counters
    """

    def __init__(
        self, ids: Iterable[int] = (10, 11, 12, 13), baud: int = 57600, backend: ServoBackend | None = None, *, firmware: int = 48
    ) -> None:
        ids = tuple(ids)
        if not ids or len(set(ids)) != len(ids) or any(not isinstance(i, int) or not 0 <= i <= p2.MAX_ID for i in ids):
            raise ValueError(f"ids: expected distinct servo IDs in 0..252, got {ids!r}")
        xm540.baud_code(baud)
        p2._check_byte("firmware", firmware)
        self.ids = tuple(sorted(ids))
        self.baud = baud
        self.backend: ServoBackend = backend if backend is not None else KinematicServos()
        self._servos = {i: _Servo(i, baud, firmware) for i in self.ids}
        self._lock = threading.RLock()
        self._pty = PseudoTerminal()
        self.port = self._pty.port
        self._parser = p2.PacketParser(on_crc_error=self._on_crc_error)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._drop = 0
        self._corrupt_p = 0.0
        self._rng: np.random.Generator | None = None
        self._pending: list[bytes] = []
        self.replies_sent = 0
        self.wrong_baud_bytes = 0
        self._lose = 0
        self.instructions_lost = 0
        self.replies_dropped = 0
        self.replies_corrupted = 0

    # ---- life cycle -------------------------------------------------------------------------------

    def start(self) -> "ServoBusEmulator":
        """Start answering (idempotent)."""
        if self._pty.closed:
            raise RuntimeError("servo bus: expected an open line to start, got a closed one")
        if self._thread is None:
            for s in self._servos.values():
                s.last_instruction_s = time.monotonic()
            self._thread = threading.Thread(target=self._run, name="servo-bus-emulator", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Unplug: the thread stops and the line disappears (the client's next read or write fails)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._pty.close()

    def __enter__(self) -> "ServoBusEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- counters and inspection ----------------------------------------------------------------

    @property
    def packets_seen(self) -> int:
        return self._parser.packets

    @property
    def crc_errors(self) -> int:
        return self._parser.crc_errors

    def register_value(self, servo_id: int, register: xm540.Register | str) -> int:
        """A register's count as the servo holds it now (present values refreshed from the backend)."""
        reg = xm540.register(register) if isinstance(register, str) else register
        with self._lock:
            servo = self._servo(servo_id)
            self._refresh([servo])
            return servo.get(reg)

    def force_register(self, servo_id: int, register: xm540.Register | str, value: int) -> None:
        """Set a register as the servo itself would, past the access rules (a brown-out's torque off,
        a temperature, a limit); the backend hears of goal and torque changes."""
        reg = xm540.register(register) if isinstance(register, str) else register
        encoded = reg.encode(value)
        with self._lock:
            servo = self._servo(servo_id)
            servo.table[reg.address : reg.end] = encoded
            if reg in (xm540.GOAL_VELOCITY, xm540.TORQUE_ENABLE, xm540.OPERATING_MODE):
                self._tell_backend(servo)

    def _servo(self, servo_id: int) -> _Servo:
        try:
            return self._servos[servo_id]
        except KeyError:
            raise ValueError(f"servo_id: expected one of {self.ids}, got {servo_id!r}") from None

    # ---- fault injection ------------------------------------------------------------------------

    def inject_hardware_error(self, servo_id: int, bit: int) -> None:
        """Raise Hardware Error Status bit ``bit`` (0..7, see ``xm540.HARDWARE_ERROR_BITS``) on a servo.

        If Shutdown(63) has the bit, torque goes off and Goal Velocity to 0. The alert bit rides on
        every status packet of the servo until a REBOOT.
        """
        if not isinstance(bit, int) or isinstance(bit, bool) or not 0 <= bit <= 7:
            raise ValueError(f"bit: expected a bit number 0..7, got {bit!r}")
        with self._lock:
            servo = self._servo(servo_id)
            servo.table[xm540.HARDWARE_ERROR_STATUS.address] |= 1 << bit
            if servo.get(xm540.SHUTDOWN) >> bit & 1:
                servo._set(xm540.TORQUE_ENABLE, 0)
                servo._set(xm540.GOAL_VELOCITY, 0)
                self._tell_backend(servo)

    def drop_replies(self, count: int) -> None:
        """Do not send the next ``count`` status packets (each servo's reply to a sync read is one)."""
        if not isinstance(count, int) or isinstance(count, bool) or count < 0:
            raise ValueError(f"count: expected a non-negative integer, got {count!r}")
        with self._lock:
            self._drop = count

    def lose_instructions(self, count: int) -> None:
        """The next ``count`` instruction packets are lost on the wire: no servo acts on them or answers."""
        if not isinstance(count, int) or isinstance(count, bool) or count < 0:
            raise ValueError(f"count: expected a non-negative integer, got {count!r}")
        with self._lock:
            self._lose = count

    def corrupt_replies(self, probability: float, rng: np.random.Generator) -> None:
        """From now on flip one byte of each reply with ``probability`` (0 stops it).

        The byte is one after the packet ID (length, instruction, error, data or CRC), so that the
        reply still reaches its addressee and fails its framing or CRC there.
        """
        if not isinstance(probability, (int, float)) or not 0.0 <= probability <= 1.0:
            raise ValueError(f"probability: expected a number in [0, 1], got {probability!r}")
        if probability > 0 and not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng: expected a numpy Generator, got {type(rng).__name__}")
        with self._lock:
            self._corrupt_p, self._rng = float(probability), rng

    # ---- the thread -------------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set() and not self._pty.closed:
            data = self._pty.read(0.002)
            if data and self._pty.line_baud() not in (None, self.baud):
                self.wrong_baud_bytes += len(data)  # at another bit rate the servos hear only noise
                continue
            with self._lock:
                for packet in self._parser.feed(data) if data else ():
                    if self._lose > 0:  # lost on the wire: no servo heard it
                        self._lose -= 1
                        self.instructions_lost += 1
                        continue
                    self._handle(packet)
                self._tick_watchdogs(time.monotonic())
                out, self._pending = self._pending, []
            for reply in out:
                self._pty.write(reply)

    def _reply(self, reply: bytes) -> None:
        if self._drop > 0:
            self._drop -= 1
            self.replies_dropped += 1
            return
        if self._corrupt_p > 0 and self._rng.random() < self._corrupt_p:
            buf = bytearray(reply)
            buf[int(self._rng.integers(5, len(buf)))] ^= int(self._rng.integers(1, 256))
            reply = bytes(buf)
            self.replies_corrupted += 1
        self._pending.append(reply)
        self.replies_sent += 1

    def _error(self, servo: _Servo, code: int = 0) -> int:
        return code | (p2.ERROR_ALERT if servo.table[xm540.HARDWARE_ERROR_STATUS.address] else 0)

    def _status(self, servo: _Servo, code: int = 0, params: bytes = b"", *, kind: str = "write") -> None:
        level = servo.get(xm540.STATUS_RETURN_LEVEL)
        if kind == "ping" or (kind == "read" and level >= 1) or level >= 2:
            self._reply(p2.status_packet(servo.id, self._error(servo, code), params))

    def _on_crc_error(self, failure: p2.CrcFailure) -> None:
        servo = self._servos.get(failure.id)
        if servo is not None and failure.instruction != p2.STATUS:
            self._status(servo, p2.ERROR_CRC)

    def _tick_watchdogs(self, now: float) -> None:
        for servo in self._servos.values():
            wd = servo.get(xm540.BUS_WATCHDOG)
            if 1 <= wd <= 127 and servo.get(xm540.TORQUE_ENABLE) and now - servo.last_instruction_s > wd * xm540.BUS_WATCHDOG_UNIT_S:
                servo._set(xm540.GOAL_VELOCITY, 0)
                servo._set(xm540.BUS_WATCHDOG, xm540.BUS_WATCHDOG_TRIPPED)
                self._tell_backend(servo)

    def _tell_backend(self, servo: _Servo) -> None:
        velocity_mode = servo.get(xm540.OPERATING_MODE) == xm540.VELOCITY_MODE
        goal = servo.get(xm540.GOAL_VELOCITY) if velocity_mode else 0
        self.backend.goal(servo.id, goal, bool(servo.get(xm540.TORQUE_ENABLE)))

    def _refresh(self, servos: Sequence[_Servo]) -> None:
        present = self.backend.present([s.id for s in servos])
        for s in servos:
            position, velocity, current = present[s.id]
            for reg, value in zip(_PRESENT, (current, velocity, position - s.offset_ticks)):
                s._set(reg, value)

    # ---- instructions -----------------------------------------------------------------------------

    def _handle(self, packet: p2.Packet) -> None:
        if packet.instruction == p2.STATUS:
            return
        now = time.monotonic()
        inst, params = packet.instruction, packet.params
        if packet.id == p2.BROADCAST_ID:
            if inst in (p2.SYNC_READ, p2.FAST_SYNC_READ):
                listed = list(params[4:])
            elif inst == p2.SYNC_WRITE and len(params) >= 4:
                n = params[2] | params[3] << 8
                listed = list(params[4 :: n + 1]) if n else []
            else:
                listed = list(self.ids)
            for i in listed:
                if i in self._servos:
                    self._servos[i].last_instruction_s = now
            self._broadcast(inst, params)
            return
        servo = self._servos.get(packet.id)
        if servo is None:
            return
        servo.last_instruction_s = now
        if inst == p2.PING:
            self._status(servo, 0, self._ping_params(servo), kind="ping")
        elif inst == p2.READ:
            if len(params) != 4:
                self._status(servo, p2.ERROR_DATA_LENGTH, kind="read")
                return
            code, data = self._read(servo, params[0] | params[1] << 8, params[2] | params[3] << 8)
            self._status(servo, code, data, kind="read")
        elif inst == p2.WRITE:
            if len(params) < 3:
                self._status(servo, p2.ERROR_DATA_LENGTH)
                return
            self._status(servo, self._write(servo, params[0] | params[1] << 8, params[2:]))
        elif inst == p2.REBOOT:
            self._status(servo)
            self._reboot(servo)
        else:
            self._status(servo, p2.ERROR_INSTRUCTION)

    def _broadcast(self, inst: int, params: bytes) -> None:
        if inst == p2.PING:
            for servo in self._servos.values():
                self._status(servo, 0, self._ping_params(servo), kind="ping")
        elif inst == p2.WRITE and len(params) >= 3:
            for servo in self._servos.values():
                self._write(servo, params[0] | params[1] << 8, params[2:])
        elif inst == p2.SYNC_WRITE and len(params) >= 4:
            address, n = params[0] | params[1] << 8, params[2] | params[3] << 8
            body = params[4:]
            if n == 0 or len(body) % (n + 1):
                return
            for k in range(0, len(body), n + 1):
                servo = self._servos.get(body[k])
                if servo is not None:
                    self._write(servo, address, body[k + 1 : k + 1 + n])
        elif inst in (p2.SYNC_READ, p2.FAST_SYNC_READ) and len(params) >= 5:
            address, n = params[0] | params[1] << 8, params[2] | params[3] << 8
            listed = list(params[4:])
            if any(i not in self._servos for i in listed):
                return  # a missing servo breaks the chain of replies: the host times out
            servos = [self._servos[i] for i in listed]
            results = [(s, *self._read(s, address, n)) for s in servos]
            if inst == p2.SYNC_READ:
                for s, code, data in results:
                    self._status(s, code, data, kind="read")
            elif all(s.get(xm540.STATUS_RETURN_LEVEL) >= 1 for s in servos):
                blocks = [(s.id, self._error(s, code), data if len(data) == n else bytes(n)) for s, code, data in results]
                self._reply(p2.fast_sync_read_status(blocks))
        elif inst == p2.REBOOT:
            for servo in self._servos.values():
                self._reboot(servo)

    @staticmethod
    def _ping_params(servo: _Servo) -> bytes:
        return servo.table[0:2] + servo.table[6:7]

    def _read(self, servo: _Servo, address: int, length: int) -> tuple[int, bytes]:
        if length == 0 or address + length > xm540.TABLE_SIZE:
            return p2.ERROR_ACCESS, b""
        self._refresh([servo])
        data = bytearray(servo.table[address : address + length])
        for a in range(max(address, xm540.INDIRECT_DATA_1), min(address + length, _INDIRECT_END)):
            data[a - address] = servo.table[self._indirect_target(servo, a)]
        return 0, bytes(data)

    @staticmethod
    def _indirect_target(servo: _Servo, address: int) -> int:
        return servo.get(xm540.INDIRECT_ADDRESSES[address - xm540.INDIRECT_DATA_1]) % xm540.TABLE_SIZE

    def _write(self, servo: _Servo, address: int, data: bytes) -> int:
        """Check the whole write, then apply it; the result code (0 = done)."""
        end = address + len(data)
        if end > xm540.TABLE_SIZE:
            return p2.ERROR_ACCESS
        torque_on = servo.get(xm540.TORQUE_ENABLE) == 1
        writes: list[tuple[int, bytes]] = []  # (address, bytes) in the table
        a = address
        while a < end:
            if xm540.INDIRECT_DATA_1 <= a < _INDIRECT_END:  # byte-wise through the indirect address
                target = self._indirect_target(servo, a)
                owner = _OWNER[target]
                if owner is None or not owner.writable or (owner.eeprom and torque_on):
                    return p2.ERROR_ACCESS
                writes.append((target, data[a - address : a - address + 1]))
                a += 1
                continue
            reg = _OWNER[a]
            if reg is None or not reg.writable:
                return p2.ERROR_ACCESS
            if reg.address != a or reg.end > end:
                return p2.ERROR_DATA_LENGTH
            if reg.eeprom and torque_on:
                return p2.ERROR_ACCESS
            raw = data[a - address : reg.end - address]
            code = self._check_value(servo, reg, reg.decode(raw))
            if code:
                return code
            writes.append((a, raw))
            a = reg.end
        for a, raw in writes:
            servo.table[a : a + len(raw)] = raw
        if servo.table[xm540.HARDWARE_ERROR_STATUS.address] & servo.get(xm540.SHUTDOWN):
            servo._set(xm540.TORQUE_ENABLE, 0)  # after a shutdown only a reboot lets the torque back on
        touched = {xm540.GOAL_VELOCITY.address, xm540.TORQUE_ENABLE.address, xm540.OPERATING_MODE.address}
        if any(_OWNER[a] is not None and _OWNER[a].address in touched for a, _ in writes):
            self._tell_backend(servo)
        return 0

    @staticmethod
    def _check_value(servo: _Servo, reg: xm540.Register, value: int) -> int:
        if reg is xm540.ID and value != servo.id:
            return p2.ERROR_RESULT_FAIL  # changing an ID is not emulated
        if reg is xm540.OPERATING_MODE and value not in xm540.OPERATING_MODES:
            return p2.ERROR_DATA_RANGE
        if reg is xm540.GOAL_VELOCITY:
            if servo.get(xm540.BUS_WATCHDOG) == xm540.BUS_WATCHDOG_TRIPPED:
                return p2.ERROR_DATA_RANGE
            if abs(value) > servo.get(xm540.VELOCITY_LIMIT):
                return p2.ERROR_DATA_LIMIT
        if reg.low is not None and not reg.low <= value <= reg.high:
            return p2.ERROR_DATA_RANGE
        return 0

    def _reboot(self, servo: _Servo) -> None:
        position = self.backend.present([servo.id])[servo.id][0]
        servo.offset_ticks = position - position % xm540.TICKS_PER_REV
        servo.reset_ram()
        servo.last_instruction_s = time.monotonic()
        self._tell_backend(servo)
