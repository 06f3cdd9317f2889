"""The tendon drive (dynamixel-sdk) against the servo-bus emulator on a pty: start-up, each cycle, faults, shutdown."""

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from tdcr.plants.hardware import xm540
from tdcr.plants.hardware.dynamixel import CYCLE_REGISTERS, ServoFault, TendonDrive
from tdcr.plants.hardware.emulators.servo_bus import KinematicServos, ServoBusEmulator
from tdcr.plants.robot import RobotConfig

CONFIG = RobotConfig()
IDS = CONFIG.hardware.servo_ids


def reg(emu, sid, name):
    return emu.register_value(sid, name)


def eventually(check, timeout_s: float = 1.0) -> bool:
    """A sync write has no reply: wait (briefly) for the emulator to have taken it."""
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


@pytest.fixture
def emu():
    with ServoBusEmulator(IDS, backend=KinematicServos({10: 5000, 11: -300, 12: 0, 13: 4095})) as e:
        yield e


def make_drive(emu, **hw):
    return TendonDrive(replace(CONFIG.hardware, **hw), CONFIG.spool, port=emu.port, control_period_s=0.06)


def test_start_up_configures_every_servo_then_torque_on_for_the_chosen(emu):
    d = make_drive(emu)
    d.open(np.array([True, False, True, False]))
    sp = CONFIG.spool
    limit_units = int(sp.velocity_limit_rad_s / (sp.velocity_unit_rev_per_min * 2 * math.pi / 60) + 1e-9)
    stall_A = sp.stall_tension_N * sp.radius_m / sp.torque_constant_Nm_per_A
    for k, sid in enumerate(IDS):
        assert reg(emu, sid, "Operating Mode") == 1
        assert reg(emu, sid, "Velocity Limit") == limit_units == 128
        assert reg(emu, sid, "Current Limit") == round(stall_A / sp.current_unit_A)
        assert reg(emu, sid, "Return Delay Time") == 0
        assert reg(emu, sid, "Bus Watchdog") == round(CONFIG.hardware.bus_watchdog_s / 0.020)
        assert reg(emu, sid, "Goal Velocity") == 0
        assert reg(emu, sid, "Torque Enable") == (k in (0, 2))
        # the indirect map: the cycle's registers side by side from Indirect Data 1
        mapped = [reg(emu, sid, f"Indirect Address {j + 1}") for j in range(sum(r.size for r in CYCLE_REGISTERS))]
        assert mapped == [r.address + i for r in CYCLE_REGISTERS for i in range(r.size)]
    assert d.fast_sync_read  # the emulated firmware (48) has it
    d.close()


def test_a_missing_servo_or_another_model_refuses_to_start():
    with ServoBusEmulator((10, 11, 13)) as emu:
        with pytest.raises(ServoFault, match=r"expected IDs 10, 11, 12, 13 .* got no answer from 12 \(tendon 2\)"):
            make_drive(emu, retries=1).open()
    with ServoBusEmulator(IDS) as emu:
        with pytest.raises(ServoFault, match="expected servo 10 to be model 1060 .* got model number 1120"):
            make_drive(emu, servo_model_number=1060).open()


def test_each_cycle_reads_what_the_servos_do_and_tracks_the_spools_from_where_they_were(emu):
    d = make_drive(emu, host_watchdog_periods=1000)
    d.open()
    first = d.poll()
    unit = CONFIG.spool.velocity_unit_rev_per_min * 2 * math.pi / 60
    v = np.array([1.0, -0.5, 0.0, 2.0])
    d.command(v)
    t0 = time.monotonic()
    time.sleep(0.3)
    s = d.poll()
    dt = time.monotonic() - t0
    goal = np.round(v / unit) * unit
    assert np.allclose(s.goal_velocity_rad_s, goal) and np.allclose(s.velocity_rad_s, goal)
    travel = s.position_rad - first.position_rad  # the host's count starts where each spool was found
    assert np.all(np.abs(travel - goal * dt) < np.abs(goal) * 0.1 + 0.02)
    assert np.all(s.torque_enabled)
    d.close()


