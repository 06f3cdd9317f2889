"""Recordings: lossless round trip, truncated and killed runs, writers that never clobber, bad files."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from tdcr.experiments.recording import (RecordingError, RecordingWriter, partial_path, read_recording,
                                        RecordingReader)
from tdcr.plants.measurements import AttitudeFrame, GroundTruth, MagRound, SpoolState, records_equal
from tdcr.plants.sim.plant import SimPlant
from tests.plants.sim.helpers import wind

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(__file__)))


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
    assert not partial_path(path).exists()
    rec = read_recording(path)
    assert rec.complete and rec.report.ended == "completed" and rec.report.expected_records == len(records)
    assert rec.metadata["seed"] == 21 and rec.metadata["format_version"] == "2"
    assert len(rec.records) == len(records)
    assert {type(r) for r in rec.records} == {AttitudeFrame, MagRound, SpoolState, GroundTruth}
    assert all(records_equal(a, b) for a, b in zip(records, rec.records))


def test_a_truncated_file_reads_up_to_its_last_chunk_and_says_where(tmp_path, records):
    path = tmp_path / "run.mcap"
    with RecordingWriter(path, chunk_size=16 * 1024) as w:
        w.write_all(records)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rec = read_recording(cut)
    rep = rec.report
    assert not rec.complete and rep.truncated and not rep.corrupt
    (damage,) = rep.damage
    assert damage.kind == "truncated" and 0.4 * len(data) < damage.offset <= 0.6 * len(data)
    assert "truncated at byte" in rep.describe()
    assert 0.4 * len(records) < len(rec.records) < 0.8 * len(records)
    assert all(records_equal(a, b) for a, b in zip(records, rec.records))  # a prefix, bit for bit


def test_a_killed_run_leaves_a_readable_partial_file(tmp_path):
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        from tdcr.experiments.recording import RecordingWriter
        from tdcr.plants.sim.plant import SimPlant
        plant = SimPlant(seed=3)
        w = RecordingWriter({str(path)!r}, {{"seed": 3}}, chunk_size=8 * 1024)
        while True:
            w.write_all(plant.next_frame())
            if plant.time_s > 1.0:
                print("ready", flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert not path.exists()  # the final name only ever holds a finished file
    with pytest.raises(RecordingError, match="expected no unfinished recording"):
        RecordingWriter(path)  # a new run does not discard the killed run's records
    rec = read_recording(partial_path(path))
    assert not rec.complete and rec.report.truncated and not rec.report.corrupt and rec.metadata["seed"] == 3
    frames = rec.of_type(AttitudeFrame)
    assert frames and frames[-1].t_s > 0.5
    t = np.array([r.t_s for r in rec.records])
    assert np.all(np.diff(t) >= 0)


def test_a_live_recording_killed_loses_at_most_its_flush_interval(tmp_path):
    """A robot's recording at a slow rate (a chunk would take minutes to fill): flush_every_s finishes the chunk
    anyway, so a kill loses at most that long."""
    path = tmp_path / "live.mcap"
    script = textwrap.dedent(f"""
        import time
        import numpy as np
        from tdcr.experiments.recording import RecordingWriter
        from tdcr.plants.measurements import SpoolState
        w = RecordingWriter({str(path)!r}, flush_every_s=0.5)
        t0 = time.monotonic()
        while True:
            t = time.monotonic() - t0
            w.write(SpoolState(t, np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4, dtype=bool)))
            print(f"{{t:.3f}}", flush=True)
            time.sleep(0.02)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        while float(proc.stdout.readline()) < 2.0:
            pass
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    written_s = 2.0  # at least this much had been written when the kill came
    rec = read_recording(partial_path(path))
    assert rec.report.truncated and rec.records
    assert written_s - rec.records[-1].t_s < 0.5 + 0.1


