"""RobotConfig: geometry, masses, stiffness, tendons, sensing and bus timing.

Defaults are the paper's (``../shared/paper``, sections Methodology and
Experimental Setup) where it gives a figure. Where it is silent the default is
an *estimate*, and the field's comment says how it was derived, so that system
identification can replace it. All values are SI.

Frames: the robot hangs along world -z from a rigid base. Body ``i``
(``i = 1..N``) turns about pivot ``p_{i-1}``; its board sits ``10 mm`` below
that pivot and ``19 mm`` above ``p_i``. Board 0 is on the base, 19 mm above
``p_0``. Coil ``j`` (on board ``j``) is read by board ``j + 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from tdcr.plants.config_io import ConfigError, bounds, dump_toml, from_mapping, load_toml, to_mapping, validate_fields

DEG = math.pi / 180.0
#: the magnetometer's full scale (LIS3MDL at +-4 gauss): a reading at or past it is saturated
MAG_FULL_SCALE_T = 400e-6
#: the sensing boards' streams the host reads (docs/sensor-bus.md)
SENSOR_PROTOCOLS = ("tdcr-bus", "modtenv1")


@dataclass(frozen=True)
class TendonConfig:
    """Four antagonistic tendons in the cardinal directions (+x, +y, -x, -y)."""

    count: int = field(default=4, metadata=bounds(4, 4))
    # estimate: holes on a 20 mm radius leave 5 mm of the 50 mm disk outside
    # them and clear the hourglass neck and electronics inside.
    routing_radius_m: float = field(default=0.020, metadata=bounds(0.002, 0.024, unit="m"))
    # estimate: braided line (0.3 mm UHMWPE, E ~ 100 GPa, ~0.3 m free length,
    # EA/l ~ 23 kN/m) in series with the flexure of 18 TPU disk edges at the
    # holes and the spool wrap, which dominate: ~2 kN/m.
    stiffness_N_per_m: float = field(default=2000.0, metadata=bounds(100.0, 1e6, unit="N/m"))
    # estimate: free slack at the zero spool position; the paper's PID has a
    # "slack take-up" phase, so the tendon is not taut at the start.
    initial_slack_m: float = field(default=0.0015, metadata=bounds(0.0, 0.02, unit="m"))
    # estimate: Coulomb friction of the line in 2x9 TPU holes and the TPU's
    # own hysteresis, lumped into each joint (N m), ~2 % of the torque that
    # holds a 10 deg bend.
    joint_friction_Nm: float = field(default=0.0004, metadata=bounds(0.0, 0.1, unit="N m"))


@dataclass(frozen=True)
class SpoolConfig:
    """A Dynamixel XM540-W270-R winding one tendon, in velocity mode."""

    # estimate: a 20 mm diameter spool on the horn: half a turn pulls 31 mm,
    # which curls a 20 mm routing radius chain by ~90 deg (the paper's cycle).
    radius_m: float = field(default=0.010, metadata=bounds(0.002, 0.05, unit="m"))
    # XM540-W270-R: no-load 30 rev/min at 12 V; Velocity Limit register 128 x 0.229 rev/min.
    velocity_limit_rad_s: float = field(default=128 * 0.229 * 2 * math.pi / 60, metadata=bounds(0.01, 10.0, unit="rad/s"))
    # estimate: Profile Acceleration 50 x 214.577 rev/min^2 ~ 18.7 rad/s^2.
    acceleration_limit_rad_s2: float = field(default=50 * 214.577 * 2 * math.pi / 3600, metadata=bounds(0.1, 1000.0, unit="rad/s^2"))
    ticks_per_rev: int = field(default=4096, metadata=bounds(16, 1 << 20))
    # estimate: Current Limit set so that the servo stalls at 30 N of tendon
    # tension (0.3 N m on the spool), below what the TPU disk holes tolerate;
    # the XM540-W270's own stall torque (10.6 N m) would be ~1 kN here.
    stall_tension_N: float = field(default=30.0, metadata=bounds(0.1, 2000.0, unit="N"))
    velocity_unit_rev_per_min: float = field(default=0.229, metadata=bounds(1e-4, 10.0, unit="rev/min"))
    # XM540-W270 at 12 V: stall torque 10.6 N m at 4.4 A -> 2.41 N m/A at the horn
    torque_constant_Nm_per_A: float = field(default=10.6 / 4.4, metadata=bounds(0.01, 100.0, unit="N m/A"))
    # Present Current register unit (XM540: 2.69 mA); estimate: 5 mA of noise on a reading
    current_unit_A: float = field(default=0.00269, metadata=bounds(0.0, 1.0, unit="A"))
    current_noise_A: float = field(default=0.005, metadata=bounds(0.0, 1.0, unit="A"))

    @property
    def velocity_unit_rad_s(self) -> float:
        """One Goal / Present Velocity register count, rad/s."""
        return self.velocity_unit_rev_per_min * 2 * math.pi / 60

    @property
    def tick_rad(self) -> float:
        """One Present Position register count, rad."""
        return 2 * math.pi / self.ticks_per_rev


@dataclass(frozen=True)
class CoilConfig:
    """The planar PCB coil, eq:coil, and its drive pulse."""

    outer_radius_m: float = field(default=0.018, metadata=bounds(0.003, 0.021, unit="m"))
    alpha: tuple[float, float, float] = field(default=(0.085, 0.100, 0.050), metadata=bounds(-0.3, 0.3))
    beta_rad: tuple[float, float, float] = field(default=(0.5, 0.2, -0.4), metadata=bounds(-math.pi, math.pi, unit="rad"))
    turns_per_layer: int = field(default=19, metadata=bounds(1, 60))
    # 10 mil trace with 10 mil space: 0.508 mm pitch.
    pitch_m: float = field(default=0.000508, metadata=bounds(1e-5, 2e-3, unit="m"))
    board_thickness_m: float = field(default=0.0008, metadata=bounds(1e-4, 5e-3, unit="m"))
    points_per_turn: int = field(default=96, metadata=bounds(12, 2000))
    # the pulse is calibrated so that the neighbour sees this field at rest
    neighbour_field_T: float = field(default=100e-6, metadata=bounds(1e-6, 1e-2, unit="T"))


@dataclass(frozen=True)
class SensorConfig:
    """BNO086 Game Rotation Vector, accelerometer, gyroscope and magnetometer."""

    heading_drift_per_rad: float = field(default=0.0065, metadata=bounds(0.0, 0.5))  # paper: ~0.65 % of travel
    tilt_noise_rad: float = field(default=0.3 * DEG, metadata=bounds(0.0, 0.2, unit="rad"))  # estimate: BNO08x spec, 1-2 deg dynamic
    tilt_noise_tau_s: float = field(default=2.0, metadata=bounds(1e-3, 1e4, unit="s"))
    assembly_yaw_rad: float = field(default=3.0 * DEG, metadata=bounds(0.0, math.pi, unit="rad"))  # std of per-board heading offset
    accel_noise_m_s2: float = field(default=0.02, metadata=bounds(0.0, 10.0, unit="m/s^2"))
    accel_bias_m_s2: float = field(default=0.05, metadata=bounds(0.0, 10.0, unit="m/s^2"))
    gyro_noise_rad_s: float = field(default=0.002, metadata=bounds(0.0, 1.0, unit="rad/s"))
    gyro_bias_rad_s: float = field(default=0.002, metadata=bounds(0.0, 1.0, unit="rad/s"))
    mag_noise_T: float = field(default=0.6e-6, metadata=bounds(0.0, 1e-4, unit="T"))  # paper: 0.6 uT per axis
    mag_rate_hz: float = field(default=90.0, metadata=bounds(1.0, 2000.0, unit="Hz"))  # paper: ~90 Hz raw
    # estimate: the conversion averages the field over its last 4 ms, so a
    # reading that straddles a coil switch is a blend (why settling is needed).
    mag_integration_s: float = field(default=0.004, metadata=bounds(0.0, 1.0, unit="s"))
    mag_lsb_T: float = field(default=0.0146e-6, metadata=bounds(0.0, 1e-5, unit="T"))  # LIS3MDL +-4 gauss
    hard_iron_T: float = field(default=8e-6, metadata=bounds(0.0, 1e-3, unit="T"))  # std per axis
    soft_iron: float = field(default=0.03, metadata=bounds(0.0, 0.5))  # std of the symmetric distortion
    earth_field_T: float = field(default=52e-6, metadata=bounds(0.0, 1e-3, unit="T"))
    earth_inclination_rad: float = field(default=66.0 * DEG, metadata=bounds(-math.pi / 2, math.pi / 2, unit="rad"))


@dataclass(frozen=True)
class BusConfig:
    """The firmware's acquisition schedule (paper, subsection Acquisition)."""

    block_s: float = field(default=0.0034, metadata=bounds(1e-5, 1.0, unit="s"))  # 96-byte block
    # estimate: I2C turnaround and processing per board, so that ten boards
    # take the paper's 52 ms sweep: 52/10 - 3.4 = 1.8 ms.
    block_gap_s: float = field(default=0.0018, metadata=bounds(0.0, 1.0, unit="s"))
    pair_period_s: float = field(default=0.300, metadata=bounds(1e-3, 60.0, unit="s"))  # T_pair
    coil_on_s: float = field(default=0.040, metadata=bounds(1e-3, 10.0, unit="s"))
    # 12-byte magnetometer block; nine receivers take the paper's ~3 ms round
    mag_block_s: float = field(default=0.00033, metadata=bounds(1e-6, 0.1, unit="s"))
    clock_resolution_s: float = field(default=1e-6, metadata=bounds(1e-9, 1e-3, unit="s"))


