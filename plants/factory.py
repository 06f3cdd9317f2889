"""Plants by name: the one door through which ctrl/ and experiments/ get a robot to drive.

``make_plant("sim", config, robot=k, seed=s)`` is simulated robot ``k`` (its manufacturing
spread fixed by ``k``; ``seed`` draws the noise and the power-up of one trial);
``make_plant("hardware", config, servo_port=..., sensor_port=...)`` is the real robot (the Dynamixel
tendon servos and the sensing boards' stream, ``plants/hardware/plant.py``; the ports default to the
robot TOML's ``[hardware]`` table), connected at its first ``reset``. Whatever the kind, a plant offers
the same methods (:data:`PLANT_METHODS`) and emits the records of ``plants/measurements.py``; callers
never look inside it.
"""

from __future__ import annotations

from tdcr.plants.checks import check_seed
from tdcr.plants.robot import RobotConfig

#: the plants by name
PLANT_KINDS = ("sim", "hardware")
#: what every plant offers its driver (the SimPlant interface)
PLANT_METHODS = ("reset", "next_frame", "command", "set_torque_enabled")


def make_plant(kind: str, config: RobotConfig, *, robot: int = 0, seed: int = 0, **options):
    """The plant ``kind`` for the robot ``config``.

    Parameters
    ----------
    kind : "sim" or "hardware"
    config : the robot
    robot : sim: which simulated robot (its manufacturing spread), the same across trials
    seed : sim: the trial's noise and power-up
    options : passed to the plant (sim: ``planar``, ``obstacles``, ``truth_rate_hz`` ... of SimPlant; hardware:
        ``servo_port``, ``sensor_port``, ``sensor_protocol``, ... of RobotPlant)
    """
    if kind not in PLANT_KINDS:
        raise ValueError(f"plant: expected one of {', '.join(PLANT_KINDS)}, got {kind!r}")
    if kind == "hardware":
        from tdcr.plants.hardware.plant import RobotPlant

        return RobotPlant(config, **options)
    robot = check_seed(robot, "robot")
    seed = check_seed(seed, "seed")
    from tdcr.plants.sim.plant import SimPlant

    return SimPlant(config, seed=seed, robot_seed=robot, **options)
