"""The bench verbs on emulated devices: tdcr servos, tdcr jog (and its faults and Ctrl-C), tdcr record (and a kill
mid-run), tdcr import-log. Each runs as a user runs it, in its own process, against emulators on ptys."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tdcr.plants.hardware import xm540
from tdcr.plants.hardware.emulators.robot import EmulatedRobot
from tdcr.plants.hardware.emulators.servo_bus import KinematicServos, ServoBusEmulator
from tdcr.plants.robot import RobotConfig

CLI = [sys.executable, "-m", "tdcr.experiments.cli"]
IDS = (10, 11, 12, 13)


def tdcr(*args, timeout=60, **kw):
    return subprocess.run(CLI + list(args), capture_output=True, text=True, timeout=timeout, **kw)


def stopped(emu, ids=IDS) -> bool:
    return all(emu.register_value(i, "Goal Velocity") == 0 and emu.register_value(i, "Torque Enable") == 0 for i in ids)


def start_jog(emu, tendon: int):
    """A 20 s jog of one tendon in its own process, returned once its servo turns."""
    proc = subprocess.Popen(CLI + ["jog", "--servo-port", emu.port, "--tendon", str(tendon), "--velocity", "1",
                                   "--seconds", "20"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while emu.register_value(IDS[tendon], "Goal Velocity") == 0:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    return proc


def test_servos_reports_every_servo_and_fails_on_a_missing_or_faulted_one():
    with ServoBusEmulator(IDS, backend=KinematicServos({12: 9000})) as emu:
        ok = tdcr("servos", "--servo-port", emu.port, "--json")
        assert ok.returncode == 0, ok.stderr
        report = json.loads(ok.stdout)
        assert [s["id"] for s in report["servos"]] == list(IDS) and report["ok"]
        s12 = report["servos"][2]
        assert s12["model_number"] == 1120 and s12["firmware_version"] == 48 and s12["operating_mode_name"] == "position"
        assert s12["present_position_rad"] == pytest.approx(9000 * 2 * np.pi / 4096)
        assert s12["present_temperature_C"] == 30 and s12["velocity_limit_rad_s"] == pytest.approx(128 * 0.229 * np.pi / 30)
        emu.inject_hardware_error(11, xm540.OVERLOAD_BIT)
        bad = tdcr("servos", "--servo-port", emu.port)
        assert bad.returncode == 5 and "faulted: [11]" in bad.stderr and "(overload)" in bad.stdout
        assert all(emu.register_value(i, "Torque Enable") == 0 for i in IDS)  # a scan writes nothing
    with ServoBusEmulator((10, 11, 13)) as emu:
        missing = tdcr("servos", "--servo-port", emu.port)
        assert missing.returncode == 5 and "missing: [12]" in missing.stderr and "ID  12 (tendon 2): MISSING" in missing.stdout
        other = tdcr("servos", "--servo-port", emu.port, "--ids", "13", "11", "10")
        assert other.returncode == 2 and "expected 4 distinct IDs" in other.stderr


def test_jog_turns_one_spool_and_leaves_every_servo_stopped():
    with ServoBusEmulator(IDS) as emu:
        r = tdcr("jog", "--servo-port", emu.port, "--tendon", "1", "--velocity", "1.5", "--seconds", "0.6", "--json")
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert 0.6 < out["travel_rad"] < 1.0 and out["travel_mm"] == pytest.approx(10 * out["travel_rad"])
        assert stopped(emu)
        assert emu.register_value(10, "Operating Mode") == 1
        too_fast = tdcr("jog", "--servo-port", emu.port, "--tendon", "0", "--velocity", "5", "--seconds", "1")
        assert too_fast.returncode == 2 and "within +-3.070 rad/s" in too_fast.stderr


def test_a_fault_during_a_jog_stops_every_servo_and_names_the_servo_and_its_error():
    with ServoBusEmulator(IDS) as emu:
        proc = start_jog(emu, 2)
        emu.inject_hardware_error(12, xm540.ELECTRICAL_SHOCK_BIT)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 5
        assert "servo 12 (tendon 2) reports a hardware error: electrical shock" in err
        assert "commanded to zero with torque off" in err
        assert stopped(emu)


def test_ctrl_c_stops_a_jog_safely():
    with ServoBusEmulator(IDS) as emu:
        proc = start_jog(emu, 0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 130 and "interrupted" in err
        assert stopped(emu)


def test_record_writes_the_raw_streams_and_a_kill_loses_at_most_the_last_second(tmp_path):
    from tdcr.experiments.recording import read_recording
    from tdcr.plants.measurements import AttitudeFrame, MagRound, SpoolState

    config = RobotConfig(n_modules=3)
    with EmulatedRobot(config, seed=2) as robot:
        done = tdcr("record", "--servo-port", robot.servo_port, "--sensor-port", robot.sensor_port, "--modules", "3",
                    "--seconds", "1.5", "--out", str(tmp_path / "short.mcap"), "--json")
        assert done.returncode == 0, done.stderr
        summary = json.loads(done.stdout)
        rec = read_recording(tmp_path / "short.mcap")
        assert rec.complete and rec.metadata["experiment"] == "record"
        kinds = {k: sum(isinstance(r, k) for r in rec.records) for k in (AttitudeFrame, MagRound, SpoolState)}
        assert kinds[AttitudeFrame] == summary["attitude"] > 40 and kinds[MagRound] > 0 and kinds[SpoolState] > 40
        assert summary["robot"]["crc_errors"] == 0
        log = rec.report.log  # the robot's counters, clock offset and events, kept in the end-of-run record
        assert log["frames"] == summary["attitude"] and log["crc_errors"] == 0 and log["events"] == []
        assert log["clock_offset_s"] == summary["robot"]["clock_offset_s"] > 0
        assert all(not s.torque_enabled.any() for s in rec.records if isinstance(s, SpoolState))  # torque off

    # the predecessor's slow text stream: in 6 s its records fill no 256 KiB chunk, so only the live flush saves them
    with EmulatedRobot(config, seed=2, sensor_protocol="modtenv1") as robot:
        proc = subprocess.Popen(CLI + ["record", "--servo-port", robot.servo_port, "--sensor-port", robot.sensor_port,
                                       "--sensor-protocol", "modtenv1", "--sensor-baud", "115200", "--modules", "3",
                                       "--seconds", "60", "--out", str(tmp_path / "killed.mcap")],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        while robot.sim_time_s < 6.0:
            time.sleep(0.01)
        # what the host had been sent by then: the controller prints a cycle when it is done, so its newest row
        # (not the simulation's clock, up to a cycle ahead) is what a kill can lose the records of
        rows = [r for r in list(robot.stream.sent) if r.startswith(("AMBIENT", "DATA"))]
        killed_at_s = int(rows[-1].split(",")[1]) * 1e-3
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    partial = tmp_path / "killed.mcap.partial"
    assert not (tmp_path / "killed.mcap").exists() and partial.exists()
    rec = read_recording(partial)
    assert rec.report.truncated and not rec.report.corrupt and rec.records
    last = max(r.t_s for r in rec.records)
    assert killed_at_s - last < 1.0, f"the kill lost {killed_at_s - last:.2f} s of the recording"


def test_import_log_turns_a_saved_text_log_into_a_recording_and_reports_its_malformed_rows(tmp_path):
    from tdcr.experiments.recording import read_recording
    from tdcr.plants.hardware.emulators.modtenv1_stream import render_log
    from tdcr.plants.measurements import AttitudeFrame
    from tdcr.plants.sim.plant import SimPlant

    config = RobotConfig(n_modules=3)
    plant = SimPlant(config, seed=0)
    records = plant.run_until(3.0)
    text = render_log(records, nan_reads=[(0, 2)], dropped_rows=[(1, 1)]).splitlines(keepends=True)
    text.insert(5, "AMBIENT,12,1,0x2A,1,2,3\r\n")  # a row cut short on the line
    (tmp_path / "run.log").write_text("".join(text))
    r = tdcr("import-log", "--format", "modtenv1", str(tmp_path / "run.log"), "--out", str(tmp_path / "run.mcap"), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["n_modules"] == 3 and summary["records_written"] > 0
    assert summary["malformed"]["field_count"]["count"] == 1 and summary["malformed"]["field_count"]["first_lines"] == [6]
    assert summary["malformed"]["missing_board"]["count"] >= 1
    rec = read_recording(tmp_path / "run.mcap")
    assert rec.complete and rec.metadata["source"] == "modtenv1"
    assert sum(isinstance(x, AttitudeFrame) for x in rec.records) == summary["records"]["attitude_frames"]
    bad = tdcr("import-log", str(tmp_path / "missing.log"), "--out", str(tmp_path / "x.mcap"))
    assert bad.returncode == 2 and "missing.log" in bad.stderr


def test_a_log_without_attitude_replays_through_the_magnetic_and_accel_variants_only(tmp_path):
    from tdcr.experiments.replay import run as replay
    from tdcr.experiments.sim_robot import sim_joint_model
    from tdcr.plants.hardware.emulators.modtenv1_stream import render_log
    from tdcr.plants.sim.plant import SimPlant

    config = RobotConfig(n_modules=3)
    (tmp_path / "run.log").write_text(render_log(SimPlant(config, seed=0).run_until(6.0)))
    assert tdcr("import-log", str(tmp_path / "run.log"), "--out", str(tmp_path / "run.mcap")).returncode == 0
    sim_joint_model(RobotConfig()).save(tmp_path / "jm.npz")
    magnetic = replay(recording=tmp_path / "run.mcap", observer="magnetic", joint_model=tmp_path / "jm.npz")
    assert magnetic["estimates"] == magnetic["attitude_frames"] > 10 and magnetic["magnetic_fixes"] > 10
    assert magnetic["scored_from_s"] == 0.0 and magnetic["warnings"] == []
    accel = replay(recording=tmp_path / "run.mcap", observer="accel")
    assert accel["estimates"] > 10
    for other in ("fused", "quaternion"):
        r = tdcr("replay", str(tmp_path / "run.mcap"), "--observer", other, "--joint-model", str(tmp_path / "jm.npz"))
        assert r.returncode == 2 and "expected boards that report their attitude" in r.stderr
