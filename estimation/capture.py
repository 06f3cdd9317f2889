"""The q^0 capture (eq:directions): was the robot still and straight while its straight reference was taken?

Every observer captures q^0 from its first frames, and the calibration window does too; a robot
already moving, or bent, then poisons every later direction. :func:`check_capture` measures the
capture's frames, :meth:`CaptureCheck.problems` names what was wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.plants.measurements import AttitudeFrame

#: q^0 capture: the robot must be still (every board's rate and attitude scatter) and straight (tilt)
CAPTURE_MAX_RATE_RAD_S = 0.05
CAPTURE_MAX_SPREAD_RAD = np.radians(0.5)
CAPTURE_MAX_TILT_RAD = np.radians(5.0)


@dataclass(frozen=True)
class CaptureCheck:
    """How still and straight the robot was while q^0 was captured."""

    frames: int
    max_rate_rad_s: float     # the largest board angular speed (gyro)
    max_spread_rad: float     # the largest angle of a frame's attitude from the capture's mean, any board
    max_tilt_rad: float       # the largest board tilt from the vertical (the Game Rotation Vector's tilt)
    tilted_board: int

    def problems(self) -> list[str]:
        """What was wrong with the capture, each as a sentence naming what was expected ([] when nothing)."""
        out = []
        if self.max_rate_rad_s > CAPTURE_MAX_RATE_RAD_S or self.max_spread_rad > CAPTURE_MAX_SPREAD_RAD:
            out.append(f"the robot moved during the q^0 capture (boards turned at up to {self.max_rate_rad_s:.3f} rad/s "
                       f"and {np.degrees(self.max_spread_rad):.2f} deg, expected <= {CAPTURE_MAX_RATE_RAD_S} rad/s and "
                       f"{np.degrees(CAPTURE_MAX_SPREAD_RAD):.1f} deg): let it hang still before the window")
        if self.max_tilt_rad > CAPTURE_MAX_TILT_RAD:
            out.append(f"the robot was not straight during the q^0 capture (board {self.tilted_board} tilted "
                       f"{np.degrees(self.max_tilt_rad):.1f} deg from the vertical, expected <= "
                       f"{np.degrees(CAPTURE_MAX_TILT_RAD):.0f} deg): release every tendon and let it hang")
        return out

    def as_dict(self) -> dict:
        return {"frames": self.frames, "max_rate_rad_s": round(self.max_rate_rad_s, 4),
                "max_spread_deg": round(float(np.degrees(self.max_spread_rad)), 3),
                "max_tilt_deg": round(float(np.degrees(self.max_tilt_rad)), 2), "tilted_board": self.tilted_board}


def check_capture(frames: list[AttitudeFrame]) -> CaptureCheck:
    """Stillness and straightness of the frames q^0 is captured from (the first ``capture_s`` of the window)."""
    from scipy.spatial.transform import Rotation

    from tdcr.estimation.chain import mean_rotation

    if not frames:
        raise ValueError("q^0 capture: expected attitude frames, got none")
    q = np.array([f.quat_xyzw for f in frames])                       # (k, boards, 4)
    rate = max(float(np.max(np.linalg.norm(f.gyro_S, axis=1))) for f in frames)
    mean = mean_rotation(q)
    scatter = 0.0
    for f in q:
        scatter = max(scatter, float(np.max((Rotation.from_quat(f) * Rotation.from_quat(mean).inv()).magnitude())))
    # a Game Rotation Vector's tilt is referenced to gravity: board z from the vertical (the mount's few tenths
    # of a degree included)
    z = Rotation.from_quat(mean).apply([0.0, 0.0, 1.0])
    tilt = np.arccos(np.clip(np.abs(z[:, 2]), -1.0, 1.0))
    return CaptureCheck(len(frames), rate, scatter, float(np.max(tilt)), int(np.argmax(tilt)))
