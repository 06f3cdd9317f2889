"""The sensor bus: COBS, the packet codec, the parser's fault handling, and the stream over a real pty."""

from __future__ import annotations

import queue
import struct
import threading
import time
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tdcr.plants.hardware import cobs
from tdcr.plants.hardware import sensor_bus as sb
from tdcr.plants.hardware.emulators.sensor_stream import SensorStreamEmulator
from tdcr.plants.measurements import AttitudeFrame, GroundTruth, MagRound, SpoolState, records_equal

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FLOAT_SLACK = 1e-12  # on top of half an LSB: the float product counts * LSB


# --- helpers --------------------------------------------------------------------------------------

def close_to(a, b) -> bool:
    """b equals a up to the documented quantization (sensor_bus.QUANTIZATION), stamps exact."""
    if type(a) is not type(b) or abs(a.t_s - b.t_s) > sb.QUANTIZATION["t_s"]:
        return False
    if isinstance(a, AttitudeFrame):
        if a.n_boards != b.n_boards or np.max(np.abs(a.board_t_s - b.board_t_s)) > sb.QUANTIZATION["t_s"]:
            return False
        return all(np.max(np.abs(getattr(a, k) - getattr(b, k))) <= sb.QUANTIZATION[k] + FLOAT_SLACK
                   for k in ("quat_xyzw", "accel_S", "gyro_S", "mag_S"))
    return (a.coil == b.coil and np.array_equal(a.boards, b.boards)
            and np.max(np.abs(a.mag_S - b.mag_S), initial=0.0) <= sb.QUANTIZATION["mag_S"] + FLOAT_SLACK)


def random_frame(rng, t_us: int, n: int) -> AttitudeFrame:
    stamps = (t_us + 5200 * np.arange(n)) * 1e-6
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return AttitudeFrame(float(stamps[-1]), stamps, q, rng.uniform(-20, 20, (n, 3)), rng.uniform(-5, 5, (n, 3)),
                         rng.uniform(-100e-6, 100e-6, (n, 3)))


def random_round(rng, t_us: int, n: int, coil: int) -> MagRound:
    boards = np.array([b for b in range(n) if b != coil])
    return MagRound(t_us * 1e-6, coil, boards, rng.uniform(-200e-6, 200e-6, (len(boards), 3)))


def synthetic_stream(rng, n_sweeps: int, n: int = 4) -> list:
    """Sweeps with a burst of 3 rounds after every 5th, stamps in whole microseconds, increasing."""
    out, t = [], 1000
    for k in range(n_sweeps):
        out.append(random_frame(rng, t, n))
        t += 5200 * n
        if k % 5 == 4:
            coil = (k // 5) % (n - 1)
            for _ in range(3):
                t += 3000
                out.append(random_round(rng, t, n, coil))
            t += 1000
    return out


def sent_records(records) -> list:
    return [r for r in records if isinstance(r, (AttitudeFrame, MagRound))]


# --- COBS -------------------------------------------------------------------------------------------

@SETTINGS
@given(st.binary(max_size=1200))
def test_cobs_round_trip_without_zeros(data):
    enc = cobs.encode(data)
    assert 0 not in enc
    assert len(data) + 1 <= len(enc) <= cobs.max_encoded_length(len(data))
    assert cobs.decode(enc) == data


def test_cobs_known_vectors():
    assert cobs.encode(b"") == b"\x01"
    assert cobs.encode(b"\x00") == b"\x01\x01"
    assert cobs.encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert cobs.encode(bytes(range(1, 255))) == b"\xff" + bytes(range(1, 255)) + b"\x01"


@pytest.mark.parametrize("bad, why", [(b"", "empty"), (b"\x03\x11\x00\x22", "zero byte"), (b"\x05\x11\x22", "code byte")])
def test_cobs_refuses_malformed_frames(bad, why):
    with pytest.raises(cobs.COBSDecodeError, match=why):
        cobs.decode(bad)


# --- the packet codec ---------------------------------------------------------------------------

def unit_quats(n):
    return st.lists(st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda v: sum(x * x for x in v) > 1e-3),
                    min_size=n, max_size=n).map(lambda v: np.array(v) / np.linalg.norm(np.array(v), axis=1, keepdims=True))