def test_commands_are_clamped_to_the_limit_and_nan_is_refused_without_sending(emu):
    d = make_drive(emu)
    d.open()
    d.command(np.array([100.0, -100.0, 0.0, 0.0]))
    assert eventually(lambda: reg(emu, 10, "Goal Velocity") == 128 and reg(emu, 11, "Goal Velocity") == -128)
    for bad in (np.array([np.nan, 0, 0, 0]), np.array([0, np.inf, 0, 0]), np.zeros(3)):
        with pytest.raises(ValueError, match="expected 4 finite spool velocities in rad/s"):
            d.command(bad)
    assert reg(emu, 10, "Goal Velocity") == 128  # nothing was sent
    d.close()


def test_a_servo_mounted_the_other_way_round_is_driven_and_read_with_its_sign(emu):
    d = make_drive(emu, servo_directions=(1, -1, 1, 1), host_watchdog_periods=1000)
    d.open()
    first = d.poll()
    d.command(np.array([0.0, 1.0, 0.0, 0.0]))
    assert eventually(lambda: reg(emu, 11, "Goal Velocity") < 0)
    time.sleep(0.2)
    s = d.poll()
    assert s.velocity_rad_s[1] > 0.9 and s.position_rad[1] - first.position_rad[1] > 0.1  # winding reads positive
    d.close()


def test_the_host_watchdog_stops_the_spools_when_commands_stop(emu):
    d = make_drive(emu, host_watchdog_periods=3)
    d.open()
    d.command(np.array([1.0, 1.0, 0.0, 0.0]))
    d.poll()
    assert eventually(lambda: reg(emu, 10, "Goal Velocity") != 0)
    d.poll()
    assert not d.events  # commands within 3 periods: nothing to do
    time.sleep(0.06 * 3 + 0.05)
    d.poll()
    assert eventually(lambda: reg(emu, 10, "Goal Velocity") == 0 and reg(emu, 11, "Goal Velocity") == 0)
    assert [e.kind for e in d.events] == ["host-watchdog"]
    d.command(np.array([1.0, 0.0, 0.0, 0.0]))  # a new command drives again
    assert eventually(lambda: reg(emu, 10, "Goal Velocity") != 0)
    d.close()


def test_a_bus_watchdog_that_fired_is_seen_and_re_armed(emu):
    d = make_drive(emu, bus_watchdog_s=0.1, host_watchdog_periods=1000)
    d.open()
    d.command(np.array([1.0, 0.0, 0.0, 0.0]))
    time.sleep(0.25)  # silence on the bus: the servos' own watchdog fires and stops them
    assert reg(emu, 10, "Bus Watchdog") == xm540.BUS_WATCHDOG_TRIPPED and reg(emu, 10, "Goal Velocity") == 0
    d.poll()
    assert "bus-watchdog" in [e.kind for e in d.events]
    assert reg(emu, 10, "Bus Watchdog") == 5
    d.command(np.array([1.0, 0.0, 0.0, 0.0]))
    assert eventually(lambda: reg(emu, 10, "Goal Velocity") != 0)  # accepted again
    d.close()


@pytest.mark.parametrize("bit, name", [(xm540.OVERLOAD_BIT, "overload"), (xm540.OVERHEATING_BIT, "overheating")])
def test_a_hardware_error_is_a_fault_that_stops_every_servo_with_torque_off(emu, bit, name):
    d = make_drive(emu)
    d.open()
    d.command(np.array([1.0, 1.0, 1.0, 1.0]))
    emu.inject_hardware_error(12, bit)
    with pytest.raises(ServoFault, match=rf"servo 12 \(tendon 2\) reports a hardware error: {name}") as err:
        for _ in range(3):  # within 3 periods
            d.poll()
    assert err.value.servo_id == 12 and err.value.error_bits == 1 << bit
    for sid in IDS:
        assert reg(emu, sid, "Goal Velocity") == 0 and reg(emu, sid, "Torque Enable") == 0
    assert [e.kind for e in d.events] == ["fault"]
    with pytest.raises(ServoFault, match="hardware error"):  # and it stays a fault
        d.command(np.zeros(4))
    d.close()


def test_lost_replies_in_a_row_are_a_fault_but_one_is_not(emu):
    d = make_drive(emu, fault_after_failed_exchanges=3)
    d.open()
    d.command(np.array([1.0, 0.0, 0.0, 0.0]))
    emu.drop_replies(1)
    assert d.poll() is None and d.fault is None and d.poll() is not None
    emu.drop_replies(3)
    with pytest.raises(ServoFault, match="3 failed exchanges in a row"):
        for _ in range(3):
            d.poll()
    for sid in IDS:
        assert reg(emu, sid, "Goal Velocity") == 0 and reg(emu, sid, "Torque Enable") == 0
    d.close()


