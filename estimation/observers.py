"""The observer protocol and the variants by name."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from tdcr.estimation.estimate import Estimate
from tdcr.plants.measurements import Record
from tdcr.plants.robot import RobotConfig


class Observer(Protocol):
    """Turns measurement records into estimates."""

    name: str

    def reset(self) -> None: ...

    def update(self, record: Record) -> Estimate | None: ...


#: every variant the paper scores; those not built yet say so when asked for
VARIANTS = ("fused", "quaternion", "magnetic", "accel-quat", "accel")


#: the variants that read no board attitude (they run on a robot whose boards report none: the predecessor's)
NO_ATTITUDE_VARIANTS = ("magnetic", "accel")


def make_observer(name: str, config: RobotConfig, *, joint_model=None, iron=None, calibration=None,
                  init_s: float = 45.0, same_power_up: bool = False, headings: str = "auto",
                  compression: bool = True, attitude: bool = True) -> Observer:
    """The observer variant ``name`` for this robot.

    ``fused`` and ``magnetic`` need a ``JointModel``; ``iron`` is per-board W, or ``calibration`` a
    saved :class:`estimation.calibration.RobotCalibration` (its W_i, A_i and measured noise densities; A_i
    is then not refitted, the heading origins are fitted in the window);
    ``init_s`` their initialization window; ``same_power_up``: the calibration's q^0 and heading
    origins hold (the trial was recorded in the calibration window's power-up): no window. ``headings``:
    the window's heading origins ("auto", "shared", "fit", "earth"); ``compression``: shorten the links by the tendons'
    tension when the calibration measured the joints' axial stiffness (as the env does). ``attitude=False``: the
    boards report no attitude (NaN quaternions: the predecessor robot's records): only the magnetic and accel
    variants run; the magnetic one then takes each receiver as mounted as the joint model's rig assumed (A_i =
    I, no window to fit it in) and chains its fixes from the base.
    """
    if not attitude and name not in NO_ATTITUDE_VARIANTS:
        raise ValueError(f"observer {name!r}: expected boards that report their attitude, got a recording whose boards "
                         f"report none: use one of {', '.join(NO_ATTITUDE_VARIANTS)}")
    if same_power_up and name not in ("fused", "magnetic"):
        raise ValueError(f"observer {name!r}: same_power_up: expected the fused or magnetic observer (the only ones "
                         "that use a calibration's heading origins), got it for another")
    if name not in VARIANTS:
        raise ValueError(f"observer: expected one of {', '.join(VARIANTS)}, got {name!r}")
    if name == "quaternion":
        from tdcr.estimation.quaternion import QuaternionObserver

        return QuaternionObserver(config.n_boards, config.pivot_spacing_m)
    if name in ("accel-quat", "accel"):
        from tdcr.estimation.inertial import InertialObserver

        return InertialObserver(config.n_boards, config.pivot_spacing_m, constrained=name == "accel-quat",
                                bend_limit_rad=config.bend_limit_rad)
    if name in ("fused", "magnetic"):
        if joint_model is None:
            raise ValueError(f"observer {name!r}: expected a joint model (tdcr train-joint-model; --joint-model PATH), got none")
        from tdcr.estimation.fused import FusedObserver
        from tdcr.estimation.magnetic import MagneticObserver

        cls = FusedObserver if name == "fused" else MagneticObserver
        joint_model.check_robot(config)
        if not attitude:
            n = config.n_boards
            iron = calibration.iron_W if calibration is not None else iron
            return MagneticObserver(n, config.pivot_spacing_m, joint_model, iron=iron, headings="shared",
                                    alignment=np.tile(np.eye(3), (n, 1, 1)), q0_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
        if calibration is not None:
            return cls.from_calibration(config.n_boards, config.pivot_spacing_m, joint_model, calibration, init_s=init_s,
                                        same_power_up=same_power_up, headings=headings,
                                        spool=config.spool if compression else None)
        return cls(config.n_boards, config.pivot_spacing_m, joint_model, iron=iron, init_s=init_s, headings=headings)
    raise AssertionError(f"observer {name!r}: listed in VARIANTS but not built")  # pragma: no cover
