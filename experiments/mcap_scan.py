"""A strict walk over an MCAP file: every record framed and bounds-checked, every checksum verified, damage located.

The MCAP format (https://mcap.dev/spec) is a magic, then records ``opcode (u8), length (u64 LE), content``:
a data section (header, metadata, chunks of schemas / channels / messages, message indexes, data end)
and, in a finished file, a summary section (schemas, channels, chunk indexes, statistics) and a footer.
This module reads the record layer only; what the records mean for a tdcr recording is in
``tdcr.experiments.recording``.

What is checked, and how damage is told apart:

* A chunk is used only if its framing fits, it decompresses to exactly ``uncompressed_size`` bytes and
  the CRC-32 of those bytes equals its non-zero ``uncompressed_crc``; its inner records must frame
  exactly. Anything else is a *corrupt* chunk, reported at its byte offset.
* A record whose length runs past the end of the file, or a broken frame, is where the walk loses its
  footing. It then looks for the next chunk that passes its checks: through the summary's chunk index
  when the summary passes its CRC, else by scanning forward. If one is found, or the file ends with a
  valid footer (so it was finished), the place is *corrupt*; if nothing valid follows in an unfinished
  file, it is a *truncated* tail (a killed run).
* The data section's CRC (the ``DataEnd`` record) and the summary's CRC (the footer) are checked when
  present and non-zero.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import BinaryIO, Iterator

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_METADATA, OP_DATA_END = 0x07, 0x08, 0x0B, 0x0C, 0x0F
_FRAME = 9                      # opcode + length
_FOOTER_LEN = 8 + 8 + 4
#: a chunk larger than this is taken for a damaged length field (the writer's chunks are 256 KiB)
MAX_CHUNK_BYTES = 64 << 20
#: a summary section larger than this is taken for a damaged footer (a 30-minute recording's is ~0.3 MB)
MAX_SUMMARY_BYTES = 64 << 20
#: the forward scan for the next valid chunk reads the file in blocks of this size
_SCAN_BLOCK = 1 << 20


class BadRecord(Exception):
    """A record whose content does not parse (internal: always turned into a reported damage)."""


@dataclass(frozen=True)
class Damage:
    """One damaged place of a file: its byte offset, ``kind`` "corrupt" or "truncated", and what was found."""

    offset: int
    kind: str
    what: str

    def __str__(self) -> str:
        return f"{self.kind} at byte {self.offset}: {self.what}"


class _Cursor:
    """Little-endian fields of one record's content, each read bounds-checked."""

    def __init__(self, data: bytes | memoryview, where: int) -> None:
        self.data, self.pos, self.where = memoryview(data), 0, where

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > len(self.data):
            raise BadRecord(f"a field of {n} bytes runs past its record's end")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        try:
            return str(self.take(self.u32()), "utf-8")
        except UnicodeDecodeError:
            raise BadRecord("a string that is not UTF-8") from None

    def done(self) -> None:
        if self.pos != len(self.data):
            raise BadRecord(f"{len(self.data) - self.pos} bytes left over after its fields")


@dataclass(frozen=True)
class SchemaRecord:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRecord:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass(frozen=True)
class MessageRecord:
    channel_id: int
    sequence: int
    log_time: int
    data: bytes


@dataclass(frozen=True)
class MetadataRecord:
    offset: int
    name: str
    values: dict


def parse_schema(c: _Cursor) -> SchemaRecord:
    s = SchemaRecord(c.u16(), c.string(), c.string(), bytes(c.take(c.u32())))
    c.done()
    return s


def parse_channel(c: _Cursor) -> ChannelRecord:
    ch_id, schema_id, topic, enc = c.u16(), c.u16(), c.string(), c.string()
    c.take(c.u32())  # channel metadata (unused)
    c.done()
    return ChannelRecord(ch_id, schema_id, topic, enc)


