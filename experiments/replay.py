"""Replay a recording through an observer variant, with metrics when it has ground truth, in constant memory.

The recording is streamed (one chunk at a time) through the observer. With ground truth in the file
the scores take a second pass over the same stream (:class:`tdcr.experiments.metrics.StreamingScore`):
the first fits the comparison frame, the second sums the errors in it. Nothing grows with the
recording's length, so a 32-minute static hold replays like a 20 s trial.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Iterator

import numpy as np

from tdcr.estimation.estimate import Health
from tdcr.estimation.inputs import check_round
from tdcr.estimation.observers import make_observer
from tdcr.experiments.reference import Coverage
from tdcr.experiments.metrics import StreamingScore
from tdcr.experiments.recording import RecordingError, RecordingReader
from tdcr.plants.config_io import ConfigError
from tdcr.plants.files import require_file
from tdcr.plants.measurements import AttitudeFrame, GroundTruth, MagRound
from tdcr.plants.robot import RobotConfig


def recording_config(metadata: dict, path: str | Path) -> RobotConfig:
    """The robot a recording names in its ``robot_toml`` (checked as a whole; defaults if it names none)."""
    toml = metadata.get("robot_toml")
    if toml is None:
        return RobotConfig()
    if not isinstance(toml, str):
        raise RecordingError(f"recording: {path}: expected robot_toml as TOML text, got {type(toml).__name__}")
    try:
        return RobotConfig.from_dict(tomllib.loads(toml))
    except tomllib.TOMLDecodeError as err:
        raise RecordingError(f"recording: {path}: expected valid TOML in robot_toml, got a syntax error: {err}") from None
    except ConfigError as err:
        raise RecordingError(f"recording: {path}: its robot_toml: {err}") from None


def run(*, recording: str | Path, observer: str = "quaternion", joint_model: str | Path | None = None,
        calibration: str | Path | None = None, window_s: float = 45.0, score_from_s: float | None = None,
        same_power_up: bool = False, headings: str = "auto", mocap: str | Path | None = None,
        markers: str | Path | None = None, mocap_start_s: float = 0.0) -> dict:
    """Feed every record of ``recording`` to ``observer``; return a summary and, with truth, the scores.

    ``joint_model`` is the artifact the ``fused`` and ``magnetic`` variants need; ``calibration`` a
    saved robot calibration (W_i, A_i, noise densities). Without one W_i is the identity and A_i is
    fitted in the recording's first ``window_s`` after the q^0 capture. ``same_power_up``: the recording
    was made in the power-up of the calibration's window, so its q^0 and heading origins hold and the
    trial is fused from its first frame (no window). ``score_from_s``: scoring starts this long after
    the first attitude frame (default: the window's end for ``fused`` and ``magnetic`` without
    ``same_power_up``, else at once; give it to score every variant over the same span). ``headings``:
    the window's heading origins ("auto", "shared", "fit", "earth"); with a calibration, ``window_s=0`` and
    ``headings="shared"`` build the env's observer (compression included when the calibration has a
    stiffness). The file is opened once and every pass reads the same bytes (even if the path is replaced
    or a live ``.partial`` grows meanwhile). The summary carries the read report
    (``complete``, ``corrupt``, ``truncated``, ``damage``, ``records_lost``, ``ended``), how many
    estimates carried each health flag, and ``warnings``; a damaged file is scored on what survived.

    ``mocap``: score against a Motive CSV take instead of the recording's own truth (``markers``: its marker
    map, docs/mocap.md; ``mocap_start_s``: the recording's time at the take's first frame, from your sync;
    the scoring then fits the residual offset within +-0.1 s). Estimates where the take lost the tip are
    not scored.
    """
    try:
        path = require_file(recording, "recording", "an MCAP file")
    except FileNotFoundError as err:
        raise RecordingError(str(err)) from None
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        with RecordingReader(path, fileobj=f, size=size) as reader:
            metadata = reader.metadata
        reference = _mocap_reference(mocap, markers, mocap_start_s, recording_config(metadata, path))
        return _replay(path, f, size, metadata, observer, joint_model, calibration, window_s, score_from_s,
                       same_power_up, headings, reference)


def _mocap_reference(mocap, markers, start_s: float, config) -> dict | None:
    """The take's reconstructed truth and what the import met, or None without a take."""
    if mocap is None and markers is None:
        return None
    if mocap is None or markers is None:
        raise ValueError("replay: expected a Motive CSV take and its marker map together (--mocap and --markers), "
                         f"got only the {'take' if markers is None else 'marker map'}")
    if not np.isfinite(start_s):
        raise ValueError(f"replay: mocap_start_s: expected a finite time in seconds, got {start_s!r}")
    from tdcr.experiments.motive import read_motive_csv, reconstruct
    from tdcr.plants.mocap import MarkerMap

    marker_map = MarkerMap.load(markers)
    marker_map.check_robot(config.n_modules)
    take, csv_report = read_motive_csv(mocap, marker_map.up_axis)
    truth, rec = reconstruct(take, marker_map, config.pivot_spacing_m, start_s=start_s)
    if len(truth) < 2:
        raise ValueError(f"replay: expected a take that sees the robot's tip, got {len(truth)} usable frames of "
                         f"{rec.frames} in {mocap} ({rec.dropped_frames} dropped: the tip segment lost, or a chain "
                         "that broke its links' lengths)")
    return {"truth": truth, "coverage": Coverage(truth), "summary": {"file": str(mocap), "take": take.take_name, **rec.as_dict(),
                                        "rows_malformed": csv_report.rows_malformed,
                                        "first_malformed_row": csv_report.first_malformed_row}}


