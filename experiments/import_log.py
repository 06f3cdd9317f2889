"""Import a log another robot's host saved into our recording (``tdcr import-log --format modtenv1 LOG --out run.mcap``)."""

from __future__ import annotations

from pathlib import Path

from tdcr.experiments.recording import RecordingWriter
from tdcr.plants.files import output_file, require_file
from tdcr.plants.robot import RobotConfig

FORMATS = ("modtenv1",)


def run(*, log: str | Path, fmt: str = "modtenv1", out: str | Path, n_modules: int | None = None,
        accel_unit: str | float = "m/s^2", gyro_unit: str | float = "deg/s", config: RobotConfig | None = None,
        first_lines: int = 10) -> dict:
    """Read the saved log ``log`` of format ``fmt`` and write its records to the recording ``out`` (MCAP).

    ``n_modules``: the robot's N (default: the log's, from its first cycle; or ``config``'s when given);
    ``accel_unit`` / ``gyro_unit``: the printed units (:mod:`tdcr.plants.hardware.modtenv1`);
    ``config``: the robot described in the recording (default: ours with the log's N; that robot's geometry
    differs, so pass its own for anything that uses the pivot spacing). Returns the report (rows read,
    records written by type, malformed rows by kind with the first ``first_lines`` line numbers, the
    median specific force to check the accelerometer unit on).
    """
    if fmt not in FORMATS:
        raise ValueError(f"import-log: expected a format among {', '.join(FORMATS)}, got {fmt!r}")
    path = require_file(log, "log", f"a saved {fmt} log (text)")
    out_path = output_file(out, "out", suffix=".mcap")
    if config is not None and n_modules is None:
        n_modules = config.n_modules
    from tdcr.plants.hardware.modtenv1 import parse_log

    with open(path, "r", encoding="ascii", errors="replace", newline="") as f:
        records, report = parse_log((line for line in f), n_modules=n_modules, accel_unit=accel_unit,
                                    gyro_unit=gyro_unit)
    if report.n_boards is None:
        raise ValueError(f"import-log: expected at least one cycle with rows in {path}, got none "
                         f"({report.rows_read} lines read)")
    config = config or RobotConfig().with_modules(report.n_boards - 1)
    if config.n_boards != report.n_boards:
        raise ValueError(f"import-log: expected a robot of {report.n_boards} boards (the log's), got a config of "
                         f"{config.n_boards}")
    meta = {"source": fmt, "log": str(path), "format": fmt, "n_modules": config.n_modules,
            "robot_toml": config.to_toml(), "accel_unit": accel_unit, "gyro_unit": gyro_unit,
            "quaternions": "none (NaN): the log has no attitude", "import": report.as_dict(first_lines)}
    with RecordingWriter(out_path, meta) as writer:
        writer.write_all(records)
    summary = {"log": str(path), "format": fmt, "recording": str(out_path), "n_modules": config.n_modules,
               "records_written": writer.count, **report.as_dict(first_lines)}
    return summary