def test_a_servo_that_switches_its_torque_off_by_itself_is_a_fault(emu):
    d = make_drive(emu)
    d.open()
    emu._servos[11]._set(xm540.TORQUE_ENABLE, 0)  # as a brown-out reboot leaves it
    with pytest.raises(ServoFault, match=r"servo 11 \(tendon 1\) switched its torque off by itself"):
        d.poll()
    d.close()


def test_a_reboot_keeps_the_spool_count_and_clears_the_error(emu):
    d = make_drive(emu, host_watchdog_periods=1000)
    d.open()
    d.command(np.array([3.0, 0.0, 0.0, 0.0]))
    time.sleep(0.6)  # a turn and more: the servo's register is multi-turn, 5000 ticks to start with
    before = d.poll().position_rad[0]
    emu.inject_hardware_error(10, xm540.OVERLOAD_BIT)
    with pytest.raises(ServoFault):
        d.poll()
    d.reboot(0)
    assert reg(emu, 10, "Present Position") < 4096  # the servo's own count went back into one turn
    after = d.poll().position_rad[0]
    assert d.fault is None and reg(emu, 10, "Hardware Error Status") == 0
    assert abs(after - before) < 0.05  # the host's count did not move (before: 1.25 turns from the servo's start)
    assert "re-reference" in [e.kind for e in d.events]
    d.close()


@pytest.mark.parametrize("torque_off", [True, False])
def test_close_commands_zero_then_torque_off_as_configured(emu, torque_off):
    d = make_drive(emu, torque_off_on_shutdown=torque_off)
    d.open()
    d.command(np.array([1.0, 1.0, 1.0, 1.0]))
    d.close()
    for sid in IDS:
        assert reg(emu, sid, "Goal Velocity") == 0 and reg(emu, sid, "Torque Enable") == (not torque_off)


def test_the_plain_sync_read_where_the_firmware_has_no_fast_one():
    with ServoBusEmulator(IDS, firmware=44) as emu:
        d = make_drive(emu)
        d.open()
        assert not d.fast_sync_read
        d.command(np.array([1.0, 0.0, 0.0, -1.0]))
        s = d.poll()
        assert s.goal_velocity_rad_s[0] > 0.9 and s.goal_velocity_rad_s[3] < -0.9
        d.close()


def test_a_slow_usb_latency_timer_is_warned_about_with_the_fix(tmp_path, monkeypatch):
    from tdcr.plants.hardware import dynamixel

    (tmp_path / "ttyUSB7").mkdir()
    (tmp_path / "ttyUSB7" / "latency_timer").write_text("16\n")
    monkeypatch.setattr(dynamixel, "USB_SERIAL_SYSFS", tmp_path)
    assert dynamixel.latency_timer_ms("/dev/ttyUSB7") == 16
    assert dynamixel.latency_timer_ms("/dev/pts/3") is None
    d = TendonDrive(CONFIG.hardware, CONFIG.spool, port="/dev/ttyUSB7")
    with pytest.warns(RuntimeWarning, match=r"latency timer is 16 ms .*echo 1 \| sudo tee .*ttyUSB7/latency_timer"):
        d._check_latency_timer()


def test_bad_configuration_is_refused_before_any_byte():
    with pytest.raises(ValueError, match="expected a serial port"):
        TendonDrive(CONFIG.hardware, CONFIG.spool)
    with pytest.raises(ValueError, match="expected a baud rate an XM540 takes .* got 12345"):
        TendonDrive(CONFIG.hardware, CONFIG.spool, port="/dev/null", baud=12345)
    with pytest.raises(ServoFault, match="expected to open /nonexistent/tty"):
        TendonDrive(CONFIG.hardware, CONFIG.spool, port="/nonexistent/tty").open()


def test_the_servo_line_going_away_is_a_fault_not_a_hang(emu):
    d = make_drive(emu)
    d.open()
    emu.close()
    t0 = time.monotonic()
    with pytest.raises(ServoFault, match=f"servos: (lost the port {emu.port}|.*failed exchanges)"):
        for _ in range(5):
            d.poll()
    assert time.monotonic() - t0 < 2.0
    with pytest.raises(ServoFault):
        d.command(np.zeros(4))
    d.close()  # the stop cannot reach the servos: kept as events, not raised