def _replay(path: Path, f, size: int, metadata: dict, observer: str, joint_model, calibration, window_s: float,
            score_from_s: float | None, same_power_up: bool, headings: str, reference: dict | None = None) -> dict:
    from tdcr.plants.checks import check_seconds

    check_seconds(window_s, "window_s", allow_zero=True)
    if score_from_s is not None:
        check_seconds(score_from_s, "score_from_s", allow_zero=True)
    if same_power_up and calibration is None:
        raise ValueError("replay: same_power_up: expected a calibration (its q^0 and heading origins), got none")
    capture_s = 0.5
    # a recording whose boards report no attitude (an imported log of the predecessor robot): no window either
    attitude = not str(metadata.get("quaternions", "")).startswith("none")
    if score_from_s is None:  # a window only the magnetic variants have: theirs is not scored
        window = observer in ("fused", "magnetic") and not same_power_up and attitude
        score_from_s = capture_s + window_s if window else 0.0
    config = recording_config(metadata, path)
    model = cal = None
    if joint_model is not None:
        from tdcr.estimation.joint_model import load_joint_model

        model = load_joint_model(joint_model)
    if calibration is not None:
        from tdcr.estimation.calibration import RobotCalibration

        cal = RobotCalibration.load(calibration, config.n_boards)
    opts = {"joint_model": model, "calibration": cal, "init_s": window_s, "same_power_up": same_power_up,
            "headings": headings, "attitude": attitude}
    make_observer(observer, config, **opts)  # bad arguments fail before any reading
    last: dict = {}

    def stream() -> Iterator:
        """One pass: the recording's truth and the observer's estimates, in file order."""
        obs = make_observer(observer, config, **opts)
        frames = estimates = 0
        t_first = None
        flags = {flag.name: 0 for flag in Health if flag}
        if reference is not None:     # the take's truth, all of it first (the pairing holds what it needs)
            yield from reference["truth"]
        with RecordingReader(path, fileobj=f, size=size) as r:
            for record in r:
                if isinstance(record, GroundTruth):
                    if reference is None and t_first is not None and record.t_s >= t_first + score_from_s:
                        yield record
                    continue
                if isinstance(record, AttitudeFrame):
                    t_first = record.t_s if t_first is None else t_first
                    if record.n_boards != config.n_boards:
                        raise RecordingError(f"recording: {path}: expected attitude frames of {config.n_boards} "
                                             f"boards (its robot_toml), got one of {record.n_boards} at t = {record.t_s} s")
                    frames += 1
                elif isinstance(record, MagRound):
                    check_round(record, config.n_boards)  # whichever observer: a round of this robot
                e = obs.update(record)
                if e is not None:
                    estimates += 1
                    for flag in Health:
                        if flag and np.any(e.health & flag):
                            flags[flag.name] += 1
                    if e.t_s >= t_first + score_from_s and (reference is None or reference["coverage"](e.t_s)[0]):
                        yield e
            seen = (r.report.digest, r.report.records, [str(d) for d in r.report.damage], frames, estimates)
            if "seen" in last and last["seen"] != seen:  # the same open file, rewritten in place meanwhile
                raise RecordingError(f"recording: {path}: expected the same content in both passes of the replay, got "
                                     "another: the file was rewritten while it was read; replay it again")
            last.update(report=r.report, observer=obs, frames=frames, estimates=estimates, flags=flags, seen=seen,
                        t_first=t_first)

    scorer = StreamingScore()
    fit = scorer.fit_pass()
    for item in stream():
        fit.truth(item) if isinstance(item, GroundTruth) else fit.estimate(item)
    report, obs = last["report"], last["observer"]
    if last["frames"] == 0:
        topics = ", ".join(sorted(report.ignored_topics)) or "none"
        raise RecordingError(f"recording: {path}: expected attitude frames on /tdcr/attitude, got none "
                             f"(other topics: {topics}; {report.describe()})")
    if fit.truths and fit.estimates:
        fit.finish()
        errors = scorer.error_pass()
        for item in stream():
            errors.truth(item) if isinstance(item, GroundTruth) else errors.estimate(item)
        errors.finish()
        report, obs = last["report"], last["observer"]
    warnings = []
    out = {"recording": str(path), "observer": observer, **report.as_dict(),
           "attitude_frames": last["frames"], "estimates": last["estimates"], "n_modules": config.n_modules,
           "robot": "its robot_toml" if "robot_toml" in metadata else "default (the recording names none)",
           "estimates_flagged": {k: v for k, v in last["flags"].items() if v}}
    if report.ended not in (None, "completed"):
        warnings.append(f"the run ended {report.ended}")
    if last["frames"] and last["estimates"] == 0:
        quaternions = metadata.get("quaternions")
        why = (f"the recording's boards report no attitude ({quaternions}): run the magnetic or accel variant"
               if quaternions else "see the q^0 capture's problems, if any")
        warnings.append(f"the {observer} observer gave no estimate from {last['frames']} attitude frames; {why}")
    if out["estimates_flagged"].get("BAD_QUATERNION") and attitude:
        warnings.append(f"{out['estimates_flagged']['BAD_QUATERNION']} estimates held a board's last good attitude "
                        "(NaN or non-unit quaternions in the recording)")
    out["scored_from_s"] = score_from_s
    chain = getattr(obs, "chain", obs)
    capture = getattr(chain, "capture", None)
    if capture is not None:
        out["q0_capture"] = capture.as_dict()
        warnings.extend(capture.problems())
    if observer in ("fused", "magnetic"):
        out["window_s"] = 0.0 if same_power_up else window_s
        out["magnetic_fixes"] = obs.fix_count
        out["fixes_gated"] = dict(obs.fixes_gated)
        out["headings_found"] = obs.headings_found
        out["heading_origins_deg"] = np.degrees(obs.heading).round(2).tolist()
        out["initialization_window_done"] = obs.headings_found is not None or obs.fix_count > 0
        if obs.fix_count == 0:
            warnings.append(f"no magnetic fix was applied (the recording ends before the {obs.init_s:g} s "
                            "initialization window, or holds no usable coil pulses): these estimates are the "
                            "quaternion chain's (use --window-s for a shorter window, or a calibration made in "
                            "this power-up with --same-power-up)")
    if fit.truths == 0 and fit.estimates == 0 and last["estimates"] > 0:
        warnings.append(f"nothing was scored: the recording ends before scoring starts ({score_from_s:g} s after its "
                        "first frame; --score-from-s sets it)")
    if reference is not None:
        m = out["mocap"] = reference["summary"]
        if m["rows_malformed"]:
            warnings.append(f"the take had {m['rows_malformed']} malformed rows (first at row {m['first_malformed_row']}): "
                            "skipped, no later row moved")
        if m["dropped_frames"]:
            warnings.append(f"the take lost the tip in {m['dropped_frames']} of {m['frames']} frames: estimates there "
                            "are not scored")
        if fit.truths and not fit.estimates:
            warnings.append("the take and the recording do not overlap in time (check --mocap-start-s)")
    if fit.truths and fit.estimates:
        out.update(scorer.scores().as_dict())
        if reference is not None and abs(out["time_offset_ms"]) >= 1e3 * 0.1 - 1e-6:
            warnings.append("the fitted time offset sits at the end of its +-0.1 s grid: the take's start "
                            "(--mocap-start-s) is probably off")
    out["warnings"] = warnings
    return out
