"""Where the motion-capture markers sit on the robot: the marker-to-segment map (docs/mocap.md).

A map names, for the base and for each segment i = 1..N, the Motive markers
fixed to it and each marker's position in that body's frame. Body i's frame
is the ground truth's (docs/recording.md): body i turns about p_{i-1}, its axis
is the frame's -z; a segment marker's position is given relative to the
segment's distal pivot p_i (the point that is scored), the base markers'
relative to the base pivot p_0. The map is a fact of the robot as built, like
the coil's trace, so the simulated reference (``plants/sim/mocap.py``) and the
importer (``experiments/motive.py``) read the same one.

File: TOML, a ``[base]`` table and one ``[[segment]]`` table per segment::

    up_axis = "y"                                   # the export's up axis: "y" (Motive's default) or "z"
    [base]
    markers = ["base_1", "base_2", "base_3"]
    positions_m = [[0.04, 0.0, 0.02], ...]           # in the base frame, relative to p_0
    [[segment]]
    index = 1
    markers = ["s1_1"]
    positions_m = [[0.0, -0.031, 0.004]]             # in body 1's frame, relative to p_1
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdcr.plants.files import require_file, write_text_atomically
from tdcr.plants.robot import RobotConfig

UP_AXES = ("y", "z")
# a 12.7 mm marker's centre stands 6.4 mm off the surface it is stuck on
MARKER_RADIUS_M = 0.0064


@dataclass(frozen=True)
class BodyMarkers:
    """The markers on one body: names and positions (n_markers, 3) in the body's frame, m."""

    names: tuple[str, ...]
    positions_m: np.ndarray


@dataclass(frozen=True)
class MarkerMap:
    """The markers of the base (``base``) and of segments 1..N (``segments[i - 1]``), and the export's up axis."""

    base: BodyMarkers
    segments: tuple[BodyMarkers, ...]
    up_axis: str = "y"

    def __post_init__(self) -> None:
        if self.up_axis not in UP_AXES:
            raise ValueError(f"marker map: expected up_axis one of {', '.join(UP_AXES)}, got {self.up_axis!r}")
        if len(self.base.names) < 3:
            raise ValueError(f"marker map: expected at least 3 base markers (they fix the base pivot and the world), "
                             f"got {len(self.base.names)}")
        if not self.segments:
            raise ValueError("marker map: expected at least one segment, got none")
        seen: set[str] = set()
        for what, body in [("base", self.base)] + [(f"segment {i + 1}", s) for i, s in enumerate(self.segments)]:
            p = np.asarray(body.positions_m, dtype=float)
            if not body.names:
                raise ValueError(f"marker map: expected at least one marker on {what}, got none")
            if p.shape != (len(body.names), 3) or not np.all(np.isfinite(p)):
                raise ValueError(f"marker map: expected {len(body.names)} finite positions (x, y, z) for {what}'s "
                                 f"markers, got an array of shape {p.shape}")
            if np.any(np.abs(p) > 1.0):
                raise ValueError(f"marker map: expected marker positions in metres within 1 m of their pivot, got "
                                 f"{np.max(np.abs(p)):.3g} on {what} (millimetres?)")
            for name in body.names:
                if not isinstance(name, str) or not name:
                    raise ValueError(f"marker map: expected marker names as non-empty strings, got {name!r} on {what}")
                if name in seen:
                    raise ValueError(f"marker map: expected each marker on one body, got {name!r} twice")
                seen.add(name)

    @property
    def n_segments(self) -> int:
        return len(self.segments)

    def markers_per_segment(self) -> tuple[int, ...]:
        return tuple(len(s.names) for s in self.segments)

    def to_toml(self) -> str:
        def body(b: BodyMarkers) -> list[str]:
            names = ", ".join(f'"{n}"' for n in b.names)
            pos = ", ".join("[" + ", ".join(f"{float(v):.6g}" for v in row) + "]" for row in b.positions_m)
            return [f"markers = [{names}]", f"positions_m = [{pos}]"]

        lines = ["# marker-to-segment map (docs/mocap.md)", f'up_axis = "{self.up_axis}"', "", "[base]", *body(self.base)]
        for i, s in enumerate(self.segments):
            lines += ["", "[[segment]]", f"index = {i + 1}", *body(s)]
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> Path:
        return write_text_atomically(path, self.to_toml())

    @classmethod
    def load(cls, path: str | Path) -> "MarkerMap":
        path = require_file(path, "marker map", "a TOML marker map (docs/mocap.md)")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"marker map {path}: expected valid UTF-8 TOML, got: {err}") from None
        try:
            return cls.from_mapping(data)
        except (ValueError, TypeError, KeyError) as err:
            raise ValueError(f"marker map {path}: {err}") from None

    @classmethod
    def from_mapping(cls, data: dict) -> "MarkerMap":
        def body(d, what: str, keys: set) -> BodyMarkers:
            if not isinstance(d, dict) or "markers" not in d or "positions_m" not in d:
                raise ValueError(f"expected {what} with 'markers' and 'positions_m', got {d!r}"[:200])
            unknown = set(d) - keys
            if unknown:
                raise ValueError(f"expected {what} to hold only {', '.join(sorted(keys))}, got also "
                                 f"{', '.join(sorted(unknown))}")
            if not isinstance(d["markers"], list) or not all(isinstance(n, str) for n in d["markers"]):
                raise ValueError(f"expected {what}'s markers as a list of names, got {d['markers']!r}"[:200])
            try:
                pos = np.array(d["positions_m"], dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"expected {what}'s positions_m as a list of [x, y, z] in metres, got "
                                 f"{d['positions_m']!r}"[:200]) from None
            return BodyMarkers(tuple(d["markers"]), pos.reshape(-1, 3) if pos.size else pos.reshape(0, 3))

        unknown = set(data) - {"up_axis", "base", "segment"}
        if unknown:
            raise ValueError(f"expected the keys up_axis, base and segment, got also {', '.join(sorted(unknown))}")
        if "base" not in data:
            raise ValueError("expected a [base] table, got none")
        segs = data.get("segment", [])
        if not isinstance(segs, list):
            raise ValueError("expected [[segment]] tables, got a single value")
        indices = [s.get("index") if isinstance(s, dict) else None for s in segs]
        if indices != list(range(1, len(segs) + 1)):
            raise ValueError(f"expected segments indexed 1..{len(segs)} in order, got indices {indices}")
        return cls(body(data["base"], "the base", {"markers", "positions_m"}),
                   tuple(body(s, f"segment {i + 1}", {"index", "markers", "positions_m"}) for i, s in enumerate(segs)),
                   str(data.get("up_axis", "y")))

    def check_robot(self, n_modules: int) -> None:
        if self.n_segments != n_modules:
            raise ValueError(f"marker map: expected {n_modules} segments, as the robot has, got {self.n_segments}")


