"""The Protocol 2.0 codec: CRC and stuffing against dynamixel-sdk (the reference implementation) and
the e-manual's worked examples, and the incremental parser against garbage, splits and corruption."""

import numpy as np
import pytest
from dynamixel_sdk import Protocol2PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from tdcr.plants.hardware import protocol2 as p2

SDK = Protocol2PacketHandler()
FAST = settings(max_examples=60, deadline=None, database=None)

# bytes rich in the stuffing pattern: runs of FF, FD and FF FF FD among arbitrary bytes
tricky_bytes = st.lists(
    st.one_of(st.binary(min_size=1, max_size=4), st.sampled_from([b"\xff\xff\xfd", b"\xff\xff\xfd\xfd", b"\xff", b"\xfd"])),
    max_size=30,
).map(b"".join)


def test_e_manual_examples():
    """The worked examples of the e-manual's Protocol 2.0 page, byte for byte (ping of ID 1, the status
    packet of an XM430-W210 with model 1030 and firmware 38, a broadcast ping, a read of Present Position)."""
    assert p2.instruction_packet(1, p2.PING).hex(" ") == "ff ff fd 00 01 03 00 01 19 4e"
    assert p2.status_packet(1, 0, bytes([0x06, 0x04, 0x26])).hex(" ") == "ff ff fd 00 01 07 00 55 00 06 04 26 65 5d"
    assert p2.instruction_packet(0xFE, p2.PING).hex(" ") == "ff ff fd 00 fe 03 00 01 31 42"
    assert p2.instruction_packet(1, p2.READ, bytes([0x84, 0, 4, 0])).hex(" ") == "ff ff fd 00 01 07 00 02 84 00 04 00 1d 15"


@FAST
@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_crc_equals_the_sdk(data, start):
    assert p2.crc16(data, start) == SDK.updateCRC(start, list(data), len(data))


class _CapturePort:
    """Just enough of a PortHandler for the SDK's txPacket: it keeps what would go on the wire."""

    is_using = False

    def clearPort(self):
        pass

    def writePort(self, packet):
        self.sent = bytes(packet)
        return len(packet)


def _sdk_packet(packet_id, instruction, params):
    tx = [0xFF, 0xFF, 0xFD, 0, packet_id, (len(params) + 3) & 0xFF, (len(params) + 3) >> 8, instruction, *params, 0, 0]
    return tx


@FAST
@given(
    st.integers(0, 252),
    st.sampled_from([p2.PING, p2.READ, p2.WRITE, p2.SYNC_WRITE, p2.REBOOT]),
    tricky_bytes.filter(lambda b: b"\xff\xff\xfd" not in b),
)
def test_instruction_packet_equals_what_the_sdk_sends(packet_id, instruction, params):
    """Header, length and CRC as dynamixel-sdk's own txPacket puts them on the wire. (Parameters holding
    FF FF FD are left to the next test: the SDK 4.1.0's txPacket discards addStuffing's result whenever
    the packet grows, so it sends those unstuffed.)"""
    port = _CapturePort()
    SDK.txPacket(port, _sdk_packet(packet_id, instruction, params))
    assert p2.instruction_packet(packet_id, instruction, params) == port.sent


@FAST
@given(st.integers(0, 252), st.sampled_from([p2.WRITE, p2.SYNC_WRITE]), tricky_bytes)
def test_stuffing_equals_the_sdk_add_stuffing(packet_id, instruction, params):
    """Stuffing and the stuffed length as the SDK's addStuffing computes them (its CRC bytes are left
    unset, so the comparison stops before them)."""
    stuffed = bytes(SDK.addStuffing(_sdk_packet(packet_id, instruction, params)))
    ours = p2.instruction_packet(packet_id, instruction, params)
    assert stuffed[:-2] == ours[:-2]


@FAST
@given(tricky_bytes)
def test_stuffing_round_trip(region):
    stuffed = p2.stuff(region)
    assert p2.unstuff(stuffed) == region
    # every FF FF FD on the wire is followed by the stuffing FD, so none can be taken for a header
    for i in range(len(stuffed) - 2):
        if stuffed[i : i + 3] == b"\xff\xff\xfd":
            assert stuffed[i + 3 : i + 4] == b"\xfd"
    assert len(stuffed) - len(region) == sum(
        region[i : i + 3] == b"\xff\xff\xfd" for i in range(len(region) - 2)
    )


@FAST
@given(st.integers(0, 252), st.integers(0, 255), tricky_bytes)
def test_status_packet_parses_back_through_the_sdk_unstuffing(packet_id, error, params):
    raw = p2.status_packet(packet_id, error, params)
    [packet] = p2.PacketParser().feed(raw)
    assert (packet.id, packet.instruction, packet.error, packet.params) == (packet_id, p2.STATUS, error, params)
    if b"\xfd\xfd" not in params:
        # the SDK's own unstuffing agrees; it compacts in place and so misreads data holding FF FD FD
        # after an earlier stuffed FF FF FD (e.g. FF FF FD FF FD FD loses its last FD): not compared
        unstuffed = SDK.removeStuffing(list(raw))
        assert bytes(unstuffed[9 : 9 + len(params)]) == params