def vectors(n, bound):
    return st.lists(st.tuples(*[st.floats(-bound, bound)] * 3), min_size=n, max_size=n).map(
        lambda v: np.array(v, dtype=float).reshape(n, 3))


@st.composite
def attitude_frames(draw):
    n = draw(st.integers(1, 12))
    start = draw(st.integers(0, 2**40))
    steps = draw(st.lists(st.integers(0, 100_000), min_size=n, max_size=n))
    stamps = (start + np.cumsum(steps)) * 1e-6
    # documented ranges: |q_i| <= 1; accel +-127 m/s^2 (Q8), gyro +-63 rad/s (Q9), field +-470 uT (LIS3MDL counts)
    return AttitudeFrame(float(stamps[-1]), stamps, draw(unit_quats(n)), draw(vectors(n, 127.0)),
                         draw(vectors(n, 63.0)), draw(vectors(n, 470e-6)))


@st.composite
def mag_rounds(draw):
    n = draw(st.integers(1, sb.MAX_BOARDS))
    coil = draw(st.integers(-1, n - 1))
    boards = np.array(draw(st.permutations([b for b in range(n) if b != coil])), dtype=int)
    k = draw(st.integers(0, len(boards)))
    return MagRound(draw(st.integers(0, 2**40)) * 1e-6, coil, boards[:k], draw(vectors(k, 470e-6)).reshape(k, 3))


@SETTINGS
@given(st.one_of(attitude_frames(), mag_rounds()))
def test_packet_round_trip_within_quantization(record):
    parser = sb.SensorBusParser()
    # the first packet's stamp sets the unwrap's epoch: a stamp past 2**32 us comes back modulo 2**32
    out = parser.feed(sb.encode_records([record]), host_time_s=0.0)
    assert len(out) == 1 and parser.counters()["crc_errors"] == 0
    back = out[0]
    wrap = (round(record.t_s * 1e6) // 2**32) * 2**32 * 1e-6
    shifted = record
    if wrap:
        if isinstance(record, AttitudeFrame):
            shifted = AttitudeFrame(record.t_s - wrap, record.board_t_s - wrap, record.quat_xyzw, record.accel_S,
                                    record.gyro_S, record.mag_S)
        else:
            shifted = MagRound(record.t_s - wrap, record.coil, record.boards, record.mag_S)
    assert close_to(shifted, back), (shifted, back)


def test_quantization_is_what_the_docs_say():
    """One LSB of each field, decoded: Q14, Q8, Q9, the LIS3MDL's 1/6842 gauss (the flips a scaling bug makes)."""
    f = AttitudeFrame(1e-6, np.array([1e-6]), np.array([[2**-14, -2 * 2**-14, 0.5, 1.0]]), np.array([[2**-8, 9.81, -1]]),
                      np.array([[2**-9, 0, 3.0]]), np.array([[1e-4 / 6842, 50e-6, -1e-4]]))
    payload = sb.decode_packet(sb.encode_records([f]))[3]
    assert struct.unpack("<BB4h3h3h3h", payload) == (0, 1, 1, -2, 8192, 16384, 1, 2511, -256, 1, 0, 1536,
                                                    1, 3421, -6842)


def test_saturation_and_refusals():
    big = AttitudeFrame(0.0, np.zeros(1), np.array([[0, 0, 0, 1.0]]), np.array([[1e4, -1e4, 0]]), np.zeros((1, 3)),
                        np.zeros((1, 3)))
    back = sb.SensorBusParser().feed(sb.encode_records([big]), 0.0)[0]
    assert back.accel_S[0, 0] == 32767 * sb.ACCEL_LSB_M_S2 and back.accel_S[0, 1] == -32768 * sb.ACCEL_LSB_M_S2
    nan = AttitudeFrame(0.0, np.zeros(1), np.array([[0, 0, 0, np.nan]]), np.zeros((1, 3)), np.zeros((1, 3)),
                        np.zeros((1, 3)))
    with pytest.raises(ValueError, match="expected finite quaternion"):
        sb.encode_records([nan])
    stale = AttitudeFrame(1.0, np.array([0.0, 0.5]), np.tile([0, 0, 0, 1.0], (2, 1)), np.zeros((2, 3)),
                          np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="last block's stamp"):
        sb.encode_records([stale])


def test_spool_states_and_truth_never_travel():
    s = SpoolState(0.0, np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4, bool))
    g = GroundTruth(0.0, np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)), np.zeros(4))
    assert sb.encode_records([s, g]) == b""


