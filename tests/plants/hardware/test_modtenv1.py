"""The predecessor robot's text stream: rows, cycles, malformed rows that never shift a board, the live reader
over a pty, the import into a recording and an observer on the result."""

from __future__ import annotations


import numpy as np
import pytest

from tdcr.plants.hardware.emulators.modtenv1_stream import Joint, ModTenV1Emulator, format_cycle, render_log
from tdcr.plants.hardware.modtenv1 import (BOARD_FROM_SENSOR, G0_M_S2, Ambient, Data, MalformedRow, ModTenV1Disconnected,
                                           ModTenV1Reader, SeqMag, parse_log, parse_row)
from tdcr.plants.measurements import AttitudeFrame, MagRound


R = BOARD_FROM_SENSOR
N_BOARDS = 4   # base + 3 modules


def board_values(cycle: int, board: int) -> dict:
    """Values that name their cycle and board (a row on the wrong board shows at once), sensor frame, printed units."""
    k = 10.0 * cycle + board
    return {"accel": np.array([0.1 * board, -0.2 * cycle, -9.8 - 0.01 * k]), "gyro": np.array([k, -k, 0.5 * k]),
            "ambient": np.array([20.0 + k, -30.0 - k, 40.0 + 0.5 * k]),
            "raw": np.array([20.0 + k + 60.0, -30.0 - k + 10.0 * board, 40.0 + 0.5 * k + 80.0])}


def cycle_joints(cycle: int, n_boards: int = N_BOARDS) -> list[Joint]:
    out = []
    for c in range(n_boards - 1):
        b = c + 1
        v = board_values(cycle, b)
        t0 = 1000 * cycle + 100 * c
        out.append(Joint(c, t0 + 10, v["accel"], v["gyro"], v["ambient"], t0 + 60, v["accel"], v["gyro"], v["raw"]))
    return out


def log_lines(n_cycles: int = 3, **per_cycle) -> list[str]:
    lines = ["# ==================== Multi-Bridge Data Collection ====================", "# Number of bridges: 4"]
    for k in range(n_cycles):
        lines += format_cycle(k, cycle_joints(k), nan_boards=per_cycle.get("nan", {}).get(k, ()),
                              drop_boards=per_cycle.get("drop", {}).get(k, ()))
    return lines


def records_equal(a, b) -> bool:
    """Bitwise equality of two records, NaN equal to NaN (missing data is part of the record)."""
    if type(a) is not type(b):
        return False
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            if x.shape != np.shape(y) or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                return False
        elif x != y:
            return False
    return True


def frames_of(records):
    return [r for r in records if isinstance(r, AttitudeFrame)]


def read_rounds(records):
    return [r for r in records if isinstance(r, MagRound) and len(r.boards)]


def check_board(frame: AttitudeFrame, cycle: int, board: int) -> None:
    v = board_values(cycle, board)
    np.testing.assert_allclose(frame.mag_S[board], R @ v["ambient"] * 1e-6, atol=1e-12)
    np.testing.assert_allclose(frame.accel_S[board], R @ v["accel"], atol=1e-9)
    np.testing.assert_allclose(frame.gyro_S[board], R @ np.radians(v["gyro"]), atol=1e-9)


# --- rows ---------------------------------------------------------------------------------------
def test_rows_parse_by_tag_and_nan_is_missing_data():
    a = parse_row("AMBIENT,1234,2,0x43,0.1,0.2,-9.8,1.0,2.0,3.0,10.5,-20.25,30.0\r\n", 7)
    assert isinstance(a, Ambient) and (a.line, a.t_ms, a.board, a.address) == (7, 1234, 2, 0x43)
    np.testing.assert_array_equal(a.mag_uT, [10.5, -20.25, 30.0])
    d = parse_row("DATA,50,0,0x1,1,0x42," + ",".join(["nan"] * 12))
    assert isinstance(d, Data) and d.coil == 0 and d.board == 1 and np.all(np.isnan(d.raw_uT))
    s = parse_row("SEQMAG,0,2,3,nan,nan,nan")
    assert isinstance(s, SeqMag) and s.coil == 2 and np.all(np.isnan(s.debias_uT))
    # what the controller's Print writes for a float that is no number (overflowed, infinite): missing, too
    o = parse_row("SEQMAG,0,2,3,ovf,-inf,-nan")
    assert isinstance(o, SeqMag) and np.all(np.isnan(o.debias_uT))
    assert parse_row("# Collecting ambient bias (all coils OFF)") is None and parse_row("") is None


