"""RobotPlant over the device emulators on ptys, driven by the simulated robot: the env runs on it unchanged, and
every fault ends the episode with the servos commanded to zero and their torque off."""

import numpy as np
import pytest

from tdcr.ctrl.env import TendonRobotEnv
from tdcr.plants.hardware import xm540
from tdcr.plants.hardware.emulators.robot import EmulatedRobot
from tdcr.plants.hardware.plant import PlantFault, RobotPlant
from tdcr.plants.measurements import AttitudeFrame, MagRound, SpoolState
from tdcr.plants.robot import RobotConfig

CONFIG = RobotConfig(n_modules=3)


@pytest.fixture
def robot():
    with EmulatedRobot(CONFIG, seed=3) as emu:
        yield emu


def servos_stopped(emu) -> bool:
    ids = CONFIG.hardware.servo_ids
    return all(emu.servo_bus.register_value(i, "Goal Velocity") == 0 and
               emu.servo_bus.register_value(i, "Torque Enable") == 0 for i in ids)


def make_env(emu, **kw):
    plant = RobotPlant(CONFIG, servo_port=emu.servo_port, sensor_port=emu.sensor_port)
    return TendonRobotEnv("height", config=CONFIG, plant=plant, observer="quaternion", active_tendons=(0,),
                          settle_s=0.5, **kw), plant


def test_the_env_runs_on_the_robot_plant_and_the_spools_follow_the_commands(robot):
    seen = []
    env, plant = make_env(robot, record_sink=seen.append)
    obs, _ = env.reset(seed=0)
    h0 = float(obs["tip_height_m"][0])
    for _ in range(60):
        obs, _, terminated, _, info = env.step(np.array([2.0, 0.0, 0.0, 0.0]))
        assert not terminated
    # the tendon wound in at the commanded 2 rad/s (less the servo's acceleration ramp) and the estimated tip rose
    wound = 2.0 * float(obs["time_s"][0])
    assert 0.8 * wound - 0.25 < obs["spool_rad"][0] < 1.05 * wound
    assert obs["tip_height_m"][0] > h0 + 0.005
    c = plant.counters()
    assert c["crc_errors"] == 0 and c["dropped_packets"] == 0 and c["frames"] > 60
    assert np.isfinite(c["clock_offset_s"])
    assert len(plant.latencies_s) >= 60 and np.median(plant.latencies_s) < 0.05
    # every record in master time: the servos' states (host-stamped) moved onto the stream's clock
    frames = np.array([r.t_s for r in seen if isinstance(r, AttitudeFrame)])
    spools = np.array([r.t_s for r in seen if isinstance(r, SpoolState)])
    assert len(frames) > 60 and len(spools) > 0.8 * CONFIG.hardware.poll_rate_hz * (frames.max() - frames.min())
    gap_s = np.abs(spools[:, None] - frames[None, :]).min(axis=1)
    assert gap_s.max() < 0.1 and spools.min() > frames.min() - 0.5 and spools.max() < frames.max() + 0.1
    env.close()
    assert servos_stopped(robot)  # close: zero, then torque off


def test_a_servo_overload_ends_the_episode_within_3_periods_with_every_servo_stopped(robot):
    env, plant = make_env(robot)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([1.0, 0.0, 0.0, 0.0]))
    robot.inject_servo_error(0, xm540.OVERLOAD_BIT)
    for step in range(1, 4):  # FAULT within 3 periods
        _, _, terminated, _, info = env.step(np.array([1.0, 0.0, 0.0, 0.0]))
        if terminated:
            break
    assert terminated, "no FAULT within 3 control periods of the overload"
    assert "servo 10 (tendon 0) reports a hardware error: overload" in info["terminated_because"]
    assert servos_stopped(robot)
    assert "fault" in [e.kind for e in plant.events]
    env.close()


def test_the_sensor_line_unplugged_mid_run_is_a_fault_and_the_recording_so_far_is_intact(robot, tmp_path):
    from tdcr.experiments.recording import RecordingWriter, read_recording

    writer = RecordingWriter(tmp_path / "run.mcap", {"experiment": "test"}, flush_every_s=0.5)
    env, plant = make_env(robot, record_sink=writer.write)
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.array([1.0, 0.0, 0.0, 0.0]))
    robot.unplug_sensors()
    for _ in range(40):
        _, _, terminated, _, info = env.step(np.array([1.0, 0.0, 0.0, 0.0]))
        if terminated:
            break
    assert terminated and "plant fault" in info["terminated_because"]
    assert "sensor bus" in info["terminated_because"] and robot.sensor_port in info["terminated_because"]
    assert servos_stopped(robot)
    written = writer.count
    writer.close("completed")
    env.close()
    rec = read_recording(tmp_path / "run.mcap")
    assert rec.complete and len(rec.records) == written
    assert sum(isinstance(r, AttitudeFrame) for r in rec.records) >= 10


def test_a_fault_is_raised_again_and_only_zero_is_accepted_after_it(robot):
    plant = RobotPlant(CONFIG, servo_port=robot.servo_port, sensor_port=robot.sensor_port)
    plant.reset()
    plant.command(np.array([1.0, 0.0, 0.0, 0.0]))
    robot.inject_servo_error(2, xm540.OVERHEATING_BIT)
    with pytest.raises(PlantFault, match=r"servo 12 \(tendon 2\) .* overheating"):
        for _ in range(50):
            list(plant.next_frame())
    plant.command(np.zeros(4))  # the env's stop after a fault: accepted, nothing to do
    with pytest.raises(PlantFault):
        plant.command(np.array([1.0, 0.0, 0.0, 0.0]))
    with pytest.raises(PlantFault):
        list(plant.next_frame())
    plant.close()
    assert servos_stopped(robot)


