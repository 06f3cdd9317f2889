import numpy as np
import pytest

from tdcr.plants.robot import CoilConfig
from tdcr.plants.sim.coil import (FastCoilField, dipole_field, fast_field_for, loop_on_axis_field, magnetic_moment_C,
                             neighbour_rest_point_C, pulse_current_A, reference_field_C, trace_radius, trace_vertices_C)

FAST_MAX_REL_ERROR = 1e-3  # the bound the docs state for the neighbour's reachable box


@pytest.fixture(scope="module")
def fast(config):
    return fast_field_for(config)


def test_trace_follows_eq_coil(config):
    coil = config.coil
    top, bottom = trace_vertices_C(coil)
    phi = np.arctan2(top[:, 1], top[:, 0])
    r = np.hypot(top[:, 0], top[:, 1])
    # the first turn starts at the outer radius R0 and follows r(phi) = R0 [1 + sum alpha_k cos(k phi + beta_k)]
    first = slice(0, coil.points_per_turn // 4)
    unwrapped = np.unwrap(phi[first])
    base = coil.outer_radius_m - coil.pitch_m * unwrapped / (2 * np.pi)
    np.testing.assert_allclose(r[first], trace_radius(unwrapped, base, coil), rtol=1e-12)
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