@pytest.mark.parametrize("text, kind", [
    ("AMBIENT,1234,2,0x43,0.1,0.2,-9.8,1.0,2.0,3.0,10.5,-20.25", "field_count"),
    ("AMBIENT,1234,2,0x43,0.1,0.2,-9.8,1.0,2.0,3.0,10.5,-20.25,3a.0", "bad_number"),
    ("AMBIENT,1234,2,43,0.1,0.2,-9.8,1.0,2.0,3.0,10.5,-20.25,3.0", "bad_number"),
    ("AMBIENT,12.5,2,0x43,0.1,0.2,-9.8,1.0,2.0,3.0,10.5,-20.25,3.0", "bad_number"),
    ("AMBIENT,1234,2,0x43,0.1,0.2,-9.8,1.0,2.0,3.0,10.5,-20.25,1e999", "bad_number"),  # a number, but not finite
    ("TEMP,1234,2,0x43,25.0", "unknown_tag"),
])
def test_malformed_rows_say_their_kind(text, kind):
    with pytest.raises(MalformedRow) as err:
        parse_row(text)
    assert err.value.kind == kind


# --- cycles -------------------------------------------------------------------------------------
def test_cycles_become_frames_and_coil_rounds_on_their_boards():
    records, rep = parse_log(log_lines(3))
    assert rep.malformed_rows == 0 and rep.cycles == 3 and rep.n_boards == N_BOARDS
    frames = frames_of(records)
    assert len(frames) == 3 * 3 and all(np.all(np.isnan(f.quat_xyzw)) for f in frames)
    assert np.all(np.isnan(frames[0].mag_S[0])) and np.all(np.isnan(frames[-1].accel_S[0]))  # the base: no IMU
    for k in range(3):
        last = frames[3 * k + 2]
        for b in (1, 2, 3):
            check_board(last, k, b)
        np.testing.assert_allclose(last.board_t_s[1:], [(1000 * k + 100 * c + 10) * 1e-3 for c in range(3)])
    rounds = read_rounds(records)
    assert [(r.coil, r.boards.tolist()) for r in rounds[:3]] == [(0, [1]), (1, [2]), (2, [3])]
    for r in rounds[3:6]:
        np.testing.assert_allclose(r.mag_S[0], R @ board_values(1, r.coil + 1)["raw"] * 1e-6, atol=1e-12)
    # each read round follows an empty one at the coil's switch-on, 20 ms before
    on = [r for r in records if isinstance(r, MagRound) and not len(r.boards)]
    np.testing.assert_allclose([r.t_s for r in on], [r.t_s - 0.020 for r in rounds])
    # the units: printed m/s^2 and deg/s by default; a parameter changes them
    again, _ = parse_log(log_lines(1), accel_unit="g", gyro_unit="rad/s")
    np.testing.assert_allclose(frames_of(again)[-1].accel_S[3], R @ board_values(0, 3)["accel"] * G0_M_S2)
    np.testing.assert_allclose(frames_of(again)[-1].gyro_S[3], R @ board_values(0, 3)["gyro"])
    assert abs(rep.accel_norm_median_m_s2() - 9.9) < 0.2


