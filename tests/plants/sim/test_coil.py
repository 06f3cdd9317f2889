import dataclasses

import numpy as np
import pytest

from tdcr.plants.robot import CoilConfig
from tdcr.plants.sim.coil import (FastCoilField, dipole_field, fast_field_for, loop_on_axis_field, magnetic_moment_C,
                             neighbour_rest_point_C, pulse_current_A, reference_field_C, trace_radius, trace_vertices_C)

FAST_MAX_REL_ERROR = 1e-3  # the bound the docs state for the neighbour's reachable box


@pytest.fixture(scope="module")
def fast(config):
    return fast_field_for(config)


#: eq:coil, r(phi) = R0 [1 + sum_k alpha_k cos(k phi + beta_k)] with the paper's alpha = (0.085, 0.100, 0.050) and
#: beta = (0.5, 0.2, -0.4) rad, worked out once outside the code for R0 = 18 mm: (phi rad, r m, r with beta's sign
#: flipped m)
EQ_COIL_R0_18MM = [
    (0.0, 2.193577605441e-02, 2.193577605441e-02),  # cos is even: at phi = 0 beta's sign cannot show
    (np.pi / 3, 1.601539312348e-02, 1.790527856690e-02),
    (2.0, 1.658979008046e-02, 1.757835246399e-02),
    (4.5, 1.745415458005e-02, 1.575141267145e-02),
]
#: the top layer's first turn, the same formula with R0 = 18 mm - 0.508 mm phi / (2 pi) (constant pitch), at its
#: vertices j = 0, 16, 31, 69 of 96 per turn (phi = 2 pi j / 96: 0, pi/3 and the vertices nearest 2 and 4.5 rad)
EQ_COIL_FIRST_TURN = [
    (0, 2.193577605441e-02, 2.193577605441e-02),
    (16, 1.594006145953e-02, 1.782105744178e-02),
    (31, 1.655047559552e-02, 1.742749478085e-02),
    (69, 1.708892692345e-02, 1.537640850716e-02),
]
EQ_COIL_RTOL = 1e-9  # the numbers above carry 13 significant digits


def test_trace_follows_eq_coil(config):
    # the numbers assume the 18 mm outer radius, the 10 mil + 10 mil pitch and 96 vertices per turn; alpha and
    # beta stay the config's, so a default that strays from the paper's fails here
    coil = dataclasses.replace(config.coil, outer_radius_m=0.018, pitch_m=0.000508, points_per_turn=96)
    phi = np.array([row[0] for row in EQ_COIL_R0_18MM])
    expected = np.array([row[1] for row in EQ_COIL_R0_18MM])
    flipped = np.array([row[2] for row in EQ_COIL_R0_18MM])
    np.testing.assert_allclose(trace_radius(phi, 0.018, coil), expected, rtol=EQ_COIL_RTOL, atol=0.0)
    # the polyline itself: R0 is the outer radius at phi = 0 and shrinks by one pitch per turn
    top, bottom = trace_vertices_C(coil)
    vertex = np.array([row[0] for row in EQ_COIL_FIRST_TURN])
    on_trace = np.array([row[1] for row in EQ_COIL_FIRST_TURN])
    flipped_trace = np.array([row[2] for row in EQ_COIL_FIRST_TURN])
    off_angle = np.arctan2(top[vertex, 1], top[vertex, 0]) - 2 * np.pi * vertex / 96
    np.testing.assert_allclose(np.sin(off_angle), 0.0, atol=1e-12)  # each vertex sits at its polar angle
    assert np.all(np.cos(off_angle) > 0)
    r_top = np.hypot(top[vertex, 0], top[vertex, 1])
    np.testing.assert_allclose(r_top, on_trace, rtol=EQ_COIL_RTOL, atol=0.0)
    # a flipped beta would not pass: away from phi = 0 it moves the trace by 1-2 mm, far above 1e5 x the tolerance
    assert np.all(np.abs(flipped[1:] - expected[1:]) > 0.5e-3)
    assert np.all(np.abs(trace_radius(phi[1:], 0.018, coil) - flipped[1:]) > 1e5 * EQ_COIL_RTOL * flipped[1:])
    assert np.all(np.abs(r_top[1:] - flipped_trace[1:]) > 1e5 * EQ_COIL_RTOL * flipped_trace[1:])
    assert top[0, 2] == pytest.approx(coil.board_thickness_m / 2) and bottom[0, 2] == pytest.approx(-coil.board_thickness_m / 2)
    # both layers circulate the same way, so the moment is along +z and close to
    # current x enclosed area summed over all turns of both layers
    m = magnetic_moment_C(coil)
    assert m[2] > 0 and abs(m[0]) < 1e-3 * m[2] and abs(m[1]) < 1e-3 * m[2]
    radii = coil.outer_radius_m - coil.pitch_m * (np.arange(coil.turns_per_layer) + 0.5)
    area_sum = 2 * np.sum(np.pi * radii**2 * (1 + 0.5 * np.sum(np.square(coil.alpha))))
    assert m[2] == pytest.approx(area_sum, rel=0.01)


