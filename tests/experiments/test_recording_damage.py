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


def _foreign(path, *, version="2", schema_text=None, encoding="ros2msg", seal=True, schema_name=None, n=1,
             end=None, chunked=True, crcs=True, topic="/tdcr/spools", index=True, chunk_size=1 << 20):
    """A recording as another writer might make it: our layout (n spool states) with one thing changed."""
    from mcap.writer import IndexType

    with open(path, "wb") as f:
        w = McapWriter(f, enable_crcs=crcs, use_chunking=chunked, chunk_size=chunk_size,
                       index_types=IndexType.ALL if index else IndexType.MESSAGE)
        w.start(profile="ros2", library="elsewhere")
        datatype, text = msgdef("tdcr_msgs/SpoolState")
        sid = w.register_schema(schema_name or datatype, encoding, (schema_text or text).encode())
        cid = w.register_channel(topic, "cdr", sid)
        meta = {"format_version": version}
        values = rec_mod._sealed(meta) if seal else {k: json.dumps(v) for k, v in meta.items()}
        w.add_metadata("tdcr", values)
        from mcap_ros2._dynamic import serialize_dynamic

        enc = serialize_dynamic(datatype, text)[datatype]
        from tdcr.plants.measurements import SpoolState

        for k in range(n):
            s = SpoolState(0.02 * k, np.full(4, float(k)), np.zeros(4), np.zeros(4), np.ones(4, bool), np.zeros(4))
            w.add_message(cid, log_time=k, data=enc(rec_mod.encode(s)), publish_time=k, sequence=k)
        if chunked:
            w.flush()
        end = {"records": n, "last_t_s": 0.02 * (n - 1), "ended": "completed"} if end is None else end
        w.add_metadata("tdcr_end", rec_mod._sealed(end))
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


@pytest.mark.parametrize("end, match", [
    ({"records": 3, "last_t_s": 0.0, "ended": "completed"}, "counts 3 records, the file holds 5"),
    ({"records": 9, "last_t_s": 0.0, "ended": "completed"}, "counts 9 records, the file holds 5"),
    ({"records": -5, "last_t_s": 0.0, "ended": "completed"}, "expected a count >= 0"),
    ({"records": 5.7, "last_t_s": 0.0, "ended": "completed"}, "expected a count >= 0"),
    ({"records": 5, "last_t_s": 0.0, "ended": [1, 2]}, "expected a count >= 0 and a reason"),
])
def test_the_end_of_run_count_must_match_exactly(tmp_path, end, match):
    with RecordingReader(_foreign(tmp_path / "end.mcap", n=5, end=end)) as r:
        assert len(list(r)) == 5
        rep = r.report
    assert rep.corrupt and not rep.complete and any(match in d.what for d in rep.damage)


def test_what_no_checksum_covers_is_refused(tmp_path):
    """Messages outside chunks, chunks without a CRC, and a schema of another name on one of our topics."""
    with pytest.raises(RecordingError, match="outside a chunk, where no CRC covers it"):
        read_recording(_foreign(tmp_path / "unchunked.mcap", n=5, chunked=False))
    with RecordingReader(_foreign(tmp_path / "nocrc.mcap", n=5, crcs=False)) as r:
        assert list(r) == []
        assert r.report.corrupt and any("got 0 (none)" in d.what for d in r.report.damage), r.report.damage
    with pytest.raises(RecordingError, match="expected schema 'tdcr_msgs/msg/SpoolState', got 'other_msgs/msg/Spools'"):
        read_recording(_foreign(tmp_path / "name.mcap", schema_name="other_msgs/msg/Spools"))


def test_a_file_with_none_of_our_topics_is_refused_by_replay(tmp_path):
    path = _foreign(tmp_path / "topics.mcap", n=5, topic="/elsewhere/spools")
    rec = read_recording(path)
    assert rec.records == [] and rec.report.ignored_topics == {"/elsewhere/spools"}
    from tdcr.experiments.replay import run

    with pytest.raises(RecordingError, match=r"expected attitude frames on /tdcr/attitude, got none \(other topics: "
                                             "/elsewhere/spools"):
        run(recording=path)


def test_a_repeated_chunk_is_not_returned_twice(tmp_path, recording):
    path, records, data, chunks = recording
    a, b = chunks[2], chunks[3]
    doubled = tmp_path / "doubled.mcap"
    doubled.write_bytes(data[:b] + data[a:b] + data[b:])  # chunk 2 (and its message index) twice
    with RecordingReader(doubled) as r:
        seqs = _check_subset(r, records)
        rep = r.report
    assert seqs == list(range(len(records))) and rep.corrupt
    assert any("repeat earlier sequence numbers" in d.what for d in rep.damage)


