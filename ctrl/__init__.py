"""Layer 3: the Gymnasium environment, the policies (PID, MPC) and gain tuning.

Importing the package registers the environments ``tdcr/HeightHold-v0`` (the
paper's height-hold robot: 8 modules, target 40 mm) and ``tdcr/ShapeHold-v0``
(target backbone points, 9 modules) with Gymnasium. Their entry point,
``tdcr.experiments.sim_robot:make_env``, makes the simulated robot's files
(joint model, calibration, identified model) from its simulated sessions when
none are given; ``TendonRobotEnv`` itself takes only files.
"""

from __future__ import annotations

import gymnasium as gym

#: one step is one attitude frame (~54 ms at N = 8, ~60 ms at N = 9)
HEIGHT_HOLD_STEPS = 800   # ~43 s: the paper's protocol needs at least 40 s
SHAPE_HOLD_STEPS = 400

if "tdcr/HeightHold-v0" not in gym.registry:
    gym.register("tdcr/HeightHold-v0", entry_point="tdcr.experiments.sim_robot:make_env",
                 kwargs={"task": "height", "n_modules": 8, "target_height_m": 0.040, "active_tendons": (0,)},
                 max_episode_steps=HEIGHT_HOLD_STEPS)
if "tdcr/ShapeHold-v0" not in gym.registry:
    gym.register("tdcr/ShapeHold-v0", entry_point="tdcr.experiments.sim_robot:make_env",
                 kwargs={"task": "shape"}, max_episode_steps=SHAPE_HOLD_STEPS)