@SETTINGS
@given(st.data())
def test_a_stream_split_anywhere_parses_the_same(data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    records = synthetic_stream(rng, 12)
    wire = sb.encode_records(records)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(wire)), max_size=40)))
    parser = sb.SensorBusParser()
    out = []
    for a, b in zip([0] + cuts, cuts + [len(wire)]):
        out += parser.feed(wire[a:b], 0.0)
    whole = sb.SensorBusParser().feed(wire, 0.0)
    assert len(out) == len(whole) == len(records)
    assert all(records_equal(x, y) for x, y in zip(out, whole))
    assert all(close_to(x, y) for x, y in zip(records, out))


# --- faults -----------------------------------------------------------------------------------------

def test_corruption_never_accepted_and_resync_within_one_packet():
    """1e-3 per byte over ~9000 packets: every accepted record is one that was sent (bit for bit, as the clean
    stream decodes it); every intact packet whose predecessor's delimiter survived is accepted; drops are
    counted exactly from the sequence numbers."""
    rng = np.random.default_rng(7)
    records = synthetic_stream(rng, 1500)
    frames = [f for _, f in sb.SensorBusEncoder(first_seq=65000).frames(records)]  # the sequence wraps too
    truth = {r.t_s: r for r in sb.SensorBusParser().feed(b"".join(frames), 0.0)}
    assert len(truth) == len(records)
    fault = np.random.default_rng(8)
    parser = sb.SensorBusParser(n_boards=4)
    accepted, intact_after_good_delimiter, accepted_ok, corrupted, last_accepted = [], 0, 0, 0, -1
    prev_delim_ok = True
    for i, f in enumerate(frames):
        b = np.frombuffer(f, dtype=np.uint8).copy()
        hit = fault.random(len(b)) < 1e-3
        b[hit] ^= fault.integers(1, 256, int(hit.sum()), dtype=np.uint8)
        corrupted += int(hit.any())
        before = parser.counters()["packets"]
        accepted += parser.feed(b.tobytes(), float(i))
        got = parser.counters()["packets"] - before
        assert got <= 1
        if hit.any():
            assert not (got and not hit[-1]), f"corrupted packet {i} accepted"
        elif prev_delim_ok:
            intact_after_good_delimiter += 1
            accepted_ok += got
        if got:
            last_accepted = i
        prev_delim_ok = not hit[-1]
    c = parser.counters()
    assert corrupted > 100
    assert accepted_ok == intact_after_good_delimiter          # resync within one packet
    assert all(records_equal(r, truth[r.t_s]) for r in accepted)  # no corrupted record accepted
    assert c["crc_errors"] + c["cobs_errors"] + c["length_errors"] >= corrupted / 2  # merged frames count once
    assert c["dropped_packets"] == last_accepted + 1 - c["packets"]
    assert c["incomplete_sweeps"] > 0
    assert len(accepted) > 0.8 * len(records)


