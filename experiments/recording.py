"""Recordings: one MCAP file per run, written incrementally under a temporary name, read back with every byte checked.

Channels, schemas, metadata and the integrity rules are documented in ``docs/recording.md``. In short:

* Messages live in zstd chunks, each with the CRC-32 of its records; the data section and the summary
  carry MCAP's own CRCs; the ``tdcr`` metadata record (the run's description, the robot TOML among it)
  carries a ``crc32`` of its own; every message's ``sequence`` is its index in the file, so a lost
  chunk shows as a gap; an end-of-run metadata record ``tdcr_end`` gives the count.
* The writer writes ``<path>.partial`` (locked against a second writer), hands every finished chunk to
  the operating system at once, and renames the file onto ``<path>`` when it closes. A run killed
  midway leaves ``<path>.partial``, readable up to its last complete chunk.
* The reader (:class:`RecordingReader`, streaming; :func:`read_recording`, all at once) returns only
  records from chunks that pass their checks, decoded with this package's own message definitions
  (a file whose definitions differ is refused). Damage is reported by kind and place: a *truncated*
  tail (a killed run) or a *corrupt* place (a bad chunk, a broken frame, lost records), after which
  it recovers the chunks that pass their checks through the chunk index or a forward scan.

Stamps are whole microseconds of the master clock, so seconds survive the round trip bit for bit.
"""

from __future__ import annotations

import fcntl
import functools
import json
import math
import os
import signal
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Iterator

import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from tdcr.experiments.mcap_scan import MAGIC as MCAP_MAGIC
from tdcr.experiments.mcap_scan import BadRecord, ChannelRecord, Damage, McapWalk, MessageRecord, SchemaRecord
from tdcr.experiments.ros2_schemas import msgdef
from tdcr.plants.files import PNG_MAGIC, check_replaceable, output_file, require_file, starts_with
from tdcr.plants.measurements import AttitudeFrame, GroundTruth, MagRound, Record, SpoolState

FORMAT_VERSION = "2"
META_NAME = "tdcr"
END_NAME = "tdcr_end"
TOPICS = {
    AttitudeFrame: ("/tdcr/attitude", "tdcr_msgs/AttitudeFrame"),
    MagRound: ("/tdcr/mag_round", "tdcr_msgs/MagRound"),
    SpoolState: ("/tdcr/spools", "tdcr_msgs/SpoolState"),
    GroundTruth: ("/tdcr/truth", "tdcr_msgs/GroundTruth"),
}
_BY_TOPIC = {topic: (cls, name) for cls, (topic, name) in TOPICS.items()}
_ZERO9 = [0.0] * 9
#: damaged places and lost ranges a read report keeps (the rest are counted)
MAX_DAMAGE = 50
#: what a message on a channel that no (surviving) channel record defines decodes to
_UNKNOWN_CHANNEL = object()


class RecordingError(ValueError):
    """A file that is not a readable tdcr recording, or a recording that cannot be trusted."""


class RecordingDamaged(RecordingError):
    """A recording whose damage leaves nothing to trust: its metadata record is damaged or unreachable."""


def _micros(t_s: float) -> int:
    return int(round(t_s * 1e6))


