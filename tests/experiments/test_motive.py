"""The Motive CSV importer and the simulated motion-capture reference (docs/mocap.md).

Physics: constant-curvature backbones (planar and out of plane), filmed with exact markers, must come back
pivot for pivot from one, two and three markers per segment, and from none on an interior segment.
Format: Motive's header rows, its Rigid Body and Rigid Body Marker columns (ignored: the latter hold stale
positions under occlusion), millimetre exports, blank cells, malformed rows counted and never shifted.
"""

import tomllib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr.experiments.metrics import score
from tdcr.experiments.motive import read_motive_csv, reconstruct, reference_estimates, write_motive_csv
from tdcr.experiments.reference import where_seen
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.mocap import MarkerMap, MarkerTake, robot_marker_map, up_to_world, world_to_up
from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.mocap import MotiveBehaviour, simulate_take

EXACT = MotiveBehaviour(noise_m=0.0, placement_m=0.0, dropout_share=0.0, clock_error_s=0.0)


def arc_truth(config: RobotConfig, bend_rad, plane_rad, t_s) -> list[GroundTruth]:
    """A constant-curvature backbone (every joint bent by the same angle, in a plane turning with time) as
    pivots and body frames: body i = Rz(plane) Ry(i bend) Rz(-plane), p_i = p_{i-1} + R_i (0, 0, -L)."""
    L, N = config.pivot_spacing_m, config.n_modules
    out = []
    for t, bend, plane in zip(t_s, bend_rad, plane_rad):
        R = [Rotation.identity()]
        P = [np.zeros(3)]
        for i in range(1, N + 1):
            R.append(Rotation.from_euler("z", plane) * Rotation.from_euler("y", i * bend) * Rotation.from_euler("z", -plane))
            P.append(P[-1] + R[-1].apply([0.0, 0.0, -L]))
        out.append(GroundTruth(float(t), np.array(P), np.array([r.as_quat() for r in R]), np.zeros(4)))
    return out


@pytest.fixture(scope="module")
def config():
    return RobotConfig()


@pytest.fixture(scope="module")
def curl(config):
    t = np.arange(0.0, 2.0, 0.01)
    return arc_truth(config, np.radians(4.0 + 10.0 * t), 0.8 * t, t)


def pivot_error_mm(ref: list[GroundTruth], truth: list[GroundTruth]) -> float:
    by_t = {round(g.t_s, 6): g for g in truth}
    return max(1e3 * np.max(np.abs(g.backbone_W - by_t[round(g.t_s, 6)].backbone_W)) for g in ref)


def test_the_y_up_export_is_a_proper_rotation_of_the_world():
    p = np.random.default_rng(0).standard_normal((5, 3))
    q = world_to_up(p, "y")
    assert np.allclose(q[:, 1], p[:, 2])                     # Motive's y is our up
    assert np.allclose(up_to_world(q, "y"), p)
    M = np.column_stack([world_to_up(e, "y") for e in np.eye(3)])
    assert np.linalg.det(M) == pytest.approx(1.0)            # not a mirror


@pytest.mark.parametrize("per_segment", [1, 3])
def test_a_constant_curvature_backbone_comes_back_through_the_csv(config, curl, per_segment, tmp_path):
    mm = robot_marker_map(config, per_segment)
    take, facts = simulate_take(curl, mm, seed=3, behaviour=EXACT)
    path = write_motive_csv(tmp_path / "take.csv", take)
    read, report = read_motive_csv(path, mm.up_axis)
    assert report.rows_malformed == 0 and read.names == take.names
    assert np.allclose(read.positions_m, take.positions_m, atol=2e-6)
    ref, rec = reconstruct(read, MarkerMap.load(mm.save(tmp_path / "map.toml")), config.pivot_spacing_m,
                           start_s=curl[0].t_s)
    assert rec.dropped_frames == 0 and rec.reconstructed_frames == 0
    assert rec.segments_by_markers_seen[per_segment] == len(curl) * config.n_modules
    # the world: Motive's origin and heading (here {facts['heading_rad']}) are gone, the base's frame is back
    assert pivot_error_mm(ref, curl) < 0.05
    s = score(reference_estimates(ref, config.pivot_spacing_m), curl)
    assert s.backbone_rmse_mm < 0.05 and abs(s.heading_deg) < 0.1


