"""OptiTrack Motive CSV takes: read, write, and reconstruct the robot's ground truth from the markers.

Format (docs/mocap.md): Motive's CSV export with its header (format version 1.2x): a row of key, value
pairs (Format Version, Take Name, Capture Frame Rate, Export Frame Rate, Rotation Type, Length Units, ...),
a blank row, then the Type, Name and ID rows, a row of kinds (Position, Rotation, ...), and the
``Frame, Time (Seconds), X, Y, Z, ...`` row; then one row per frame, an occluded marker's cells blank.
Only the physical ``Marker`` columns are read: a ``Rigid Body Marker`` column holds where Motive expects
the marker, its last known position while it is occluded, so using it would hide an occlusion.

Reconstruction (:func:`reconstruct`), per frame, from the base to the tip, in the marker map's bodies
(``plants/mocap.py``):

* the base markers fix p_0 and the heading of the base frame (one rigid fit over the take: the base does
  not move); with Motive's up axis they make the truth's world frame (origin p_0, z up, the base level);
* a segment with three or more markers seen: a rigid fit of its markers (its pose, then p_i);
* two seen: the rotation about the line through them is the one that points the segment's axis from
  p_{i-1} to p_i (the missing rotation inferred from the chain's pitch, as the paper did);
* one seen: the segment turns from its parent without twist, its marker at link length from p_{i-1};
* none seen: an interior segment is reconstructed from its neighbours (p_i at link length from both,
  nearest the parent's straight continuation); a frame whose tip segment is lost is dropped.
"""

from __future__ import annotations

import csv
import io
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.estimation.estimate import Estimate
from tdcr.plants.files import require_file, write_text_atomically
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.mocap import MarkerMap, MarkerTake, up_to_world

LENGTH_UNITS_M = {"meters": 1.0, "centimeters": 0.01, "millimeters": 0.001}
FORMAT_VERSION = "1.23"
FILL_ITERATIONS = 300  # the rebuilt pivots and the poses above them, solved in turn until they agree (1e-7 m)
#: a frame is kept only if every link has its length L to within this (markers placed by hand err by ~1 mm
#: each, a joint compresses by < 1 mm under load): a pose solved wrongly breaks a link by centimetres
MAX_LINK_ERROR_M = 0.006
#: the base markers must fit the map's base layout to within this RMS, and stand level to within this tilt
MAX_BASE_RMS_MM = 5.0
MAX_BASE_TILT_DEG = 20.0


# --- the CSV ------------------------------------------------------------------------------------------------
def write_motive_csv(path: str | Path, take: MarkerTake, *, start_time: str = "2026-01-01 12.00.00.000 PM") -> Path:
    """Write ``take`` as Motive exports it (metres, markers only, blank cells where a marker was not seen)."""
    T = len(take.t_s)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\r\n")
    rate = f"{take.rate_hz:.6f}"
    w.writerow(["Format Version", FORMAT_VERSION, "Take Name", take.take_name, "Take Notes", "",
                "Capture Frame Rate", rate, "Export Frame Rate", rate, "Capture Start Time", start_time,
                "Total Frames in Take", T, "Total Exported Frames", T, "Rotation Type", "Quaternion",
                "Length Units", "Meters", "Coordinate Space", "Global"])
    w.writerow([])
    cols = [(n, a) for n in take.names for a in "XYZ"]
    w.writerow(["", "Type"] + ["Marker"] * len(cols))
    w.writerow(["", "Name"] + [n for n, _ in cols])
    w.writerow(["", "ID"] + [f"{1 + take.names.index(n)}" for n, _ in cols])
    w.writerow(["", ""] + ["Position"] * len(cols))
    w.writerow(["Frame", "Time (Seconds)"] + [a for _, a in cols])
    flat = take.positions_m.reshape(T, -1)
    for k in range(T):
        w.writerow([k, f"{take.t_s[k]:.6f}"] + ["" if not np.isfinite(v) else f"{v:.6f}" for v in flat[k]])
    return write_text_atomically(path, out.getvalue())


@dataclass
class CsvReport:
    """What the reader met: the header's fields, columns it skipped by type, rows it could not read."""

    header: dict = field(default_factory=dict)
    skipped_columns: dict = field(default_factory=dict)
    rows_malformed: int = 0
    first_malformed_row: int | None = None
    incomplete_markers: list = field(default_factory=list)   # markers without all of X, Y and Z (not read)


