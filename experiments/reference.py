"""The simulated robot scored as a real user scores it: against a motion-capture reference.

:func:`mocap_reference` films a simulated trial with the simulated Motive (``plants/sim/mocap.py``),
writes the take as a Motive CSV with its marker map, and reads it back through the importer
(``experiments/motive.py``) that scores a real robot's runs. The reference's own error against the
simulator's exact truth is its floor (the paper: 2.0 mm without contact, 8.8 mm with, 1.4 mm in its best
trial).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdcr.experiments.metrics import DEFAULT_OFFSETS_S, Scores, score
from tdcr.experiments.motive import Reconstruction, read_motive_csv, reconstruct, reference_estimates, write_motive_csv
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.mocap import MarkerMap, robot_marker_map
from tdcr.plants.robot import RobotConfig

PAPER_FLOOR_MM = {"without_contact": 2.0, "with_contact": 8.8, "best_trial": 1.4}
LEAD_S = 1.0   # the take starts this long before the scored part, so the scoring's time offset has truth on both sides


@dataclass(frozen=True)
class Reference:
    """A trial's motion-capture reference: the imported truth, how it was reconstructed, its files, its floor."""

    truth: list[GroundTruth]
    reconstruction: Reconstruction
    csv_path: Path
    map_path: Path
    floor: Scores | None        # None when the take kept too few frames to score (the tip lost throughout)
    coverage: "Coverage | None"  # where it saw the robot (None with the floor)


def trial_marker_map(config: RobotConfig, planar: bool) -> MarkerMap:
    """The paper's markers: one per segment on planar trials, three on 3D trials."""
    return robot_marker_map(config, 1 if planar else 3)


def mocap_reference(truth: list[GroundTruth], config: RobotConfig, *, planar: bool, seed: int, folder: str | Path,
                    stem: str, from_s: float = 0.0, obstacles=(), held_modules=()) -> Reference:
    """Film ``truth`` from ``from_s`` - LEAD_S on, write ``folder/stem.csv`` and the map ``folder/markers-*.toml``,
    import them, and score the reference (from ``from_s`` on) against ``truth``."""
    from tdcr.plants.sim.mocap import simulate_take

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    filmed = [g for g in truth if g.t_s >= from_s - LEAD_S]
    marker_map = trial_marker_map(config, planar)
    map_path = marker_map.save(folder / f"markers-{'planar' if planar else '3d'}.toml")
    take, _ = simulate_take(filmed, marker_map, seed=seed, obstacles=obstacles, held_modules=held_modules,
                            disk_radius_m=config.disk_diameter_m / 2)
    csv_path = write_motive_csv(folder / f"{stem}.csv", take)
    # what a user does with the files
    marker_map = MarkerMap.load(map_path)
    read, _ = read_motive_csv(csv_path, marker_map.up_axis)
    ref, rec = reconstruct(read, marker_map, config.pivot_spacing_m, start_s=filmed[0].t_s)
    ref = [g for g in ref if g.t_s >= from_s]
    scored = [g for g in truth if g.t_s >= from_s]
    if len(ref) < 2:
        return Reference(ref, rec, csv_path, map_path, None, None)
    floor = score(reference_estimates(ref, config.pivot_spacing_m), scored)
    return Reference(ref, rec, csv_path, map_path, floor, Coverage(ref))


class Coverage:
    """Where a reference saw the robot: times whose scoring window (the offsets' span) holds no gap of the
    reference (frames dropped: its tip was lost), the paper's "evaluation restricted to measured positions";
    scoring across a gap would compare with a line drawn through it. A gap is a step over ``max_gap_s``
    (default 1.5 frame periods of the reference's own rate). Built once, asked in O(log gaps) per time."""

    def __init__(self, reference: list[GroundTruth], *, max_gap_s: float | None = None,
                 offsets_s: np.ndarray = DEFAULT_OFFSETS_S) -> None:
        t_ref = np.array([g.t_s for g in reference])
        if len(t_ref) < 2:
            raise ValueError(f"reference: expected at least 2 frames, got {len(t_ref)}")
        step = np.diff(t_ref)
        limit = 1.5 * float(np.median(step)) if max_gap_s is None else float(max_gap_s)
        k = np.flatnonzero(step > limit)
        self.first, self.last = float(t_ref[0]), float(t_ref[-1])
        self.gap_start, self.gap_end = t_ref[k], t_ref[k + 1]
        self.lo, self.hi = float(np.min(offsets_s)), float(np.max(offsets_s))

    def keep(self, items: list, time_of=lambda item: item.t_s) -> list:
        """The items (estimates, or fixes with ``time_of=lambda f: f[0]``) at whose times the reference saw the
        robot."""
        if not items:
            return []
        return [x for x, k in zip(items, self(np.array([time_of(x) for x in items]))) if k]

    def __call__(self, t_s) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        lo, hi = t + self.lo, t + self.hi
        ok = (lo >= self.first) & (hi <= self.last)
        # the first gap ending after lo overlaps [lo, hi] if it starts before hi
        j = np.searchsorted(self.gap_end, lo, side="right")
        has = j < len(self.gap_end)
        ok[has] &= ~(self.gap_start[j[has]] < hi[has])
        return ok


def where_seen(t_s, reference: list[GroundTruth], **kw) -> np.ndarray:
    """(T,) :class:`Coverage` of ``reference`` at times t_s."""
    return Coverage(reference, **kw)(t_s)