@settings(max_examples=15, deadline=None, database=None)
@given(st.integers(0, 252), st.binary(max_size=12))
def test_crc_detects_every_single_byte_corruption(packet_id, params):
    """Every position, every wrong value: the CRC check fails and the parser returns nothing."""
    raw = p2.instruction_packet(packet_id, p2.WRITE, params)
    for pos in range(len(raw)):
        for flip in range(1, 256):
            bad = bytearray(raw)
            bad[pos] ^= flip
            assert p2.crc16(bad[:-2]) != (bad[-2] | bad[-1] << 8)
    rng = np.random.default_rng(packet_id)
    for pos in range(len(raw)):
        bad = bytearray(raw)
        bad[pos] ^= int(rng.integers(1, 256))
        assert p2.PacketParser().feed(bytes(bad)) == []


def _packets():
    return st.builds(
        lambda i, inst, params: p2.instruction_packet(i, inst, params),
        st.integers(0, 254).filter(lambda i: i != 0xFD),
        st.sampled_from([p2.PING, p2.READ, p2.WRITE, p2.SYNC_READ, p2.SYNC_WRITE, p2.FAST_SYNC_READ]),
        tricky_bytes,
    ) | st.builds(p2.status_packet, st.integers(0, 252), st.integers(0, 255), tricky_bytes)


@FAST
@given(
    st.lists(st.tuples(_packets(), st.binary(max_size=20).filter(lambda g: p2.HEADER not in g), st.booleans()), min_size=1, max_size=8),
    st.lists(st.integers(0, 2000), max_size=10),
    st.integers(0, 2**32 - 1),
)
def test_parser_recovers_packets_from_garbage_corruption_and_splits(items, cuts, seed):
    """Packets, each after garbage and some after a corrupted copy of themselves, fed in random pieces:
    exactly the intact packets come out, in order, and every corrupted copy counts as a CRC error or
    is dropped as garbage."""
    rng = np.random.default_rng(seed)
    stream = bytearray()
    for packet, garbage, with_corrupt_copy in items:
        stream += garbage
        if with_corrupt_copy:
            bad = bytearray(packet)
            bad[int(rng.integers(4, len(bad)))] ^= int(rng.integers(1, 256))
            stream += bad
        stream += packet
    stream += bytes(p2.MAX_LENGTH + 8)  # a corrupted length may hold the parser waiting: the line goes on
    parser = p2.PacketParser()
    got = []
    edges = sorted({0, len(stream), *(c % (len(stream) + 1) for c in cuts)})
    for a, b in zip(edges, edges[1:]):
        got += parser.feed(bytes(stream[a:b]))
    assert [g.raw for g in got] == [packet for packet, _, _ in items]
    assert parser.packets == len(items)


def test_parser_reports_crc_failures_and_bounds_its_buffer():
    failures = []
    parser = p2.PacketParser(on_crc_error=failures.append)
    good = p2.instruction_packet(7, p2.READ, bytes([132, 0, 4, 0]))
    bad = bytearray(good)
    bad[-1] ^= 0x40
    assert parser.feed(bytes(bad)) == []
    assert parser.crc_errors == 1 and failures[0].id == 7 and failures[0].instruction == p2.READ
    # headers claiming 1024 and 65535 bytes, then floods: the parser never holds more than one longest packet
    for length in (p2.MAX_LENGTH, 0xFFFF):
        parser.feed(p2.HEADER + bytes([1, length & 0xFF, length >> 8]))
        for _ in range(5):
            parser.feed(b"\x00" * 1000)
            assert parser.buffered <= 7 + p2.MAX_LENGTH
    parser.feed(b"\xff" * 20_000)
    assert parser.buffered <= parser.max_buffer and parser.overflows == 1
    assert [p.raw for p in parser.feed(good)] == [good]


def test_fast_sync_read_reply_layout():
    """One packet from 0xFE: per servo [error, id, data, crc], each crc the running CRC of the packet so
    far, the last the packet's own; not stuffed even where the data holds FF FF FD."""
    blocks = [(10, 0, b"\xff\xff\xfd\x01"), (11, 0x80, b"\x02\x03\x04\x05")]
    raw = p2.fast_sync_read_status(blocks)
    assert raw[:8] == p2.HEADER + bytes([0xFE, 1 + 2 * 8, 0, p2.STATUS])
    assert raw[8:14] == bytes([0, 10]) + b"\xff\xff\xfd\x01"
    assert raw[14:16] == p2.crc16(raw[:14]).to_bytes(2, "little")
    assert p2.crc16(raw[:-2]) == int.from_bytes(raw[-2:], "little")
    assert p2.split_fast_sync_read(raw, 4) == [(10, 0, b"\xff\xff\xfd\x01"), (11, 0x80, b"\x02\x03\x04\x05")]
    [packet] = p2.PacketParser().feed(raw)
    assert packet.id == 0xFE and packet.error == 0 and packet.params == raw[9:-2]
    bad = bytearray(raw)
    bad[15] ^= 1  # the first block's CRC
    with pytest.raises(ValueError, match="expected block CRC"):
        p2.split_fast_sync_read(bytes(bad), 4)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: p2.instruction_packet(0xFD, p2.PING), "packet_id: expected"),
        (lambda: p2.instruction_packet(1, 256), "instruction: expected"),
        (lambda: p2.status_packet(0xFE, 0), "packet_id: expected"),
        (lambda: p2.status_packet(1, 0, [256]), "params: expected"),
        (lambda: p2.fast_sync_read_status([]), "blocks: expected"),
        (lambda: p2.PacketParser(max_buffer=10), "max_buffer: expected"),
    ],
)
def test_refuses_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()