def test_servos_at_another_baud_rate_are_found_and_named():
    with ServoBusEmulator(IDS, baud=1_000_000) as emu:
        with pytest.warns(RuntimeWarning, match="none answered at 57600 baud but they answer at 1000000: use 1000000"):
            with pytest.raises(ServoFault, match="got no answer from 10 \\(tendon 0\\), 11"):
                make_drive(emu, retries=1).open()
        assert emu.wrong_baud_bytes > 0
        d = TendonDrive(CONFIG.hardware, CONFIG.spool, port=emu.port, baud=1_000_000)
        d.open()
        assert d.poll() is not None
        d.close()


def test_a_goal_lost_on_the_wire_is_seen_and_sent_again_and_a_servo_that_keeps_refusing_is_a_fault(emu):
    d = make_drive(emu, host_watchdog_periods=1000)
    d.open()
    d.command(np.array([1.0, 0.0, 0.0, 0.0]))
    d.poll()
    emu.lose_instructions(1)  # the stop's sync write never arrives
    d.command(np.zeros(4))
    assert reg(emu, 10, "Goal Velocity") != 0
    d.poll()  # the cycle's read shows the servo still driving: the goal goes out again
    assert eventually(lambda: reg(emu, 10, "Goal Velocity") == 0)
    assert [e.kind for e in d.events] == ["goal-resent"]
    d.command(np.array([1.0, 0.0, 0.0, 0.0]))
    with pytest.raises(ServoFault, match=r"servo 10 \(tendon 0\) does not take its Goal Velocity: it holds 5"):
        for _ in range(4):  # a servo that will not keep the goal: FAULT after fault_after_failed_exchanges cycles
            assert eventually(lambda: reg(emu, 10, "Goal Velocity") not in (0, 5))  # the host's goal landed
            emu.force_register(10, xm540.GOAL_VELOCITY, 5)
            d.poll()
    assert reg(emu, 10, "Torque Enable") == 0
    d.close()


def test_the_host_watchdogs_stop_is_confirmed_even_when_lost(emu):
    d = make_drive(emu, host_watchdog_periods=3)
    d.open()
    d.command(np.array([1.0, 0.0, 0.0, 0.0]))
    time.sleep(0.25)
    emu.lose_instructions(1)  # the watchdog's zero is lost
    d.poll()
    d.poll()
    assert eventually(lambda: reg(emu, 10, "Goal Velocity") == 0)
    d.close()


def test_ctrl_c_inside_an_exchange_still_lets_the_stop_through(emu, monkeypatch):
    d = make_drive(emu, host_watchdog_periods=1000)
    d.open()
    d.command(np.array([1.0, 0.0, 0.0, 0.0]))
    read = d._port.readPort

    def interrupted(length):
        raise KeyboardInterrupt

    monkeypatch.setattr(d._port, "readPort", interrupted)
    with pytest.raises(KeyboardInterrupt):
        d.poll()  # the SDK marked its port busy and never got to clear it
    monkeypatch.setattr(d._port, "readPort", read)
    d.close()
    assert reg(emu, 10, "Goal Velocity") == 0 and reg(emu, 10, "Torque Enable") == 0
    assert not [e for e in d.events if e.kind == "stop-failed"]


def test_a_stop_that_cannot_reach_the_servos_says_so_loudly(emu):
    d = make_drive(emu, host_watchdog_periods=1000, retries=2)
    d.open()
    d.command(np.array([1.0, 0.0, 0.0, 0.0]))
    emu.drop_replies(1000)  # the servos act but never answer: no write is confirmed
    with pytest.raises(ServoFault, match=r"THE STOP DID NOT REACH servo\(s\) 10, 11, 12, 13"):
        d.close()


def test_a_stop_write_lost_once_is_retried(emu):
    d = make_drive(emu, host_watchdog_periods=1000)
    d.open()
    d.command(np.array([1.0, 1.0, 0.0, 0.0]))
    emu.lose_instructions(1)  # the first write of the stop
    d.close()
    assert all(reg(emu, i, "Goal Velocity") == 0 and reg(emu, i, "Torque Enable") == 0 for i in IDS)