def test_a_nan_row_stays_missing_on_its_own_board():
    """The predecessor's host parser dropped a NaN row and so moved every later joint by one: here the NaN
    stays on board 2, and boards 1 and 3 keep their own values in every frame and round."""
    records, rep = parse_log(log_lines(3, nan={1: [2]}))
    assert rep.malformed_rows == 0, rep.as_dict()
    frames = frames_of(records)
    assert len(frames) == 9
    f = frames[3 * 1 + 2]                                   # cycle 1's last frame
    assert np.all(np.isnan(f.mag_S[2])) and np.all(np.isnan(f.accel_S[2]))
    check_board(f, 1, 1)
    check_board(f, 1, 3)
    check_board(frames[3 * 2 + 2], 2, 2)                    # the next cycle reads board 2 again
    rounds = read_rounds(records)
    assert [r.coil for r in rounds] == [0, 1, 2] * 3
    assert np.all(np.isnan(rounds[4].mag_S[0])) and rounds[4].boards.tolist() == [2]
    for r in (rounds[3], rounds[5]):
        np.testing.assert_allclose(r.mag_S[0], R @ board_values(1, r.coil + 1)["raw"] * 1e-6, atol=1e-12)


def test_a_dropped_row_is_reported_and_shifts_no_board():
    lines = log_lines(3, drop={1: [2]})
    end = [i + 1 for i, s in enumerate(lines) if s == "# Sequential array dump complete"]
    records, rep = parse_log(lines)
    assert rep.counts == {"missing_board": 1} and rep.malformed["missing_board"] == [end[1]]
    frames = frames_of(records)
    assert len(frames) == 8
    f = frames[3 + 1]                                       # cycle 1: boards 1 and 3 read, board 2 not
    check_board(f, 1, 1)
    check_board(f, 1, 3)
    check_board(f, 0, 2)                                    # board 2 still holds its own last reading
    assert f.board_t_s[2] == pytest.approx(0.110)
    # a row of another board in its place: its address gives it away, and it lands on no board
    lines = log_lines(3)
    k = next(i for i, s in enumerate(lines) if s.startswith("AMBIENT,1110,2,0x43,"))
    lines[k] = lines[k].replace("AMBIENT,1110,2,0x43,", "AMBIENT,1110,1,0x43,")
    records, rep = parse_log(lines)
    assert rep.malformed["bad_address"] == [k + 1] and rep.counts["missing_board"] == 1
    f = frames_of(records)[3 + 1]
    check_board(f, 1, 1)
    check_board(f, 0, 2)


def test_every_malformed_kind_is_counted_with_its_line_number():
    lines = log_lines(2)
    a1 = next(s for s in lines if s.startswith("AMBIENT,10,1,"))
    lines[lines.index(next(s for s in lines if s.startswith("DATA,160,1,")))] = lost = \
        next(s for s in lines if s.startswith("DATA,160,1,")).rsplit(",", 1)[0]          # a field lost
    a3 = next(s for s in lines if s.startswith("AMBIENT,1210,3,"))
    lines[lines.index(a3)] = garbled = a3.replace(",-9.", ",-9x")                      # a number garbled
    outside = a1.replace("AMBIENT,10,", "AMBIENT,5,")
    lines.insert(lines.index("# ==================== Cycle 0 ===================="), outside)  # before any cycle
    twice = a1.replace("AMBIENT,10,", "AMBIENT,11,")
    lines.insert(lines.index(a1) + 1, twice)                                          # a board twice in a cycle
    lines.append("GARBAGE,1,2,3")                                                     # an unknown tag
    records, rep = parse_log(lines)
    ln = lambda s: lines.index(s) + 1   # noqa: E731
    assert rep.malformed["outside_cycle"] == [ln(outside)]
    assert rep.malformed["duplicate_board"] == [ln(twice)]
    assert rep.malformed["field_count"] == [ln(lost)]
    assert rep.malformed["bad_number"] == [ln(garbled)]
    assert rep.malformed["unknown_tag"] == [len(lines)]
    # the rows refused leave their boards' data missing in their cycle, reported at its end marker
    ends = [i + 1 for i, s in enumerate(lines) if s == "# Sequential array dump complete"]
    assert rep.counts["missing_board"] == 2 and rep.malformed["missing_board"] == ends
    assert rep.as_dict()["malformed"]["field_count"]["first_lines"] == [ln(lost)]
    assert rep.malformed_rows == 7
    # the first of the two rows of board 1 is the one taken; every board keeps its own data
    f0 = frames_of(records)[0]
    check_board(f0, 0, 1)
    assert f0.board_t_s[1] == pytest.approx(0.010)
    last = frames_of(records)[-1]
    check_board(last, 1, 1)
    check_board(last, 1, 2)
    check_board(last, 0, 3)        # cycle 1's row of board 3 was refused: board 3 holds cycle 0's


