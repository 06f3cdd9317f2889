"""The PCB coil as designed (paper, eq:coil): its trace, its Biot-Savart field, where its neighbour reads it.

A description of the part, not of the simulator: the simulator tabulates this field
(``plants/sim/coil.py``) and the estimator may use it (the field's fall-off with distance turns a
loaded session's field changes into joint shortening, ``estimation/axial.py``).

Coil frame C: origin at the board centre, z along the board normal (the robot's axis, pointing up
toward the base), the trace in the plane z = 0 split into two layers at z = +-t/2. Fields are per ampere.
"""

from __future__ import annotations

import numpy as np

from tdcr.plants.robot import CoilConfig, RobotConfig

MU0 = 4e-7 * np.pi


def trace_radius(phi: np.ndarray, base_radius: np.ndarray, coil: CoilConfig) -> np.ndarray:
    """r(phi) = R0 [1 + sum_k alpha_k cos(k phi + beta_k)] (eq:coil).

    Parameters
    ----------
    phi : (n,) polar angle in rad
    base_radius : (n,) or scalar R0 at that angle (it shrinks with constant pitch)
    """
    shape = np.ones_like(phi)
    for k, (a, b) in enumerate(zip(coil.alpha, coil.beta_rad), start=1):
        shape = shape + a * np.cos(k * phi + b)
    return base_radius * shape


def trace_vertices_C(coil: CoilConfig) -> list[np.ndarray]:
    """The two layers' polylines in the coil frame, each (n_vertices, 3) in m.

    The top layer spirals inward from the outer radius at constant pitch; the
    bottom layer spirals back outward under it, turning the same way, so that
    both layers' fields add (a via joins them at the centre).
    """
    n = coil.turns_per_layer * coil.points_per_turn + 1
    phi = np.linspace(0.0, 2 * np.pi * coil.turns_per_layer, n)
    travel = coil.pitch_m * phi / (2 * np.pi)
    inner = coil.outer_radius_m - travel[-1]
    half = coil.board_thickness_m / 2
    r_top = trace_radius(phi, coil.outer_radius_m - travel, coil)  # inward
    r_bot = trace_radius(phi, inner + travel, coil)  # outward, same circulation
    top = np.column_stack([r_top * np.cos(phi), r_top * np.sin(phi), np.full(n, half)])
    bottom = np.column_stack([r_bot * np.cos(phi), r_bot * np.sin(phi), np.full(n, -half)])
    return [top, bottom]


def reference_field_C(points_C: np.ndarray, coil: CoilConfig) -> np.ndarray:
    """Biot-Savart field of the coil at 1 A (magpylib), (n, 3) points -> (n, 3) T."""
    import magpylib as magpy

    lines = [magpy.current.Polyline(current=1.0, vertices=v) for v in trace_vertices_C(coil)]
    pts = np.atleast_2d(np.asarray(points_C, dtype=float))
    out = np.zeros_like(pts)
    for start in range(0, len(pts), 20000):  # bound magpylib's temporary memory
        out[start : start + 20000] = magpy.getB(lines, pts[start : start + 20000], sumup=True)
    return out


def loop_on_axis_field(radius_m: float, z_m: np.ndarray, current_A: float = 1.0) -> np.ndarray:
    """Analytic B_z on the axis of a circular loop: mu0 I R^2 / (2 (R^2 + z^2)^(3/2))."""
    z = np.asarray(z_m, dtype=float)
    return MU0 * current_A * radius_m**2 / (2.0 * (radius_m**2 + z**2) ** 1.5)


def magnetic_moment_C(coil: CoilConfig) -> np.ndarray:
    """Dipole moment at 1 A: m = (1/2) sum r x dl over both layers, A m^2."""
    m = np.zeros(3)
    for v in trace_vertices_C(coil):
        mid = 0.5 * (v[1:] + v[:-1])
        m += 0.5 * np.cross(mid, np.diff(v, axis=0)).sum(axis=0)
    return m


def dipole_field(points: np.ndarray, moment: np.ndarray) -> np.ndarray:
    """Point-dipole field at points (n, 3) relative to the dipole, (n, 3) T."""
    r = np.atleast_2d(points)
    rn = np.linalg.norm(r, axis=1, keepdims=True)
    rn = np.maximum(rn, 1e-6)
    rhat = r / rn
    return 1e-7 * (3.0 * rhat * (rhat @ moment)[:, None] - moment) / rn**3


def neighbour_rest_point_C(config: RobotConfig) -> np.ndarray:
    """Where the next board's magnetometer sits, straight and nominal, in the coil frame."""
    chip = np.asarray(config.mag_chip_offset_m, dtype=float)
    return np.array([chip[0], chip[1], -config.pivot_spacing_m + chip[2]])


