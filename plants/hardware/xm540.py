"""The XM540-W270-R control table (Protocol 2.0): the one home of its addresses, sizes and units.

Used by the servo-bus emulator and by the tendon drive. Addresses, sizes, ranges and units are
those of the ROBOTIS e-manual's XM540-W270-T/R page ("Control Table of EEPROM Area", "... of RAM
Area"); the Bus Watchdog's behaviour is the one of the e-manual's Bus Watchdog(98) section.

Addresses below 64 are the EEPROM area: the servo refuses writes there (access error) while
Torque Enable(64) is 1. ``unit`` is the SI value of one count (rad/s, A, V, s, rad), or None;
temperatures are in degC per count (a difference of one kelvin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MODEL_NUMBER = 1120
"""Model Number(0) of the XM540-W270."""
TICKS_PER_REV = 4096
EEPROM_END = 64
"""First address of the RAM area."""
TABLE_SIZE = 662
"""Addresses 0..661 (Indirect Data 56 is the last)."""

RPM_PER_VELOCITY_UNIT = 0.229
VELOCITY_UNIT_RAD_S = RPM_PER_VELOCITY_UNIT * 2.0 * math.pi / 60.0
CURRENT_UNIT_A = 2.69e-3
POSITION_UNIT_RAD = 2.0 * math.pi / TICKS_PER_REV
VOLTAGE_UNIT_V = 0.1
RETURN_DELAY_UNIT_S = 2e-6
BUS_WATCHDOG_UNIT_S = 0.020
BUS_WATCHDOG_TRIPPED = 0xFF
"""Bus Watchdog(98) reads -1 (0xFF) after it fired; only writing 0 clears it."""

OPERATING_MODES = {0: "current", 1: "velocity", 3: "position", 4: "extended position", 5: "current-based position", 16: "PWM"}
VELOCITY_MODE = 1

BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}
"""Baud Rate(8): code -> bit/s."""

HARDWARE_ERROR_BITS = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock", 5: "overload"}
"""Hardware Error Status(70) and Shutdown(63): bit number -> name."""
INPUT_VOLTAGE_BIT, OVERHEATING_BIT, MOTOR_ENCODER_BIT, ELECTRICAL_SHOCK_BIT, OVERLOAD_BIT = 0, 2, 3, 4, 5
SHUTDOWN_DEFAULT = 0x34
"""Shutdown(63) as shipped (52): overheating, electrical shock and overload switch the torque off."""


@dataclass(frozen=True)
class Register:
    """One control-table item.

    Attributes
    ----------
    name : as the e-manual names it
    address : first byte
    size : bytes (1, 2 or 4), little-endian on the wire
    signed : two's complement
    unit : SI value of one count, or None
    writable : RW (False: R)
    low, high : the accepted range of a write (None: not checked here); a range that depends on
        another register (Goal Velocity within +-Velocity Limit) is the emulator's to check
    initial : value at power-up
    """

    name: str
    address: int
    size: int
    signed: bool = False
    unit: float | None = None
    writable: bool = True
    low: int | None = None
    high: int | None = None
    initial: int = 0

    @property
    def eeprom(self) -> bool:
        return self.address < EEPROM_END

    @property
    def end(self) -> int:
        return self.address + self.size

    def encode(self, value: int) -> bytes:
        """The register's bytes for ``value`` (counts)."""
        if not isinstance(value, int) or isinstance(value, bool):
            raise ValueError(f"{self.name}: expected an integer count, got {value!r}")
        bits = 8 * self.size
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if self.signed else (0, (1 << bits) - 1)
        if not lo <= value <= hi:
            raise ValueError(f"{self.name}: expected a count in [{lo}, {hi}], got {value}")
        return (value & ((1 << bits) - 1)).to_bytes(self.size, "little")

    def decode(self, data: bytes | bytearray) -> int:
        """The count held in ``data`` (exactly ``size`` bytes)."""
        if len(data) != self.size:
            raise ValueError(f"{self.name}: expected {self.size} bytes, got {len(data)}")
        return int.from_bytes(bytes(data), "little", signed=self.signed)

    def count(self, raw: int) -> int:
        """The count an unsigned register word ``raw`` holds (as dynamixel-sdk hands it over): two's complement
        for a signed register."""
        bits = 8 * self.size
        return raw - (1 << bits) if self.signed and raw >= 1 << (bits - 1) else raw

    def to_si(self, count: int) -> float:
        """``count`` in SI units (rad/s, A, V, s, rad; degC for temperatures)."""
        if self.unit is None:
            raise ValueError(f"{self.name}: expected a register with a unit, got one without")
        return count * self.unit

    def from_si(self, value: float) -> int:
        """The nearest count to ``value`` in SI units."""
        if self.unit is None:
            raise ValueError(f"{self.name}: expected a register with a unit, got one without")
        if not math.isfinite(value):
            raise ValueError(f"{self.name}: expected a finite value, got {value!r}")
        return int(round(value / self.unit))