def test_sequence_gaps_and_dropped_packets_counted():
    rng = np.random.default_rng(1)
    records = [random_round(rng, 1000 * (k + 1), 4, 0) for k in range(30)]
    frames = [f for _, f in sb.SensorBusEncoder(first_seq=65530).frames(records)]  # wraps at 65536
    keep = [f for i, f in enumerate(frames) if i not in (3, 10, 11, 20, 21, 22)]
    parser = sb.SensorBusParser()
    out = parser.feed(b"".join(keep), 0.0)
    c = parser.counters()
    assert len(out) == 24 and c["seq_gaps"] == 3 and c["dropped_packets"] == 6 and c["seq_restarts"] == 0
    # a master reboot (sequence back to 0) is a restart, not 65000 drops
    parser.feed(sb.encode_records(records[:2], first_seq=0), 0.0)
    c = parser.counters()
    assert c["seq_restarts"] == 1 and c["dropped_packets"] == 6


def test_a_sweep_with_a_board_missing_is_dropped_and_counted():
    rng = np.random.default_rng(2)
    frames = [random_frame(rng, 100_000 * (k + 1), 5) for k in range(4)]
    packets = [f for _, f in sb.SensorBusEncoder().frames(frames)]
    for lost in (2 * 5 + 2, 3 * 5 + 4):        # a middle board of sweep 2; the last (flagged) block of sweep 3
        packets[lost] = b""
    unsized = sb.SensorBusParser()              # n_boards unknown: the board order alone must catch the gap
    assert [round(f.t_s * 1e6) for f in unsized.feed(b"".join(packets), 0.0)] == [
        round(f.t_s * 1e6) for f in frames[:2]]
    assert unsized.counters()["incomplete_sweeps"] == 1
    parser = sb.SensorBusParser(n_boards=5)
    out = parser.feed(b"".join(packets), 0.0)
    assert [round(f.t_s * 1e6) for f in out] == [round(f.t_s * 1e6) for f in frames[:2]]
    assert parser.counters()["incomplete_sweeps"] == 1  # sweep 3's loss shows when the next sweep begins
    more = parser.feed(sb.encode_records([random_frame(rng, 10**6, 5)], first_seq=20), 0.0)
    assert len(more) == 1                       # the next whole sweep is accepted again
    assert parser.counters()["incomplete_sweeps"] == 2
    # a flagged sweep of the wrong size (n_boards known) is incomplete too
    short = sb.SensorBusParser(n_boards=5)
    assert short.feed(sb.encode_records([random_frame(rng, 0, 4)]), 0.0) == []
    assert short.counters()["incomplete_sweeps"] == 1


def test_u32_timestamp_wrap_is_unwrapped():
    rng = np.random.default_rng(3)
    records = [random_round(rng, 20_000 * k, 3, 1) for k in range(50)]  # 1 s of master time
    offset = 2**32 - 300_000                                            # the master clock wraps 0.3 s in
    out = sb.SensorBusParser().feed(sb.SensorBusEncoder(stamp_offset_us=offset).encode_records(records), 0.0)
    us = np.array([round(r.t_s * 1e6) for r in out])
    assert len(out) == 50 and np.all(np.diff(us) == 20_000)
    assert us[0] == offset and us[-1] == offset + 49 * 20_000 > 2**32


def test_crc_failure_is_refused_even_with_valid_framing():
    rec = random_round(np.random.default_rng(4), 5000, 4, 2)
    body = cobs.decode(sb.encode_records([rec])[:-1])
    bad = bytearray(body)
    bad[12] ^= 0x04                                 # one bit of a field
    parser = sb.SensorBusParser()
    assert parser.feed(cobs.encode(bytes(bad)) + b"\x00", 0.0) == []
    assert parser.counters()["crc_errors"] == 1 and parser.counters()["packets"] == 0
    # a CRC-valid packet of an unknown type is counted as a format error, not parsed
    raw = struct.pack("<BHI", 0x7E, 1, 6000) + b"\x01\x02"
    parser.feed(cobs.encode(raw + struct.pack("<I", zlib.crc32(raw))) + b"\x00", 0.0)
    assert parser.counters()["format_errors"] == 1
    assert len(parser.feed(sb.encode_records([rec], first_seq=2), 0.0)) == 1


