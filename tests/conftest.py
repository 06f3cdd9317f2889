import numpy as np
import pytest

from tdcr.plants.robot import RobotConfig


@pytest.fixture(scope="session")
def config() -> RobotConfig:
    return RobotConfig()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