def _stamp(t_s: float) -> dict:
    us = _micros(t_s)
    return {"sec": us // 1_000_000, "nanosec": (us % 1_000_000) * 1000}


def _seconds(stamp: Any) -> float:
    return (stamp.sec * 1_000_000 + stamp.nanosec // 1000) * 1e-6


def _vec(v: np.ndarray) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _mag_msg(t_s: float, board: int, b_S: np.ndarray) -> dict:
    return {"header": {"stamp": _stamp(t_s), "frame_id": f"board_{board}"},
            "magnetic_field": _vec(b_S), "magnetic_field_covariance": _ZERO9}


def encode(record: Record) -> dict:
    """The ROS 2 message (as a dict) of one record."""
    if isinstance(record, AttitudeFrame):
        imu = []
        for b in range(record.n_boards):
            q = record.quat_xyzw[b]
            imu.append({
                "header": {"stamp": _stamp(record.board_t_s[b]), "frame_id": f"board_{b}"},
                "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
                "orientation_covariance": _ZERO9,
                "angular_velocity": _vec(record.gyro_S[b]), "angular_velocity_covariance": _ZERO9,
                "linear_acceleration": _vec(record.accel_S[b]), "linear_acceleration_covariance": _ZERO9,
            })
        mag = [_mag_msg(record.board_t_s[b], b, record.mag_S[b]) for b in range(record.n_boards)]
        return {"header": {"stamp": _stamp(record.t_s), "frame_id": "bus"}, "imu": imu, "mag": mag}
    if isinstance(record, MagRound):
        return {"header": {"stamp": _stamp(record.t_s), "frame_id": "bus"}, "coil": int(record.coil),
                "mag": [_mag_msg(record.t_s, int(b), record.mag_S[k]) for k, b in enumerate(record.boards)]}
    if isinstance(record, SpoolState):
        n = len(record.position_rad)
        return {"state": {"header": {"stamp": _stamp(record.t_s), "frame_id": "spools"},
                          "name": [f"tendon_{k}" for k in range(n)],
                          "position": [float(x) for x in record.position_rad],
                          "velocity": [float(x) for x in record.velocity_rad_s], "effort": []},
                "goal_velocity": [float(x) for x in record.goal_velocity_rad_s],
                "torque_enabled": [bool(x) for x in record.torque_enabled],
                "present_current": [float(x) for x in record.current_A]}
    if isinstance(record, GroundTruth):
        poses = [{"position": _vec(p), "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}}
                 for p, q in zip(record.backbone_W, record.body_quat_xyzw)]
        return {"bodies": {"header": {"stamp": _stamp(record.t_s), "frame_id": "world"}, "poses": poses},
                "tendon_tension": [float(x) for x in record.tendon_tension_N]}
    raise TypeError(f"recording: expected a measurement record, got {type(record).__name__}")


def _xyz(v: Any) -> list[float]:
    return [v.x, v.y, v.z]


def _board(frame_id: str) -> int:
    if not frame_id.startswith("board_") or not frame_id[len("board_"):].isdigit():
        raise RecordingError(f"recording: expected a frame_id 'board_<b>', got {frame_id!r}")
    return int(frame_id[len("board_"):])


def decode(cls: type, msg: Any) -> Record:
    """The record of class ``cls`` of one decoded ROS 2 message (inverse of :func:`encode`)."""
    if cls is AttitudeFrame:
        return AttitudeFrame(
            _seconds(msg.header.stamp),
            np.array([_seconds(m.header.stamp) for m in msg.imu]),
            np.array([[m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w] for m in msg.imu]).reshape(-1, 4),
            np.array([_xyz(m.linear_acceleration) for m in msg.imu]).reshape(-1, 3),
            np.array([_xyz(m.angular_velocity) for m in msg.imu]).reshape(-1, 3),
            np.array([_xyz(m.magnetic_field) for m in msg.mag]).reshape(-1, 3),
        )
    if cls is MagRound:
        return MagRound(_seconds(msg.header.stamp), int(msg.coil),
                        np.array([_board(m.header.frame_id) for m in msg.mag], dtype=np.int64),
                        np.array([_xyz(m.magnetic_field) for m in msg.mag]).reshape(-1, 3))
    if cls is SpoolState:
        st = msg.state
        current = msg.present_current
        return SpoolState(_seconds(st.header.stamp), np.array(st.position, dtype=float), np.array(st.velocity, dtype=float),
                          np.array(msg.goal_velocity, dtype=float), np.array(msg.torque_enabled, dtype=bool),
                          np.array(current, dtype=float) if len(current) else None)
    if cls is GroundTruth:
        poses = msg.bodies.poses
        return GroundTruth(_seconds(msg.bodies.header.stamp), np.array([_xyz(p.position) for p in poses]).reshape(-1, 3),
                           np.array([[p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w] for p in poses]).reshape(-1, 4),
                           np.array(msg.tendon_tension, dtype=float))
    raise TypeError(f"recording: expected a record class, got {cls!r}")  # pragma: no cover


# --- metadata ---------------------------------------------------------------------------------------
def metadata_crc(values: dict[str, str]) -> str:
    """The ``crc32`` of a metadata record: CRC-32 (zlib) of the UTF-8 JSON text of every other key's
    stored value, keys sorted, no spaces (``json.dumps(values, sort_keys=True, separators=(",", ":"))``),
    as 8 lowercase hex digits."""
    text = json.dumps({k: v for k, v in values.items() if k != "crc32"}, sort_keys=True, separators=(",", ":"))
    return f"{zlib.crc32(text.encode()):08x}"


def _json_default(value):
    """numpy scalars and arrays as the Python values they hold (run descriptions often carry them)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"recording: expected JSON-serializable metadata, got a {type(value).__name__}")


def _sealed(meta: dict) -> dict[str, str]:
    """A metadata record's values (each a JSON text) with their ``crc32``."""
    try:
        values = {str(k): json.dumps(v, default=_json_default, allow_nan=False) for k, v in meta.items()}
    except ValueError as err:  # NaN or inf in the description
        raise ValueError(f"recording: expected finite numbers in the metadata, got {err}") from None
    return {**values, "crc32": metadata_crc(values)}


def _partial_refusal(fd: int) -> str | None:
    """Why the ``.partial`` open at ``fd`` may not be overwritten (None: it is empty, or a recording that holds
    no record)."""
    size = os.fstat(fd).st_size
    if size == 0:
        return None
    with open(os.dup(fd), "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            return "a file that is not an MCAP recording"
        try:
            if any(item.kind == "chunk" and item.records for item in McapWalk(f, size).items()):
                return "one with records (a killed or failed run; tdcr replay reads it)"
        except BadRecord:  # pragma: no cover - the magic was read above
            pass
    return None


def _opened(values: dict[str, str], where: str) -> dict:
    """The JSON values of a sealed metadata record, checked (RecordingError if its checksum or JSON fails)."""
    if "crc32" not in values:
        raise RecordingError(f"recording: {where} has no crc32 (format 2 seals its metadata, docs/recording.md)")
    if values["crc32"] != metadata_crc(values):
        raise RecordingDamaged(f"recording: {where} fails its checksum (stored crc32 {values['crc32'][:16]!r}, computed "
                             f"{metadata_crc(values)!r}): the run's description cannot be trusted")
    try:
        return {k: json.loads(v) for k, v in values.items() if k != "crc32"}
    except json.JSONDecodeError as err:
        raise RecordingError(f"recording: {where}: expected JSON values, got {err}") from None


@functools.lru_cache(maxsize=None)
def _codec(topic: str, *, decode: bool) -> tuple[type, Any]:
    """(record class, CDR decoder or encoder) of one of our topics, from the package's own definition (built once)."""
    from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

    cls, name = _BY_TOPIC[topic]
    datatype, text = msgdef(name)
    return cls, (generate_dynamic if decode else serialize_dynamic)(datatype, text)[datatype]


def ended_by(err: BaseException, writer: "RecordingWriter | None" = None) -> str:
    """What ``RecordingWriter.close`` records of a run that ``err`` stopped ("interrupted" for Ctrl-C, else the
    error); when the writer holds records, ``err`` gets a note of where they are."""
    if writer is not None and writer.count:
        err.add_note(f"the recording so far is in {writer.path}")
    return "interrupted" if isinstance(err, KeyboardInterrupt) else f"error: {type(err).__name__}: {err}"


def partial_path(path: Path) -> Path:
    """Where a recording is written until it is closed: ``<path>.partial``."""
    return path.with_name(path.name + ".partial")


def plot_path(recording: Path) -> Path:
    """The figure beside a recording: ``run.mcap`` -> ``run.png`` (never the recording itself)."""
    png = recording.with_suffix(".png")
    if png == recording:
        raise ValueError(f"out: expected a recording path that its figure cannot overwrite (.mcap), got {recording}")
    return check_replaceable(output_file(png, "plot"), PNG_MAGIC)


# --- writing ----------------------------------------------------------------------------------------
class RecordingWriter:
    """Append records to an MCAP file; use as a context manager.

    Writes ``<path>.partial``, held with an exclusive lock (a second writer to the same path is
    refused, and so is a path whose ``.partial`` a killed run left behind: its records are kept),
    and renames it onto ``path`` when closed. Closing after an exception still finishes the
    file and records why the run ended (``tdcr_end``: "completed", "interrupted" or the error).
    While it is open in the main thread, a Ctrl-C (SIGINT, with Python's own handler in place) is held
    until the record being written is whole, then raised from :meth:`write` (or :meth:`close`) as
    KeyboardInterrupt: an interrupt inside the MCAP writer's chunk would damage the chunk and lose its
    records. A second Ctrl-C before that is raised at once.

    Parameters
    ----------
    path : output file (.mcap)
    metadata : JSON-serializable run description (robot config, scenario, seed, ...)
    chunk_size : bytes per chunk; each finished chunk reaches the file at once
    flush_every_s : also finish the chunk once this much wall time has passed since the last one (a live robot's
        recording: a kill loses at most this long); None: by size only
    """

    def __init__(self, path: str | Path, metadata: dict | None = None, *, chunk_size: int = 256 * 1024,
                 flush_every_s: float | None = None) -> None:
        if flush_every_s is not None and not (isinstance(flush_every_s, (int, float)) and flush_every_s > 0
                                              and math.isfinite(flush_every_s)):
            raise ValueError(f"recording: flush_every_s: expected a positive duration in s or None, got {flush_every_s!r}")
        self.flush_every_s = flush_every_s
        self._flushed_at = time.monotonic()
        self.path = output_file(path, "recording")
        if self.path.is_file() and not starts_with(self.path, MCAP_MAGIC):
            raise RecordingError(f"recording: expected to write a new recording or replace one, got {self.path}, an "
                                 "existing file that is not an MCAP recording (it is not replaced)")
        # before any file is made: a description that cannot be written costs nothing
        sealed = _sealed({"format_version": FORMAT_VERSION, **(metadata or {}),
                          "channels": {str(k + 1): topic for k, (topic, _) in enumerate(TOPICS.values())}})
        self.partial = partial_path(self.path)
        try:  # never through a link: what it points at is not ours
            fd = os.open(self.partial, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as err:
            raise RecordingError(f"recording: expected {self.partial} to be a file of its own to write, got "
                                 f"{'a symbolic link' if os.path.islink(self.partial) else err.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RecordingError(f"recording: expected {self.path} free to write, got another writer holding "
                                 f"{self.partial}") from None
        refusal = _partial_refusal(fd)
        if refusal:  # a run that died before it finished, or someone else's file: not ours to discard
            os.close(fd)
            raise RecordingError(f"recording: expected no unfinished recording at {self.partial}, got {refusal}: "
                                 "move or delete it first")
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)  # the check above moved the shared offset
        self._file = os.fdopen(fd, "wb")
        self.closed = False
        try:
            self._mcap = McapWriter(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                                    enable_crcs=True, enable_data_crcs=True)
            self._mcap.start(profile="ros2", library="tdcr-loop")
            self._channels: dict[type, tuple[int, Any]] = {}
            for k, (cls, (topic, name)) in enumerate(TOPICS.items()):
                datatype, text = msgdef(name)
                schema_id = self._mcap.register_schema(datatype, "ros2msg", text.encode())
                channel_id = self._mcap.register_channel(topic, "cdr", schema_id)
                if channel_id != k + 1:  # pragma: no cover - the mcap writer numbers channels from 1
                    raise RuntimeError(f"recording: expected channel id {k + 1} for {topic}, got {channel_id}")
                self._channels[cls] = (channel_id, _codec(topic, decode=False)[1])
            self._mcap.add_metadata(META_NAME, sealed)
            self._file.flush()
        except OSError as err:
            self._abandon()
            raise self._located(err) from None
        self.count = 0
        self.last_t_s: float | None = None
        self._flushed = self._file.tell()
        self._interrupted = False
        self._sigint = None     # the handler to put back, while ours holds Ctrl-C between records
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._sigint = signal.signal(signal.SIGINT, self._hold_interrupt)

    def _hold_interrupt(self, signum, frame) -> None:
        """The first Ctrl-C is held for the end of the record; a second one, before that, is not."""
        if self._interrupted:
            self._interrupted = False   # delivered now
            self._release_interrupt()
            raise KeyboardInterrupt
        self._interrupted = True

    def _release_interrupt(self) -> None:
        """Put the previous SIGINT handler back (once)."""
        if getattr(self, "_sigint", None) is not None:
            signal.signal(signal.SIGINT, self._sigint)
            self._sigint = None

    def _located(self, err: OSError) -> OSError:
        """The OS error with the file it concerns (a full disk names the recording)."""
        return err if err.filename else OSError(err.errno, err.strerror, str(self.partial))

    def _abandon(self) -> None:
        """Give up on a file that holds no records yet (nothing to keep)."""
        self._release_interrupt()
        self.closed = True
        self._file.close()
        self.partial.unlink(missing_ok=True)

    def write(self, record: Record) -> None:
        try:
            channel_id, encoder = self._channels[type(record)]
        except KeyError:
            raise TypeError(f"recording: expected a measurement record, got {type(record).__name__}") from None
        ns = _micros(record.t_s) * 1000
        try:
            self._mcap.add_message(channel_id, log_time=ns, data=encoder(encode(record)), publish_time=ns,
                                   sequence=self.count)
            self.count += 1
            self.last_t_s = record.t_s
            if self.flush_every_s is not None and time.monotonic() - self._flushed_at >= self.flush_every_s:
                self._mcap.flush()  # finish the chunk now: a kill loses at most flush_every_s
                self._flushed_at = time.monotonic()
            pos = self._file.tell()
            if pos != self._flushed:  # a chunk was finished: hand it to the OS now
                self._file.flush()
                self._flushed = pos
                self._flushed_at = time.monotonic()
        except OSError as err:
            raise self._located(err) from None
        if self._interrupted:  # Ctrl-C came while the record was written: raise it now that the record is whole
            self._interrupted = False
            raise KeyboardInterrupt

    def write_all(self, records) -> None:
        for r in records:
            self.write(r)

    def close(self, ended: str = "completed", log: dict | None = None) -> Path | None:
        """Finish the file (with its end-of-run record), fsync it and rename it onto ``path``; a run that ``ended``
        otherwise than "completed" before writing a record leaves no file (and returns None). ``log``: what the
        run kept besides its records (JSON; a robot's events and error counters), in the end-of-run record."""
        if self.closed:
            return self.path
        held, self._interrupted = self._interrupted, False
        try:
            return self._finish(ended, log)
        finally:
            self._release_interrupt()
            if held:  # a Ctrl-C that came after the last record: the file is finished, the run still stops
                raise KeyboardInterrupt

    def _finish(self, ended: str, log: dict | None = None) -> Path | None:
        if ended != "completed" and self.count == 0:  # a run that failed before recording anything
            self._abandon()  # leaves the file at path (a previous run's) as it was
            return None
        self.closed = True
        try:
            self._mcap.flush()  # the last chunk first: the end-of-run record follows every record
            self._mcap.add_metadata(END_NAME, _sealed({"records": self.count, "last_t_s": self.last_t_s,
                                                       "ended": ended, **({"log": log} if log else {})}))
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            os.replace(self.partial, self.path)
        except OSError as err:
            raise self._located(err) from None
        finally:
            self._file.close()  # releases the lock
        return self.path

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close("interrupted")
        elif issubclass(exc_type, OSError):  # the disk is full or gone: keep what reached the partial file
            self._release_interrupt()
            self.closed = True
            try:
                self._file.close()
            except OSError:
                pass
        else:
            self.close(f"error: {exc_type.__name__}: {exc}")


# --- reading ----------------------------------------------------------------------------------------
@dataclass
class ReadReport:
    """What a read found besides the records: damage by place, lost record ranges, how the run ended."""

    path: str
    finished: bool = False            # the file ends with a valid MCAP footer
    damage: list[Damage] = field(default_factory=list)
    lost: list[tuple[int, int]] = field(default_factory=list)   # [first, last] sequence numbers not returned
    records: int = 0                  # records returned
    expected_records: int | None = None   # from the end-of-run record
    ended: str | None = None          # "completed", "interrupted", "error: ..." (None: no end record read)
    log: dict = field(default_factory=dict)   # what the run kept besides its records (a robot's events, counters)
    ignored_topics: set[str] = field(default_factory=set)
    more_damage: int = 0              # damaged places found beyond the first MAX_DAMAGE
    digest: int = 0                   # CRC-32 over the CRCs of the chunks read, in order (the content read)

    def add(self, damage: Damage) -> None:
        """Note one damaged place (the first MAX_DAMAGE are kept, the rest counted)."""
        if len(self.damage) < MAX_DAMAGE:
            self.damage.append(damage)
        else:
            self.more_damage += 1

    def lose(self, first: int, last: int) -> None:
        """Note the records ``first..last`` as lost (adjacent ranges merge; the first MAX_DAMAGE kept)."""
        if self.lost and self.lost[-1][1] == first - 1:
            self.lost[-1] = (self.lost[-1][0], last)
        elif len(self.lost) < MAX_DAMAGE:
            self.lost.append((first, last))
        else:
            self.lost[-1] = (self.lost[-1][0], last)

    @property
    def corrupt(self) -> bool:
        return any(d.kind == "corrupt" for d in self.damage)

    @property
    def truncated(self) -> bool:
        return any(d.kind == "truncated" for d in self.damage)

    @property
    def complete(self) -> bool:
        """Every record the run wrote was read and checked."""
        return self.finished and not self.damage and self.ended is not None

    def describe(self) -> str:
        """One line: how the file stands and where it is damaged."""
        if self.complete:
            return f"{self.path}: complete, {self.records} records, run {self.ended}"
        parts = [str(d) for d in self.damage[:5]]
        if len(self.damage) > 5 or self.more_damage:
            parts.append(f"and {len(self.damage) - 5 + self.more_damage} more damaged places")
        if self.lost:
            n = sum(b - a + 1 for a, b in self.lost)
            parts.append(f"{n} records lost (" + ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in self.lost[:5])
                         + (", ..." if len(self.lost) > 5 else "") + ")")
        state = "corrupt" if self.corrupt else "truncated" if self.truncated else "incomplete"
        return f"{self.path}: {state}, {self.records} records read; " + "; ".join(parts)

    def as_dict(self) -> dict:
        return {"complete": self.complete, "corrupt": self.corrupt, "truncated": self.truncated,
                "records_read": self.records, "records_expected": self.expected_records, "ended": self.ended,
                "damage": [str(d) for d in self.damage], "more_damage": self.more_damage,
                "records_lost": sum(b - a + 1 for a, b in self.lost), "ignored_topics": sorted(self.ignored_topics)}


class RecordingReader:
    """Stream the records of a recording, checking everything (see the module docstring).

    Opening reads and checks the run's metadata (``metadata``); iterating yields records in file order;
    ``report`` (a :class:`ReadReport`) is complete once iteration ends. Use as a context manager.
    """

    def __init__(self, path: str | Path, *, fileobj: BinaryIO | None = None, size: int | None = None) -> None:
        """``fileobj`` (with ``size``): read this already open file, as it was when it was ``size`` bytes long,
        instead of opening ``path`` (several passes over one file read the same bytes even if the path is
        replaced or the file grows meanwhile); it is not closed."""
        try:
            self.path = require_file(path, "recording", "an MCAP file") if fileobj is None else Path(path)
        except FileNotFoundError as err:
            raise RecordingError(str(err)) from None
        self._own = fileobj is None
        self._f = open(self.path, "rb") if fileobj is None else fileobj
        try:
            self._open(os.fstat(self._f.fileno()).st_size if size is None else size)
        except BaseException:
            self.close()
            raise

    def _open(self, size: int) -> None:
        try:
            self._walk = McapWalk(self._f, size)
        except BadRecord:
            self._f.seek(0)
            raise RecordingError(f"recording: expected an MCAP file, got {self.path} starting with "
                                 f"{self._f.read(8)!r}") from None
        self.report = ReadReport(str(self.path), finished=self._walk.finished)
        self._items = self._walk.items()
        self._schemas: dict[int, SchemaRecord] = dict(self._walk.summary.schemas) if self._walk.summary else {}
        self._channels: dict[int, ChannelRecord] = dict(self._walk.summary.channels) if self._walk.summary else {}
        self._decoders: dict[int, tuple[type, Any]] = {}
        self._undefined: set[int] = set()
        self.metadata: dict = {}
        for item in self._items:
            if item.kind == "metadata" and item.metadata.name == META_NAME:
                self.metadata = _opened(item.metadata.values, f"the metadata record at byte {item.offset}")
                break
            if item.kind == "damage" and item.damage is self._walk.summary_damage:
                self.report.add(item.damage)
                continue
            if item.kind in ("damage", "chunk", "end"):
                found = str(item.damage) if item.kind == "damage" else (
                    f"a chunk at byte {item.offset}" if item.kind == "chunk" else "the end of the data")
                error = RecordingDamaged if item.kind == "damage" else RecordingError
                raise error(f"recording: {self.path}: expected the '{META_NAME}' metadata record before the first "
                            f"chunk (docs/recording.md), got {found}")
        channels = self.metadata.get("channels", {})
        self._metadata_channels = channels if isinstance(channels, dict) else {}
        version = self.metadata.get("format_version")
        if version != FORMAT_VERSION:
            hint = " (format 1 files carry no checksum over their metadata; record them again)" if version == "1" else ""
            raise RecordingError(f"recording: {self.path}: expected format_version {FORMAT_VERSION!r}, "
                                 f"got {version!r}{hint}")

    # --- schemas and channels ------------------------------------------------------------
    def _learn(self, rec: SchemaRecord | ChannelRecord) -> None:
        """A schema or channel record of a chunk (it replaces the summary's copy; decoders are rebuilt)."""
        if isinstance(rec, SchemaRecord):
            self._schemas[rec.id] = rec
            self._decoders.clear()
        else:
            self._channels[rec.id] = rec
            self._decoders.pop(rec.id, None)

    def _decoder(self, channel_id: int) -> tuple[type, Any] | None:
        """(record class, CDR decoder) of a channel of ours, None for another topic (skipped)."""
        if channel_id in self._decoders:
            return self._decoders[channel_id]
        ch = self._channels.get(channel_id)
        if ch is None:  # its channel record was in a damaged chunk and no summary holds it: the metadata's map
            topic = self._metadata_channels.get(str(channel_id))
            if topic not in _BY_TOPIC:
                return _UNKNOWN_CHANNEL
            self._decoders[channel_id] = _codec(topic, decode=True)
            return self._decoders[channel_id]
        if ch.topic not in _BY_TOPIC:
            self.report.ignored_topics.add(ch.topic)
            self._decoders[channel_id] = None
            return None
        datatype, text = msgdef(_BY_TOPIC[ch.topic][1])
        schema = self._schemas.get(ch.schema_id)
        if schema is None:
            raise RecordingError(f"recording: {self.path}: channel {ch.topic} names schema {ch.schema_id}, "
                                 "which no schema record defines")
        if ch.message_encoding != "cdr" or schema.encoding != "ros2msg":
            raise RecordingError(f"recording: {self.path}: channel {ch.topic}: expected message encoding 'cdr' "
                                 f"and schema encoding 'ros2msg', got {ch.message_encoding!r} and {schema.encoding!r}")
        if schema.name != datatype:
            raise RecordingError(f"recording: {self.path}: channel {ch.topic}: expected schema {datatype!r}, "
                                 f"got {schema.name!r}")
        if schema.data != text.encode():
            raise RecordingError(f"recording: {self.path}: schema {datatype!r}: expected the definition of "
                                 "docs/recording.md, got a different one (fields, types or order differ)")
        self._decoders[channel_id] = _codec(ch.topic, decode=True)
        return self._decoders[channel_id]

    def _record(self, msg: MessageRecord) -> Record | None:
        found = self._decoder(msg.channel_id)
        if found is None or found is _UNKNOWN_CHANNEL:
            return found
        cls, decoder = found
        try:
            return decode(cls, decoder(msg.data))
        except RecordingError:
            raise
        except Exception as err:  # a checked chunk whose message does not fit its definition: the writer's fault
            raise RecordingError(f"recording: {self.path}: message {msg.sequence} on {TOPICS[cls][0]} does not "
                                 f"decode with its definition ({type(err).__name__}: {err})") from None

    # --- iteration -------------------------------------------------------------------------
    def indexed(self) -> Iterator[tuple[int, Record]]:
        """(sequence number, record) of every record that passed its checks, in file order."""
        rep = self.report
        expected = 0
        damaged_since_last = bool(rep.damage)
        for item in self._items:
            if item.kind == "damage":
                rep.add(item.damage)
                damaged_since_last = True
            elif item.kind == "metadata" and item.metadata.name == END_NAME:
                self._end_record(item)
            elif item.kind == "chunk":
                rep.digest = zlib.crc32(item.crc.to_bytes(4, "little"), rep.digest)
                repeats = 0
                for rec in item.records:
                    if not isinstance(rec, MessageRecord):
                        self._learn(rec)
                        continue
                    if rec.sequence < expected:
                        repeats += 1
                        continue
                    if rec.sequence > expected:
                        rep.lose(expected, rec.sequence - 1)
                        if not damaged_since_last:
                            rep.add(Damage(item.offset, "corrupt", f"records {expected}-{rec.sequence - 1} are "
                                           "missing before this chunk"))
                    damaged_since_last = False
                    expected = rec.sequence + 1
                    record = self._record(rec)
                    if record is _UNKNOWN_CHANNEL:
                        rep.lose(rec.sequence, rec.sequence)
                        if rec.channel_id not in self._undefined:
                            self._undefined.add(rec.channel_id)
                            rep.add(Damage(item.offset, "corrupt", f"messages on channel {rec.channel_id}, whose "
                                           "channel record was lost with a damaged chunk"))
                    elif record is not None:
                        rep.records += 1
                        yield rec.sequence, record
                if repeats:
                    rep.add(Damage(item.offset, "corrupt", f"{repeats} messages of this chunk repeat earlier sequence "
                                   f"numbers (expected {expected} or later); they were not returned"))
        if rep.expected_records is not None and expected != rep.expected_records:
            if expected < rep.expected_records:
                rep.lose(expected, rep.expected_records - 1)
            rep.add(Damage(self._walk.data_end, "corrupt", f"the end-of-run record counts {rep.expected_records} "
                           f"records, the file holds {expected}"))
        if rep.ended is None and not rep.damage:
            kind = "corrupt" if rep.finished else "truncated"
            rep.add(Damage(self._walk.data_end, kind, "the file ends without its end-of-run record"
                           + ("" if rep.finished else " (a killed run)")))

    def _end_record(self, item) -> None:
        """The end-of-run record: its count and how the run ended, each checked."""
        rep = self.report
        try:
            end = _opened(item.metadata.values, f"the end-of-run record at byte {item.offset}")
            count, ended = end.get("records"), end.get("ended")
            if isinstance(count, bool) or not isinstance(count, int) or count < 0 or not isinstance(ended, str):
                raise RecordingError(f"expected a count >= 0 and a reason, got records {count!r} and ended {ended!r}")
            if rep.expected_records is not None:
                raise RecordingError("a second end-of-run record")
            rep.expected_records, rep.ended = count, ended
            rep.log = end.get("log") if isinstance(end.get("log"), dict) else {}
        except RecordingError as err:
            rep.add(Damage(item.offset, "corrupt", f"end-of-run record: {err}"))

    def __iter__(self) -> Iterator[Record]:
        return (r for _, r in self.indexed())

    def close(self) -> None:
        if self._own:
            self._f.close()

    def __enter__(self) -> "RecordingReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Recording:
    """What :func:`read_recording` found: metadata, records in file order, and the read report."""

    metadata: dict = field(default_factory=dict)
    records: list = field(default_factory=list)
    report: ReadReport | None = None

    @property
    def complete(self) -> bool:
        return self.report is not None and self.report.complete

    def of_type(self, cls: type) -> list:
        return [r for r in self.records if isinstance(r, cls)]


def read_recording(path: str | Path) -> Recording:
    """Read a whole recording into memory (see :class:`RecordingReader`; ``report`` says what was found)."""
    with RecordingReader(path) as reader:
        records = list(reader)
        return Recording(reader.metadata, records, reader.report)