def robot_marker_map(config: RobotConfig, markers_per_segment: int) -> MarkerMap:
    """The markers as they are stuck on this robot's disks: one per segment (planar trials, facing the cameras
    along -y) or three at 120 deg (3D trials), each on the disk's rim just above the distal pivot; three base
    markers on the base plate 40 mm out and 20 mm above p_0."""
    if markers_per_segment not in (1, 3):
        raise ValueError(f"marker map: expected 1 or 3 markers per segment, got {markers_per_segment!r}")
    r = config.disk_diameter_m / 2 + MARKER_RADIUS_M
    z = 0.004
    if markers_per_segment == 1:
        ring = np.array([[0.0, -r, z]])
    else:
        a = np.radians([90.0, 210.0, 330.0])
        ring = np.column_stack([r * np.cos(a), r * np.sin(a), np.full(3, z)])
    b = np.radians([0.0, 120.0, 240.0])
    base = BodyMarkers(("base_1", "base_2", "base_3"),
                       np.column_stack([0.04 * np.cos(b), 0.04 * np.sin(b), np.full(3, 0.02)]))
    segs = tuple(BodyMarkers(tuple(f"s{i}_{k + 1}" for k in range(markers_per_segment)), ring.copy())
                 for i in range(1, config.n_modules + 1))
    return MarkerMap(base, segs, "y")


@dataclass(frozen=True)
class MarkerTake:
    """A motion-capture take as Motive exports it: frame times (T,) from the take's start, s; marker names (M,);
    positions (T, M, 3) in Motive's world frame (``up_axis`` up), m, NaN where a marker was not seen."""

    t_s: np.ndarray
    names: tuple[str, ...]
    positions_m: np.ndarray
    rate_hz: float
    up_axis: str = "y"
    take_name: str = "take"

    def __post_init__(self) -> None:
        T, M = len(self.t_s), len(self.names)
        if self.positions_m.shape != (T, M, 3):
            raise ValueError(f"marker take: expected positions of shape ({T}, {M}, 3), got {self.positions_m.shape}")
        if self.up_axis not in UP_AXES:
            raise ValueError(f"marker take: expected up_axis one of {', '.join(UP_AXES)}, got {self.up_axis!r}")
        if len(set(self.names)) != M:
            raise ValueError("marker take: expected unique marker names, got a name twice")

    def column(self, name: str) -> np.ndarray:
        """(T, 3) one marker's positions."""
        return self.positions_m[:, self.names.index(name)]


def up_to_world(p_up: np.ndarray, up_axis: str) -> np.ndarray:
    """Points in a right-handed frame with ``up_axis`` up, as points in a z-up frame: Motive's y-up (x, y, z)
    becomes (x, -z, y), a proper rotation."""
    p = np.asarray(p_up, dtype=float)
    if up_axis == "z":
        return p.copy()
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def world_to_up(p_W: np.ndarray, up_axis: str) -> np.ndarray:
    """The inverse of :func:`up_to_world`."""
    p = np.asarray(p_W, dtype=float)
    if up_axis == "z":
        return p.copy()
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)
