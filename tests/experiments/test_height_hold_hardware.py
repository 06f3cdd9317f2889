"""tdcr height-hold --plant hardware against tdcr emulate: the whole protocol through dynamixel-sdk and pyserial over
ptys, the emulators driven by the simulated robot in real time, against the same trial on the direct simulation.

Stated tolerance: every height metric in mm (peak, hold mean, load minimum, steady state) within 2 mm of the
direct run's, and the hold within 2 mm of the emulated robot's true height. The two runs are the same robot with
the same trial seed but not the same bits: over the ptys a command reaches the physics one simulation chunk
(10 ms) and the host's latency later, and the trial starts when the host connects.
"""

import json
import signal
import subprocess
import sys
import time

import numpy as np

CLI = [sys.executable, "-m", "tdcr.experiments.cli"]
HEIGHTS_MM = ("peak_mm", "hold_mean_mm", "load_min_mm", "steady_state_mm")


def start_emulator(tmp_path, *extra):
    proc = subprocess.Popen(CLI + ["emulate", "--json", "--files-out", str(tmp_path / "files"),
                                   "--truth-out", str(tmp_path / "truth.mcap"), "--seconds", "120", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line, f"tdcr emulate printed no ports: {proc.stderr.read()}"
    return proc, json.loads(line)


def stop(proc) -> None:
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=20)


def test_the_height_hold_over_the_ptys_matches_the_direct_simulation(tmp_path):
    emu, ports = start_emulator(tmp_path)
    try:
        hw = subprocess.run(CLI + ["height-hold", "--plant", "hardware", "--servo-port", ports["servo_port"],
                                   "--sensor-port", ports["sensor_port"], "--joint-model", ports["joint_model"],
                                   "--calibration", ports["calibration"], "--seed", "0", "--json",
                                   "--out", str(tmp_path / "hw.mcap")], capture_output=True, text=True, timeout=240)
    finally:
        stop(emu)
    assert hw.returncode == 0, hw.stderr
    r = json.loads(hw.stdout.strip().splitlines()[-1])
    direct = subprocess.run(CLI + ["height-hold", "--seed", "0", "--json", "--out", str(tmp_path / "direct.mcap")],
                            capture_output=True, text=True, check=True, timeout=240)
    d = json.loads(direct.stdout.strip().splitlines()[-1])
    assert not r["terminated"] and r["plant"] == "hardware" and r["true"] is None  # the host sees no truth
    est, ref = r["estimated"], d["estimated"]
    for key in HEIGHTS_MM:
        assert abs(est[key] - ref[key]) < 2.0, (key, est[key], ref[key])
    assert est["recovery_time_s"] is not None and abs(est["steady_state_error_mm"]) < 1.0
    robot = r["robot"]
    assert robot["crc_errors"] == 0 and robot["dropped_packets"] == 0 and robot["records_dropped"] == 0
    assert [e for e in robot["events"] if not e.startswith("prompt")] == []  # no watchdog, no fault
    # the emulated robot's own truth: the loop held the real tip, not only its estimate
    from tdcr.experiments.recording import read_recording
    from tdcr.plants.measurements import GroundTruth

    from tdcr.plants.measurements import SpoolState

    rec = read_recording(tmp_path / "hw.mcap")
    assert rec.complete and rec.metadata["source"] == "hardware"
    assert not any(isinstance(x, GroundTruth) for x in rec.records)
    # control starts at the first non-zero goal; the hold is the 10 s before the load at 24 s (master time is the
    # emulator's simulated time)
    start_s = min(s.t_s for s in rec.records if isinstance(s, SpoolState) and np.any(s.goal_velocity_rad_s != 0))
    truth = [g for g in read_recording(tmp_path / "truth.mcap").records if isinstance(g, GroundTruth)]
    t = np.array([g.t_s for g in truth]) - start_s
    h = np.array([g.tip_height_m(0.029) for g in truth])
    hold = (t >= 14.0) & (t < 24.0)
    assert hold.sum() > 900 and abs(1e3 * np.mean(h[hold]) - est["hold_mean_mm"]) < 2.0


def test_ctrl_c_in_a_hardware_height_hold_stops_the_servos_and_keeps_the_recording(tmp_path):
    from tdcr.experiments.recording import read_recording

    emu, ports = start_emulator(tmp_path, "--modules", "3", "--no-load")
    try:
        hh = subprocess.Popen(CLI + ["height-hold", "--plant", "hardware", "--modules", "3",
                                     "--servo-port", ports["servo_port"], "--sensor-port", ports["sensor_port"],
                                     "--joint-model", ports["joint_model"], "--calibration", ports["calibration"],
                                     "--out", str(tmp_path / "hw.mcap")], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while not (tmp_path / "hw.mcap.partial").exists() or (tmp_path / "hw.mcap.partial").stat().st_size < 20_000:
            assert time.monotonic() < deadline and hh.poll() is None, hh.communicate()
            time.sleep(0.1)
        hh.send_signal(signal.SIGINT)
        _, err = hh.communicate(timeout=30)
        servos = subprocess.run(CLI + ["servos", "--servo-port", ports["servo_port"], "--json"], capture_output=True,
                                text=True, timeout=30)
    finally:
        stop(emu)
    assert hh.returncode == 130 and "interrupted" in err and "hw.mcap" in err
    report = json.loads(servos.stdout)
    assert all(s["torque_enable"] == 0 for s in report["servos"])  # torque off on the way out
    rec = read_recording(tmp_path / "hw.mcap")
    assert rec.complete and rec.report.ended == "interrupted" and len(rec.records) > 100
    assert rec.report.log["frames"] > 10 and "clock_offset_s" in rec.report.log