# --- the live reader over a pty --------------------------------------------------------------------
def sim_like_records(n_cycles: int = 4, n_boards: int = N_BOARDS, seed: int = 3) -> list:
    """Records shaped as a SimPlant emits them: attitude sweeps between coil bursts of several rounds."""
    rng = np.random.default_rng(seed)
    out, t = [], 0.0
    for _ in range(n_cycles):
        for c in range(n_boards - 1):
            t += 0.06
            accel = np.tile([0.0, 0.0, 9.81], (n_boards, 1)) + rng.normal(0, 0.05, (n_boards, 3))
            out.append(AttitudeFrame(t, np.full(n_boards, t) - 0.003 * np.arange(n_boards)[::-1],
                                     np.tile([0.0, 0.0, 0.0, 1.0], (n_boards, 1)), accel,
                                     rng.normal(0, 0.02, (n_boards, 3)), rng.normal(0, 40e-6, (n_boards, 3))))
            for _ in range(4):
                t += 0.01
                out.append(MagRound(t, c, np.array([b for b in range(n_boards) if b != c]),
                                    rng.normal(0, 90e-6, (n_boards - 1, 3))))
    return out


def test_live_reader_over_a_pty_gives_the_saved_logs_records_then_names_the_lost_port():
    recs = sim_like_records()
    options = {"nan_reads": [(1, 2)], "dropped_rows": [(2, 3)]}
    expected, exp_rep = parse_log(render_log(recs, **options).splitlines())
    assert exp_rep.counts == {"missing_board": 1}
    got = []
    emu = ModTenV1Emulator(recs, malformed_cycles=[3], **options)
    reader = ModTenV1Reader(emu.port, 115200, stall_s=3.0)      # open before the controller talks
    try:
        emu.start()
        with pytest.raises(ModTenV1Disconnected, match=emu.port):
            for r in reader:
                got.append(r)
    finally:
        reader.close()
        emu.close()
    assert emu.done.is_set()
    rep = reader.report
    assert rep.counts == {"field_count": 1, "missing_board": 2}      # the drop, and the DATA row that lost a field
    assert rep.malformed["field_count"] == [next(i + 1 for i, s in enumerate(emu.sent) if s.count(",") == 16)]
    # live and saved give the same records, in order
    saved, saved_rep = parse_log(emu.sent)
    assert len(got) == len(saved) and all(records_equal(a, b) for a, b in zip(got, saved))
    assert saved_rep.as_dict() == rep.as_dict()
    # and against the clean stream only the broken row's two rounds are missing: nothing moved
    assert len(got) == len(expected) - 2
    assert sum(any(records_equal(a, b) for b in got) for a in expected) == len(expected) - 2


def test_reader_refuses_a_port_that_is_not_there():
    with pytest.raises(ModTenV1Disconnected, match="/dev/nonexistent-modtenv1"):
        ModTenV1Reader("/dev/nonexistent-modtenv1")