def parse_message(c: _Cursor) -> MessageRecord:
    ch, seq, log_time = c.u16(), c.u32(), c.u64()
    c.u64()  # publish time (not used)
    return MessageRecord(ch, seq, log_time, bytes(c.take(len(c.data) - c.pos)))


def parse_metadata(c: _Cursor) -> MetadataRecord:
    name = c.string()
    body = _Cursor(c.take(c.u32()), c.where)
    values: dict[str, str] = {}
    while body.pos < len(body.data):
        key = body.string()
        values[key] = body.string()
    c.done()
    return MetadataRecord(c.where, name, values)


def _decompress(compression: str, data: memoryview, size: int) -> bytes:
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard

        import io

        try:  # read at most one byte past the promised size: a damaged frame header cannot make it allocate more
            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(bytes(data))) as reader:
                return reader.read(size + 1)
        except zstandard.ZstdError as err:
            raise BadRecord(f"its zstd data does not decompress ({err})") from None
    if compression == "lz4":
        import io

        import lz4.frame

        try:
            with lz4.frame.LZ4FrameFile(io.BytesIO(bytes(data))) as reader:
                return reader.read(size + 1)
        except (RuntimeError, EOFError, OSError) as err:
            raise BadRecord(f"its lz4 data does not decompress ({err})") from None
    raise BadRecord(f"expected compression zstd, lz4 or none, got {compression[:20]!r}")


def parse_chunk(content: bytes | memoryview, where: int) -> list[SchemaRecord | ChannelRecord | MessageRecord]:
    """The inner records of a chunk whose size and CRC check out (BadRecord otherwise)."""
    c = _Cursor(content, where)
    c.u64(), c.u64()  # message start and end time (not used)
    size, crc = c.u64(), c.u32()
    compression = c.string()
    data = c.take(c.u64())
    c.done()
    if size > MAX_CHUNK_BYTES:
        raise BadRecord(f"expected an uncompressed size up to {MAX_CHUNK_BYTES} bytes, got {size}")
    if crc == 0:
        raise BadRecord("expected a CRC-32 of its records, got 0 (none)")
    raw = _decompress(compression, data, size)
    if len(raw) != size:
        raise BadRecord(f"expected {size} bytes of records, got {len(raw)}")
    if zlib.crc32(raw) != crc:
        raise BadRecord(f"its records fail their CRC-32 (stored {crc:#010x}, computed {zlib.crc32(raw):#010x})")
    out: list = []
    for offset, op, body in frames(raw):
        inner = _Cursor(body, where)
        if op == OP_SCHEMA:
            out.append(parse_schema(inner))
        elif op == OP_CHANNEL:
            out.append(parse_channel(inner))
        elif op == OP_MESSAGE:
            out.append(parse_message(inner))
    return out


def frames(buf: bytes | memoryview) -> Iterator[tuple[int, int, memoryview]]:
    """(offset, opcode, content) of each record of a buffer that must be framed exactly."""
    view, pos = memoryview(buf), 0
    while pos < len(view):
        if pos + _FRAME > len(view):
            raise BadRecord("a record header runs past the chunk's end")
        op = view[pos]
        (length,) = struct.unpack("<Q", view[pos + 1:pos + _FRAME])
        if pos + _FRAME + length > len(view):
            raise BadRecord(f"a record of {length} bytes runs past the chunk's end")
        yield pos, op, view[pos + _FRAME:pos + _FRAME + length]
        pos += _FRAME + length


@dataclass
class Summary:
    """What a finished file's summary section holds, if it passed its CRC."""

    chunk_offsets: list[int] = field(default_factory=list)
    schemas: dict[int, SchemaRecord] = field(default_factory=dict)
    channels: dict[int, ChannelRecord] = field(default_factory=dict)


@dataclass
class Item:
    """One unit the walk hands on: a verified chunk's inner records, a metadata record, or damage."""

    offset: int
    kind: str                    # "chunk", "metadata", "damage", "end"
    records: list = field(default_factory=list)
    metadata: MetadataRecord | None = None
    damage: Damage | None = None
    crc: int = 0                 # a chunk's CRC-32 of its records