def test_a_run_without_delimiter_is_bounded_and_discarded():
    rec = random_round(np.random.default_rng(5), 5000, 4, 2)
    parser = sb.SensorBusParser()
    junk = bytes(np.random.default_rng(6).integers(1, 256, 5000, dtype=np.uint8))
    for k in range(0, len(junk), 97):
        parser.feed(junk[k:k + 97], 0.0)
        assert parser.buffered_bytes <= sb.MAX_FRAME_BYTES
    out = parser.feed(b"\x00" + sb.encode_records([rec]), 0.0)
    c = parser.counters()
    assert c["oversize_runs"] == 1 and c["discarded_bytes"] == 5000 and len(out) == 1


def test_clock_offset_is_the_windowed_minimum():
    rng = np.random.default_rng(9)
    records = [random_round(rng, 10_000 * (k + 1), 3, 0) for k in range(400)]  # every 10 ms, 4 s
    frames = sb.SensorBusEncoder().frames(records)
    parser = sb.SensorBusParser(offset_window_s=1.0)
    latency = 0.002 + rng.exponential(0.003, len(frames))
    offsets = []
    for k, ((t, f), lat) in enumerate(zip(frames, latency)):
        offset = 100.0 if t < 2.0 else 100.5      # the host clock steps by 0.5 s at master time 2 s
        parser.feed(f, t + offset + lat)
        offsets.append(parser.clock_offset_s)
    late = [o for (t, _), o in zip(frames, offsets) if t > 3.2]
    early = [o for (t, _), o in zip(frames, offsets) if 1.2 < t < 2.0]
    assert all(100.002 <= o < 100.01 for o in early)
    assert all(100.502 <= o < 100.51 for o in late)   # the window forgot the old offset
    assert sb.SensorBusParser().clock_offset_s is None


def test_master_status_and_coil_events_parse():
    enc = sb.SensorBusEncoder()
    wire = enc.encode_records([sb.CoilEvent(0.001, 2, True), sb.MasterStatus(0.002, 10, 1, 5, 6, 7, 8),
                               sb.CoilEvent(0.041, 2, False)])
    parser = sb.SensorBusParser()
    assert parser.feed(wire, 0.0) == []
    events = parser.take_coil_events()
    assert [(e.coil, e.on) for e in events] == [(2, True), (2, False)]
    assert [round(e.t_s * 1e6) for e in events] == [1000, 41000]
    assert parser.take_coil_events() == []
    assert parser.master_status == sb.MasterStatus(2000 * 1e-6, 10, 1, 5, 6, 7, 8)


# --- the port ---------------------------------------------------------------------------------------

def test_port_opens_without_a_reset_pulse(monkeypatch):
    """The lines go (DTR, RTS) = kernel's (1, 1) -> (1, 0) -> (0, 0): never (0, 1), the ESP32's reset."""
    import serial

    log = []

    class FakeSerial:
        def __init__(self):
            self.is_open = False
            self.__dict__["dtr"] = self.__dict__["rts"] = True

        def __setattr__(self, name, value):
            if name in ("dtr", "rts") and self.__dict__.get("is_open"):
                log.append((name, value))
            self.__dict__[name] = value

        def open(self):
            log.append(("open", self.dtr, self.rts, self.dsrdtr, self.rtscts))
            self.__dict__["is_open"] = True

    monkeypatch.setattr(serial, "Serial", FakeSerial)
    sb.open_serial_no_reset("/dev/null-esp", 921600)
    assert log[0] == ("open", True, True, False, False)
    dtr, rts, states = True, True, []
    for name, value in log[1:]:
        dtr, rts = (value, rts) if name == "dtr" else (dtr, value)
        states.append((dtr, rts))
    assert states[-1] == (False, False) and (False, True) not in states


