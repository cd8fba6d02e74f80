import numpy as np
import pytest

from qp_cobot.config import available_robots, load_robot_config
from qp_cobot.robot_model import RobotModel

ROBOTS = available_robots()


@pytest.fixture(params=ROBOTS)
def robot(request):
    """(config, model) for each robot in robots/."""
    cfg = load_robot_config(request.param)
    return cfg, RobotModel(cfg)


def random_q(cfg, rng, margin=0.0):
    """Uniform joint positions inside the limits (UR5's ±2π ranges capped to ±π)."""
    lo = np.maximum(cfg.q_min, -np.pi) + margin
    hi = np.minimum(cfg.q_max, np.pi) - margin
    return rng.uniform(lo, hi)