@dataclass(frozen=True)
class RealismConfig:
    """Effects that break the estimator's assumptions, each switchable (paper, Discussion)."""

    axial_compression: bool = True   # joints shorten under load and contact
    # estimate: TPU 90A (E ~ 26 MPa) neck of 5 mm over ~6 mm: EA/l ~ 85 kN/m,
    # halved for the hourglass flanks' bulging.
    axial_stiffness_N_per_m: float = field(default=40000.0, metadata=bounds(100.0, 1e8, unit="N/m"))
    twist: bool = True               # hand torques twist the joint about its axis
    # estimate: G = E/3, J = pi d^4/32 for d = 5 mm over ~6 mm: GJ/l ~ 0.09 N m/rad
    twist_stiffness_Nm_per_rad: float = field(default=0.09, metadata=bounds(1e-4, 100.0, unit="N m/rad"))
    manufacturing_spread: bool = True  # coil centre/tilt, magnetometer offset, board yaw
    coil_offset_std_m: float = field(default=0.0003, metadata=bounds(0.0, 0.005, unit="m"))
    coil_tilt_std_rad: float = field(default=1.0 * DEG, metadata=bounds(0.0, 0.3, unit="rad"))
    mag_offset_std_m: float = field(default=0.0003, metadata=bounds(0.0, 0.005, unit="m"))
    board_tilt_std_rad: float = field(default=0.5 * DEG, metadata=bounds(0.0, 0.3, unit="rad"))
    rest_heading_drift: bool = True  # gyro-bias residual while at rest
    # estimate: BNO08x game RV at rest, ~0.1 deg/min
    rest_heading_drift_rad_s: float = field(default=0.1 * DEG / 60.0, metadata=bounds(0.0, 0.1, unit="rad/s"))
    motor_stray_field: bool = True   # the servos' magnets near the base
    # estimate: a ~0.02 A m^2 rotor magnet gives ~4 uT at 10 cm (~6 uT at board 1)
    motor_dipole_A_m2: float = field(default=0.02, metadata=bounds(0.0, 10.0, unit="A m^2"))
    independent_headings: bool = False  # boards powered at different times: arbitrary heading each