# --- import into a recording, then an observer on it -------------------------------------------------
def normalizer_onnx(path) -> None:
    """A joint model in that robot's convention that returns the field's own direction (d = dB / |dB|)."""
    import onnx
    from onnx import TensorProto, helper

    nodes = [helper.make_node("ReduceL2", ["input"], ["n"], axes=[1], keepdims=1),
             helper.make_node("Div", ["input", "n"], ["output"])]
    graph = helper.make_graph(nodes, "normalize", [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["batch", 3])],
                              [helper.make_tensor_value_info("output", TensorProto.FLOAT, ["batch", 3])])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))


def test_import_log_writes_a_recording_and_the_magnetic_observer_runs_on_it(tmp_path):
    from tdcr.estimation.magnetic import MagneticObserver
    from tdcr.estimation.onnx_joint_model import OnnxJointModel
    from tdcr.experiments.import_log import run
    from tdcr.experiments.recording import read_recording

    # joints bent by known directions: the coil field at each receiver is d (sensor frame) * 100 uT
    rng = np.random.default_rng(1)
    v = rng.normal(size=(3, 3)) * [0.3, 0.3, 0.0] + [0, 0, -1.0]
    v /= np.linalg.norm(v, axis=1, keepdims=True)                    # child directions, our parent board frame
    lines = ["# boot"]
    for k in range(6):
        joints = []
        for c in range(3):
            amb = board_values(k, c + 1)["ambient"]
            t0 = 1000 * k + 100 * c
            joints.append(Joint(c, t0 + 10, [0, 0, -9.81], [0, 0, 0], amb, t0 + 60, [0, 0, -9.81], [0, 0, 0],
                                amb + 100.0 * (R.T @ v[c])))
        lines += format_cycle(k, joints, nan_boards=[2] if k == 4 else [])
    lines.insert(20, "DATA,1,2,3")
    log = tmp_path / "modtenv1.log"
    log.write_text("\r\n".join(lines) + "\r\n")
    summary = run(log=log, out=tmp_path / "run.mcap")
    assert summary["n_modules"] == 3 and summary["malformed"]["field_count"]["first_lines"] == [21]
    assert summary["records_written"] == summary["records"]["attitude_frames"] + summary["records"]["mag_rounds"]
    rec = read_recording(tmp_path / "run.mcap")
    assert rec.complete and len(rec.records) == summary["records_written"]
    assert rec.metadata["source"] == "modtenv1" and rec.metadata["import"]["malformed_rows"] == 1
    direct, _ = parse_log(log.read_text().splitlines())
    assert all(records_equal(a, b) for a, b in zip(direct, rec.records))

    normalizer_onnx(tmp_path / "f.onnx")
    model = OnnxJointModel(tmp_path / "f.onnx")
    obs = MagneticObserver(4, 0.029, model, alignment=np.tile(np.eye(3), (4, 1, 1)), headings="shared",
                           q0_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (4, 1)))
    estimates = [e for r in rec.records if (e := obs.update(r)) is not None]
    assert estimates and obs.fix_count >= 3 * 5 - 1
    u = estimates[-1].directions_W
    # the chain from the base: u_1 = v_1, u_2 = Swing(e -> v_1) v_2, ...
    np.testing.assert_allclose(u[0], v[0], atol=1e-4)
    assert np.all(np.isfinite(u)) and abs(np.linalg.norm(u[1]) - 1) < 1e-9


