"""The records every plant emits: the wire contract between plants and observers.

The simulated plant and the hardware stream deliver the same types with the
same content and the timestamps the bus master stamps (integer microseconds
of the master clock, held here as seconds). Ground truth, which only the sim
has and only evaluation may read, travels beside them as ``GroundTruth``.

Board ``b`` (0 = base) reports in its own sensor frame S. Quaternions are
scalar-last (x, y, z, w), as the BNO086 reports them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Union

import numpy as np
from scipy.spatial.transform import Rotation

NO_COIL = -1


def _readonly(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


def _shapes(record: str, t_s: float, **arrays: tuple[np.ndarray, tuple]) -> None:
    """Refuse a record whose arrays do not have the shapes they must share (``None`` in a shape: any length),
    or whose stamp is not a finite number. (Every record the plants emit passes here: kept cheap.)"""
    if not (isinstance(t_s, (int, float, np.floating)) and math.isfinite(t_s)):
        raise ValueError(f"{record}: expected a finite stamp in s, got {t_s!r}")
    for name, (a, shape) in arrays.items():
        got = np.shape(a)
        if got != shape and (len(got) != len(shape) or any(w is not None and g != w for g, w in zip(got, shape))):
            want = str(tuple("k" if w is None else w for w in shape)).replace("'", "")
            raise ValueError(f"{record} at t = {t_s} s: expected {name} of shape {want}, got {got}")


@dataclass(frozen=True, eq=False)
class AttitudeFrame:
    """One sweep of 96-byte blocks over all boards.

    Attributes
    ----------
    t_s : master stamp of the sweep's last block
    board_t_s : (n_boards,) stamp of each board's block
    quat_xyzw : (n_boards, 4) Game Rotation Vector, board S in its own heading frame
    accel_S : (n_boards, 3) specific force, m/s^2 (+g along world +z at rest)
    gyro_S : (n_boards, 3) angular velocity, rad/s
    mag_S : (n_boards, 3) the magnetometer's latest conversion at the block read, T (coil off)
    """

    t_s: float
    board_t_s: np.ndarray
    quat_xyzw: np.ndarray
    accel_S: np.ndarray
    gyro_S: np.ndarray
    mag_S: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.board_t_s)
        _shapes("attitude frame", self.t_s, board_t_s=(self.board_t_s, (n,)), quat_xyzw=(self.quat_xyzw, (n, 4)),
                accel_S=(self.accel_S, (n, 3)), gyro_S=(self.gyro_S, (n, 3)), mag_S=(self.mag_S, (n, 3)))
        _readonly(self.board_t_s, self.quat_xyzw, self.accel_S, self.gyro_S, self.mag_S)

    @property
    def n_boards(self) -> int:
        return len(self.board_t_s)

    def rotations(self) -> Rotation:
        """The boards' reported attitudes as one Rotation of length n_boards."""
        return Rotation.from_quat(self.quat_xyzw)


@dataclass(frozen=True, eq=False)
class MagRound:
    """One polling round of 12-byte magnetometer blocks during a coil burst.

    Attributes
    ----------
    t_s : master stamp at the end of the round
    coil : board index of the coil that is on, or ``NO_COIL``
    boards : (k,) receiver board indices (all boards but the active coil's)
    mag_S : (k, 3) latest conversion of each receiver, T, raw (iron not removed)
    """

    t_s: float
    coil: int
    boards: np.ndarray
    mag_S: np.ndarray

    def __post_init__(self) -> None:
        k = len(self.boards)
        _shapes("magnetometer round", self.t_s, boards=(self.boards, (k,)), mag_S=(self.mag_S, (k, 3)))
        if len(np.unique(self.boards)) != k or self.coil in self.boards:
            raise ValueError(f"magnetometer round at t = {self.t_s} s: expected distinct receivers other than the "
                             f"coil's board {self.coil}, got {np.asarray(self.boards).tolist()}")
        _readonly(self.boards, self.mag_S)


@dataclass(frozen=True, eq=False)
class SpoolState:
    """Present state of the tendon servos, as Dynamixel registers report it.

    Attributes
    ----------
    t_s : stamp
    position_rad : (n_tendons,) present position (4096 ticks per turn), winding positive
    velocity_rad_s : (n_tendons,) present velocity (0.229 rev/min units)
    goal_velocity_rad_s : (n_tendons,) the commanded goal velocity
    torque_enabled : (n_tendons,) Torque Enable register
    current_A : (n_tendons,) Present Current, A (2.69 mA units), positive while winding against the
        tendon's pull; zeros when not given (recordings made before it was recorded)
    """

    t_s: float
    position_rad: np.ndarray
    velocity_rad_s: np.ndarray
    goal_velocity_rad_s: np.ndarray
    torque_enabled: np.ndarray
    current_A: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.current_A is None:
            object.__setattr__(self, "current_A", np.zeros(len(self.position_rad)))
        n = len(self.position_rad)
        _shapes("spool state", self.t_s, position_rad=(self.position_rad, (n,)), velocity_rad_s=(self.velocity_rad_s, (n,)),
                goal_velocity_rad_s=(self.goal_velocity_rad_s, (n,)), torque_enabled=(self.torque_enabled, (n,)),
                current_A=(self.current_A, (n,)))
        _readonly(self.position_rad, self.velocity_rad_s, self.goal_velocity_rad_s, self.torque_enabled, self.current_A)


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """What motion capture would see (sim only), at >= 100 Hz.

    Attributes
    ----------
    t_s : time
    backbone_W : (N + 1, 3) pivots p_0..p_N in the world frame, m (p_0 = 0)
    body_quat_xyzw : (N + 1, 4) orientation of body i (0 = base); body i turns about p_{i-1}
    tendon_tension_N : (n_tendons,) tension in each tendon
    """

    t_s: float
    backbone_W: np.ndarray
    body_quat_xyzw: np.ndarray
    tendon_tension_N: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.backbone_W)
        _shapes("ground truth", self.t_s, backbone_W=(self.backbone_W, (n, 3)), body_quat_xyzw=(self.body_quat_xyzw, (n, 4)),
                tendon_tension_N=(self.tendon_tension_N, (None,)))
        _readonly(self.backbone_W, self.body_quat_xyzw, self.tendon_tension_N)

    @property
    def joint_dir_W(self) -> np.ndarray:
        """(N, 3) true joint directions u_i = R_i e, e = -z (on joints, not points)."""
        return Rotation.from_quat(self.body_quat_xyzw[1:]).apply([0.0, 0.0, -1.0])

    def tip_height_m(self, pivot_spacing_m: float) -> float:
        """Height of the tip pivot p_N above its straight hanging position -N L (eq:height's truth)."""
        n = len(self.backbone_W) - 1
        return float(self.backbone_W[-1, 2] + n * pivot_spacing_m)


Record = Union[AttitudeFrame, MagRound, SpoolState, GroundTruth]


def records_equal(a: Record, b: Record) -> bool:
    """Bitwise equality of two records of the same type (for round-trip tests)."""
    if type(a) is not type(b):
        return False
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            if x.shape != np.shape(y) or not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True
