"""Every path and number the CLI takes: a clear `tdcr <verb>: error: ...`, exit status 2, no traceback, no work."""

import os
import resource
import signal
import subprocess
import sys
import time

import pytest

from tdcr.experiments.recording import RecordingReader, partial_path, read_recording

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(__file__)))


def tdcr(*args, timeout=120, **kwargs):
    return subprocess.run([sys.executable, "-m", "tdcr", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=kwargs.pop("cwd", ROOT), **kwargs)


def refused(proc, verb: str, *fragments: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"tdcr {verb}: error: "), last
    for f in fragments:
        assert f in last, last


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    a_file = root / "a_file.mcap"
    a_file.write_text("not a recording")
    return root, a_file


def test_output_paths_that_cannot_be_written_are_refused(places):
    root, a_file = places
    refused(tdcr("simulate", "--out", root), "simulate", "--out")
    refused(tdcr("simulate", "--out", ""), "simulate", "empty path")
    refused(tdcr("simulate", "--out", a_file / "run.mcap"), "simulate", "under the file")
    refused(tdcr("simulate", "--out", root / "run.png"), "simulate", "ending in .mcap")  # the plot would take it
    refused(tdcr("height-hold", "--out", root / "hh.png"), "height-hold", "ending in .mcap")
    refused(tdcr("train-joint-model", "--out", root), "train-joint-model", "got the directory")
    for verb in ("analyze", "tune", "evaluate"):
        refused(tdcr(verb, "--out", a_file), verb, "expected a directory, got the existing file")


def test_input_paths_that_are_not_files_are_refused(places):
    root, a_file = places
    refused(tdcr("simulate", "--robot", root), "simulate", "--robot", "got the directory")
    refused(tdcr("replay", root), "replay", "got the directory")
    refused(tdcr("replay", root / "none.mcap"), "replay", "does not exist")
    refused(tdcr("replay", a_file), "replay", "expected an MCAP file")
    refused(tdcr("replay", ""), "replay", "empty path")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_an_unwritable_directory_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    refused(tdcr("simulate", "--out", locked / "run.mcap"), "simulate", "permission denied")


def test_a_full_target_is_a_clear_error_and_keeps_what_was_written(tmp_path):
    out = tmp_path / "run.mcap"

    def small_files():  # the target fills up after 60 kB
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))

    proc = tdcr("simulate", "--seconds", "5", "--out", out, "--no-plot", preexec_fn=small_files)
    refused(proc, "simulate", "File too large")
    rec = read_recording(partial_path(out))
    assert rec.report.truncated and len(rec.records) > 50  # what reached the file before it filled is readable


@pytest.mark.parametrize("argv, fragment", [
    (["height-hold", "--seed", "-1"], "argument --seed: expected an integer seed in [0, 4294967295], got -1"),
    (["tune", "--seed", "-1"], "argument --seed: expected an integer seed"),
    (["simulate", "--seed", "1.5"], "argument --seed: expected an integer seed, got '1.5'"),
    (["evaluate", "--seconds", "nan"], "argument --seconds: expected a finite number in (0, 604800] s, got nan"),
    (["evaluate", "--seconds", "1e308"], "argument --seconds: expected a finite number"),
    (["evaluate", "--init-seconds", "-1"], "argument --init-seconds: expected a finite number in [1, 604800] s"),
    (["evaluate", "--cyclic-seconds", "inf"], "argument --cyclic-seconds"),
    (["simulate", "--seconds", "0"], "argument --seconds"),
    (["simulate", "--modules", "0"], "argument --modules: expected an integer in [1, 64], got 0"),
    (["height-hold", "--target-mm", "nan"], "argument --target-mm"),
    (["height-hold", "--seconds", "39"], "argument --seconds: expected a finite number in [40, 604800] s"),
    (["train-joint-model", "--epochs", "0"], "argument --epochs: expected an integer in [1, 100000], got 0"),
    (["tune", "--trials", "0"], "argument --trials"),
    (["tune", "--heartbeat-s", "0"], "argument --heartbeat-s"),
])
def test_numbers_are_checked_before_any_work(argv, fragment):
    t0 = time.monotonic()
    proc = tdcr(*argv)
    refused(proc, argv[0], fragment)
    assert time.monotonic() - t0 < 30  # refused at once, not after the work


def test_a_calibration_for_another_module_count_is_refused_naming_both(tmp_path):
    import numpy as np

    from tdcr.estimation.calibration import RobotCalibration

    run = tmp_path / "run.mcap"
    assert tdcr("simulate", "--seconds", "1", "--out", run, "--no-plot").returncode == 0
    cal = RobotCalibration(np.tile(np.eye(3), (5, 1, 1)), np.zeros((5, 3)), np.tile(np.eye(3), (5, 1, 1)))
    cal.save(tmp_path / "cal.npz")
    model = tmp_path / "model.npz"
    proc = tdcr("train-joint-model", "--poses", "300", "--sessions", "2", "--epochs", "1", "--out", tmp_path / "m.txt",
                "--json")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "m.txt").exists() and not (tmp_path / "m.txt.npz").exists()  # written where it says
    assert f'"artifact": "{tmp_path / "m.txt"}"' in proc.stdout
    os.replace(tmp_path / "m.txt", model)
    refused(tdcr("replay", run, "--observer", "fused", "--joint-model", model, "--calibration", tmp_path / "cal.npz"),
            "replay", "this robot's 9 modules (10 boards), got one for 4 modules (5 boards)")


def test_ctrl_c_finishes_the_recording_and_exits_130_with_one_line(tmp_path):
    out = tmp_path / "long.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "tdcr", "simulate", "--seconds", "600", "--out", str(out),
                             "--no-plot"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    partial = partial_path(out)
    t0 = time.monotonic()
    while not (partial.exists() and partial.stat().st_size > 300_000):  # well into the run
        assert proc.poll() is None and time.monotonic() - t0 < 120
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err.strip().count("\n") == 0 and "Traceback" not in err
    assert err.startswith("tdcr simulate: interrupted; the recording so far") and str(out) in err
    with RecordingReader(out) as r:
        records = list(r)
        assert r.report.complete and r.report.ended == "interrupted" and len(records) > 100