def _r(name, address, size, **kw) -> Register:
    return Register(name, address, size, **kw)


MODEL_NUMBER_REG = _r("Model Number", 0, 2, writable=False, initial=MODEL_NUMBER)
MODEL_INFORMATION = _r("Model Information", 2, 4, writable=False)
FIRMWARE_VERSION = _r("Firmware Version", 6, 1, writable=False, initial=48)
ID = _r("ID", 7, 1, low=0, high=252, initial=1)
BAUD_RATE = _r("Baud Rate", 8, 1, low=0, high=7, initial=1)
RETURN_DELAY_TIME = _r("Return Delay Time", 9, 1, unit=RETURN_DELAY_UNIT_S, low=0, high=254, initial=250)
DRIVE_MODE = _r("Drive Mode", 10, 1, low=0, high=5)
OPERATING_MODE = _r("Operating Mode", 11, 1, low=0, high=16, initial=3)
SECONDARY_ID = _r("Secondary(Shadow) ID", 12, 1, low=0, high=255, initial=255)
PROTOCOL_TYPE = _r("Protocol Type", 13, 1, low=1, high=2, initial=2)
HOMING_OFFSET = _r("Homing Offset", 20, 4, signed=True, unit=POSITION_UNIT_RAD, low=-1_044_479, high=1_044_479)
MOVING_THRESHOLD = _r("Moving Threshold", 24, 4, unit=VELOCITY_UNIT_RAD_S, low=0, high=1023, initial=10)
TEMPERATURE_LIMIT = _r("Temperature Limit", 31, 1, unit=1.0, low=0, high=100, initial=80)
MAX_VOLTAGE_LIMIT = _r("Max Voltage Limit", 32, 2, unit=VOLTAGE_UNIT_V, low=95, high=160, initial=160)
MIN_VOLTAGE_LIMIT = _r("Min Voltage Limit", 34, 2, unit=VOLTAGE_UNIT_V, low=95, high=160, initial=95)
PWM_LIMIT = _r("PWM Limit", 36, 2, low=0, high=885, initial=885)
CURRENT_LIMIT = _r("Current Limit", 38, 2, unit=CURRENT_UNIT_A, low=0, high=2047, initial=2047)
VELOCITY_LIMIT = _r("Velocity Limit", 44, 4, unit=VELOCITY_UNIT_RAD_S, low=0, high=1023, initial=128)
MAX_POSITION_LIMIT = _r("Max Position Limit", 48, 4, unit=POSITION_UNIT_RAD, low=0, high=4095, initial=4095)
MIN_POSITION_LIMIT = _r("Min Position Limit", 52, 4, unit=POSITION_UNIT_RAD, low=0, high=4095)
SHUTDOWN = _r("Shutdown", 63, 1, initial=SHUTDOWN_DEFAULT)
TORQUE_ENABLE = _r("Torque Enable", 64, 1, low=0, high=1)
LED = _r("LED", 65, 1, low=0, high=1)
STATUS_RETURN_LEVEL = _r("Status Return Level", 68, 1, low=0, high=2, initial=2)
REGISTERED_INSTRUCTION = _r("Registered Instruction", 69, 1, writable=False)
HARDWARE_ERROR_STATUS = _r("Hardware Error Status", 70, 1, writable=False)
VELOCITY_I_GAIN = _r("Velocity I Gain", 76, 2, low=0, high=16383, initial=1920)
VELOCITY_P_GAIN = _r("Velocity P Gain", 78, 2, low=0, high=16383, initial=100)
BUS_WATCHDOG = _r("Bus Watchdog", 98, 1, unit=BUS_WATCHDOG_UNIT_S, low=0, high=127)
GOAL_PWM = _r("Goal PWM", 100, 2, signed=True, low=-885, high=885)
GOAL_CURRENT = _r("Goal Current", 102, 2, signed=True, unit=CURRENT_UNIT_A, low=-2047, high=2047)
GOAL_VELOCITY = _r("Goal Velocity", 104, 4, signed=True, unit=VELOCITY_UNIT_RAD_S)
PROFILE_ACCELERATION = _r("Profile Acceleration", 108, 4, low=0, high=32767)
PROFILE_VELOCITY = _r("Profile Velocity", 112, 4, unit=VELOCITY_UNIT_RAD_S, low=0, high=32767)
GOAL_POSITION = _r("Goal Position", 116, 4, signed=True, unit=POSITION_UNIT_RAD)
REALTIME_TICK = _r("Realtime Tick", 120, 2, unit=1e-3, writable=False)
MOVING = _r("Moving", 122, 1, writable=False)
MOVING_STATUS = _r("Moving Status", 123, 1, writable=False)
PRESENT_PWM = _r("Present PWM", 124, 2, signed=True, writable=False)
PRESENT_CURRENT = _r("Present Current", 126, 2, signed=True, unit=CURRENT_UNIT_A, writable=False)
PRESENT_VELOCITY = _r("Present Velocity", 128, 4, signed=True, unit=VELOCITY_UNIT_RAD_S, writable=False)
PRESENT_POSITION = _r("Present Position", 132, 4, signed=True, unit=POSITION_UNIT_RAD, writable=False)
VELOCITY_TRAJECTORY = _r("Velocity Trajectory", 136, 4, signed=True, unit=VELOCITY_UNIT_RAD_S, writable=False)
POSITION_TRAJECTORY = _r("Position Trajectory", 140, 4, signed=True, unit=POSITION_UNIT_RAD, writable=False)
PRESENT_INPUT_VOLTAGE = _r("Present Input Voltage", 144, 2, unit=VOLTAGE_UNIT_V, writable=False, initial=120)
PRESENT_TEMPERATURE = _r("Present Temperature", 146, 1, unit=1.0, writable=False, initial=30)

