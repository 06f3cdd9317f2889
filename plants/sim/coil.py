"""The simulated coil field: a fast table of the PCB coil's Biot-Savart field (``plants/coil.py``).

Coil frame C: origin at the board centre, z along the board normal (the
robot's axis, pointing up toward the base), the trace in the plane z = 0
split into two layers at z = +-t/2. All fields here are per ampere; the sim
scales them by the pulse current.

The fast model is a regular grid of the reference field over the box that
the neighbouring magnetometer can reach, interpolated trilinearly, with a
point dipole of the coil's own moment outside the box (far receivers, which
the estimator never reads). Tables are cached on disk, keyed by the coil
parameters, so that the reference is evaluated once per coil design.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from tdcr.plants.coil import (MU0, dipole_field, loop_on_axis_field, magnetic_moment_C,  # noqa: F401 (re-exported)
                              neighbour_rest_point_C, reference_field_C, trace_radius, trace_vertices_C)
from tdcr.plants.files import cache_dir, write_atomically
from tdcr.plants.robot import CoilConfig, RobotConfig

@dataclass(frozen=True)
class FieldBox:
    """Axis-aligned box in the coil frame and the grid spacing of the table."""

    lo_m: tuple[float, float, float]
    hi_m: tuple[float, float, float]
    spacing_m: float


def neighbour_box(config: RobotConfig, spacing_m: float = 0.0007) -> FieldBox:
    """The region the next board's magnetometer reaches, in the coil frame.

    The receiver sits at the pivot 19 mm below the coil plus 10 mm along the
    child's axis, bent up to the limit on both axes, plus the chip offset,
    axial compression and manufacturing spread (with margin).
    """
    below = config.electronics_offset_m + config.pivot_to_next_m  # coil plane -> next pivot
    arm = config.pivot_radius_m
    bend = min(np.pi / 2, np.sqrt(2.0) * config.bend_limit_rad)  # both hinges at the limit
    chip = float(np.max(np.abs(config.mag_chip_offset_m)))
    margin = 0.0025
    reach = arm * np.sin(bend) + chip + margin
    z_hi = -below - arm * np.cos(bend) + chip + margin
    z_lo = -below - arm - chip - margin
    return FieldBox((-reach, -reach, z_lo), (reach, reach, z_hi), spacing_m)


class FastCoilField:
    """Table of the coil's field per ampere over a box, trilinear inside, dipole outside.

    Parameters
    ----------
    coil : the coil design
    box : the region to tabulate, in the coil frame
    """

    def __init__(self, coil: CoilConfig, box: FieldBox, *, use_cache: bool = True) -> None:
        self.coil = coil
        self.box = box
        self.lo = np.asarray(box.lo_m, dtype=float)
        hi = np.asarray(box.hi_m, dtype=float)
        self.shape = tuple(int(np.ceil((h - l) / box.spacing_m)) + 1 for l, h in zip(self.lo, hi))
        self.hi = self.lo + (np.asarray(self.shape) - 1) * box.spacing_m
        self.inv_h = 1.0 / box.spacing_m
        self.moment_C = magnetic_moment_C(coil)
        self.table = self._load_or_build(use_cache)  # (nx, ny, nz, 3)
        self._flat = self.table.reshape(-1, 3)
        nx, ny, nz = self.shape
        self._strides = np.array([ny * nz, nz, 1])

    def _key(self) -> str:
        payload = json.dumps({"coil": repr(self.coil), "lo": self.lo.tolist(), "shape": self.shape,
                              "h": self.box.spacing_m, "v": 1}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def _load_or_build(self, use_cache: bool) -> np.ndarray:
        path = cache_dir() / f"coil_table_{self._key()}.npy" if use_cache else None
        if path is not None and path.exists():
            return np.load(path)
        axes = [self.lo[i] + np.arange(self.shape[i]) * self.box.spacing_m for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        table = reference_field_C(grid, self.coil).reshape(*self.shape, 3)
        if path is not None:
            write_atomically(path, lambda f: np.save(f, table))
        return table

    def inside(self, points_C: np.ndarray) -> np.ndarray:
        p = np.atleast_2d(points_C)
        return np.all((p >= self.lo) & (p <= self.hi), axis=1)

    def field_C(self, points_C: np.ndarray) -> np.ndarray:
        """Field per ampere at points (n, 3) in the coil frame, (n, 3) T/A."""
        p = np.atleast_2d(np.asarray(points_C, dtype=float))
        out = np.empty_like(p)
        ins = self.inside(p)
        if ins.any():
            out[ins] = self._interp(p[ins])
        if not ins.all():
            out[~ins] = dipole_field(p[~ins], self.moment_C)
        return out

    def _interp(self, p: np.ndarray) -> np.ndarray:
        u = (p - self.lo) * self.inv_h
        i0 = np.minimum(np.floor(u).astype(np.int64), np.asarray(self.shape) - 2)
        f = u - i0
        base = i0 @ self._strides
        sx, sy, sz = self._strides
        fx, fy, fz = f[:, 0:1], f[:, 1:2], f[:, 2:3]
        t = self._flat
        c00 = t[base] * (1 - fz) + t[base + sz] * fz
        c01 = t[base + sy] * (1 - fz) + t[base + sy + sz] * fz
        c10 = t[base + sx] * (1 - fz) + t[base + sx + sz] * fz
        c11 = t[base + sx + sy] * (1 - fz) + t[base + sx + sy + sz] * fz
        c0 = c00 * (1 - fy) + c01 * fy
        c1 = c10 * (1 - fy) + c11 * fy
        return c0 * (1 - fx) + c1 * fx


def pulse_current_A(config: RobotConfig, field_model: FastCoilField | None = None) -> float:
    """The current that gives the neighbour ``coil.neighbour_field_T`` at rest (~100 uT)."""
    p = neighbour_rest_point_C(config)[None, :]
    b = field_model.field_C(p)[0] if field_model is not None else reference_field_C(p, config.coil)[0]
    return float(config.coil.neighbour_field_T / np.linalg.norm(b))


def fast_field_for(config: RobotConfig, spacing_m: float = 0.0007) -> FastCoilField:
    """The fast model over the neighbour's reachable box for this robot."""
    return FastCoilField(config.coil, neighbour_box(config, spacing_m))