def test_missing_port_is_a_clear_error():
    with pytest.raises(sb.SensorBusError, match="/dev/nonexistent-sensor-bus"):
        sb.SensorBusReader("/dev/nonexistent-sensor-bus")


@pytest.fixture(scope="module")
def sim_stream():
    """A SimPlant's direct records for ~6 s of master time (computed once, then streamed)."""
    from tdcr.plants.robot import RobotConfig
    from tdcr.plants.sim.plant import SimPlant

    p = SimPlant(RobotConfig(n_modules=3), seed=0)
    return p


def test_simplant_over_a_pty_equals_the_direct_records(sim_stream):
    plant = sim_stream
    direct: list = []
    lock = threading.Lock()

    def next_records():
        recs = plant.next_frame()
        with lock:
            direct.extend(recs)
        return recs

    emu = SensorStreamEmulator(next_records, speed=4.0, heartbeat_s=0.5, start=False)
    try:
        with sb.SensorBusReader(emu.port, silence_s=2.0, n_boards=4) as reader:
            emu.start()
            got, t_end = [], time.monotonic() + 1.5
            while time.monotonic() < t_end:
                got += reader.poll()
            c = reader.counters()
            events, status = reader.take_coil_events(), reader.master_status
            offset = reader.clock_offset_s
    finally:
        emu.close()
    with lock:
        sent = sent_records(direct)
    assert emu.error is None
    assert len(got) > 100 and sum(isinstance(r, AttitudeFrame) for r in got) > 30
    assert len(got) <= len(sent)
    assert all(close_to(a, b) for a, b in zip(sent, got))       # in order, none lost, within quantization
    assert all(c[k] == 0 for k in ("crc_errors", "cobs_errors", "seq_gaps", "dropped_packets", "incomplete_sweeps"))
    assert events and events[0].on and status is not None and status.n_boards == 4
    assert offset is not None


def test_packets_come_on_the_firmware_timing():
    """Each packet is written at t0 + stamp / speed: the host's arrival minus stamp / speed stays constant
    (an emulator that ignored the stamps would deliver 1.2 s of stream at once)."""
    rng = np.random.default_rng(10)
    q = queue.Queue()
    for k in range(13):
        q.put(random_round(rng, 100_000 * k, 3, 0))
    q.put(None)
    emu = SensorStreamEmulator(q, speed=2.0, heartbeat_s=None, infer_coil_events=False, start=False)
    try:
        with sb.SensorBusReader(emu.port, silence_s=5.0) as reader:  # pyserial flushes input at open: start after
            emu.start()
            arrivals = []
            while len(arrivals) < 13:
                arrivals += [(time.monotonic(), r.t_s) for r in reader.records(timeout_s=3.0)]
    finally:
        emu.close()
        assert abs(emu.master_time_s - 1.2) < 1.0     # the stream ended at master time 1.2 s, a moment ago
    lag = np.array([h - t / 2.0 for h, t in arrivals])
    assert lag.max() - lag.min() < 0.25          # 0.6 s of wall time spanned; loaded-machine slack


def test_dropped_and_corrupted_packets_from_the_emulator_are_counted():
    rng = np.random.default_rng(11)
    q = queue.Queue()
    q.put(synthetic_stream(rng, 400))
    q.put(None)
    emu = SensorStreamEmulator(q, speed=40.0, drop_probability=0.05, corrupt_probability=1e-3, seed=3,
                               heartbeat_s=None, infer_coil_events=False, start=False)
    got = []
    try:
        with sb.SensorBusReader(emu.port, silence_s=5.0, n_boards=4) as reader:
            emu.start()
            while True:
                finished = emu.finished
                new = reader.records(timeout_s=0.3)
                got += new
                if finished and not new:
                    break
            c = reader.counters()
    finally:
        emu.close()
    assert emu.error is None and emu.overrun_bytes == 0
    assert emu.dropped_packets > 20 and emu.corrupted_bytes > 10
    lost = emu.dropped_packets + c["crc_errors"] + c["cobs_errors"] + c["length_errors"]
    assert c["dropped_packets"] >= emu.dropped_packets - 2
    assert c["packets"] + c["dropped_packets"] <= emu.sent_packets + emu.dropped_packets
    assert lost > 0 and c["seq_gaps"] > 0