def test_circular_loop_matches_analytic_on_axis_field():
    # one turn of negligible pitch, no shape harmonics: two circular loops at z = +-t/2
    coil = CoilConfig(outer_radius_m=0.015, alpha=(0.0, 0.0, 0.0), turns_per_layer=1, pitch_m=1e-5,
                      points_per_turn=1500, board_thickness_m=0.0008)
    z = np.linspace(-0.05, 0.05, 21)
    pts = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
    b = reference_field_C(pts, coil)
    r_mean = coil.outer_radius_m - coil.pitch_m / 2
    analytic = loop_on_axis_field(r_mean, z - 0.0004) + loop_on_axis_field(r_mean, z + 0.0004)
    np.testing.assert_allclose(b[:, 2], analytic, rtol=2e-4)
    np.testing.assert_allclose(b[:, :2], 0.0, atol=1e-4 * analytic.max())


def test_fast_field_matches_magpylib_in_the_reachable_box(fast, config):
    rng = np.random.default_rng(7)
    pts = rng.uniform(fast.lo, fast.hi, size=(3000, 3))
    ref = reference_field_C(pts, config.coil)
    err = np.linalg.norm(fast.field_C(pts) - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert err.max() < FAST_MAX_REL_ERROR


def test_far_field_is_the_coil_dipole(fast, config):
    pts = np.array([[0.0, 0.0, -0.25], [0.2, 0.1, 0.05], [0.0, -0.3, 0.0]])
    ref = reference_field_C(pts, config.coil)
    err = np.linalg.norm(fast.field_C(pts) - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert err.max() < 0.02
    np.testing.assert_allclose(dipole_field(pts, magnetic_moment_C(config.coil)), fast.field_C(pts))


def test_pulse_gives_100_uT_at_the_resting_neighbour(fast, config):
    current = pulse_current_A(config, fast)
    b = current * reference_field_C(neighbour_rest_point_C(config)[None, :], config.coil)[0]
    assert np.linalg.norm(b) == pytest.approx(100e-6, rel=2e-3)
    assert 0.1 < current < 5.0  # a few hundred mA to a few A through ~1-3 ohm at 3.3 V


def test_table_is_cached_and_reloaded(tmp_path, monkeypatch, config):
    monkeypatch.setenv("TDCR_CACHE_DIR", str(tmp_path))
    from tdcr.plants.sim.coil import FieldBox
    box = FieldBox((-0.002, -0.002, -0.03), (0.002, 0.002, -0.027), 0.001)
    first = FastCoilField(config.coil, box)
    files = list(tmp_path.glob("coil_table_*.npy"))
    assert len(files) == 1
    second = FastCoilField(config.coil, box)
    np.testing.assert_array_equal(first.table, second.table)
