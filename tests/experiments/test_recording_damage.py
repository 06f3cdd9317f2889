"""Damaged recordings: every damage is found, placed and named; nothing changed is ever returned as good."""

import json
import os
import struct
import subprocess
import sys

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter

from tdcr.experiments import recording as rec_mod
from tdcr.experiments.mcap_scan import OP_CHUNK, frames
from tdcr.experiments.recording import (RecordingDamaged, RecordingError, RecordingReader, RecordingWriter,
                                        read_recording)
from tdcr.experiments.ros2_schemas import msgdef
from tdcr.plants.measurements import records_equal
from tdcr.plants.sim.plant import SimPlant
from tests.plants.sim.helpers import wind

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(__file__)))


@pytest.fixture(scope="module")
def recording(tmp_path_factory, config):
    """A real recording in many small chunks, its records, and the chunks' byte offsets."""
    plant = SimPlant(config, seed=5)
    records = plant.run_until(0.8) + wind(plant, 1, 0.8, 1.4)
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    with RecordingWriter(path, {"seed": 5, "robot_toml": config.to_toml(), "source": "sim"}, chunk_size=8 * 1024) as w:
        w.write_all(records)
    data = path.read_bytes()
    chunks = [off for off, op, _ in frames(memoryview(data)[8:_summary_start(data)]) if op == OP_CHUNK]
    return path, records, data, [8 + c for c in chunks]


def _summary_start(data: bytes) -> int:
    return struct.unpack("<Q", data[-8 - 20:-8 - 12])[0]


def _damaged(tmp_path, data: bytes, *flips: int, name="bad.mcap"):
    d = bytearray(data)
    for at in flips:
        d[at] ^= 0x5A
    path = tmp_path / name
    path.write_bytes(bytes(d))
    return path


def _check_subset(reader, records):
    """The (sequence, record) pairs read, each equal to the original record with that sequence number."""
    got = list(reader.indexed())
    for seq, r in got:
        assert records_equal(r, records[seq]), f"record {seq} was changed and returned as good"
    return [seq for seq, _ in got]


def test_a_corrupt_chunk_in_the_middle_is_placed_and_the_records_after_it_recovered(tmp_path, recording):
    path, records, data, chunks = recording
    assert len(chunks) >= 6
    bad_chunk = chunks[len(chunks) // 2]
    for summary_too in (False, True):  # through the chunk index, and by a forward scan when the summary is damaged
        flips = [bad_chunk + 120] + ([_summary_start(data) + 30] if summary_too else [])
        with RecordingReader(_damaged(tmp_path, data, *flips)) as r:
            seqs = _check_subset(r, records)
            rep = r.report
        assert rep.corrupt and not rep.truncated and not rep.complete
        assert any(d.offset == bad_chunk and ("CRC" in d.what or "decompress" in d.what) for d in rep.damage)
        (lost,) = rep.lost
        assert seqs == [s for s in range(len(records)) if not lost[0] <= s <= lost[1]]
        assert seqs[-1] == len(records) - 1  # the chunks after the damage came back
        assert 0 < lost[1] - lost[0] + 1 < len(records) / 3
        assert f"corrupt at byte {bad_chunk}" in rep.describe()


def test_a_broken_frame_in_the_middle_is_corrupt_not_truncated(tmp_path, recording):
    path, records, data, chunks = recording
    at = chunks[2]
    d = bytearray(data)
    d[at + 1:at + 9] = struct.pack("<Q", len(data) * 4)  # the chunk's length now runs past the end of the file
    bad = tmp_path / "frame.mcap"
    bad.write_bytes(bytes(d))
    with RecordingReader(bad) as r:
        seqs = _check_subset(r, records)
        rep = r.report
    assert rep.corrupt and not rep.truncated
    assert rep.damage[0].offset == at and "runs past the end" in rep.damage[0].what
    assert seqs[-1] == len(records) - 1 and len(seqs) < len(records)


def test_a_changed_digit_in_the_robot_toml_is_refused(tmp_path, recording):
    path, records, data, _ = recording
    at = data.index(b"joint_stiffness_Nm_per_rad = 0.12") + len("joint_stiffness_Nm_per_rad = 0.1")
    bad = tmp_path / "toml.mcap"
    d = bytearray(data)
    d[at:at + 1] = b"3"  # 0.12 -> 0.13, still valid TOML and a valid config
    bad.write_bytes(bytes(d))
    with pytest.raises(RecordingDamaged, match="fails its checksum"):
        read_recording(bad)
    proc = subprocess.run([sys.executable, "-m", "tdcr", "replay", str(bad)], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 4 and "fails its checksum" in proc.stderr and "Traceback" not in proc.stderr


def test_replay_of_a_corrupt_file_names_the_damage_and_exits_non_zero(tmp_path, recording):
    path, records, data, chunks = recording
    bad = _damaged(tmp_path, data, chunks[3] + 200)
    proc = subprocess.run([sys.executable, "-m", "tdcr", "replay", str(bad), "--json"], capture_output=True, text=True,
                          cwd=ROOT)
    assert proc.returncode == 4 and "is corrupt" in proc.stderr and f"byte {chunks[3]}" in proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["corrupt"] and summary["records_lost"] > 0 and summary["backbone_rmse_mm"] >= 0
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:chunks[-2] + 100])
    proc = subprocess.run([sys.executable, "-m", "tdcr", "replay", str(cut)], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0 and "is truncated" in proc.stderr


def _foreign(path, *, version="2", schema_text=None, encoding="ros2msg", seal=True):
    """A recording as another writer might make it: our layout with one thing changed."""
    with open(path, "wb") as f:
        w = McapWriter(f, enable_crcs=True)
        w.start(profile="ros2", library="elsewhere")
        datatype, text = msgdef("tdcr_msgs/SpoolState")
        sid = w.register_schema(datatype, encoding, (schema_text or text).encode())
        cid = w.register_channel("/tdcr/spools", "cdr", sid)
        meta = {"format_version": version}
        values = rec_mod._sealed(meta) if seal else {k: json.dumps(v) for k, v in meta.items()}
        w.add_metadata("tdcr", values)
        from mcap_ros2._dynamic import serialize_dynamic

        enc = serialize_dynamic(datatype, text)[datatype]
        from tdcr.plants.measurements import SpoolState

        s = SpoolState(0.0, np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4, bool), np.zeros(4))
        w.add_message(cid, log_time=0, data=enc(rec_mod.encode(s)), publish_time=0, sequence=0)
        w.add_metadata("tdcr_end", rec_mod._sealed({"records": 1, "last_t_s": 0.0, "ended": "completed"}))
        w.finish()
    return path