def test_closing_the_pty_mid_stream_raises_within_a_second(sim_stream):
    plant = sim_stream
    emu = SensorStreamEmulator(plant.next_frame, speed=4.0)
    with sb.SensorBusReader(emu.port, silence_s=5.0) as reader:
        assert reader.records(timeout_s=3.0)
        emu.close()
        t0 = time.monotonic()
        with pytest.raises(sb.SensorBusError, match=emu.port) as err:
            while time.monotonic() - t0 < 5.0:
                reader.poll()
        assert time.monotonic() - t0 < 1.0
        assert "disconnected" in str(err.value) or "none for" in str(err.value)


def test_a_silent_master_raises_after_silence_s():
    q = queue.Queue()
    q.put(random_round(np.random.default_rng(12), 0, 3, 0))
    emu = SensorStreamEmulator(q, heartbeat_s=None, start=False)  # one packet, then the line stays open, silent
    try:
        with sb.SensorBusReader(emu.port, silence_s=0.3) as reader:
            emu.start()
            assert reader.records(timeout_s=2.0)
            t0 = time.monotonic()
            with pytest.raises(sb.SensorBusError, match="none for"):
                while time.monotonic() - t0 < 5.0:
                    reader.poll()
            assert 0.25 < time.monotonic() - t0 < 1.5
    finally:
        emu.close()


def test_a_valid_crc_over_a_wrong_stamp_board_or_quaternion_is_not_taken_as_data():
    """Payloads a CRC cannot catch (the master's own bug, another firmware): refused or marked, never data."""
    from tdcr.plants.hardware.sensor_bus import SensorBusEncoder, SensorBusParser
    from tdcr.plants.measurements import AttitudeFrame, MagRound

    def frame(t, quat=None, board_t=None):
        q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)) if quat is None else quat
        b = np.full(3, t) if board_t is None else np.array(board_t)
        return AttitudeFrame(t, b, q, np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)))

    enc, parser = SensorBusEncoder(), SensorBusParser(3)
    good = enc.encode_records([frame(1.0), frame(1.05)])
    out = parser.feed(good, host_time_s=101.0)
    offset = parser.clock_offset_s
    # one block stamped 1000 s later (a corrupted clock word under a valid CRC): refused, its sweep dropped
    poisoned = frame(1.10, board_t=[1.08, 1000.0, 1.10])
    out += parser.feed(enc.encode_records([poisoned, frame(1.15), frame(1.2)]), host_time_s=101.2)
    assert [round(f.t_s, 2) for f in out] == [1.0, 1.05, 1.15, 1.2]
    assert parser.counters()["stamp_jumps"] >= 1 and abs(parser.clock_offset_s - offset) < 0.3
    # a master silent for 20 s: its clock did move on, and the stream follows it
    out = parser.feed(enc.encode_records([frame(21.2), frame(21.25)]), host_time_s=121.3)
    assert [round(f.t_s, 2) for f in out] == [21.25]
    # a receiver the robot does not have; a quaternion that is no attitude
    bad_round = MagRound(21.3, 0, np.array([1, 7]), np.zeros((2, 3)))
    out = parser.feed(enc.encode_records([bad_round]), host_time_s=121.4)
    assert out == [] and parser.counters()["format_errors"] == 1
    zero = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    zero[1] = 0.0
    (f,) = parser.feed(enc.encode_records([frame(21.4, zero)]), host_time_s=121.5)
    assert np.all(np.isnan(f.quat_xyzw[1])) and np.all(np.isfinite(f.quat_xyzw[[0, 2]]))
    assert parser.counters()["bad_quaternions"] == 1