def test_the_predecessors_text_stream_feeds_the_same_records():
    with EmulatedRobot(CONFIG, seed=1, sensor_protocol="modtenv1") as emu:
        plant = RobotPlant(CONFIG, servo_port=emu.servo_port, sensor_port=emu.sensor_port,
                           sensor_protocol="modtenv1", sensor_baud=115200)
        plant.set_torque_enabled(np.zeros(4, dtype=bool))
        plant.reset()
        got = [r for _ in range(12) for r in plant.next_frame()]
        plant.close()
    frames = [r for r in got if isinstance(r, AttitudeFrame)]
    assert len(frames) == 12 and all(f.n_boards == CONFIG.n_boards for f in frames)
    assert np.all(np.isnan(frames[-1].quat_xyzw))  # that robot reports no attitude
    rounds = [r for r in got if isinstance(r, MagRound)]
    assert rounds and {r.coil for r in rounds if len(r.boards)} <= set(range(CONFIG.n_modules))
    assert any(isinstance(r, SpoolState) for r in got)
    assert plant.counters()["malformed_rows"] == 0


def test_missing_ports_are_refused_before_anything_opens():
    with pytest.raises(ValueError, match="robot: expected a sensor port"):
        RobotPlant(CONFIG, servo_port="/dev/null")
    with pytest.raises(ValueError, match="servos: expected a serial port"):
        RobotPlant(CONFIG, sensor_port="/dev/null")


def test_any_servo_error_stops_every_servo_even_one_the_drive_did_not_trip_on(robot, monkeypatch):
    from tdcr.plants.hardware.dynamixel import ServoFault

    env, plant = make_env(robot)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([1.0, 0.0, 0.0, 0.0]))
    write = plant.drive._write

    def refuse_rearm(sid, register, value):
        if register is xm540.BUS_WATCHDOG:
            raise ServoFault(f"servos: expected servo {sid} to take Bus Watchdog = {value}, got a refusal", sid)
        return write(sid, register, value)

    monkeypatch.setattr(plant.drive, "_write", refuse_rearm)
    robot.servo_bus.force_register(10, xm540.GOAL_VELOCITY, 0)  # the servo's own watchdog fires: it stops ...
    robot.servo_bus.force_register(10, xm540.BUS_WATCHDOG, xm540.BUS_WATCHDOG_TRIPPED)  # ... and says so
    for _ in range(10):
        _, _, terminated, _, info = env.step(np.array([1.0, 0.0, 0.0, 0.0]))
        if terminated:
            break
    assert terminated and "Bus Watchdog" in info["terminated_because"]
    assert "every servo commanded to zero with torque off" in info["terminated_because"]
    assert servos_stopped(robot)
    env.close()


def test_a_bus_master_that_restarts_is_a_fault_that_names_it():
    from tdcr.plants.hardware.emulators.servo_bus import ServoBusEmulator
    from tdcr.plants.hardware.sensor_bus import SensorBusEncoder, SensorBusParser
    from tdcr.plants.sim.plant import SimPlant

    records = [r for r in SimPlant(CONFIG, seed=0).run_until(1.0) if isinstance(r, (AttitudeFrame, MagRound))]
    first, again = SensorBusEncoder(first_seq=500), SensorBusEncoder(first_seq=0)  # the master rebooted: seq 0 again
    chunks = [first.encode_records(records[:40]), again.encode_records(records[:40])]

    class Stream:  # the bus master's bytes, handed over as a reader does
        parser = SensorBusParser(CONFIG.n_boards)

        def records(self, timeout_s):
            import time

            time.sleep(0.01)
            return self.parser.feed(chunks.pop(0), time.monotonic()) if chunks else []

        def counters(self):
            return self.parser.counters()

        clock_offset_s = property(lambda self: self.parser.clock_offset_s)

        def close(self):
            pass

    with ServoBusEmulator(CONFIG.hardware.servo_ids) as emu:
        plant = RobotPlant(CONFIG, servo_port=emu.port, stream=Stream())
        plant.reset()
        with pytest.raises(PlantFault, match="the bus master .* restarted .* start a new trial"):
            for _ in range(100):
                plant.next_frame()
        plant.close()
        assert all(emu.register_value(i, "Torque Enable") == 0 for i in CONFIG.hardware.servo_ids)


def test_a_silent_stream_is_a_fault_though_the_servos_keep_reporting():
    import time

    from tdcr.plants.hardware.emulators.servo_bus import ServoBusEmulator

    class Silent:  # a stream that neither delivers nor fails (its own silence check broken or too slow)
        clock_offset_s = 0.0

        def records(self, timeout_s):
            time.sleep(timeout_s)
            return []

        def counters(self):
            return {}

        def close(self):
            pass

    with ServoBusEmulator(CONFIG.hardware.servo_ids) as emu:
        plant = RobotPlant(CONFIG, servo_port=emu.port, stream=Silent())
        plant.reset()
        t0 = time.monotonic()
        with pytest.raises(PlantFault, match="expected an attitude frame within 1.0 s, got .* records and no frame"):
            plant.next_frame()
        assert time.monotonic() - t0 < 1.5
        plant.close()
        recorder = RobotPlant(CONFIG, servo_port=emu.port, stream=Silent())  # a recorder's read, as tdcr record's
        recorder.reset()
        t0 = time.monotonic()
        with pytest.raises(PlantFault, match="expected an attitude frame within 1.0 s, got none"):
            while time.monotonic() - t0 < 5.0:
                assert all(isinstance(r, SpoolState) for r in recorder.arrived(0.1))
        assert time.monotonic() - t0 < 1.5
        recorder.close()