def test_two_markers_take_the_missing_turn_from_the_chains_pitch(config, curl):
    """One of three markers lost on every segment: the turn about the other two's line is fixed by the axis
    pointing from p_{i-1} to p_i. Without that inference (the turn left at the parent's) the pivots err by
    millimetres; with it, by micrometres."""
    mm = robot_marker_map(config, 3)
    take, _ = simulate_take(curl, mm, seed=3, behaviour=EXACT)
    P = take.positions_m.copy()
    for i in range(1, config.n_modules + 1):
        P[:, take.names.index(f"s{i}_{1 + i % 3}")] = np.nan
    hidden = MarkerTake(take.t_s, take.names, P, take.rate_hz, take.up_axis)
    ref, rec = reconstruct(hidden, mm, config.pivot_spacing_m, start_s=curl[0].t_s)
    assert rec.segments_by_markers_seen[2] == len(curl) * config.n_modules
    s = score(reference_estimates(ref, config.pivot_spacing_m), curl)
    assert s.backbone_rmse_mm < 0.05 and s.link_angle_rmse_deg < 0.05


def test_an_interior_segment_lost_is_rebuilt_from_its_neighbours_and_a_lost_tip_drops_the_frame(config, curl):
    mm = robot_marker_map(config, 1)
    take, _ = simulate_take(curl, mm, seed=3, behaviour=EXACT)
    P = take.positions_m.copy()
    P[:, take.names.index("s4_1")] = np.nan                      # segment 4 hidden throughout
    P[50:60, take.names.index(f"s{config.n_modules}_1")] = np.nan  # the tip hidden in 10 frames
    ref, rec = reconstruct(MarkerTake(take.t_s, take.names, P, take.rate_hz, take.up_axis), mm,
                           config.pivot_spacing_m, start_s=curl[0].t_s)
    assert rec.dropped_frames == 10 and len(ref) == len(curl) - 10
    assert rec.reconstructed_frames == len(ref) and rec.segments_by_markers_seen[0] == len(ref)
    # on a constant-curvature arc the point at link length from both neighbours, nearest the straight
    # continuation, is the true pivot
    assert score(reference_estimates(ref, config.pivot_spacing_m), curl).backbone_rmse_mm < 0.1
    seen = where_seen(np.array([g.t_s for g in curl]), ref)
    assert not np.any(seen[45:65]) and np.all(seen[15:38]) and np.all(seen[71:150])       # no scoring across the gap (+- 0.1 s)


MOTIVE_CSV = """Format Version,1.23,Take Name,hand 3,Take Notes,,Capture Frame Rate,100.000000,Export Frame Rate,100.000000,\
Capture Start Time,2026-05-04 02.13.09.221 PM,Total Frames in Take,4,Total Exported Frames,4,Rotation Type,Quaternion,\
Length Units,Millimeters,Coordinate Space,Global

,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body Marker,Rigid Body Marker,Rigid Body Marker,Marker,Marker,Marker,Marker,Marker,Marker
,Name,base,base,base,base,base,base,base,base,base:m1,base:m1,base:m1,a,a,a,b,b,b
,ID,1,1,1,1,1,1,1,1,2,2,2,3,3,3,4,4,4
,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,Position,Position,Position,Position,Position,Position,Position,Position,Position
Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,X,Y,Z,X,Y,Z,X,Y,Z
0,0.000000,0,0,0,1,100,1200,5,0.1,1,2,3,10.0,20.0,30.0,40.0,50.0,60.0
1,0.010000,0,0,0,1,100,1200,5,0.1,1,2,3,11.0,21.0,31.0,,,
2,0.020000,0,0,0,1,100,1200,5,0.1,1,2,3,12.0,22.0
3,0.030000,0,0,0,1,100,1200,5,0.1,1,2,3,13.0,23.0,33.0,43.0,53.0,63.0
"""


