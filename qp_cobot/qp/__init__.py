"""The per-cycle QP: tasks (costs), limits (hard constraints), solvers, controller."""

from .controller import Controller, SolveInfo, decelerate
from .limits import (
    HalfSpaceWall,
    JointAccelerationLimit,
    JointPositionLimit,
    JointVelocityLimit,
    Limit,
    TcpSpeedLimit,
)
from .solvers import InfeasibleQP, QPError, SolverFailed, make_solver
from .tasks import DampingTask, FrameTask, PostureTask, SE3Task, Task

__all__ = [
    "Controller",
    "DampingTask",
    "FrameTask",
    "HalfSpaceWall",
    "InfeasibleQP",
    "JointAccelerationLimit",
    "JointPositionLimit",
    "JointVelocityLimit",
    "Limit",
    "PostureTask",
    "QPError",
    "SE3Task",
    "SolveInfo",
    "SolverFailed",
    "Task",
    "TcpSpeedLimit",
    "decelerate",
    "make_solver",
]


def standard_limits(cfg, tcp_speed: float | None = None, walls=()):
    """The robot's joint limits from its config, optionally a TCP speed cap [m/s] and walls."""
    pos = JointPositionLimit(cfg.q_min, cfg.q_max, a_max=cfg.a_max)
    pos.set_far_speed(cfg.v_max)
    lims = [pos, JointVelocityLimit(cfg.v_max), JointAccelerationLimit(cfg.a_max)]
    if tcp_speed is not None:
        lims.append(TcpSpeedLimit(tcp_speed))
    lims.extend(walls)
    return lims