def test_a_broken_last_chunk_of_a_finished_file_is_corrupt_not_truncated(tmp_path, recording):
    path, records, data, chunks = recording
    d = bytearray(data)
    d[chunks[-1] + 1:chunks[-1] + 9] = struct.pack("<Q", len(data) * 4)
    bad = tmp_path / "last.mcap"
    bad.write_bytes(bytes(d))
    with RecordingReader(bad) as r:
        _check_subset(r, records)
        rep = r.report
    assert rep.finished and rep.corrupt and not rep.truncated


def test_cuts_at_record_boundaries_and_in_the_summary_are_truncations(tmp_path, recording):
    path, records, data, chunks = recording
    for cut in (chunks[-1], chunks[-1] + 1, len(data) - 1, _summary_start(data) + 10):
        short = tmp_path / "short.mcap"
        short.write_bytes(data[:cut])
        with RecordingReader(short) as r:
            seqs = _check_subset(r, records)
            rep = r.report
        assert rep.truncated and not rep.corrupt and not rep.complete, (cut, rep.damage)
        if cut > chunks[-1] + 100:
            assert seqs == list(range(len(records)))  # only the summary was lost
            assert "every record passed its checks" in rep.describe()


def test_damage_outside_the_records_is_still_reported(tmp_path, recording):
    """The summary's CRC, the data section's CRC (a message index is covered by nothing else) and DataEnd's size."""
    path, records, data, chunks = recording
    summary = _summary_start(data)
    data_end = summary - 13
    index = chunks[1] + 9 + struct.unpack("<Q", data[chunks[1] + 1:chunks[1] + 9])[0] + 20  # inside a message index
    for at, match in ((summary + 40, "summary section fails its CRC"), (index, "data section fails its CRC"),
                      (data_end + 1, "DataEnd record of 4 bytes")):
        with RecordingReader(_damaged(tmp_path, data, at)) as r:
            seqs = _check_subset(r, records)
            rep = r.report
        assert rep.corrupt and any(match in d.what for d in rep.damage), (at, rep.damage)
        assert seqs == list(range(len(records)))


def test_without_a_chunk_index_the_records_after_damage_are_found_by_a_scan(tmp_path):
    path = _foreign(tmp_path / "noindex.mcap", n=400, index=False, chunk_size=2048)
    good = read_recording(path)
    assert good.complete and len(good.records) == 400
    data = path.read_bytes()
    chunks = [8 + off for off, op, _ in frames(memoryview(data)[8:_summary_start(data)]) if op == OP_CHUNK]
    d = bytearray(data)
    d[chunks[1] + 1:chunks[1] + 9] = struct.pack("<Q", len(data) * 4)
    bad = tmp_path / "noindex_bad.mcap"
    bad.write_bytes(bytes(d))
    with RecordingReader(bad) as r:
        got = list(r.indexed())
        rep = r.report
    assert rep.corrupt and got[-1][0] == 399 and len(got) > 300
    assert rep.as_dict()["records_lost"] == 400 - len(got) > 0


def test_replay_reads_one_file_even_when_the_path_is_replaced_between_passes(tmp_path, recording, monkeypatch):
    from tdcr.experiments import replay

    path, records, data, _ = recording
    mine = tmp_path / "mine.mcap"
    mine.write_bytes(data)
    expected = replay.run(recording=mine)
    other = tmp_path / "other.mcap"
    plant = SimPlant(seed=9)
    with RecordingWriter(other, {"robot_toml": rec_mod.read_recording(path).metadata["robot_toml"]}) as w:
        w.write_all(plant.run_until(1.4) + wind(plant, 2, 1.4, 2.0))

    class Swapping(replay.StreamingScore):
        def error_pass(self):
            os.replace(other, mine)  # another run renames its recording onto the path between the passes
            return super().error_pass()

    monkeypatch.setattr(replay, "StreamingScore", Swapping)
    got = replay.run(recording=mine)
    assert not other.exists()
    assert got["backbone_rmse_mm"] == expected["backbone_rmse_mm"] and got["records_read"] == expected["records_read"]


def test_a_writer_that_fails_before_recording_leaves_nothing_and_takes_numpy_values(tmp_path):
    with pytest.raises(ValueError, match="finite numbers in the metadata"):
        RecordingWriter(tmp_path / "a.mcap", {"gain": float("nan")})
    assert not list(tmp_path.iterdir())
    with RecordingWriter(tmp_path / "a.mcap", {"seed": np.int64(3), "gains": np.array([1.0, 2.0])}) as w:
        w.write_all([])
    assert read_recording(tmp_path / "a.mcap").metadata["gains"] == [1.0, 2.0]
    (tmp_path / "b.mcap.partial").write_bytes(b"\x89MCAP0\r\n")  # a run that died before its first record
    with RecordingWriter(tmp_path / "b.mcap") as w:  # holds nothing to keep: the path is free
        w.write_all([])


