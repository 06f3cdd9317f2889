"""``tdcr calibrate``: a robot's calibration from its session recordings, the same on the sim and the robot.

Reads an iron-session recording (W_i and the hard-iron offsets, per board), an
initialization-window recording (A_i, this power-up's q^0 and heading origins, the filter's noise
densities) and optionally a loaded session (the joints' axial stiffness), prints each fit's quality,
and writes ``calibration.npz`` (docs/calibration.md). A session too poor to fit is refused with what
it lacks (exit 2); a damaged recording exits 4.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from tdcr.estimation.calibrate import calibrate_window, fit_iron_session
from tdcr.estimation.calibration import CALIBRATION_KIND, RobotCalibration
from tdcr.estimation.joint_model import JointModel, load_joint_model
from tdcr.experiments.recording import RecordingDamaged, RecordingError, RecordingReader
from tdcr.experiments.replay import recording_config
from tdcr.plants.files import check_replaceable, is_npz_artifact, output_file, require_file
from tdcr.plants.robot import RobotConfig


#: the metadata keys that name which robot a recording is of (sim: the simulated robot; a real robot's logger
#: may write ``robot_id``)
ROBOT_KEYS = ("robot_id", "robot_seed")


def robot_of(metadata: dict):
    """The robot a recording names (None when it names none)."""
    return next((metadata[k] for k in ROBOT_KEYS if metadata.get(k) is not None), None)


def read_session(path: str | Path, what: str, warnings: list | None = None) -> tuple[list, dict]:
    """(records, metadata) of a session recording (calibration, excitation); a corrupt one is refused (the fit would
    rest on gaps), a truncated one or one that did not end normally is used and named in ``warnings``."""
    try:
        path = require_file(path, what, "an MCAP recording")
    except FileNotFoundError as err:
        raise RecordingError(str(err)) from None
    with open(path, "rb") as f, RecordingReader(path, fileobj=f, size=os.fstat(f.fileno()).st_size) as reader:
        records = list(reader)
        report, metadata = reader.report, reader.metadata
    if report.corrupt:
        raise RecordingDamaged(f"{what}: {path} is corrupt ({report.describe()}): record the session again")
    if warnings is not None and report.truncated:
        warnings.append(f"{what}: {path} is truncated ({report.describe()}): fitted on the records before the cut")
    elif warnings is not None and report.ended not in (None, "completed"):
        warnings.append(f"{what}: {path} ended {report.ended}")
    return records, metadata


def run(*, iron: str | Path, window: str | Path, joint_model: str | Path | JointModel, out: str | Path | None = None,
        config: RobotConfig | None = None, headings: str = "auto", field_uT: float | None = None,
        strict: bool = True, loaded: str | Path | None = None) -> dict:
    """Fit the calibration from the sessions; write it at ``out`` (if given); return the fits' quality.

    ``loaded``: a loaded-session recording (every tendon wound together in steps), for the joints' axial
    stiffness (``estimation/axial.py``); without one the calibration has none and the observer keeps the
    paper's fixed link length.

    ``config``: the robot (default: the window recording's robot_toml). ``field_uT``: the site's Earth
    field magnitude (default the robot config's ``sensors.earth_field_T``). ``strict`` False turns the
    window's refusals (motion during q^0, too few pulses, a poor alignment) into warnings.
    """
    out_path = None
    if out is not None:
        out_path = output_file(out, "out")
        check_replaceable(out_path, is_npz_artifact(CALIBRATION_KIND))
    model = load_joint_model(joint_model) if isinstance(joint_model, (str, Path)) else joint_model
    warnings: list[str] = []
    iron_records, iron_meta = read_session(iron, "iron session", warnings)
    window_records, window_meta = read_session(window, "initialization window", warnings)
    robots = {name: robot_of(meta) for name, meta in (("iron session", iron_meta), ("initialization window", window_meta))}
    if config is None:
        config = recording_config(window_meta, window)
        iron_config = recording_config(iron_meta, iron)
        if iron_config.n_boards != config.n_boards:
            raise ValueError(f"calibrate: expected both sessions of one robot, got an iron session of "
                             f"{iron_config.n_modules} modules and a window of {config.n_modules}")
    _check_one_robot(robots)
    model.check_robot(config)
    field_T = config.sensors.earth_field_T if field_uT is None else 1e-6 * float(field_uT)
    if not np.isfinite(field_T) or field_T <= 0:
        raise ValueError(f"calibrate: expected a positive Earth field in uT, got {field_uT!r}")
    iron_fits = fit_iron_session(iron_records, config.n_boards, field_T)
    W = np.array([f.iron.W for f in iron_fits])
    win = calibrate_window(window_records, model, W, config.n_boards, config.pivot_spacing_m, headings=headings,
                           strict=strict, hard_iron_T=np.array([f.iron.hard_iron_T for f in iron_fits]))
    quality = {"iron": [f.as_dict() for f in iron_fits], "window": win.quality(), "capture": win.capture.as_dict(),
               "headings": win.headings}
    stiffness = None
    if loaded is not None:
        from tdcr.estimation.axial import fit_axial_stiffness

        loaded_records, loaded_meta = read_session(loaded, "loaded session", warnings)
        robots["loaded session"] = robot_of(loaded_meta)
        _check_one_robot(robots)
        axial = fit_axial_stiffness(loaded_records, config, W)
        quality["loaded"] = axial.as_dict()
        stiffness = axial.stiffness_N_per_m
    cal = RobotCalibration(W, np.array([f.iron.hard_iron_T for f in iron_fits]), win.alignment,
                           {"source": str(window_meta.get("source", "unknown")), "iron_session": str(iron),
                            "window": str(window), "quality": quality, "field_uT": round(1e6 * field_T, 3),
                            "robot": robots.get("initialization window")},
                           q0_xyzw=win.q0_xyzw, heading_origins_rad=win.heading_origins_rad,
                           sigma_m_rad=win.sigma_m_rad, sigma_b_rad_per_sqrt_s=win.sigma_b_rad_per_sqrt_s,
                           p0_rad2=win.p0_rad2, axial_stiffness_N_per_m=stiffness)
    if out_path is not None:
        cal.save(out_path)
    return {"calibration": str(out_path) if out_path else None, "n_modules": config.n_modules,
            "iron_coverage_pct_min": min(f.as_dict()["coverage_pct"] for f in iron_fits),
            "iron_rms_uT_max": max(f.as_dict()["rms_uT"] for f in iron_fits),
            "alignment_rms_deg_max": max(q["rms_deg"] for q in quality["window"]),
            "fix_std_deg_max": max(q["fix_std_deg"] for q in quality["window"]),
            "axial_stiffness_N_per_m": None if stiffness is None else round(stiffness, 1),
            "headings": win.headings, "sigma_m_deg": round(float(np.degrees(win.sigma_m_rad)), 3),
            "sigma_b_rad_per_sqrt_s": round(win.sigma_b_rad_per_sqrt_s, 6), "p0_deg": round(float(np.degrees(np.sqrt(win.p0_rad2))), 3),
            "quality": quality, "warnings": warnings + win.warnings, "_calibration": cal}


def _check_one_robot(robots: dict) -> None:
    """Refuse sessions that name different robots (recordings that name none are taken as the same)."""
    named = {k: v for k, v in robots.items() if v is not None}
    if len(set(map(str, named.values()))) > 1:
        raise ValueError("calibrate: expected every session of one robot, got " +
                         ", ".join(f"the {k} of robot {v}" for k, v in named.items()))
