"""Gain tuning: the cost, a local study, and one study shared by two worker processes through PostgreSQL."""

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from tdcr.ctrl.protocol import HeightHoldProtocol, Trace
from tdcr.ctrl.tuning import FAILED_COST, height_hold_cost


def _trace(h, t, **flags):
    base = dict(initial_height_m=0.0, rejected=False, terminated=False, terminated_because=None)
    base.update(flags)
    return Trace(t, h, h, np.zeros_like(t), np.zeros_like(t), **base)


def test_cost_adds_settling_recovery_overshoot_and_error():
    p = HeightHoldProtocol()
    t = np.arange(0.0, 40.0, 0.05)
    h = 0.040 * (1 - np.exp(-t / 1.0))
    after = t >= 24.0
    h[after] -= 0.009 * np.exp(-(t[after] - 24.0) / 1.0)
    cost = height_hold_cost(_trace(h, t), p)
    assert cost == pytest.approx(np.log(20.0) + np.log(4.5), abs=0.15)  # settle + recover, no overshoot, no error
    assert height_hold_cost(_trace(h, t, terminated=True), p) == FAILED_COST
    # a robot without a scorer (no truth, no reference): its scored height is NaN; the tuner then costs the estimate
    unscored = Trace(t, h, np.full_like(t, np.nan), np.zeros_like(t), np.zeros_like(t), initial_height_m=0.0,
                     rejected=False, terminated=False, terminated_because=None)
    assert height_hold_cost(unscored, p) == FAILED_COST
    assert height_hold_cost(unscored, p, on="estimated") == pytest.approx(cost)
    assert height_hold_cost(_trace(h, t, rejected=True), p) == FAILED_COST
    never = height_hold_cost(_trace(0.040 + 0.005 * np.sin(t), t), p)
    assert never > 2 * p.seconds  # never settles, never recovers


def test_a_local_study_runs_on_two_robots_and_resumes(tmp_path):
    import optuna

    from tdcr.ctrl.tuning import tune
    from tdcr.experiments.sim_robot import height_hold_env, true_tip_height

    kw = dict(study="local", trials=1, robots=2, out_dir=tmp_path, progress=False, make_env=height_hold_env,
              scored_height=true_tip_height)
    first = tune(**kw)
    again = tune(**kw)
    assert first["trials_in_study"] == 1 and again["trials_in_study"] == 2
    assert (tmp_path / "local.db").exists()
    assert first["study"] == again["study"] == "local" and first["storage"] == again["storage"]
    # the study as stored, read back without tune: the resumed run added its trial to the first one's
    stored = optuna.load_study(study_name="local", storage=f"sqlite:///{(tmp_path / 'local.db').resolve()}")
    trials = sorted(stored.trials, key=lambda t: t.number)
    assert [t.state for t in trials] == [optuna.trial.TrialState.COMPLETE] * 2
    # the earlier trial is kept as it was: it is what the first run reported (its only trial, so its best)
    assert trials[0].value == pytest.approx(first["best_value"], abs=5e-5)
    assert trials[0].params == pytest.approx(first["best_params"], abs=5e-5)
    # each trial ran both robots and scores their mean cost
    for t in trials:
        assert len(t.user_attrs["costs"]) == 2 and t.value == pytest.approx(np.mean(t.user_attrs["costs"]), rel=1e-12)
    # the reported best is the study's, over both runs' trials (values and gains rounded to 4 decimals)
    best = min(trials, key=lambda t: t.value)
    assert again["best_value"] == pytest.approx(best.value, abs=5e-5)
    assert set(again["best_params"]) == {"kp", "ki", "kd"}
    assert again["best_params"] == pytest.approx(best.params, abs=5e-5)


def _postgres_bin(name):
    found = shutil.which(name)
    if found:
        return found
    for d in sorted(Path("/usr/lib/postgresql").glob("*/bin"), reverse=True):
        if (d / name).exists():
            return str(d / name)
    return None