@dataclass(frozen=True)
class HardwareConfig:
    """The real robot's ports and servos (the ``[hardware]`` table of the robot TOML).

    The defaults are the predecessor robot's: four XM540-W270-R on one bus at 57600 baud, IDs 10, 11, 12,
    13 winding the tendons at +x, +y, -x, -y (tendon k of ``tendons`` sits at azimuth 2 pi k / 4, so
    ``servo_ids[k]`` is tendon k's servo). ``servo_directions[k]`` is +1 where a positive Goal Velocity
    winds tendon k in, -1 where the servo is mounted the other way round. A port left empty must be given
    on the command line (``--servo-port``, ``--sensor-port``).
    """

    servo_port: str = ""
    servo_baud: int = field(default=57600, metadata=bounds(9600, 4_500_000, unit="baud"))
    servo_ids: tuple[int, ...] = field(default=(10, 11, 12, 13), metadata=bounds(0, 252))
    servo_directions: tuple[int, ...] = field(default=(1, 1, 1, 1), metadata=bounds(-1, 1))
    #: the XM540-W270-R's Model Number register
    servo_model_number: int = field(default=1120, metadata=bounds(0, 65535))
    sensor_port: str = ""
    sensor_baud: int = field(default=921600, metadata=bounds(9600, 12_000_000, unit="baud"))
    #: "tdcr-bus" (the binary sensor bus, docs/sensor-bus.md) or "modtenv1" (the predecessor's text rows)
    sensor_protocol: str = "tdcr-bus"
    #: the servos' own Bus Watchdog (register 98, 20 ms units): no instruction for this long stops them
    bus_watchdog_s: float = field(default=0.5, metadata=bounds(0.1, 2.54, unit="s"))  # register: 1..127 x 20 ms
    #: the host's watchdog: no new command for this many control periods commands zero velocity
    host_watchdog_periods: int = field(default=3, metadata=bounds(1, 1000))
    #: this many failed exchanges in a row with the servos is a FAULT
    fault_after_failed_exchanges: int = field(default=3, metadata=bounds(1, 1000))
    #: attempts of every start-up and shutdown write before it is given up
    retries: int = field(default=3, metadata=bounds(1, 100))
    #: Present Current / Position / Velocity polling rate (the paper: 50 Hz)
    poll_rate_hz: float = field(default=50.0, metadata=bounds(1.0, 1000.0, unit="Hz"))
    #: on shutdown (also after an exception or Ctrl-C): torque off after the zero velocity
    torque_off_on_shutdown: bool = True
    #: the sensor stream silent for this long is a disconnect
    sensor_silence_s: float = field(default=1.0, metadata=bounds(0.05, 60.0, unit="s"))


