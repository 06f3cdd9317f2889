"""The policy protocol: one evaluation loop runs any PID, MPC or trained agent."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Policy(Protocol):
    """Maps an observation (the env's dict) to an action (spool velocities, rad/s, one per tendon)."""

    def reset(self) -> None: ...

    def act(self, observation: dict[str, Any]) -> np.ndarray: ...