@pytest.fixture
def postgres(tmp_path):
    """A throwaway PostgreSQL server on a unix socket (run as the postgres user when we are root)."""
    initdb, pg_ctl = _postgres_bin("initdb"), _postgres_bin("pg_ctl")
    if initdb is None or pg_ctl is None:
        if os.environ.get("CI"):
            pytest.fail("PostgreSQL is not installed (.ci/run installs it)")
        pytest.skip("PostgreSQL server binaries not installed")
    as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    # the server's own folder, outside pytest's root-only tmp tree so that the postgres user can reach it
    root = Path(tempfile.mkdtemp(prefix="tdcr-pg-", dir="/tmp"))
    data, sock = root / "pg", root / "sock"
    data.mkdir()
    sock.mkdir()
    if as_user:
        for p in (root, data, sock):
            shutil.chown(p, "postgres")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    subprocess.run(as_user + [initdb, "-D", str(data), "-A", "trust", "-U", "tdcr"], check=True, capture_output=True)
    subprocess.run(as_user + [pg_ctl, "-D", str(data), "-w", "-l", str(root / "pg.log"), "-o",
                              f"-p {port} -k {sock} -c listen_addresses=''", "start"], check=True, capture_output=True)
    try:
        import psycopg

        with psycopg.connect(dbname="postgres", user="tdcr", host=str(sock), port=port, autocommit=True) as conn:
            conn.execute("CREATE DATABASE tune")
        yield f"postgresql://tdcr@/tune?host={sock}&port={port}"  # the README's form: the db extra's driver
    finally:
        subprocess.run(as_user + [pg_ctl, "-D", str(data), "-m", "fast", "stop"], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


def test_two_workers_share_one_study_through_postgresql(postgres, tmp_path):
    import optuna

    optuna.create_study(study_name="shared", storage=postgres, direction="minimize")
    cmd = [sys.executable, "-m", "tdcr.experiments.cli", "tune", "--storage", postgres, "--study", "shared",
           "--trials", "2", "--robots", "1", "--json"]
    workers = [subprocess.Popen(cmd + ["--seed", str(k), "--out", str(tmp_path)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True) for k in range(2)]
    outs = [w.communicate(timeout=600) for w in workers]
    for w, (out, err) in zip(workers, outs):
        assert w.returncode == 0, err
    summaries = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    study = optuna.load_study(study_name="shared", storage=postgres)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 4
    assert len({t.user_attrs["worker_pid"] for t in done}) == 2       # both workers wrote into the one study
    assert max(s["trials_in_study"] for s in summaries) == 4            # the last to finish saw all four
    assert study.best_value == min(t.value for t in done)


def _wait_for(predicate, timeout_s: float, what: str):
    import time

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def test_a_killed_workers_trial_is_failed_and_retried(tmp_path):
    """A worker SIGKILLed mid-trial leaves it RUNNING; past three silent heartbeats the next worker fails it and
    runs its parameters again (the default local storage, SQLite)."""
    import signal
    import time

    import optuna

    url = f"sqlite:///{tmp_path / 'killed.db'}"
    cmd = [sys.executable, "-m", "tdcr", "tune", "--storage", url, "--study", "killed", "--trials", "1",
           "--robots", "1", "--heartbeat-s", "1", "--seconds", "120", "--json", "--out", str(tmp_path)]
    from tdcr.ctrl.pid import PIDGains

    gains = PIDGains()  # the default gains hold the robot: the victim's trial runs its whole (long) protocol
    optuna.create_study(study_name="killed", storage=url, direction="minimize").enqueue_trial(
        {"kp": gains.kp, "ki": gains.ki, "kd": gains.kd})
    victim = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def running():
        try:
            study = optuna.load_study(study_name="killed", storage=url)
        except Exception:  # not created yet
            return None
        return [t for t in study.trials if t.state == optuna.trial.TrialState.RUNNING and "worker_pid" in t.user_attrs
                and len(t.params) == 3]  # its gains drawn: the height hold has begun

    try:
        (doomed,) = _wait_for(running, 300, "the first worker's trial to run")
        time.sleep(1.0)  # it has been beating (the trial takes several seconds)
    finally:
        victim.send_signal(signal.SIGKILL)
        victim.wait()
    assert doomed.user_attrs["worker_pid"] == victim.pid
    study = optuna.load_study(study_name="killed", storage=url)
    assert study.trials[doomed.number].state == optuna.trial.TrialState.RUNNING   # left behind by the dead worker
    time.sleep(3.5)  # three silent beats
    rescue = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert rescue.returncode == 0, rescue.stderr
    trials = optuna.load_study(study_name="killed", storage=url).trials
    assert trials[doomed.number].state == optuna.trial.TrialState.FAIL
    (retry,) = [t for t in trials if t.number != doomed.number]
    assert retry.state == optuna.trial.TrialState.COMPLETE and retry.params == doomed.params
    assert doomed.params == {"kp": gains.kp, "ki": gains.ki, "kd": gains.kd}
    assert optuna.storages.RetryHeartbeatStaleTrialCallback.retried_trial_number(retry) == doomed.number
    summary = json.loads(rescue.stdout.strip().splitlines()[-1])
    assert summary["trials_in_study"] == 2 and retry.user_attrs["worker_pid"] != victim.pid


def test_a_study_is_for_one_controller_and_one_trial_length_and_a_plain_name(tmp_path):
    from tdcr.ctrl.tuning import open_study

    open_study("one", None, out_dir=tmp_path, controller="pid", seconds=40.0)
    open_study("one", None, out_dir=tmp_path, controller="pid", seconds=40.0)  # the same again: resumed
    with pytest.raises(ValueError, match="holds trials of controller 'pid', got 'mpc'"):
        open_study("one", None, out_dir=tmp_path, controller="mpc", seconds=40.0)
    with pytest.raises(ValueError, match="holds trials of seconds 40.0, got 45.0"):
        open_study("one", None, out_dir=tmp_path, controller="pid", seconds=45.0)
    for bad in ("", "a/b", "../out", ".hidden"):
        with pytest.raises(ValueError, match="study: expected a name of letters"):
            open_study(bad, None, out_dir=tmp_path)
    with pytest.raises(ValueError, match="expected a study storage that can be opened"):
        open_study("x", f"sqlite:///{tmp_path}/no/such/dir/x.db")


def test_a_study_made_before_its_attributes_is_known_by_its_trials(tmp_path):
    import optuna

    from tdcr.ctrl.tuning import open_study

    url = f"sqlite:///{tmp_path / 'legacy.db'}"
    old = optuna.create_study(study_name="legacy", storage=url)
    old.add_trial(optuna.trial.create_trial(params={"kp": 5.0}, distributions={
        "kp": optuna.distributions.FloatDistribution(1.0, 10.0)}, value=3.0))
    with pytest.raises(ValueError, match="holds trials of controller 'pid', got 'mpc'"):
        open_study("legacy", url, controller="mpc", seconds=40.0)
    opened, _ = open_study("legacy", url, controller="pid", seconds=40.0)
    assert opened.user_attrs["controller"] == "pid"
    (tmp_path / "broken.journal").write_text("garbage")
    with pytest.raises(ValueError, match="broken.journal"):
        open_study("broken", None, out_dir=tmp_path)