def test_a_motive_export_is_read_as_motive_writes_it(tmp_path):
    path = tmp_path / "export.csv"
    path.write_text(MOTIVE_CSV.replace("\n", "\r\n"), encoding="utf-8")
    take, report = read_motive_csv(path, "y")
    assert take.names == ("a", "b")                              # the physical markers only
    assert report.skipped_columns == {"Rigid Body": 8, "Rigid Body Marker": 3}
    assert report.rows_malformed == 1 and report.first_malformed_row == 10
    assert np.allclose(take.t_s, [0.0, 0.01, 0.03])              # the short row dropped, no later row moved
    assert np.allclose(take.column("a")[2], [0.013, 0.023, 0.033])   # millimetres to metres
    assert np.all(np.isnan(take.column("b")[1])) and np.allclose(take.column("b")[0], [0.04, 0.05, 0.06])
    assert take.rate_hz == 100.0 and take.take_name == "hand 3"


@pytest.mark.parametrize("damage, message", [
    (lambda s: s.replace("Format Version", "Frame"), "Format Version"),
    (lambda s: s.replace("Millimeters", "Furlongs"), "Length Units"),
    (lambda s: s.replace(",Type,", ",Kind,"), "Type, Name"),
    (lambda s: s.replace("0.030000", "0.005000"), "increasing"),
    (lambda s: s.replace(",Marker,Marker,Marker,Marker,Marker,Marker", ",Bone,Bone,Bone,Bone,Bone,Bone"), "Marker columns"),
])
def test_a_damaged_export_is_refused_by_name(tmp_path, damage, message):
    path = tmp_path / "export.csv"
    path.write_text(damage(MOTIVE_CSV))
    with pytest.raises(ValueError, match=message):
        read_motive_csv(path)


def test_a_map_that_does_not_fit_the_take_is_refused(config, curl, tmp_path):
    mm = robot_marker_map(config, 3)
    take, _ = simulate_take(curl, mm, seed=3, behaviour=EXACT)
    renamed = MarkerMap.from_mapping(tomllib.loads(mm.to_toml().replace('"s3_2"', '"seg3_b"')))
    with pytest.raises(ValueError, match="every marker of the map.*seg3_b"):
        reconstruct(take, renamed, config.pivot_spacing_m)
    text = mm.to_toml().replace("index = 2", "index = 7")
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ValueError, match="indexed 1..9"):
        MarkerMap.load(tmp_path / "bad.toml")
    (tmp_path / "mm.toml").write_text(mm.to_toml().replace("0.0314", "31.4"))
    with pytest.raises(ValueError, match="millimetres"):
        MarkerMap.load(tmp_path / "mm.toml")


def test_the_simulated_motive_behaves_as_stated(config, curl):
    """Dropouts take their stated share; a contact hides the touching segments; the clock error lies within its
    bound and the scoring's fitted offset finds it (to its 5 ms grid) on a noisy, hand-placed take."""
    t = np.arange(0.0, 12.0, 0.01)
    truth = arc_truth(config, np.radians(4.0 + 8.0 * np.sin(0.9 * t) ** 2), 0.5 * t, t)
    mm = robot_marker_map(config, 3)
    b = MotiveBehaviour()
    take, facts = simulate_take(truth, mm, seed=11, behaviour=b)
    seg = np.array([not n.startswith("base") for n in take.names])
    lost = np.isnan(take.positions_m[:, seg, 0]).mean()
    assert lost == pytest.approx(b.dropout_share, abs=0.007)
    assert abs(facts["clock_error_s"]) <= b.clock_error_s
    ref, rec = reconstruct(take, mm, config.pivot_spacing_m, start_s=truth[0].t_s)
    s = score(reference_estimates(ref, config.pivot_spacing_m), truth)
    # reference stamp = robot time + clock error: the truth is found that much later
    assert abs(1e-3 * s.time_offset_ms + facts["clock_error_s"]) <= 0.0075
    assert 0.3 < s.backbone_rmse_mm < 3.0                            # placement (1 mm) and jitter (0.15 mm)
    from tdcr.plants.sim.model import Box

    tip = truth[0].backbone_W[-1]
    box = Box((tip[0] + 0.025 + 0.05, 0.0, tip[2]), (0.05, 0.05, 0.02))  # touching the straight tip's rim
    take, _ = simulate_take(truth[:5], mm, seed=1, behaviour=EXACT, obstacles=(box,))
    hidden = {n.split("_")[0] for n, h in zip(take.names, np.isnan(take.positions_m[0, :, 0])) if h}
    assert f"s{config.n_modules}" in hidden and "s1" not in hidden