INDIRECT_ADDRESS_1 = 168
"""Indirect Address k (k = 1..28) is 2 bytes at 168 + 2 (k - 1), initially 224 + (k - 1)."""
INDIRECT_DATA_1 = 224
"""Indirect Data k (k = 1..28) is 1 byte at 224 + (k - 1): it reads (and writes) the byte at Indirect Address k."""
INDIRECT_COUNT = 28
INDIRECT_ADDRESSES = tuple(
    _r(f"Indirect Address {k + 1}", INDIRECT_ADDRESS_1 + 2 * k, 2, low=64, high=661, initial=INDIRECT_DATA_1 + k)
    for k in range(INDIRECT_COUNT)
)
INDIRECT_DATA = tuple(_r(f"Indirect Data {k + 1}", INDIRECT_DATA_1 + k, 1) for k in range(INDIRECT_COUNT))

REGISTERS: tuple[Register, ...] = tuple(
    sorted(
        [v for v in dict(globals()).values() if isinstance(v, Register)] + list(INDIRECT_ADDRESSES) + list(INDIRECT_DATA),
        key=lambda r: r.address,
    )
)
"""Every item emulated, by address (Indirect Address/Data 29..56 are not)."""
BY_NAME = {r.name: r for r in REGISTERS}
_BY_ADDRESS = {r.address: r for r in REGISTERS}


def register(name: str) -> Register:
    """The item called ``name`` (as the e-manual spells it, e.g. ``"Goal Velocity"``)."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(f"register: expected one of the XM540 items ({', '.join(BY_NAME)}), got {name!r}") from None


def register_at(address: int) -> Register | None:
    """The item starting at ``address``, or None."""
    return _BY_ADDRESS.get(address)


def baud_code(baud: int) -> int:
    """The Baud Rate(8) code of ``baud`` bit/s."""
    for code, b in BAUD_RATES.items():
        if b == baud:
            return code
    raise ValueError(f"baud: expected one of {sorted(BAUD_RATES.values())} bit/s, got {baud!r}")


def error_bits_text(status: int) -> str:
    """Name the set bits of a Hardware Error Status(70) byte, e.g. ``0x24 -> "overheating, overload"``.

    Returns "" for 0; bits the XM540 does not define are named ``"bit N"``.
    """
    if not isinstance(status, int) or isinstance(status, bool) or not 0 <= status <= 0xFF:
        raise ValueError(f"status: expected a byte 0..255, got {status!r}")
    return ", ".join(HARDWARE_ERROR_BITS.get(b, f"bit {b}") for b in range(8) if status >> b & 1)