def test_the_emulator_streams_a_simplants_records_and_the_reader_gets_them_all():
    from tdcr.plants.robot import RobotConfig
    from tdcr.plants.sim import scenarios

    config = RobotConfig().with_modules(3)
    sc = scenarios.build("hold", config, 1)
    plant = sc.make_plant(config, 1)
    sim = [r for frame in sc.frames(plant, 3.0) for r in frame if isinstance(r, (AttitudeFrame, MagRound))]
    saved, saved_rep = parse_log(render_log(sim).splitlines())
    assert saved_rep.malformed_rows == 0 and saved_rep.cycles >= 2 and saved_rep.n_boards == 4
    assert abs(saved_rep.accel_norm_median_m_s2() - 9.81) < 0.1          # the default units hold on the sim's data
    emu = ModTenV1Emulator(iter(sim))
    got = []
    with ModTenV1Reader(emu.port) as reader:
        emu.start()
        with pytest.raises(ModTenV1Disconnected):
            got.extend(reader)
    emu.close()
    assert len(got) == len(saved) and all(records_equal(a, b) for a, b in zip(got, saved))
    # each joint's field as the controller de-biased it is what our extractor will form: raw - that board's ambient
    frame = next(r for r in saved if isinstance(r, AttitudeFrame))
    first = next(r for r in saved if isinstance(r, MagRound) and len(r.boards) and r.t_s > frame.t_s)
    assert np.linalg.norm(first.mag_S[0] - frame.mag_S[first.boards[0]]) > 20e-6     # the coil's ~100 uT


def _restamp(lines: list[str], change) -> list[str]:
    """Each AMBIENT / DATA row's t_ms through ``change(row_index, t_ms)``."""
    out, k = [], 0
    for text in lines:
        tag, _, rest = text.partition(",")
        if tag in ("AMBIENT", "DATA"):
            t, _, tail = rest.partition(",")
            text = f"{tag},{change(k, int(t))},{tail}"
            k += 1
        out.append(text)
    return out


def test_a_controller_restart_keeps_every_row_and_a_wild_stamp_loses_only_its_own():
    lines = log_lines(6)
    records, rep = parse_log(lines)
    # the controller restarts before the 20th row: millis() from 5 again
    t20 = int(_restamp(lines, lambda k, t: t)[[i for i, x in enumerate(lines) if x.startswith(("AMBIENT", "DATA"))][20]]
              .split(",")[1])
    restarted, rep2 = parse_log(_restamp(lines, lambda k, t: t if k < 20 else t - t20 + 5))
    assert len(restarted) == len(records) and rep2.malformed_rows == 0 and len(rep2.restarts) == 1
    stamps = [r.t_s for r in restarted if isinstance(r, AttitudeFrame)]
    assert np.all(np.diff(stamps) > 0)  # one clock on: the observers' stamps never go back
    # one digit of one stamp corrupted (far ahead): that row alone is refused, the rest go on
    wild, rep3 = parse_log(_restamp(lines, lambda k, t: t + 900_000 if k == 13 else t))
    assert rep3.counts.pop("time_jump") == 1 and set(rep3.counts) <= {"missing_board"}
    assert len(records) - 2 <= len(wild) < len(records)


def test_n_is_inferred_from_the_first_cycles_not_a_short_first_one_or_a_stray_row():
    lines = log_lines(5, drop={0: (3,)})  # the first cycle lacks its top board
    _, rep = parse_log(lines)
    assert rep.n_boards == N_BOARDS and rep.counts.get("bad_board", 0) == 0
    stray = log_lines(5)
    i = next(k for k, t in enumerate(stray) if t.startswith("AMBIENT"))
    stray.insert(i + 1, stray[i].replace("AMBIENT,10,1,", "AMBIENT,11,99,", 1))
    _, rep = parse_log(stray)
    assert rep.n_boards == N_BOARDS and rep.counts.get("bad_board") == 1


def test_the_live_reader_holds_no_more_than_one_line_of_garbage():
    from tdcr.plants.hardware.emulators.pty import PseudoTerminal
    from tdcr.plants.hardware.modtenv1 import MAX_LINE_BYTES

    with PseudoTerminal() as pty, ModTenV1Reader(pty.port, timeout_s=0.05) as reader:
        for _ in range(40):
            pty.write(b"x" * 1000)  # 40 kB and no line end
            reader.records(0.01)
        assert len(reader._buffer) <= MAX_LINE_BYTES and reader.report.counts["field_count"] >= 5
