"""The servo bench verbs: ``tdcr servos`` (scan and report) and ``tdcr jog`` (take up slack by hand)."""

from __future__ import annotations

import math
import time

import numpy as np

from tdcr.plants.hardware.dynamixel import ServoFault, TendonDrive
from tdcr.plants.robot import RobotConfig


def _drive(config: RobotConfig, port: str | None, baud: int | None, ids: tuple[int, ...] | None) -> TendonDrive:
    hw = config.hardware
    if ids is not None:
        if len(ids) != config.tendons.count or len(set(ids)) != len(ids):
            raise ValueError(f"servos: expected {config.tendons.count} distinct IDs (one per tendon, in tendon order), "
                             f"got {list(ids)}")
        from dataclasses import replace

        hw = replace(hw, servo_ids=tuple(ids))
        config = replace(config, hardware=hw)
    return TendonDrive(config.hardware, config.spool, port=port, baud=baud)


def scan(*, config: RobotConfig | None = None, port: str | None = None, baud: int | None = None,
         ids: tuple[int, ...] | None = None) -> dict:
    """Every servo's model, firmware, mode, limits, error status, position and temperature, read without writing.

    Returns {"port", "baud", "servos": [...], "missing": [ids], "faulted": [ids], "ok": bool}.
    """
    config = config or RobotConfig()
    drive = _drive(config, port, baud, ids)
    try:
        rows = drive.scan()
    finally:
        drive.close()
    missing = [r["id"] for r in rows if not r["found"]]
    wrong = [r["id"] for r in rows if r["found"] and r["model_number"] != config.hardware.servo_model_number]
    faulted = [r["id"] for r in rows if r["found"] and r["hardware_error_status"]]
    return {"port": drive.port, "baud": drive.baud, "servos": rows, "missing": missing, "wrong_model": wrong,
            "faulted": faulted, "answers_at_baud": drive.answers_at_baud, "ok": not (missing or wrong or faulted)}


def jog(*, config: RobotConfig | None = None, port: str | None = None, baud: int | None = None, tendon: int,
        velocity_rad_s: float, seconds: float, on_state=None) -> dict:
    """Turn one tendon's spool at ``velocity_rad_s`` for ``seconds`` (the others torque-off), then stop.

    Ctrl-C stops it the same way (zero velocity, torque off); a fault stops every servo and raises
    :class:`ServoFault` naming the servo and its error bit. ``on_state`` is called with each polled SpoolState.
    Returns {"tendon", "seconds", "travel_rad", "travel_mm"}.
    """
    config = config or RobotConfig()
    k = config.tendons.count
    if isinstance(tendon, bool) or not isinstance(tendon, int) or not 0 <= tendon < k:
        raise ValueError(f"jog: tendon: expected an integer in [0, {k - 1}], got {tendon!r}")
    limit = config.spool.velocity_limit_rad_s
    if not (math.isfinite(velocity_rad_s) and abs(velocity_rad_s) <= limit):
        raise ValueError(f"jog: velocity: expected a finite spool velocity within +-{limit:.3f} rad/s (the Velocity "
                         f"Limit), got {velocity_rad_s!r}")
    if not (math.isfinite(seconds) and 0 < seconds <= 600):
        raise ValueError(f"jog: seconds: expected a duration in (0, 600] s, got {seconds!r}")
    drive = _drive(config, port, baud, None)
    torque = np.zeros(k, dtype=bool)
    torque[tendon] = True
    command = np.zeros(k)
    command[tendon] = velocity_rad_s
    period = 1.0 / config.hardware.poll_rate_hz
    start = None
    try:
        drive.open(torque)
        first = drive.poll()
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            drive.command(command)
            state = drive.poll()
            if state is not None:
                start = first if start is None else start
                last = state
                if on_state is not None:
                    on_state(state)
            time.sleep(max(0.0, period - (time.monotonic() - t0) % period))
        drive.command(np.zeros(k))
    finally:
        drive.close()
    travel = float(last.position_rad[tendon] - first.position_rad[tendon]) if start is not None else 0.0
    return {"tendon": tendon, "seconds": seconds, "travel_rad": travel,
            "travel_mm": 1e3 * travel * config.spool.radius_m, "events": [f"{e.kind}: {e.message}" for e in drive.events]}


__all__ = ["scan", "jog", "ServoFault"]