@dataclass(frozen=True)
class RobotConfig:
    """The whole robot: geometry, mechanics, tendons, spools, coil, sensors, bus.

    Parameters
    ----------
    n_modules
        Sensing modules N (joints), plus one base board; the chain has N + 1
        backbone points p_0..p_N and N + 1 boards.

    Notes
    -----
    Derivations of the estimated mechanical values:

    * ``module_mass_kg``: two TPU disks (pi 25^2 2 mm^3 each, 1.2 g/cm^3:
      9.4 g), the hourglass (~2 g), the PCB (0.8 mm FR4, ~3 g), IMU, MCU,
      MOSFET, standoffs, M2 screws and nuts (~5 g): ~20 g.
    * ``joint_stiffness_Nm_per_rad``: a 5 mm TPU 90A neck (E ~ 26 MPa,
      I = pi d^4/64) bending over an effective ~6.5 mm: EI/l ~ 0.12 N m/rad.
    * ``bend_limit_rad``: where the hourglass stop engages, per hinge axis (x
      and y), so a diagonal bend reaches sqrt(2) x 30 deg. The stop is a stiff
      soft constraint: in the scenarios the tip module chatters on it by up to
      ~3 deg at a curl's peak, and it yields ~4 deg with every joint on its
      stop and the servo stalled at 30 N.
    * ``joint_damping_Nms_per_rad``: TPU is hysteretic, loss factor eta ~ 0.3:
      its equivalent viscous damping c = eta k / omega falls with frequency.
      Taken at the modes that matter for control, the chain swinging with the
      500 g tip load (~0.4 Hz, omega ~ 2.5 rad/s): c = 0.3 x 0.12 / 2.5 ~ 0.015.
      (At the module's own first mode, omega = sqrt(k / I) ~ 77 rad/s, the same
      material gives ~5e-4, the value used before: with it the loaded chain
      rang for tens of seconds, which the paper's recovery in 5 s rules out.)
    """

    n_modules: int = field(default=9, metadata=bounds(1, 64))
    pivot_radius_m: float = field(default=0.010, metadata=bounds(1e-3, 0.1, unit="m"))
    electronics_offset_m: float = field(default=0.009, metadata=bounds(0.0, 0.1, unit="m"))
    pivot_to_next_m: float = field(default=0.010, metadata=bounds(1e-3, 0.1, unit="m"))
    disk_diameter_m: float = field(default=0.050, metadata=bounds(0.005, 0.3, unit="m"))
    disk_thickness_m: float = field(default=0.002, metadata=bounds(1e-4, 0.02, unit="m"))
    joint_height_m: float = field(default=0.016, metadata=bounds(1e-3, 0.1, unit="m"))
    neck_diameter_m: float = field(default=0.005, metadata=bounds(1e-4, 0.05, unit="m"))
    bend_limit_rad: float = field(default=30.0 * DEG, metadata=bounds(1.0 * DEG, 80.0 * DEG, unit="rad"))
    module_mass_kg: float = field(default=0.020, metadata=bounds(1e-4, 10.0, unit="kg"))
    joint_stiffness_Nm_per_rad: float = field(default=0.12, metadata=bounds(1e-4, 100.0, unit="N m/rad"))
    joint_damping_Nms_per_rad: float = field(default=0.015, metadata=bounds(0.0, 10.0, unit="N m s/rad"))
    tip_load_kg: float = field(default=0.5, metadata=bounds(0.0, 20.0, unit="kg"))
    # board -> magnetometer chip, in the board frame (estimate: chip beside the IMU)
    mag_chip_offset_m: tuple[float, float, float] = field(default=(0.003, -0.002, 0.0), metadata=bounds(-0.02, 0.02, unit="m"))
    # servo rotor magnets: height above p_0 and radius of the motor ring
    motor_height_m: float = field(default=0.07, metadata=bounds(0.0, 1.0, unit="m"))
    motor_ring_radius_m: float = field(default=0.04, metadata=bounds(0.0, 1.0, unit="m"))
    tendons: TendonConfig = TendonConfig()
    spool: SpoolConfig = SpoolConfig()
    coil: CoilConfig = CoilConfig()
    sensors: SensorConfig = SensorConfig()
    bus: BusConfig = BusConfig()
    realism: RealismConfig = RealismConfig()
    hardware: HardwareConfig = HardwareConfig()

    def __post_init__(self) -> None:
        for section in ("tendons", "spool", "coil", "sensors", "bus", "realism", "hardware"):
            validate_fields(getattr(self, section), f"{section}.")
        validate_fields(self)
        self._check_geometry()
        self._check_schedule()
        self._check_limits()
        self._check_hardware()

    def _check_geometry(self) -> None:
        """Parts that must fit together: the pivot chain, the disks, the neck, the holes, the coil, the chip."""
        disk_r = self.disk_diameter_m / 2
        if self.joint_height_m >= self.pivot_spacing_m:
            raise _invalid("joint_height_m", f"less than the pivot spacing {self.pivot_spacing_m:.4g} m (pivot_radius_m + "
                           "electronics_offset_m + pivot_to_next_m), so that neighbouring joints do not overlap",
                           self.joint_height_m)
        if self.disk_thickness_m >= self.joint_height_m / 2:
            raise _invalid("disk_thickness_m", f"less than half the joint height ({self.joint_height_m / 2:.4g} m)",
                           self.disk_thickness_m)
        if self.neck_diameter_m >= self.disk_diameter_m:
            raise _invalid("neck_diameter_m", f"less than disk_diameter_m ({self.disk_diameter_m})", self.neck_diameter_m)
        if self.tendons.routing_radius_m >= disk_r:
            raise _invalid("tendons.routing_radius_m", f"inside the disk radius {disk_r}", self.tendons.routing_radius_m)
        if self.tendons.routing_radius_m <= self.neck_diameter_m / 2:
            raise _invalid("tendons.routing_radius_m", f"outside the neck (neck_diameter_m / 2 = {self.neck_diameter_m / 2})",
                           self.tendons.routing_radius_m)
        if self.coil.outer_radius_m * (1 + sum(abs(a) for a in self.coil.alpha)) > disk_r:
            raise _invalid("coil.outer_radius_m", "a trace that fits on the disk", self.coil.outer_radius_m)
        inner = self.coil.outer_radius_m - self.coil.pitch_m * (self.coil.turns_per_layer - 1)
        if inner <= 0:
            raise _invalid("coil.turns_per_layer", "turns that fit inside the outer radius at this pitch", self.coil.turns_per_layer)
        if math.hypot(*self.mag_chip_offset_m[:2]) >= disk_r:
            raise _invalid("mag_chip_offset_m", f"a magnetometer on the board (within the disk radius {disk_r} m)",
                           self.mag_chip_offset_m)

    def _check_schedule(self) -> None:
        """A bus schedule that advances: bursts end before the next pair period, each holds a magnetometer round,
        and the clock resolves every duration."""
        bus = self.bus
        if bus.coil_on_s >= bus.pair_period_s:
            raise _invalid("bus.coil_on_s", f"less than bus.pair_period_s ({bus.pair_period_s} s), or the master never "
                           "leaves the coil burst to read an attitude", bus.coil_on_s)
        round_s = bus.mag_block_s * (self.n_boards - 1)
        if self.n_boards > 1 and round_s > bus.coil_on_s:
            raise _invalid("bus.coil_on_s", f"at least one magnetometer round (bus.mag_block_s x {self.n_boards - 1} "
                           f"receivers = {round_s:.4g} s)", bus.coil_on_s)
        for name in ("block_s", "mag_block_s", "coil_on_s"):
            if bus.clock_resolution_s > getattr(bus, name):
                raise _invalid("bus.clock_resolution_s", f"no coarser than bus.{name} ({getattr(bus, name)} s)",
                               bus.clock_resolution_s)
        if self.sensors.mag_integration_s > 1.0 / self.sensors.mag_rate_hz:
            raise _invalid("sensors.mag_integration_s", f"at most one conversion period (1 / sensors.mag_rate_hz = "
                           f"{1.0 / self.sensors.mag_rate_hz:.4g} s)", self.sensors.mag_integration_s)

    def _check_limits(self) -> None:
        """Limits that must be ordered: register resolutions below the limits, fields below full scale."""
        sp = self.spool
        unit_rad_s = sp.velocity_unit_rad_s
        if unit_rad_s > sp.velocity_limit_rad_s:
            raise _invalid("spool.velocity_limit_rad_s", f"at least one velocity register unit "
                           f"(spool.velocity_unit_rev_per_min = {unit_rad_s:.4g} rad/s)", sp.velocity_limit_rad_s)
        stall_A = sp.stall_tension_N * sp.radius_m / sp.torque_constant_Nm_per_A
        if sp.current_unit_A > stall_A:
            raise _invalid("spool.current_unit_A", f"finer than the stall current ({stall_A:.4g} A from "
                           "spool.stall_tension_N, radius_m and torque_constant_Nm_per_A)", sp.current_unit_A)
        peak_T = self.sensors.earth_field_T + self.coil.neighbour_field_T + 3 * self.sensors.hard_iron_T
        if peak_T >= MAG_FULL_SCALE_T:
            raise _invalid("coil.neighbour_field_T", f"a pulse the magnetometer can read: sensors.earth_field_T + "
                           f"coil.neighbour_field_T + 3 sensors.hard_iron_T below its {MAG_FULL_SCALE_T * 1e6:.0f} uT "
                           "full scale", self.coil.neighbour_field_T)

    def _check_hardware(self) -> None:
        """One servo per tendon, distinct IDs, directions of +-1, a protocol we read."""
        hw, k = self.hardware, self.tendons.count
        for name in ("servo_ids", "servo_directions"):
            values = getattr(hw, name)
            if len(values) != k or not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
                raise _invalid(f"hardware.{name}", f"{k} integers, one per tendon (tendons.count)", list(values))
        if len(set(hw.servo_ids)) != k:
            raise _invalid("hardware.servo_ids", "distinct IDs", list(hw.servo_ids))
        if any(d not in (-1, 1) for d in hw.servo_directions):
            raise _invalid("hardware.servo_directions", "+1 or -1 per servo", list(hw.servo_directions))
        if hw.bus_watchdog_s < 3.0 / hw.poll_rate_hz:
            raise _invalid("hardware.bus_watchdog_s", f"at least 3 polling periods (3 / hardware.poll_rate_hz = "
                           f"{3.0 / hw.poll_rate_hz:.3g} s), or the servos stop themselves between polls", hw.bus_watchdog_s)
        if hw.sensor_protocol not in SENSOR_PROTOCOLS:
            raise _invalid("hardware.sensor_protocol", f"one of {', '.join(SENSOR_PROTOCOLS)}", hw.sensor_protocol)

    # --- derived geometry ------------------------------------------------
    @property
    def pivot_spacing_m(self) -> float:
        """L: pivot radius + electronics offset + distance to the next pivot (29 mm)."""
        return self.pivot_radius_m + self.electronics_offset_m + self.pivot_to_next_m

    @property
    def n_boards(self) -> int:
        """N + 1: one board per module plus the base board."""
        return self.n_modules + 1

    @property
    def length_m(self) -> float:
        """N L, the straight length from p_0 to the tip pivot p_N."""
        return self.n_modules * self.pivot_spacing_m

    @property
    def board_below_pivot_m(self) -> float:
        """Distance from a body's proximal pivot down to its board (10 mm)."""
        return self.pivot_radius_m

    # --- I/O -------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path) -> "RobotConfig":
        """Load from a TOML file; unknown keys and out-of-range values raise ConfigError."""
        return load_toml(cls, path)

    @classmethod
    def from_dict(cls, data: dict) -> "RobotConfig":
        """Build from a nested mapping like the TOML file's."""
        return from_mapping(cls, data)

    def to_dict(self) -> dict:
        return to_mapping(self)

    def to_toml(self) -> str:
        return dump_toml(self)

    def robot_key(self) -> str:
        """The TOML of the robot itself, without its ``[hardware]`` ports and servo IDs: what a file made for
        this robot (a joint model, a calibration, a cache entry) depends on."""
        return dump_toml(replace(self, hardware=HardwareConfig())).split("\n[hardware]\n")[0]

    def with_modules(self, n_modules: int) -> "RobotConfig":
        """The same robot with another number of modules (modularity)."""
        return replace(self, n_modules=n_modules)


def _invalid(name: str, expected: str, got: object) -> ConfigError:
    """The one message shape for a rejected value: what was expected, what came."""
    return ConfigError(f"{name}: expected {expected}, got {got!r}")
