"""Recordings: lossless round trip, truncated and killed runs, bad files."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from tdcr.experiments.recording import RecordingError, RecordingWriter, read_recording
from tdcr.plants.measurements import AttitudeFrame, GroundTruth, MagRound, SpoolState, records_equal
from tdcr.plants.sim.plant import SimPlant
from tests.plants.sim.helpers import wind


@pytest.fixture(scope="module")
def records(config):
    plant = SimPlant(config, seed=21)
    out = plant.run_until(1.0)
    out += wind(plant, 0, 1.0, 1.5)
    return out


def test_round_trip_is_lossless(tmp_path, records, config):
    path = tmp_path / "run.mcap"
    with RecordingWriter(path, {"seed": 21, "robot_toml": config.to_toml()}) as w:
        w.write_all(records)
    rec = read_recording(path)
    assert rec.complete
    assert rec.metadata["seed"] == 21 and rec.metadata["format_version"] == "1"
    assert len(rec.records) == len(records)
    assert {type(r) for r in rec.records} == {AttitudeFrame, MagRound, SpoolState, GroundTruth}
    assert all(records_equal(a, b) for a, b in zip(records, rec.records))


def test_a_truncated_file_reads_up_to_its_last_chunk(tmp_path, records):
    path = tmp_path / "run.mcap"
    with RecordingWriter(path, chunk_size=16 * 1024) as w:
        w.write_all(records)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rec = read_recording(cut)
    assert not rec.complete
    assert 0.4 * len(records) < len(rec.records) < 0.8 * len(records)
    assert all(records_equal(a, b) for a, b in zip(records, rec.records))  # a prefix, bit for bit


def test_a_killed_run_leaves_a_readable_file(tmp_path):
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import sys
        from tdcr.experiments.recording import RecordingWriter
        from tdcr.plants.sim.plant import SimPlant
        plant = SimPlant(seed=3)
        w = RecordingWriter({str(path)!r}, {{"seed": 3}}, chunk_size=8 * 1024)
        while True:
            w.write_all(plant.next_frame())
            if plant.time_s > 1.0:
                print("ready", flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    rec = read_recording(path)
    assert not rec.complete and rec.metadata["seed"] == 3
    frames = rec.of_type(AttitudeFrame)
    assert frames and frames[-1].t_s > 0.5
    t = np.array([r.t_s for r in rec.records])
    assert np.all(np.diff(t) >= 0)


def test_not_a_recording_is_rejected_clearly(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello")
    with pytest.raises(RecordingError, match="expected an MCAP file"):
        read_recording(bad)
    with pytest.raises(RecordingError, match="does not exist"):
        read_recording(tmp_path / "missing.mcap")


def test_only_records_can_be_written(tmp_path):
    with RecordingWriter(tmp_path / "x.mcap") as w:
        with pytest.raises(TypeError, match="expected a measurement record"):
            w.write({"t_s": 0.0})
