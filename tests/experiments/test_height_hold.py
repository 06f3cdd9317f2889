"""tdcr height-hold: the paper's protocol closed through the fused estimate on the simulated robot."""

import json
import subprocess
import sys

import pytest


def test_pid_reaches_holds_and_recovers_from_the_load(tmp_path):
    out = tmp_path / "hh.mcap"
    proc = subprocess.run([sys.executable, "-m", "tdcr.experiments.cli", "height-hold", "--controller", "pid",
                           "--out", str(out), "--json"], capture_output=True, text=True, check=True)
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    est, true = r["estimated"], r["true"]
    assert not r["terminated"] and r["initial_height_mm"] < 5.0
    # reaches 40 mm, holds within +-2 mm of the true height, recovers from the 500 g load (on the estimate)
    assert true["time_to_target_s"] is not None and true["settling_time_s"] is not None
    assert abs(true["hold_mean_mm"] - 40.0) + 2 * true["hold_std_mm"] < 2.0
    assert est["load_min_mm"] < 35.0                      # the load really pulled the tip down
    assert est["recovery_time_s"] is not None and abs(est["steady_state_error_mm"]) < 1.0
    # on the true height too: the observer shortens its links by the tendons' tension under the load
    assert true["recovery_time_s"] is not None and abs(true["steady_state_error_mm"]) < 1.0
    assert out.exists() and out.with_suffix(".png").stat().st_size > 10_000
    from tdcr.experiments.recording import read_recording

    rec = read_recording(out)
    assert rec.complete and rec.metadata["experiment"] == "height-hold"
    # the same trial through a simulated motion-capture take, written beside the recording and imported
    mocap = r["mocap"]
    assert (tmp_path / "hh-mocap.csv").exists() and (tmp_path / "markers-3d.toml").exists()
    assert 0.05 < mocap["reference_height_rmse_mm"] < 2.0        # placement and jitter, not zero, not a wrong frame
    assert abs(mocap["hold_mean_mm"] - true["hold_mean_mm"]) < 2 * mocap["reference_height_rmse_mm"] + 0.2
    assert abs(mocap["time_offset_ms"]) <= 100.0 and mocap["time_to_target_s"] is not None


def test_bad_protocol_arguments_are_rejected():
    from tdcr.experiments.height_hold import run

    with pytest.raises(ValueError, match="at least 40 s"):
        run(seconds=10.0, out=None)
    with pytest.raises(ValueError, match="expected plant one of sim, hardware, got 'robot'"):
        run(plant="robot", out=None)
    with pytest.raises(ValueError, match="the hardware plant expects the robot's own files, got none of: a joint "
                                         r"model \(--joint-model\), a calibration"):
        run(plant="hardware", out=None)
    with pytest.raises(ValueError, match="expected the load within the trial"):
        run(load_at_s=50.0, out=None)


def test_mpc_reaches_the_target_faster_than_pid_with_less_overshoot():
    from tdcr.experiments.height_hold import run
    from tdcr.experiments.sim_robot import height_hold_env

    env = height_hold_env(0)
    pid = run(controller="pid", env=env, out=None)["true"]
    mpc_run = run(controller="mpc", env=env, out=None)
    mpc = mpc_run["true"]
    assert mpc["time_to_target_s"] < pid["time_to_target_s"]
    assert mpc["overshoot_pct"] < pid["overshoot_pct"]
    assert mpc["settling_time_s"] is not None and mpc["settling_time_s"] < pid["settling_time_s"]
    stats = mpc_run["solver"]
    assert stats["solves"] > 500 and stats["failures"] == 0


def test_without_the_compression_model_the_loaded_tip_reads_low():
    """The paper's fixed-length chain under ~20 N of tendon tension: the true tip ends mm above the estimate."""
    from tdcr.experiments.height_hold import run
    from tdcr.experiments.sim_robot import height_hold_env

    env = height_hold_env(0, compensate_compression=False)
    r = run(env=env, out=None)
    gap = r["true"]["steady_state_mm"] - r["estimated"]["steady_state_mm"]
    assert 1.5 < gap < 6.0


def test_a_seeded_mpc_height_hold_gives_the_same_metrics_beside_cpu_load():
    """The MPC's budget (set at its median solve time, so that many solves overrun) must not change a simulated run:
    the simulated plant waits for the policy, so late solves are kept and counted (deadline "count")."""
    from tdcr.experiments.height_hold import run
    from tdcr.experiments.sim_robot import height_hold_env

    env = height_hold_env(0)
    quiet = run(controller="mpc", env=env, out=None, seed=3, gains={"budget_s": 0.002})
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = run(controller="mpc", env=env, out=None, seed=3, gains={"budget_s": 0.002})
    finally:
        for b in burners:
            b.kill()
            b.wait()
    assert quiet["solver"]["overruns"] > 0 and loaded["solver"]["overruns"] > 0
    assert loaded["solver"]["overruns"] != quiet["solver"]["solves"]  # not every solve was late
    for side in ("estimated", "true"):
        assert loaded[side] == quiet[side]
