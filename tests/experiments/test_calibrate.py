"""tdcr calibrate and tdcr identify on simulated sessions: the files, the quality figures, the refusals, and a
trial fused from its first frame with its power-up's calibration."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tdcr.experiments.simulate import run as simulate

CLI = [sys.executable, "-m", "tdcr.experiments.cli"]


def calibrate(sessions, iron, window, out, *extra):
    """tdcr calibrate on these files (the module's joint model), as a subprocess."""
    return subprocess.run(CLI + ["calibrate", "--iron", str(iron), "--window", str(window), "--joint-model",
                                 str(sessions / "jm.npz"), "--out", str(out), *extra], capture_output=True, text=True)


@pytest.fixture(scope="module")
def sessions(tmp_path_factory, config):
    """Robot 5's three sessions as recordings, and the cached rig-trained joint model saved beside them."""
    from tdcr.experiments.sim_robot import sim_joint_model

    d = tmp_path_factory.mktemp("sessions")
    for name, seconds, seed in (("iron-session", 90.0, 1), ("init-window", 46.0, 2), ("loaded-session", 48.0, 3)):
        simulate(scenario=name, seconds=seconds, seed=seed, robot_seed=5, out=d / f"{name}.mcap", progress=False,
                 plot=False)
    sim_joint_model(config).save(d / "jm.npz")
    return d


def test_calibrate_writes_a_calibration_with_every_part_measured(sessions, config):
    from tdcr.estimation.calibration import RobotCalibration

    out = sessions / "cal.npz"
    proc = calibrate(sessions, sessions / "iron-session.mcap", sessions / "init-window.mcap", out,
                     "--loaded", str(sessions / "loaded-session.mcap"), "--json")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert s["iron_coverage_pct_min"] >= 60.0 and s["iron_rms_uT_max"] < 1.0
    assert s["headings"] == "shared" and s["alignment_rms_deg_max"] < 8.0
    # the simulator's joints are 40 kN/m stiff; the session measures them through the coil field alone
    assert 30_000 < s["axial_stiffness_N_per_m"] < 50_000
    cal = RobotCalibration.load(out, config.n_boards)
    assert cal.q0_xyzw is not None and cal.heading_origins_rad is not None
    assert np.radians(1.0) <= cal.sigma_m_rad <= np.radians(15.0) and cal.p0_rad2 > 0
    assert cal.axial_stiffness_N_per_m == pytest.approx(s["axial_stiffness_N_per_m"], rel=1e-3)
    # every iron fit undoes its board's soft iron: W S close to a rotation-free identity
    from tdcr.plants.sim.spread import robot_spread

    soft = robot_spread(config, 5).soft_iron
    assert np.max(np.abs(np.einsum("bij,bjk->bik", cal.iron_W, soft) - np.eye(3))) < 0.02


def test_a_poor_iron_session_and_a_moving_capture_are_refused_naming_what_is_missing(sessions, tmp_path):
    short = tmp_path / "short-iron.mcap"
    simulate(scenario="iron-session", seconds=15.0, seed=1, robot_seed=5, out=short, progress=False, plot=False)
    proc = calibrate(sessions, short, sessions / "init-window.mcap", tmp_path / "c.npz")
    assert proc.returncode == 2 and "% of the sphere, expected >= 60 %" in proc.stderr, proc.stderr
    assert not (tmp_path / "c.npz").exists()
    # a "window" that starts while the robot is already bending (a 3d curl's middle): q^0 refused
    moving = tmp_path / "moving.mcap"
    from tdcr.experiments.recording import RecordingWriter, read_recording

    rec = read_recording(sessions / "init-window.mcap")
    late = [r for r in rec.records if r.t_s > 5.0]  # from inside the first stroke
    with RecordingWriter(moving, rec.metadata) as w:
        w.write_all(late)
    proc = calibrate(sessions, sessions / "iron-session.mcap", moving, tmp_path / "c.npz")
    assert proc.returncode == 2 and "during the q^0 capture" in proc.stderr, proc.stderr


def test_a_trial_in_the_windows_power_up_is_fused_from_its_first_frame(sessions, config):
    """The window and then a 25 s curl in one power-up (one plant run on): with the calibration's q^0 and heading
    origins the fused observer takes fixes from the first pulses, and replay says so."""
    from tdcr.estimation.calibrate import calibrate_window, fit_iron_session
    from tdcr.estimation.fused import FusedObserver
    from tdcr.estimation.joint_model import JointModel
    from tdcr.estimation.quaternion import QuaternionObserver
    from tdcr.experiments.metrics import score
    from tdcr.experiments.recording import read_recording
    from tdcr.plants.measurements import GroundTruth
    from tdcr.plants.sim import scenarios

    model = JointModel.load(sessions / "jm.npz")
    iron = fit_iron_session(read_recording(sessions / "iron-session.mcap").records, config.n_boards,
                            config.sensors.earth_field_T)
    W = np.array([f.iron.W for f in iron])
    window = scenarios.build("init-window", config, 8)
    plant = window.make_plant(config, 8, robot_seed=5)
    win_records = [r for frame in window.frames(plant, 46.0) for r in frame]
    fit = calibrate_window(win_records, model, W, config.n_boards, config.pivot_spacing_m)
    curl = scenarios.build("3d-curl", config, 9)
    curl = scenarios.Scenario("3d-curl", False, (), scenarios.CurlProgram(curl.curl.tendon, curl.curl.amplitude_rad,
                                                                         curl.curl.period_s, start_s=47.0), None)
    curl.start(plant)
    trial = [r for frame in curl.frames(plant, 71.0) for r in frame]
    truth = [r for r in trial if isinstance(r, GroundTruth)]
    fused = FusedObserver(config.n_boards, config.pivot_spacing_m, model, iron=W, alignment=fit.alignment,
                          q0_xyzw=fit.q0_xyzw, heading_origins_rad=fit.heading_origins_rad, p0_rad2=fit.p0_rad2,
                          sigma_m=fit.sigma_m_rad)
    est = [e for r in trial if (e := fused.update(r)) is not None]
    assert fused.headings_found == "calibration"
    first_fix = min(t for t, _, _ in fused.fixes)
    assert first_fix < trial[0].t_s + 3.0          # within the first round of pulses, not after a 45 s window
    assert fused.fix_count > 50
    chain = QuaternionObserver(config.n_boards, config.pivot_spacing_m, q0_xyzw=fit.q0_xyzw)
    s_f = score(est, truth)
    s_q = score([e for r in trial if (e := chain.update(r)) is not None], truth)
    assert s_f.backbone_rmse_mm < 1.15 * s_q.backbone_rmse_mm and s_f.backbone_rmse_mm < 6.0


def test_identify_from_the_estimate_matches_the_truth_identified_model(tmp_path):
    out = tmp_path / "model.npz"
    proc = subprocess.run(CLI + ["identify", "--plant", "sim", "--tendon", "0", "--out", str(out),
                                 "--record", str(tmp_path / "exc.mcap"), "--json"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    cmp = s["identified_vs_truth"]
    # the height map from the fused estimate within a few mm of the one from truth, over the whole ramp
    assert cmp["height_map_rms_mm"] < 3.0 and cmp["height_map_max_mm"] < 6.0 and cmp["bend_map_rms_deg"] < 3.0
    assert 100.0 < s["identified"]["height_at_range_mm"] < 140.0
    assert out.exists() and out.with_suffix(".png").exists()
    # the same identification from the recording alone gives the same model
    from tdcr.ctrl.identify import IdentifiedModel
    from tdcr.experiments.sim_robot import sim_calibration, sim_joint_model
    from tdcr.plants.robot import RobotConfig

    cfg = RobotConfig(n_modules=8)
    model = sim_joint_model(cfg)
    model.save(tmp_path / "jm.npz")
    sim_calibration(cfg, model, robot=0).save(tmp_path / "cal.npz")
    again = tmp_path / "again.npz"
    proc = subprocess.run(CLI + ["identify", "--recording", str(tmp_path / "exc.mcap"), "--joint-model",
                                 str(tmp_path / "jm.npz"), "--calibration", str(tmp_path / "cal.npz"), "--out",
                                 str(again), "--no-plot"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    a, b = IdentifiedModel.load(out), IdentifiedModel.load(again)
    np.testing.assert_allclose(a.height_map.height_m, b.height_map.height_m)
    np.testing.assert_allclose(a.bend_map.bend_rad, b.bend_map.bend_rad)
    missing = subprocess.run(CLI + ["identify", "--recording", str(tmp_path / "exc.mcap"), "--out", str(again)],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "expected --joint-model and --calibration" in missing.stderr


def test_sessions_of_two_robots_and_a_bent_loaded_session_are_refused(sessions, config, tmp_path):
    other = tmp_path / "iron-robot6.mcap"
    simulate(scenario="iron-session", seconds=5.0, seed=1, robot_seed=6, out=other, progress=False, plot=False)
    proc = calibrate(sessions, other, sessions / "init-window.mcap", tmp_path / "c.npz")
    assert proc.returncode == 2 and "expected every session of one robot" in proc.stderr, proc.stderr
    assert "robot 6" in proc.stderr and "robot 5" in proc.stderr
    # a "loaded session" that bends (the window: tendons one at a time) is no measure of axial stiffness
    from tdcr.estimation.axial import fit_axial_stiffness
    from tdcr.estimation.calibrate import CalibrationRefused
    from tdcr.experiments.recording import read_recording

    with pytest.raises(CalibrationRefused, match="expected the chain straight throughout"):
        fit_axial_stiffness(read_recording(sessions / "init-window.mcap").records, config)

