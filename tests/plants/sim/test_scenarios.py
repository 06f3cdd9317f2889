"""Scenarios: determinism under a seed, and what makes each one the paper's."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tdcr.plants.measurements import GroundTruth, records_equal
from tdcr.plants.sim import scenarios


def drive(sc, plant, seconds):
    return [r for frame in sc.frames(plant, seconds) for r in frame]


@pytest.mark.parametrize("name", scenarios.NAMES)
def test_same_seed_same_bits_other_seed_other_run(config, name):
    a = drive(scenarios.build(name, config, 4), scenarios.build(name, config, 4).make_plant(config, 4), 2.0)
    sc = scenarios.build(name, config, 4)
    b = drive(sc, sc.make_plant(config, 4), 2.0)
    assert len(a) == len(b) and all(records_equal(x, y) for x, y in zip(a, b))
    sc = scenarios.build(name, config, 5)
    c = drive(sc, sc.make_plant(config, 5), 2.0)
    assert not all(records_equal(x, y) for x, y in zip(a, c))


def test_2d_curl_stays_in_its_plane_and_curls(config):
    sc = scenarios.build("2d-curl", config, 1)
    truth = [r for r in drive(sc, sc.make_plant(config, 1), 8.0) if isinstance(r, GroundTruth)]
    y = np.array([t.backbone_W[:, 1] for t in truth])
    assert np.abs(y).max() < 1e-6
    assert max(t.tip_height_m(config.pivot_spacing_m) for t in truth) > 0.03


def test_2d_obstacle_touches_the_box(config):
    sc = scenarios.build("2d-obstacle", config, 0)
    plant = sc.make_plant(config, 0)
    contacts = 0
    for _ in sc.frames(plant, sc.curl.start_s + sc.curl.period_s / 2):
        contacts = max(contacts, plant.data.ncon)
    assert contacts > 0


def test_3d_hand_bends_with_slack_tendons(config):
    sc = scenarios.build("3d-hand", config, 2)
    truth = [r for r in drive(sc, sc.make_plant(config, 2), 12.0) if isinstance(r, GroundTruth)]
    tip = np.array([t.backbone_W[-1] for t in truth])
    assert np.ptp(tip[:, 0]) > 0.03 and np.ptp(tip[:, 1]) > 0.03  # moved in 3D
    # servos torque-off: only backdrive friction (0.5 N, plus one step's lag when jerked) loads a tendon
    tension = np.array([t.tendon_tension_N for t in truth])
    assert tension.mean() < 0.5 and tension.max() < 3.5


def test_drift_recordings_cycle_and_hold(config):
    """cyclic: half a spool turn in 10 s cycles, back to the start each cycle; hold: up in 5 s and stays."""
    cyc = scenarios.build("cyclic", config, 0)
    c = cyc.curl
    assert c.amplitude_rad == pytest.approx(np.pi) and c.period_s == 10.0
    assert c.target_rad(c.start_s + 5.0) == pytest.approx(np.pi) and c.target_rad(c.start_s + 30.0) == pytest.approx(0.0)
    hold = scenarios.build("hold", config, 0)
    h = hold.curl
    for t in (h.start_s + 5.0, h.start_s + 7.0, h.start_s + 600.0):
        assert h.target_rad(t) == pytest.approx(np.pi) and h.target_rate_rad_s(t) == 0.0
    truth = [r for r in drive(hold, hold.make_plant(config, 0), 9.0) if isinstance(r, GroundTruth)]
    heights = np.array([g.tip_height_m(config.pivot_spacing_m) for g in truth if g.t_s > 7.0])
    assert heights.min() > 0.005 and np.ptp(heights) < 0.002  # curled, and held still


def test_unknown_scenario_is_named_in_the_error(config):
    with pytest.raises(ValueError, match="expected one of 2d-curl, 2d-obstacle, 3d-curl, 3d-hand, cyclic, hold, iron-session, init-window, loaded-session, got 'curl'"):
        scenarios.build("curl", config, 0)


def test_cli_simulate_writes_a_recording_and_a_plot(tmp_path):
    out = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "simulate", "--scenario", "3d-curl", "--seconds", "2",
                           "--seed", "1", "--out", str(out), "--json"], capture_output=True, text=True, check=True)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["attitude_frames"] >= 30 and summary["frame_rate_hz"] == pytest.approx(16.7, abs=0.6)
    assert out.exists() and out.with_suffix(".png").exists()
    bad = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "simulate", "--seconds", "-1", "--out", str(out)],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "argument --seconds: expected a finite number in (0, 604800] s, got -1" in bad.stderr