class McapWalk:
    """Walk one MCAP file: :meth:`items` yields verified chunks, metadata records and damage, in file order.

    Reads one record at a time (constant memory). ``finished`` says whether the file ends with a valid
    footer; ``summary`` is its summary section when that passed its CRC, else None.
    """

    def __init__(self, f: BinaryIO, size: int) -> None:
        self.f, self.size = f, size
        f.seek(0)
        if f.read(len(MAGIC)) != MAGIC:
            raise BadRecord("no MCAP magic at its start")
        self._summary_start = 0
        self.ends_with_magic = False
        self.finished, self.summary, self.summary_damage = self._read_summary()

    # --- the end of the file ---------------------------------------------------------
    def _read_summary(self) -> tuple[bool, Summary | None, Damage | None]:
        f, size = self.f, self.size
        footer_at = size - len(MAGIC) - _FRAME - _FOOTER_LEN
        if footer_at < len(MAGIC):
            return False, None, None
        f.seek(footer_at)
        tail = f.read(_FRAME + _FOOTER_LEN + len(MAGIC))
        self.ends_with_magic = tail[-len(MAGIC):] == MAGIC  # a closed file, whatever its footer says
        if tail[-len(MAGIC):] != MAGIC or tail[0] != OP_FOOTER or struct.unpack("<Q", tail[1:9])[0] != _FOOTER_LEN:
            return False, None, None
        summary_start, _offsets_start, crc = struct.unpack("<QQI", tail[_FRAME:_FRAME + _FOOTER_LEN])
        if summary_start == 0:
            return True, None, None
        if not len(MAGIC) <= summary_start <= footer_at or footer_at - summary_start > MAX_SUMMARY_BYTES:
            return True, None, Damage(footer_at, "corrupt", f"the footer points its summary at byte {summary_start}")
        f.seek(summary_start)
        body = f.read(footer_at - summary_start)
        crc_bytes = body + tail[:_FRAME + 16]
        if crc and zlib.crc32(crc_bytes) != crc:
            return True, None, Damage(summary_start, "corrupt", "the summary section fails its CRC-32 "
                                      "(its chunk index is not used)")
        summary = Summary()
        try:
            for offset, op, content in frames(body):
                c = _Cursor(content, summary_start + offset)
                if op == OP_SCHEMA:
                    s = parse_schema(c)
                    summary.schemas[s.id] = s
                elif op == OP_CHANNEL:
                    ch = parse_channel(c)
                    summary.channels[ch.id] = ch
                elif op == OP_CHUNK_INDEX:
                    c.u64(), c.u64()
                    summary.chunk_offsets.append(c.u64())
        except BadRecord as err:
            return True, None, Damage(summary_start, "corrupt", f"the summary section does not parse ({err})")
        self._summary_start = summary_start  # trusted only now: the data section ends where the summary starts
        return True, summary, None

    # --- the data section -------------------------------------------------------------
    def items(self) -> Iterator[Item]:
        """Verified chunks, metadata records and damage, in file order, ending with one "end" item."""
        f, pos = self.f, len(MAGIC)
        end = self.data_end
        if self.summary_damage is not None:
            yield Item(self.summary_damage.offset, "damage", damage=self.summary_damage)
        crc, crc_ok = zlib.crc32(MAGIC), True  # the data section's running CRC, while nothing was damaged
        anchor = pos  # the walk reached pos through records that passed their checks since anchor
        while pos < end:
            f.seek(pos)
            head = f.read(_FRAME)
            if len(head) < _FRAME:
                lost = "the file ends inside a record header"
            else:
                op, length = head[0], struct.unpack("<Q", head[1:])[0]
                lost = None
                if pos + _FRAME + length > self.size:
                    lost = f"a record (opcode {op:#04x}) of {length} bytes runs past the end of the file ({self.size} bytes)"
                elif op not in _DATA_OPCODES:
                    lost = f"expected a data-section record, got opcode {op:#04x}"
                elif op == OP_CHUNK and length > MAX_CHUNK_BYTES + 1024:
                    lost = f"a chunk of {length} bytes, over the {MAX_CHUNK_BYTES}-byte limit"
            if lost is None:
                content = f.read(length)
                if op == OP_DATA_END:
                    yield from self._data_end(pos, content, crc if crc_ok else None)
                    break
                crc = zlib.crc32(content, zlib.crc32(head, crc))
                try:
                    item = self._item(pos, op, content)
                except BadRecord as err:
                    if op == OP_MESSAGE_INDEX:  # its frame is not to be trusted: find the next chunk
                        lost = f"a message index that does not parse ({err})"
                    else:  # its length may be damaged too: a lost footing later looks for chunks from here
                        crc_ok = False
                        yield Item(pos, "damage", damage=Damage(pos, "corrupt", f"{_NAMES[op]}: {err}"))
                        pos += _FRAME + length
                        continue
                else:
                    if item is not None:
                        yield item
                    pos += _FRAME + length
                    anchor = pos
                    continue
            # the walk lost its footing at pos: the next chunk that passes its checks, if any
            crc_ok = False
            nxt = self._next_chunk(anchor)
            if nxt is None:
                kind = "corrupt" if self.finished else "truncated"
                yield Item(pos, "damage", damage=Damage(pos, kind, lost))
                break
            yield Item(pos, "damage", damage=Damage(pos, "corrupt", f"{lost}; the walk resumes at the chunk at byte {nxt}"))
            pos = anchor = nxt
        else:  # the data ran out after a whole record, with no DataEnd
            closed = self.finished or self.ends_with_magic
            yield Item(pos, "damage", damage=Damage(pos, "corrupt" if closed else "truncated",
                                                    "the file ends before its DataEnd record"
                                                    + ("" if closed else " (a killed run, or one that died closing)")))
        yield Item(pos, "end")

    def _data_end(self, pos: int, content: bytes, crc: int | None) -> Iterator[Item]:
        """Damage at the DataEnd record at ``pos``: its CRC (``crc``: the running one, None after damage), its
        size, and what follows it in a file that did not finish."""
        if len(content) != 4:
            yield Item(pos, "damage", damage=Damage(pos, "corrupt", f"expected a DataEnd record of 4 bytes, got "
                                                    f"{len(content)}"))
            return
        stored = struct.unpack("<I", content)[0]
        if stored and crc is not None and stored != crc:
            yield Item(pos, "damage", damage=Damage(pos, "corrupt", f"the data section fails its CRC-32 "
                                                    f"(stored {stored:#010x}, computed {crc:#010x})"))
        after = pos + _FRAME + 4
        if self._summary_start and after != self._summary_start:
            yield Item(after, "damage", damage=Damage(after, "corrupt", f"{self._summary_start - after} bytes between "
                                                      "the data section and the summary"))
        if not self.finished:
            yield Item(after, "damage", damage=self._tail_damage(after))

    def _tail_damage(self, pos: int) -> Damage:
        """What ends a file whose data section is whole but that has no valid footer: a summary cut short
        (truncated) or one that does not frame (corrupt)."""
        f = self.f
        while pos < self.size:
            f.seek(pos)
            head = f.read(_FRAME)
            if len(head) < _FRAME:
                break
            op, length = head[0], struct.unpack("<Q", head[1:])[0]
            if op not in _SUMMARY_OPCODES:
                return Damage(pos, "corrupt", f"expected a summary record after the data section, got opcode {op:#04x} "
                                              "(every record before it passed its checks)")
            if pos + _FRAME + length > self.size:
                if self.ends_with_magic:  # the file was closed: a length that runs past its end is damage
                    return Damage(pos, "corrupt", f"a summary record (opcode {op:#04x}) of {length} bytes runs past "
                                                  "the end of the file (every record passed its checks)")
                break
            pos += _FRAME + length
            if op == OP_FOOTER:
                if self.size - pos >= len(MAGIC):
                    return Damage(pos, "corrupt", "the footer or the closing magic is damaged (every record passed "
                                                  "its checks)")
                break
        if self.ends_with_magic:
            return Damage(pos, "corrupt", "the summary section or its footer is damaged (every record passed its checks)")
        return Damage(pos, "truncated", "the file ends inside its summary section, before its footer (every record "
                                        "passed its checks)")

    @property
    def data_end(self) -> int:
        """Where the data section ends: the summary's start in a finished file, else the file's end."""
        return self._summary_start or self.size

    def _item(self, pos: int, op: int, content: bytes) -> Item | None:
        """The item of one framed data-section record (None for records without meaning here)."""
        if op == OP_CHUNK:
            records = parse_chunk(content, pos)
            return Item(pos, "chunk", records=records, crc=struct.unpack_from("<I", content, 24)[0])
        if op == OP_METADATA:
            return Item(pos, "metadata", metadata=parse_metadata(_Cursor(content, pos)))
        if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
            raise BadRecord("a schema, channel or message outside a chunk, where no CRC covers it "
                            "(docs/recording.md)")
        if op == OP_MESSAGE_INDEX:
            c = _Cursor(content, pos)
            c.u16()
            entries = c.u32()
            if entries % 16 or c.pos + entries != len(c.data):
                raise BadRecord(f"expected 16-byte entries filling the record, got {entries} bytes")
        return None

    def _chunk_at(self, at: int) -> int | None:
        """The length of a chunk that starts at byte ``at`` and passes its checks, else None."""
        f = self.f
        f.seek(at)
        head = f.read(_FRAME)
        if len(head) < _FRAME or head[0] != OP_CHUNK:
            return None
        (length,) = struct.unpack("<Q", head[1:])
        if length > MAX_CHUNK_BYTES + 1024 or at + _FRAME + length > self.data_end:
            return None
        try:
            parse_chunk(f.read(length), at)
        except BadRecord:
            return None
        return length

    def _next_chunk(self, pos: int) -> int | None:
        """The offset of the first chunk after ``pos`` that passes its checks: from the summary's chunk index
        when the summary passed its CRC, else by scanning forward."""
        if self.summary is not None:
            indexed = next((at for at in sorted(self.summary.chunk_offsets) if at > pos and self._chunk_at(at)), None)
            if indexed is not None:
                return indexed
        at = pos + 1  # no summary, or an index that names nothing valid after pos: scan
        while at < self.data_end:
            at = self._find_opcode(at)
            if at < 0:
                return None
            if self._chunk_at(at) is not None:
                return at
            at += 1
        return None

    def _find_opcode(self, start: int) -> int:
        """The next byte offset >= start that holds the chunk opcode, or -1."""
        f, at = self.f, start
        while at < self.data_end:
            f.seek(at)
            block = f.read(min(_SCAN_BLOCK, self.data_end - at))
            i = block.find(bytes([OP_CHUNK]))
            if i >= 0:
                return at + i
            at += len(block)
        return -1


_SUMMARY_OPCODES = {OP_SCHEMA, OP_CHANNEL, OP_CHUNK_INDEX, 0x0A, OP_STATISTICS, 0x0D, 0x0E, OP_FOOTER}
_DATA_OPCODES = {OP_HEADER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, 0x09, OP_METADATA,
                 OP_DATA_END}
_NAMES = {OP_HEADER: "header", OP_SCHEMA: "schema", OP_CHANNEL: "channel", OP_MESSAGE: "message", OP_CHUNK: "chunk",
          OP_MESSAGE_INDEX: "message index", 0x09: "attachment", OP_METADATA: "metadata record"}