def test_a_second_writer_to_the_same_path_is_refused_and_the_first_keeps_its_file(tmp_path, records):
    path = tmp_path / "run.mcap"
    first = RecordingWriter(path, {"writer": 1})
    first.write_all(records[:50])
    with pytest.raises(RecordingError, match="another writer holding"):
        RecordingWriter(path, {"writer": 2})
    # the CLI too: a simulate run to the same --out exits 2 with one line and writes nothing
    proc = subprocess.run([sys.executable, "-m", "tdcr", "simulate", "--seconds", "0.5", "--out", str(path)],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and "another writer holding" in proc.stderr and "Traceback" not in proc.stderr
    first.write_all(records[50:80])
    first.close()
    rec = read_recording(path)
    assert rec.complete and rec.metadata["writer"] == 1 and len(rec.records) == 80
    # a writer after the first has closed replaces the file as a whole
    with RecordingWriter(path, {"writer": 3}) as again:
        again.write_all(records[:5])
    rec = read_recording(path)
    assert rec.complete and rec.metadata["writer"] == 3 and len(rec.records) == 5


def test_an_interrupted_run_is_finished_and_says_so(tmp_path, records):
    path = tmp_path / "run.mcap"
    with pytest.raises(KeyboardInterrupt):
        with RecordingWriter(path) as w:
            w.write_all(records[:30])
            raise KeyboardInterrupt
    rec = read_recording(path)
    assert rec.complete and rec.report.ended == "interrupted" and len(rec.records) == 30


def test_not_a_recording_is_rejected_clearly(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello")
    with pytest.raises(RecordingError, match="expected an MCAP file"):
        read_recording(bad)
    with pytest.raises(RecordingError, match="does not exist"):
        read_recording(tmp_path / "missing.mcap")
    with pytest.raises(RecordingError, match="got the directory"):
        read_recording(tmp_path)
    with pytest.raises(RecordingError, match="got an empty path"):
        RecordingReader("")


def test_only_records_can_be_written(tmp_path):
    with RecordingWriter(tmp_path / "x.mcap") as w:
        with pytest.raises(TypeError, match="expected a measurement record"):
            w.write({"t_s": 0.0})


def test_outputs_that_cannot_be_files_are_refused_before_writing(tmp_path):
    (tmp_path / "a_file").write_text("x")
    for bad, match in ((tmp_path, "got the directory"), (tmp_path / "a_file" / "run.mcap", "under the file"),
                       ("", "empty path")):
        with pytest.raises(ValueError, match=match):
            RecordingWriter(bad)


def test_a_ctrl_c_inside_a_write_waits_for_the_record_and_loses_nothing(tmp_path, records):
    """SIGINT delivered while the MCAP writer is inside a record (here: just before it adds the message; in a
    real run it may land inside a chunk being written, which damaged the chunk and lost its ~120 records) is
    raised from write() once the record is whole; the file closed as interrupted holds every record. A second
    Ctrl-C before that is raised at once."""
    path = tmp_path / "int.mcap"
    writer = RecordingWriter(path)
    real = writer._mcap.add_message
    k = len(records) // 2

    def interrupted(*args, **kwargs):
        if writer.count == k:
            os.kill(os.getpid(), signal.SIGINT)
        return real(*args, **kwargs)

    writer._mcap.add_message = interrupted
    with pytest.raises(KeyboardInterrupt):
        for r in records:
            writer.write(r)
    assert writer.count == k + 1                      # the record being written when Ctrl-C came is in
    writer.close("interrupted")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with RecordingReader(path) as reader:
        back = list(reader)
        assert reader.report.complete and reader.report.ended == "interrupted"
    assert len(back) == k + 1 and all(records_equal(a, b) for a, b in zip(back, records))

    twice = RecordingWriter(tmp_path / "twice.mcap")
    real2 = twice._mcap.add_message

    def hit_twice(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        return real2(*args, **kwargs)

    twice._mcap.add_message = hit_twice
    with pytest.raises(KeyboardInterrupt):
        twice.write(records[0])
    assert twice.count == 0
    twice.close("interrupted")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
