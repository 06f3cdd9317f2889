"""``tdcr record --plant hardware``: the robot's raw streams to a recording, with a live line of rates and errors.

The servos are configured and polled as in a trial; by default their torque is off, so that the robot can be
moved by hand (the calibration sessions: the iron session, the initialization window). The recording is the
same format as every other (docs/recording.md); a chunk is finished at least every ``LIVE_FLUSH_S`` of wall
time, so a kill loses at most that much.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tdcr.experiments.height_hold import LIVE_FLUSH_S, robot_log
from tdcr.experiments.recording import RecordingWriter, ended_by
from tdcr.plants.files import output_file
from tdcr.plants.hardware.plant import RobotPlant
from tdcr.plants.measurements import AttitudeFrame, MagRound, SpoolState
from tdcr.plants.robot import RobotConfig


def status_line(counts: dict, elapsed_s: float, plant: RobotPlant) -> str:
    """One line: record rates over the run so far, the stream's error counters, the servos' events."""
    c = plant.counters()
    rate = {k: v / max(elapsed_s, 1e-9) for k, v in counts.items()}
    errors = {k: c.get(k, 0) for k in ("crc_errors", "cobs_errors", "dropped_packets", "incomplete_sweeps",
                                       "malformed_rows", "records_dropped")}
    shown = ", ".join(f"{k} {v}" for k, v in errors.items() if k in c or v)
    offset = c["clock_offset_s"]
    return (f"{elapsed_s:6.1f} s  attitude {rate['attitude']:5.1f} Hz  mag {rate['mag']:5.1f} Hz  "
            f"spools {rate['spools']:5.1f} Hz  |  {shown}  servo events {c['servo_events']}  |  clock offset "
            + (f"{offset:.4f} s" if np.isfinite(offset) else "not yet"))


def run(*, config: RobotConfig | None = None, seconds: float, out: str | Path, torque: bool = False,
        hardware: dict | None = None, on_status=None, on_event=None, status_every_s: float = 0.5) -> dict:
    """Record ``seconds`` of the robot's streams to ``out``; returns the counts and the stream's counters.

    ``on_status`` is called with the live line about every ``status_every_s``; ``on_event`` with each event.
    """
    config = config or RobotConfig()
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"record: seconds: expected a positive duration in s, got {seconds!r}")
    path = output_file(out, "out", suffix=".mcap")
    plant = RobotPlant(config, on_event=on_event, **(hardware or {}))
    plant.set_torque_enabled(np.full(config.tendons.count, torque))
    counts = {"attitude": 0, "mag": 0, "spools": 0}
    kinds = {AttitudeFrame: "attitude", MagRound: "mag", SpoolState: "spools"}
    ended = "completed"
    writer = None
    try:
        plant.reset()
        writer = RecordingWriter(path, {"experiment": "record", "source": "hardware", "robot_toml": config.to_toml(),
                                        "torque": torque}, flush_every_s=LIVE_FLUSH_S)
        t0 = time.monotonic()
        next_status = t0 + status_every_s
        while time.monotonic() - t0 < seconds:
            for r in plant.arrived(0.1):  # as they come: a slow stream's frames are a second apart
                writer.write(r)
                counts[kinds[type(r)]] += 1
            if on_status is not None and time.monotonic() >= next_status:
                on_status(status_line(counts, time.monotonic() - t0, plant))
                next_status += status_every_s
    except BaseException as err:
        ended = ended_by(err, writer)
        raise
    finally:
        plant.close()
        if writer is not None:
            writer.close(ended, robot_log(plant))
    return {"out": str(path), "seconds": seconds, "records": sum(counts.values()), **counts, "robot": robot_log(plant)}