def read_motive_csv(path: str | Path, up_axis: str = "y") -> tuple[MarkerTake, CsvReport]:
    """The physical markers of a Motive CSV export, in metres, as a :class:`MarkerTake` (``up_axis``: the
    export's axis convention, which the file does not state; the marker map's)."""
    path = require_file(path, "motive", "a Motive CSV export")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as err:
        raise ValueError(f"motive: expected a UTF-8 CSV export, got bytes that are not text in {path} "
                         f"({err.reason} at byte {err.start})") from None
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as err:
        raise ValueError(f"motive: expected a CSV export, got a file the CSV reader refuses in {path}: {err}") from None
    report = CsvReport()
    if not rows or len(rows[0]) < 2 or rows[0][0].strip() != "Format Version":
        raise ValueError(f"motive: expected a CSV export with its header (first cell 'Format Version'), got "
                         f"{(rows[0][:2] if rows else 'an empty file')!r} in {path}; export with 'Header information' on")
    head = rows[0]
    report.header = {head[i].strip(): head[i + 1].strip() for i in range(0, len(head) - 1, 2) if head[i].strip()}
    labels = {}
    frame_row = None
    for r, row in enumerate(rows[1:12], start=1):
        if len(row) > 1 and row[1].strip() in ("Type", "Name", "ID"):
            labels[row[1].strip()] = row
        elif row and row[0].strip() == "Frame":
            frame_row = r
            break
    if frame_row is None or "Type" not in labels or "Name" not in labels:
        raise ValueError(f"motive: expected the Type, Name and 'Frame, Time (Seconds), ...' header rows in {path}, "
                         f"got {'no Frame row' if frame_row is None else 'no Type or Name row'}")
    kinds = rows[frame_row - 1]
    axes = rows[frame_row]
    units = report.header.get("Length Units")
    if units is None:
        warnings.warn(f"motive: {path} does not state its Length Units; read as metres", stacklevel=2)
        scale = 1.0
    elif units.lower() not in LENGTH_UNITS_M:
        raise ValueError(f"motive: expected Length Units among {', '.join(k.title() for k in LENGTH_UNITS_M)}, "
                         f"got {units!r} in {path}")
    else:
        scale = LENGTH_UNITS_M[units.lower()]
    width = len(axes)
    columns: dict[str, dict[str, int]] = {}
    for c in range(2, width):
        kind = labels["Type"][c].strip() if c < len(labels["Type"]) else ""
        name = labels["Name"][c].strip() if c < len(labels["Name"]) else ""
        what = kinds[c].strip() if c < len(kinds) else ""
        if kind != "Marker" or what != "Position":
            key = kind or "(untyped)"
            report.skipped_columns[key] = report.skipped_columns.get(key, 0) + 1
            continue
        axis = axes[c].strip() if c < len(axes) else ""
        if axis in columns.get(name, {}):
            raise ValueError(f"motive: expected each marker name once, got {name!r} twice (its {axis} column again, "
                             f"column {c + 1}) in {path}: rename the markers in Motive before exporting")
        columns.setdefault(name, {})[axis] = c
    incomplete = sorted(n for n, ax in columns.items() if not set(ax) >= {"X", "Y", "Z"})
    report.incomplete_markers = incomplete
    names = tuple(n for n, ax in columns.items() if set(ax) >= {"X", "Y", "Z"})
    if not names:
        raise ValueError(f"motive: expected physical Marker columns (X, Y, Z positions) in {path}, got none "
                         f"(columns by type: {report.skipped_columns}"
                         f"{'; without all of X, Y, Z: ' + ', '.join(incomplete) if incomplete else ''}); "
                         "export with 'Markers' on")
    index = np.array([[columns[n][a] for a in "XYZ"] for n in names])
    t, P = [], []
    for r, row in enumerate(rows[frame_row + 1:], start=frame_row + 2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            if len(row) != width:
                raise ValueError
            tk = float(row[1])
            vals = np.array([float(row[c]) if row[c].strip() else np.nan for c in index.ravel()]).reshape(-1, 3)
            if not np.isfinite(tk) or np.any(np.isinf(vals)):
                raise ValueError
        except (ValueError, IndexError):
            report.rows_malformed += 1
            report.first_malformed_row = report.first_malformed_row or r
            continue
        t.append(tk)
        P.append(vals * scale)
    if len(t) < 2:
        raise ValueError(f"motive: expected at least 2 frames in {path}, got {len(t)} "
                         f"({report.rows_malformed} rows malformed)")
    t_s = np.array(t)
    if not np.all(np.diff(t_s) > 0):
        k = int(np.argmax(np.diff(t_s) <= 0))
        raise ValueError(f"motive: expected frame times increasing, got {t_s[k + 1]} s after {t_s[k]} s in {path}")
    try:
        rate = float(report.header.get("Export Frame Rate", "nan"))
    except ValueError:
        rate = float("nan")
    spacing = np.diff(t_s)
    from_times = float(1.0 / np.median(spacing))
    agrees = np.isfinite(rate) and rate > 0 and min(abs(rate * np.median(spacing) - 1.0), abs(rate * np.min(spacing) - 1.0)) < 0.01
    if not agrees:
        rate = from_times    # the frames' own spacing, where the header says nothing or something else
    take = MarkerTake(t_s, names, np.array(P), rate, up_axis, report.header.get("Take Name", path.stem))
    return take, report


# --- reconstruction -----------------------------------------------------------------------------------------
def _rigid_fit(local: np.ndarray, seen: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted rigid fits, batched: rotations (F, 3, 3) and translations (F, 3) with seen ~ R local + t, over the
    visible markers of each frame (local (M, 3), seen (F, M, 3), visible (F, M) with >= 3 true per frame)."""
    w = visible.astype(float)[..., None]
    seen = np.where(visible[..., None], seen, 0.0)
    n = w.sum(axis=1)
    c_loc = (w * local[None]).sum(axis=1) / n
    c_seen = (w * seen).sum(axis=1) / n
    H = np.einsum("fmi,fmj->fij", w * (local[None] - c_loc[:, None]), seen - c_seen[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("fji,fkj->fik", Vt, U)))
    D = np.zeros_like(H)
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("fji,fjk,flk->fil", Vt, D, U)
    return R, c_seen - np.einsum("fij,fj->fi", R, c_loc)


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F, 3, 3) the least rotations taking unit vectors a (F, 3) onto b (F, 3)."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.arctan2(s, np.sum(a * b, axis=1, keepdims=True))
    rotvec = np.where(s > 1e-12, axis / np.maximum(s, 1e-12) * angle, 0.0)
    return Rotation.from_rotvec(rotvec).as_matrix()


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


DOWN = np.array([0.0, 0.0, -1.0])


@dataclass
class Reconstruction:
    """How the reference was made: frames, frames dropped (tip lost, or a rebuild that broke the links' lengths),
    segment poses by markers seen."""

    frames: int
    dropped_frames: int
    reconstructed_frames: int        # frames in which an interior segment had to be reconstructed
    segments_by_markers_seen: dict   # {3: count, 2: ..., 1: ..., 0: ...} over kept frames and segments
    base_fit_rms_mm: float
    rebuild_failed: int = 0          # of the dropped frames, those whose chain broke its links' lengths

    @property
    def reconstructed_share(self) -> float:
        kept = self.frames - self.dropped_frames
        return self.reconstructed_frames / kept if kept else 0.0

    def as_dict(self) -> dict:
        return {"frames": self.frames, "dropped_frames": self.dropped_frames,
                "reconstructed_frames": self.reconstructed_frames,
                "reconstructed_share": round(self.reconstructed_share, 4), "rebuild_failed": self.rebuild_failed,
                "segments_by_markers_seen": {str(k): v for k, v in self.segments_by_markers_seen.items()},
                "base_fit_rms_mm": round(self.base_fit_rms_mm, 3)}


def reconstruct(take: MarkerTake, marker_map: MarkerMap, pivot_spacing_m: float, *,
                start_s: float = 0.0) -> tuple[list[GroundTruth], Reconstruction]:
    """The robot's ground truth from a take (module docstring), stamped ``start_s`` + the take's time (the robot
    time of the take's first frame, from the user's sync; scoring then fits the residual offset). The list is
    empty when no frame could be kept (the tip never seen): the caller says what that means for it."""
    missing = [n for b in (marker_map.base, *marker_map.segments) for n in b.names if n not in take.names]
    if missing:  # (a marker exported without all of X, Y and Z is not in the take)
        raise ValueError(f"motive: expected every marker of the map in the take, got none of "
                         f"{', '.join(missing[:6])}{' ...' if len(missing) > 6 else ''} (take has "
                         f"{', '.join(take.names[:6])}{' ...' if len(take.names) > 6 else ''})")
    if not (np.isfinite(pivot_spacing_m) and pivot_spacing_m > 0):
        raise ValueError(f"motive: expected a pivot spacing > 0 m, got {pivot_spacing_m!r}")
    L = float(pivot_spacing_m)
    X = up_to_world(take.positions_m, marker_map.up_axis)
    T, N = len(take.t_s), marker_map.n_segments

    # the base: one rigid pose over the take
    cols = [take.names.index(n) for n in marker_map.base.names]
    base_seen = X[:, cols]
    full = np.all(np.isfinite(base_seen), axis=(1, 2))
    if not np.any(full):
        raise ValueError(f"motive: expected the base markers {', '.join(marker_map.base.names)} seen together in at "
                         f"least one frame, got none")
    Rb, tb = _rigid_fit(marker_map.base.positions_m, base_seen[full], np.ones((int(full.sum()), len(cols)), bool))
    R_fit = Rotation.from_matrix(Rb).mean()
    p0 = np.median(tb, axis=0)
    model = R_fit.apply(marker_map.base.positions_m) + p0
    base_rms = float(1e3 * np.sqrt(np.mean(np.sum((base_seen[full] - model[None]) ** 2, axis=2))))
    if base_rms > MAX_BASE_RMS_MM:
        raise ValueError(f"motive: expected the base markers where the map puts them (rigid-fit RMS <= "
                         f"{MAX_BASE_RMS_MM:g} mm), got {base_rms:.1f} mm: the take's length unit or the map's base "
                         "positions are wrong")
    tilt = float(np.degrees(np.arccos(np.clip(R_fit.apply([0.0, 0.0, 1.0])[2], -1.0, 1.0))))
    if tilt > MAX_BASE_TILT_DEG:
        raise ValueError(f"motive: expected the base level in the export's up axis {marker_map.up_axis!r} (its "
                         f"markers' fit tilted <= {MAX_BASE_TILT_DEG:g} deg), got {tilt:.0f} deg: is the map's "
                         "up_axis the export's (Motive's default is \"y\")?")
    # up is Motive's (its ground plane's), not the fit's: a millimetre of marker placement on the base tilts the
    # fit by a degree, which the chain's length turns into millimetres at the tip; the base hangs level
    x_axis = R_fit.apply([1.0, 0.0, 0.0])
    R_base = Rotation.from_euler("z", np.arctan2(x_axis[1], x_axis[0]))
    # every marker in the truth's world: origin p_0, the base's axes
    X = R_base.inv().apply((X - p0).reshape(-1, 3)).reshape(X.shape)

    P = np.full((T, N + 1, 3), np.nan)
    R = np.full((T, N + 1, 3, 3), np.nan)
    P[:, 0] = 0.0
    R[:, 0] = np.eye(3)
    segments = []
    for body in marker_map.segments:
        m = X[:, [take.names.index(n) for n in body.names]]
        segments.append((body.positions_m, m, np.all(np.isfinite(m), axis=2)))
    seen_count = np.stack([vis.sum(axis=1) for _, _, vis in segments], axis=1)       # (T, N)
    lost = seen_count == 0
    everywhere = np.arange(T)
    _chain_pass(segments, everywhere, P, R, L)
    # none seen: interior segments from their neighbours, then the chain above them solved again from the
    # rebuilt pivots (their one- and two-marker poses hang on it); frames that lost the tip are dropped
    keep = np.isfinite(P[:, N, 0])
    redo = np.flatnonzero(keep & np.any(lost, axis=1))
    for _ in range(FILL_ITERATIONS):
        before = P[redo].copy()
        for f in redo:
            P[f, 1:][lost[f]] = np.nan
            _fill_interior(P[f], R[f], L)
        _chain_pass(segments, redo, P, R, L)
        if not len(redo) or np.nanmax(np.abs(P[redo] - before)) < 1e-7:
            break
    # a rebuild that leaves a link far from its length did not find the chain (one marker per segment leaves
    # the poses above a lost segment weakly fixed): the frame is dropped, not scored
    # a frame whose chain breaks its links' lengths was not found (a lost segment leaves the poses above it
    # weakly fixed by one marker each): it is dropped, not scored
    links = np.abs(np.linalg.norm(np.diff(P, axis=1), axis=2) - L)                  # (T, N)
    failed = np.flatnonzero(keep & ~(np.max(links, axis=1) <= MAX_LINK_ERROR_M))
    keep[failed] = False
    redo = np.setdiff1d(redo, failed)
    counts = {c: int(np.sum(np.minimum(seen_count[keep], 3) == c)) for c in (3, 2, 1, 0)}
    kept = np.flatnonzero(keep)
    quats = np.empty((len(kept), N + 1, 4))
    quats[:, 0] = [0.0, 0.0, 0.0, 1.0]
    if len(kept):
        quats[:, 1:] = Rotation.from_matrix(R[kept, 1:].reshape(-1, 3, 3)).as_quat().reshape(len(kept), N, 4)
    truth = [GroundTruth(float(start_s + take.t_s[f]), P[f].copy(), quats[k], np.zeros(0)) for k, f in enumerate(kept)]
    rec = Reconstruction(T, int(np.sum(~keep)), len(redo), counts, base_rms, rebuild_failed=int(len(failed)))
    return truth, rec


def _chain_pass(segments: list, frames: np.ndarray, P: np.ndarray, R: np.ndarray, L: float) -> None:
    """Solve segments 1..N in order at ``frames`` (in place): each from its markers seen, hanging on the nearest
    body below that has a pivot; a lost segment that was rebuilt (finite P) turns from its parent without twist."""
    last_p, last_R = P[frames, 0].copy(), R[frames, 0].copy()
    links = np.ones(len(frames))        # links from that body up to this segment's pivot
    for i, (local, m, vis) in enumerate(segments, start=1):
        m, vis = m[frames], vis[frames]
        k = vis.sum(axis=1)
        f3, f2, f1 = np.flatnonzero(k >= 3), np.flatnonzero(k == 2), np.flatnonzero(k == 1)
        if len(f3):       # three or more: the segment's pose
            R[frames[f3], i], P[frames[f3], i] = _rigid_fit(local, m[f3], vis[f3])
        if len(f2):       # two: the turn about the two markers' line from the chain's pitch
            R[frames[f2], i], P[frames[f2], i] = _two_markers(local, m[f2], vis[f2], last_p[f2], last_R[f2])
        if len(f1):       # one: no twist from the body below
            j = np.argmax(vis[f1], axis=1)
            R[frames[f1], i], P[frames[f1], i] = _one_marker(local[j], m[f1, j], last_p[f1], last_R[f1], L * links[f1])
        f0 = np.flatnonzero((k == 0) & np.isfinite(P[frames, i, 0]) & np.isfinite(P[frames, i - 1, 0]))
        if len(f0):       # lost but rebuilt: no twist from the parent
            g = frames[f0]
            u = _unit(P[g, i] - P[g, i - 1])
            R[g, i] = _swing(np.einsum("fij,j->fi", R[g, i - 1], DOWN), u) @ R[g, i - 1]
        ok = np.isfinite(P[frames, i, 0])
        last_p[ok], last_R[ok] = P[frames[ok], i], R[frames[ok], i]
        links = np.where(ok, 1.0, links + 1.0)


def _one_marker(local: np.ndarray, seen: np.ndarray, p_below: np.ndarray, R_below: np.ndarray, L,
                iterations: int = 8):
    """One marker per frame (local (F, 3), seen (F, 3)): the segment turns from the body below without twist (a
    swing R_i = R_below Rot(a, b, 0)) and its marker lies at p_below + R_i (local - L z): two unknowns, solved by
    Gauss-Newton on the marker's direction from p_below. ``L`` (scalar or (F,)): the length from p_below to p_i
    (k links where the k - 1 segments between were lost: then only a first guess)."""
    v = _unit(np.einsum("fji,fj->fi", R_below, seen - p_below))       # in the body below's frame
    w = local - np.asarray(L, dtype=float).reshape(-1, 1) * np.array([0.0, 0.0, 1.0])
    ab = np.zeros((len(v), 2))                                          # from the body below's pose: the nearest

    def residual(x: np.ndarray) -> np.ndarray:
        rv = np.column_stack([x, np.zeros(len(x))])
        return _unit(Rotation.from_rotvec(rv).apply(w)) - v

    eps = 1e-7
    for _ in range(iterations):
        r = residual(ab)
        J = np.stack([(residual(ab + eps * np.eye(2)[k]) - r) / eps for k in range(2)], axis=2)   # (F, 3, 2)
        JtJ = np.einsum("fik,fil->fkl", J, J) + 1e-12 * np.eye(2)
        ab = ab - np.linalg.solve(JtJ, np.einsum("fik,fi->fk", J, r)[..., None])[..., 0]
    Ri = R_below @ Rotation.from_rotvec(np.column_stack([ab, np.zeros(len(ab))])).as_matrix()
    return Ri, seen - np.einsum("fij,fj->fi", Ri, local)


def _two_markers(local: np.ndarray, seen: np.ndarray, vis: np.ndarray, p_below: np.ndarray, R_below: np.ndarray):
    """Two markers per frame: their line fixes two of the rotation's three freedoms; the turn about it is the one
    that puts the segment's axis along p_i - p_below (the chain's pitch), found on a grid, then refined."""
    F = len(seen)
    a_idx = np.argmax(vis, axis=1)
    b_idx = len(local) - 1 - np.argmax(vis[:, ::-1], axis=1)
    ca, cb = local[a_idx], local[b_idx]
    ma, mb = seen[np.arange(F), a_idx], seen[np.arange(F), b_idx]
    d = _unit(mb - ma)
    R0 = _swing(_unit(np.einsum("fij,fj->fi", R_below, cb - ca)), d) @ R_below

    def cost(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F, G) angle between the axis and the pitch direction, and the rotations (F, G, 3, 3)."""
        G = theta.shape[1]
        turn = Rotation.from_rotvec((d[:, None, :] * theta[..., None]).reshape(-1, 3)).as_matrix().reshape(F, G, 3, 3)
        Rg = turn @ R0[:, None]
        p = ma[:, None] - np.einsum("fgij,fj->fgi", Rg, ca)
        axis = Rg @ DOWN
        return -np.sum(axis * _unit(p - p_below[:, None]), axis=2), Rg

    theta = np.tile(np.linspace(-np.pi, np.pi, 72, endpoint=False), (F, 1))
    for width in (np.radians(5.0), np.radians(0.5), np.radians(0.05)):
        c, _ = cost(theta)
        best = theta[np.arange(F), np.argmin(c, axis=1)]
        theta = best[:, None] + np.linspace(-width, width, 21)[None]
    c, Rg = cost(theta)
    Ri = Rg[np.arange(F), np.argmin(c, axis=1)]
    return Ri, ma - np.einsum("fij,fj->fi", Ri, ca)


def _fill_interior(P: np.ndarray, R: np.ndarray, L: float) -> None:
    """Fill the lost interior pivots of one frame (P (N + 1, 3), NaN where lost) in place (R unused): a lone one at link length
    from both neighbours, nearest the straight continuation of the link below; a longer run on the chord."""
    n = len(P) - 1
    i = 1
    while i < n:
        if np.isfinite(P[i, 0]):
            i += 1
            continue
        j = i
        while not np.isfinite(P[j, 0]):
            j += 1
        a, b = P[i - 1], P[j]
        if j - i == 1:
            mid, chord = (a + b) / 2, b - a
            half = np.linalg.norm(chord) / 2
            e = chord / max(2 * half, 1e-12)
            below = P[i - 1] - P[i - 2] if i >= 2 else L * DOWN
            guess = a + L * _unit(below) - mid
            n_perp = guess - np.dot(guess, e) * e
            h = np.sqrt(max(L * L - half * half, 0.0))
            P[i] = mid + h * _unit(n_perp) if np.linalg.norm(n_perp) > 1e-9 else mid
        else:
            for k in range(i, j):
                P[k] = a + (b - a) * (k - i + 1) / (j - i + 1)
        i = j


def reference_estimates(truth: list[GroundTruth], pivot_spacing_m: float) -> list[Estimate]:
    """The reference as if it were an estimate, to score it against exact truth (its own floor)."""
    out = []
    for g in truth:
        n = len(g.backbone_W) - 1
        out.append(Estimate(g.t_s, g.backbone_W, g.joint_dir_W, g.tip_height_m(pivot_spacing_m), np.zeros(n, dtype=int),
                            np.zeros((n, 3, 3)), np.full(n, np.inf)))
    return out
