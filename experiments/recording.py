"""Recordings: one MCAP file per run, written incrementally, read back losslessly.

Channels, schemas and metadata are documented in ``docs/recording.md``.
Stamps are whole microseconds of the master clock, so seconds survive the
round trip bit for bit. The writer writes each finished chunk straight to the
file, so a run killed midway leaves a file that :func:`read_records` reads up
to its last complete chunk.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer

from tdcr.experiments.ros2_schemas import msgdef
from tdcr.plants.files import require_file
from tdcr.plants.measurements import AttitudeFrame, GroundTruth, MagRound, Record, SpoolState

FORMAT_VERSION = "1"
TOPICS = {
    AttitudeFrame: ("/tdcr/attitude", "tdcr_msgs/AttitudeFrame"),
    MagRound: ("/tdcr/mag_round", "tdcr_msgs/MagRound"),
    SpoolState: ("/tdcr/spools", "tdcr_msgs/SpoolState"),
    GroundTruth: ("/tdcr/truth", "tdcr_msgs/GroundTruth"),
}
_ZERO9 = [0.0] * 9
_UNKNOWN9 = [-1.0] + [0.0] * 8  # ROS convention: covariance[0] = -1 means "not provided"


class RecordingError(ValueError):
    """A file that is not a readable tdcr recording."""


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
    if not frame_id.startswith("board_"):
        raise RecordingError(f"recording: expected a frame_id 'board_<b>', got {frame_id!r}")
    return int(frame_id[len("board_"):])


def decode(schema_name: str, msg: Any) -> Record:
    """The record of one decoded ROS 2 message (inverse of :func:`encode`)."""
    if schema_name.endswith("AttitudeFrame"):
        return AttitudeFrame(
            _seconds(msg.header.stamp),
            np.array([_seconds(m.header.stamp) for m in msg.imu]),
            np.array([[m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w] for m in msg.imu]),
            np.array([_xyz(m.linear_acceleration) for m in msg.imu]).reshape(-1, 3),
            np.array([_xyz(m.angular_velocity) for m in msg.imu]).reshape(-1, 3),
            np.array([_xyz(m.magnetic_field) for m in msg.mag]).reshape(-1, 3),
        )
    if schema_name.endswith("MagRound"):
        return MagRound(_seconds(msg.header.stamp), int(msg.coil),
                        np.array([_board(m.header.frame_id) for m in msg.mag], dtype=np.int64),
                        np.array([_xyz(m.magnetic_field) for m in msg.mag]).reshape(-1, 3))
    if schema_name.endswith("SpoolState"):
        st = msg.state
        current = getattr(msg, "present_current", None)
        return SpoolState(_seconds(st.header.stamp), np.array(st.position, dtype=float), np.array(st.velocity, dtype=float),
                          np.array(msg.goal_velocity, dtype=float), np.array(msg.torque_enabled, dtype=bool),
                          np.array(current, dtype=float) if current is not None and len(current) else None)
    if schema_name.endswith("GroundTruth"):
        poses = msg.bodies.poses
        return GroundTruth(_seconds(msg.bodies.header.stamp), np.array([_xyz(p.position) for p in poses]).reshape(-1, 3),
                           np.array([[p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w] for p in poses]).reshape(-1, 4),
                           np.array(msg.tendon_tension, dtype=float))
    raise RecordingError(f"recording: unknown schema {schema_name!r}")


class RecordingWriter:
    """Append records to an MCAP file; use as a context manager.

    Parameters
    ----------
    path : output file
    metadata : JSON-serializable run description (robot config, scenario, seed, ...)
    chunk_size : bytes per chunk; each finished chunk reaches the file at once
    """

    def __init__(self, path: str | Path, metadata: dict | None = None, *, chunk_size: int = 256 * 1024) -> None:
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size)
        self._schemas = {}
        for cls, (topic, name) in TOPICS.items():
            datatype, text = msgdef(name)
            self._schemas[cls] = (topic, self._writer.register_msgdef(datatype, text))
        meta = {"format_version": FORMAT_VERSION, **(metadata or {})}
        self._writer._writer.add_metadata("tdcr", {k: json.dumps(v) for k, v in meta.items()})
        self.count = 0
        self._file.flush()
        self._flushed = self._file.tell()

    def write(self, record: Record) -> None:
        try:
            topic, schema = self._schemas[type(record)]
        except KeyError:
            raise TypeError(f"recording: expected a measurement record, got {type(record).__name__}") from None
        ns = _micros(record.t_s) * 1000
        self._writer.write_message(topic, schema, encode(record), log_time=ns, publish_time=ns, sequence=self.count)
        self.count += 1
        pos = self._file.tell()
        if pos != self._flushed:  # a chunk was finished: hand it to the OS now
            self._file.flush()
            self._flushed = pos

    def write_all(self, records) -> None:
        for r in records:
            self.write(r)

    def close(self) -> None:
        if self._file.closed:
            return
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Recording:
    """What :func:`read_recording` found: metadata, records in file order, and completeness."""

    metadata: dict = field(default_factory=dict)
    records: list = field(default_factory=list)
    complete: bool = True

    def of_type(self, cls: type) -> list:
        return [r for r in self.records if isinstance(r, cls)]


def iter_records(path: str | Path, meta_out: dict | None = None, status: dict | None = None) -> Iterator[Record]:
    """Records of a recording in file order, tolerating a truncated tail.

    A file cut mid-chunk (a killed run) yields every record of its complete
    chunks and sets ``status["complete"] = False``.
    """
    try:
        path = require_file(path, "recording", "an MCAP file")
    except FileNotFoundError as err:
        raise RecordingError(str(err)) from None
    factory = DecoderFactory()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, Any] = {}
    complete = False
    with open(path, "rb") as f:
        head = f.read(8)
        if head[:5] != b"\x89MCAP":
            raise RecordingError(f"recording: expected an MCAP file, got {path} starting with {head!r}")
        f.seek(0)
        reader = StreamReader(f, validate_crcs=True)
        it = iter(reader.records)
        while True:
            try:
                rec = next(it)
            except StopIteration:
                break
            except Exception:  # truncated or corrupt tail: keep what was read
                break
            if isinstance(rec, Footer):
                complete = True
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Metadata) and meta_out is not None and rec.name == "tdcr":
                meta_out.update({k: json.loads(v) for k, v in rec.metadata.items()})
            elif isinstance(rec, Message):
                ch = channels[rec.channel_id]
                sch = schemas[ch.schema_id]
                dec = decoders.get(sch.id)
                if dec is None:
                    dec = decoders[sch.id] = factory.decoder_for(ch.message_encoding, sch)
                yield decode(sch.name, dec(rec.data))
    if status is not None:
        status["complete"] = complete


def read_recording(path: str | Path) -> Recording:
    """Read a whole recording (see :func:`iter_records`)."""
    meta: dict = {}
    status: dict = {}
    records = list(iter_records(path, meta, status))
    return Recording(meta, records, status.get("complete", True))
