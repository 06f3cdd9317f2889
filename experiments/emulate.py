"""``tdcr emulate``: the simulated robot behind both device emulators on pseudo-terminals.

Prints the two port paths (and, with ``files_out``, writes the simulated robot's joint model and
calibration there), then runs until ``seconds`` have passed or Ctrl-C. The robot is simulated robot
``robot`` of the height-hold experiment with the trial noise that ``tdcr height-hold --seed SEED``
gives it on the direct simulation (:func:`tdcr.ctrl.env.episode_plant_seed`), so the two runs can be
compared. The simulated ground truth can be written to a recording (``truth_out``) for scoring afterwards.
"""

from __future__ import annotations

import queue
import time
from pathlib import Path

from tdcr.plants.robot import RobotConfig


def sim_robot_files(config: RobotConfig, robot: int, folder: Path) -> dict:
    """The simulated robot's joint model and calibration (made once and cached), saved in ``folder``."""
    from tdcr.experiments.sim_robot import sim_files

    files = sim_files(config, robot)
    folder.mkdir(parents=True, exist_ok=True)
    out = {"joint_model": folder / "joint_model.npz", "calibration": folder / "calibration.npz"}
    files["joint_model"].save(out["joint_model"])
    files["calibration"].save(out["calibration"])
    return {k: str(v) for k, v in out.items()}


def run(*, config: RobotConfig | None = None, seed: int = 0, robot: int = 0, speed: float = 1.0,
        sensor_protocol: str = "tdcr-bus", seconds: float | None = None, load_at_s: float | None = 24.0,
        load_kg: float | None = None, files_out: str | Path | None = None, truth_out: str | Path | None = None,
        on_ready=None, stream_options: dict | None = None) -> dict:
    """Start the emulated robot; call ``on_ready(info)`` with the ports (and files) once both ptys are open;
    return when ``seconds`` have passed (None: never, until Ctrl-C) or the simulation failed."""
    from tdcr.ctrl.env import episode_plant_seed
    from tdcr.experiments.recording import RecordingWriter, ended_by
    from tdcr.plants.checks import check_seed
    from tdcr.plants.files import output_file
    from tdcr.plants.hardware.emulators.robot import EmulatedRobot

    config = config or RobotConfig(n_modules=8)
    seed, robot = check_seed(seed), check_seed(robot, "robot")
    files = sim_robot_files(config, robot, Path(files_out)) if files_out is not None else {}
    writer = None
    if truth_out is not None:
        writer = RecordingWriter(output_file(truth_out, "truth_out", suffix=".mcap"),
                                 {"experiment": "emulate", "source": "sim", "seed": seed, "robot": robot,
                                  "robot_toml": config.to_toml(), "content": "ground truth only"}, flush_every_s=0.5)
    truths: queue.SimpleQueue = queue.SimpleQueue()  # written here, in the main thread (its Ctrl-C is held there)
    emulator = EmulatedRobot(config, seed=episode_plant_seed(seed), robot=robot, speed=speed,
                             sensor_protocol=sensor_protocol, load_at_s=load_at_s, load_kg=load_kg,
                             truth_sink=truths.put if writer is not None else None, stream_options=stream_options)
    info = {"servo_port": emulator.servo_port, "sensor_port": emulator.sensor_port,
            "sensor_protocol": sensor_protocol, "n_modules": config.n_modules, "seed": seed, "robot": robot, **files}
    ended = "completed"
    try:
        emulator.start()
        if on_ready is not None:
            on_ready(info)
        t0 = time.monotonic()
        while seconds is None or time.monotonic() - t0 < seconds:
            if emulator.error is not None:
                raise RuntimeError(f"emulator: the simulation stopped: {emulator.error}") from emulator.error
            while writer is not None and not truths.empty():
                writer.write(truths.get())
            time.sleep(0.05)
    except BaseException as err:
        ended = ended_by(err)
        raise
    finally:
        emulator.close()
        if writer is not None:
            writer.close(ended)
    return {**info, "sim_time_s": round(emulator.sim_time_s, 3), "servo_packets": emulator.servo_bus.packets_seen,
            "sensor_packets": getattr(emulator.stream, "sent_packets", None)}