def test_format_version_and_message_definitions_are_checked(tmp_path):
    ok = read_recording(_foreign(tmp_path / "ok.mcap"))
    assert ok.complete and len(ok.records) == 1
    with pytest.raises(RecordingError, match="expected format_version '2', got '1'"):
        read_recording(_foreign(tmp_path / "v1.mcap", version="1"))
    with pytest.raises(RecordingError, match="has no crc32"):
        read_recording(_foreign(tmp_path / "unsealed.mcap", seal=False))
    _, text = msgdef("tdcr_msgs/SpoolState")
    swapped = text.replace("float64[] goal_velocity", "float32[] goal_velocity")
    with pytest.raises(RecordingError, match="expected the definition of docs/recording.md, got a different one"):
        read_recording(_foreign(tmp_path / "def.mcap", schema_text=swapped))
    with pytest.raises(RecordingError, match="schema encoding 'ros2msg'"):
        read_recording(_foreign(tmp_path / "enc.mcap", encoding="ros2idl"))


def test_fuzz_no_damaged_copy_returns_a_changed_record(tmp_path, recording):
    """Seeded random byte damage (1e-4 and 1e-3 per byte) over a real recording, 1200 copies: each read
    returns only original records (with their damage reported) and the original metadata, or fails with a
    RecordingError."""
    path, records, data, _ = recording
    metadata = read_recording(path).metadata
    rng = np.random.default_rng(2026)
    raw = np.frombuffer(data, dtype=np.uint8)
    outcomes = {"whole": 0, "partial": 0, "refused": 0}
    target = tmp_path / "fuzz.mcap"
    for trial in range(1200):
        rate = 1e-4 if trial % 2 == 0 else 1e-3
        d = raw.copy()
        n = max(1, rng.binomial(len(d), rate))
        at = rng.choice(len(d), n, replace=False)
        d[at] ^= rng.integers(1, 256, n).astype(np.uint8)
        target.write_bytes(d.tobytes())
        try:
            with RecordingReader(target) as r:
                assert r.metadata == metadata, f"trial {trial}: changed metadata returned as good"
                seqs = _check_subset(r, records)
                rep = r.report
        except RecordingError:
            outcomes["refused"] += 1
            continue
        if len(seqs) < len(records):
            assert rep.damage, f"trial {trial}: records lost without a report"
            outcomes["partial"] += 1
        else:
            outcomes["whole"] += 1
    assert sum(outcomes.values()) == 1200 and outcomes["partial"] > 300, outcomes
