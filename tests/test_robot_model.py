"""Kinematics on pinocchio: every frame Jacobian against finite differences."""

import numpy as np
import pinocchio as pin
import pytest

from qp_cobot.qp import FrameTask
from tests.conftest import random_q


def _fd_twist_world(model, q, frame, h=1e-7):
    """Columns: finite-difference [v; ω] of ``frame`` per joint, world-aligned."""
    T0 = model.fk(q, frame)
    J = np.zeros((6, len(q)))
    for j in range(len(q)):
        dq = np.zeros(len(q))
        dq[j] = h
        Tp = model.fk(q + dq, frame)
        Tm = model.fk(q - dq, frame)
        J[:3, j] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        # ω: log of the rotation change, expressed in world
        J[3:, j] = pin.log3(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
    return J, T0


@pytest.mark.parametrize("frame", ["tcp", "sensor", "flange"])
def test_jacobians_match_finite_differences(robot, frame):
    cfg, model = robot
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = random_q(cfg, rng)
        model.update(q)
        J_fd, T = _fd_twist_world(model, q, frame)
        J_world = model.jacobian(frame, "world_aligned")
        assert np.allclose(J_world, J_fd, atol=1e-6), frame
        R = T[:3, :3]
        J_local = model.jacobian(frame, "local")
        assert np.allclose(np.vstack((R @ J_local[:3], R @ J_local[3:])), J_fd, atol=1e-6)


def test_frame_task_jacobian_in_task_frame(robot):
    """FrameTask rows in a custom task frame are R_world_taskᵀ J, selected axes only."""
    cfg, model = robot
    rng = np.random.default_rng(2)
    q = random_q(cfg, rng)
    model.update(q)
    R_wt = pin.exp3(rng.normal(size=3))
    task = FrameTask("tcp", axes="x z ry", expressed_in=R_wt)
    J, _v = task.compute(model, np.zeros(cfg.nq), cfg.period)
    J_fd, _ = _fd_twist_world(model, q, "tcp")
    J_task = np.vstack((R_wt.T @ J_fd[:3], R_wt.T @ J_fd[3:]))
    assert J.shape == (3, cfg.nq)
    assert np.allclose(J, J_task[[0, 2, 4]], atol=1e-6)
    local = FrameTask("tcp", expressed_in="local")
    J_l, _ = local.compute(model, np.zeros(cfg.nq), cfg.period)
    assert np.allclose(J_l, model.jacobian("tcp", "local"), atol=1e-12)


def test_tcp_frame_is_tool_tcp_on_flange(robot):
    """T_world_tcp = T_world_flange · T_flange_sensor · T_sensor_tcp."""
    cfg, model = robot
    q = cfg.home
    model.update(q)
    T = (model.T_world("flange") @ cfg.sensor.pose_in_flange.matrix()
         @ cfg.tool.tcp_in_sensor.matrix())
    assert np.allclose(model.T_world("tcp"), T, atol=1e-12)


def test_pose_feedback_task_reduces_error(robot):
    """A pose-tracking FrameTask's reference points towards the target (world)."""
    cfg, model = robot
    model.update(cfg.home)
    T = model.T_world("tcp").copy()
    T[:3, 3] += [0.01, -0.02, 0.005]
    task = FrameTask("tcp", position_gain=10.0, orientation_gain=10.0)
    task.set_target(T)
    _, v = task.compute(model, np.zeros(cfg.nq), cfg.period)
    assert np.allclose(v[:3], 10.0 * np.array([0.01, -0.02, 0.005]), atol=1e-12)
    assert np.allclose(v[3:], 0.0, atol=1e-9)