def test_takes_that_cannot_be_the_map_or_the_file_are_refused(config, curl, tmp_path):
    """A map with the wrong up axis (the base then stands on its side), a take in millimetres labelled metres
    (the base does not fit its layout), a marker named twice, a line past the CSV reader's field limit."""
    mm = robot_marker_map(config, 3)
    take, _ = simulate_take(curl, mm, seed=3, behaviour=EXACT)
    z_up = MarkerMap(mm.base, mm.segments, "z")
    with pytest.raises(ValueError, match="up_axis"):
        reconstruct(take, z_up, config.pivot_spacing_m)
    in_mm = MarkerTake(take.t_s, take.names, 1e3 * take.positions_m, take.rate_hz, take.up_axis)
    with pytest.raises(ValueError, match="length unit or the map's base"):
        reconstruct(in_mm, mm, config.pivot_spacing_m)
    twice = MOTIVE_CSV.replace(",a,a,a,b,b,b", ",a,a,a,a,a,a")
    (tmp_path / "twice.csv").write_text(twice)
    with pytest.raises(ValueError, match="'a' twice"):
        read_motive_csv(tmp_path / "twice.csv")
    (tmp_path / "long.csv").write_text(MOTIVE_CSV + '0,"' + "9" * 200_000 + '"\n')
    with pytest.raises(ValueError, match="CSV reader refuses"):
        read_motive_csv(tmp_path / "long.csv")
    (tmp_path / "map.toml").write_text(mm.to_toml().replace("[base]", "[base]\nradius = 3"))
    with pytest.raises(ValueError, match="only markers, positions_m, got also radius"):
        MarkerMap.load(tmp_path / "map.toml")


def test_a_pose_solved_wrongly_is_dropped_not_scored(config, curl):
    """One marker knocked 5 cm in one frame: the chain it gives breaks a link's length, and that frame is
    dropped (counted), the others kept exact."""
    mm = robot_marker_map(config, 1)
    take, _ = simulate_take(curl, mm, seed=3, behaviour=EXACT)
    P = take.positions_m.copy()
    P[30, take.names.index("s5_1")] += 0.05
    ref, rec = reconstruct(MarkerTake(take.t_s, take.names, P, take.rate_hz, take.up_axis), mm, config.pivot_spacing_m,
                           start_s=curl[0].t_s)
    assert rec.dropped_frames == 1 and rec.rebuild_failed == 1 and len(ref) == len(curl) - 1
    assert pivot_error_mm(ref, curl) < 0.05


def test_a_gap_is_a_gap_at_any_frame_rate(config, curl):
    """The coverage's gap is 1.5 of the reference's own frame periods: a 25 Hz take is covered throughout, and
    one lost frame at 100 Hz is a gap."""
    from tdcr.experiments.reference import Coverage

    slow = curl[::4]
    t = np.array([g.t_s for g in curl])
    assert np.all(Coverage(slow)(t[15:-15]))
    holed = curl[:100] + curl[101:]
    seen = Coverage(holed)(t)
    assert not np.any(seen[91:110]) and np.all(seen[20:89])