def test_no_writer_replaces_a_file_of_another_kind(tmp_path, recording):
    from tdcr.experiments.simulate import run as simulate
    from tdcr.plants.files import OutputError

    path, records, data, _ = recording
    kept = tmp_path / "run.mcap"
    kept.write_bytes(data)
    with pytest.raises(ValueError, match="ending in .mcap"):  # its plot would be written over it
        simulate(scenario="3d-curl", seconds=0.5, seed=0, out=tmp_path / "run.png")
    with pytest.raises(ValueError, match="that its figure cannot overwrite"):
        rec_mod.plot_path(tmp_path / "run.png")
    notes = tmp_path / "notes.mcap"
    notes.write_text("my notes")
    with pytest.raises(RecordingError, match="not an MCAP recording"):
        RecordingWriter(notes)
    from tdcr.estimation.calibration import RobotCalibration

    cal = RobotCalibration(np.tile(np.eye(3), (4, 1, 1)), np.zeros((4, 3)), np.tile(np.eye(3), (4, 1, 1)))
    with pytest.raises(OutputError, match="an existing file of another kind"):
        cal.save(kept)
    assert kept.read_bytes() == data and notes.read_text() == "my notes"


def test_a_partial_path_that_is_a_link_or_another_kind_of_file_is_never_written_through(tmp_path):
    precious = tmp_path / "precious.txt"
    precious.write_text("precious")
    (tmp_path / "sym.mcap.partial").symlink_to(precious)
    with pytest.raises(RecordingError, match="got a symbolic link"):
        RecordingWriter(tmp_path / "sym.mcap")
    (tmp_path / "notes.mcap.partial").write_text("my notes")
    with pytest.raises(RecordingError, match="a file that is not an MCAP recording"):
        RecordingWriter(tmp_path / "notes.mcap")
    assert precious.read_text() == "precious" and (tmp_path / "notes.mcap.partial").read_text() == "my notes"


def test_a_run_that_fails_before_its_first_record_leaves_the_previous_recording(tmp_path, recording):
    path, records, data, _ = recording
    good = tmp_path / "good.mcap"
    good.write_bytes(data)
    for failure in (RuntimeError("x"), KeyboardInterrupt()):
        with pytest.raises(type(failure)):
            with RecordingWriter(good, {"s": "ok"}):
                raise failure
        assert good.read_bytes() == data and not (tmp_path / "good.mcap.partial").exists()


def test_replay_refuses_a_file_rewritten_in_place_between_its_passes(tmp_path, recording, monkeypatch):
    from tdcr.experiments import replay

    path, records, data, _ = recording
    victim = tmp_path / "victim.mcap"
    victim.write_bytes(data)
    plant = SimPlant(seed=11)
    other = tmp_path / "other.mcap"
    with RecordingWriter(other, {"robot_toml": rec_mod.read_recording(path).metadata["robot_toml"]}) as w:
        w.write_all(plant.run_until(1.4) + wind(plant, 2, 1.4, 2.0))

    class Rewriting(replay.StreamingScore):
        def error_pass(self):
            with open(victim, "r+b") as f:  # the same inode, other bytes
                f.write(other.read_bytes())
            return super().error_pass()

    monkeypatch.setattr(replay, "StreamingScore", Rewriting)
    with pytest.raises(RecordingError, match="expected the same content in both passes"):
        replay.run(recording=victim)


def test_a_run_that_died_closing_and_a_damaged_footer_are_told_apart(tmp_path, recording):
    path, records, data, chunks = recording
    data_end = _summary_start(data) - 13
    with RecordingReader(_cut(tmp_path, data, data_end)) as r:  # after tdcr_end, before DataEnd
        assert len(list(r)) == len(records)
        assert r.report.truncated and not r.report.corrupt and r.report.ended == "completed"
    footer_len = len(data) - 8 - 20 - 8  # the footer record's length field
    d = bytearray(data)
    d[footer_len] ^= 0xFF
    with RecordingReader(_write(tmp_path, d)) as r:
        assert len(list(r)) == len(records)
        assert r.report.corrupt and not r.report.truncated


def test_lost_channel_records_are_recovered_from_the_sealed_metadata(tmp_path, recording):
    path, records, data, chunks = recording
    bad = _damaged(tmp_path, data, chunks[0] + 60, _summary_start(data) + 30)  # the first chunk and the summary
    with RecordingReader(bad) as r:
        seqs = _check_subset(r, records)
        rep = r.report
    assert rep.corrupt and seqs and seqs[-1] == len(records) - 1 and seqs[0] > 0


def _cut(tmp_path, data, at):
    return _write(tmp_path, data[:at])


def _write(tmp_path, data):
    path = tmp_path / "w.mcap"
    path.write_bytes(bytes(data))
    return path
