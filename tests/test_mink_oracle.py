"""The peer as an oracle: with no active limit, our QP equals mink's ``solve_ik``.

Same problem on both sides — the MuJoCo world model (site ``tcp``) for mink, the pinocchio
model (frame ``tcp``) for us — at random configurations, targets, costs, gains and damping.

Parameter mapping (mink minimises over Δq = q̇·dt, our controller over q̇):

    mink: ½‖c_f ⊙ (J_m Δq + α_f e_m)‖² + ½‖c_p (Δq + α_p (q − q*))‖² + ½λ‖Δq‖²
        = ½dt² [ ‖c_f ⊙ (J q̇ + α_f e/dt)‖² + c_p²‖q̇ − (α_p/dt)(q* − q)‖² + λ‖q̇‖² ]

with e_m = log6(T⁻¹T*) = −e, J_m = −J (e = log6(T*⁻¹T), J = Jlog6 · J_local), so

    SE3Task(position_cost=c_f[:3], orientation_cost=c_f[3:], gain=α_f)   (v = −α_f e/dt)
    PostureTask(q*, weight=c_p, gain=α_p/dt)                              (v = (α_p/dt)(q* − q))
    DampingTask(weight=√λ)                                                (λ enters H unsquared)

The common factor ½dt² does not move the minimiser.
"""

import mink
import numpy as np
import pinocchio as pin
import pytest

from qp_cobot.config import available_robots, load_robot_config
from qp_cobot.qp import Controller, DampingTask, PostureTask
from qp_cobot.qp.tasks import SE3Task
from qp_cobot.robot_model import RobotModel
from qp_cobot.sim.world import build_world
from tests.conftest import random_q

N_CONFIGS = 25
TOL = 1e-6          # [rad/s]
MARGIN = 0.3        # [rad] from the joint limits


@pytest.fixture(scope="module", params=available_robots())
def rig(request):
    cfg = load_robot_config(request.param)
    world = build_world(cfg)
    # mink's configuration vector is the sim model's qpos: it must be exactly our joints
    assert world.model.nq == world.model.nv == cfg.nq
    assert np.array_equal(world.qpos_adr, np.arange(cfg.nq))
    assert np.array_equal(world.dof_adr, np.arange(cfg.nq))
    return cfg, world, RobotModel(cfg)


def _problem(cfg, model, rng):
    """A random configuration away from the limits, a nearby target and random costs."""
    q = random_q(cfg, rng, margin=MARGIN)
    model.update(q.copy())
    T = model.T_world("tcp").copy()
    dxi = np.r_[rng.uniform(-0.03, 0.03, 3), rng.uniform(-0.15, 0.15, 3)]   # [m; rad]
    T_target = T @ pin.exp6(dxi).homogeneous
    return {
        "q": q,
        "T_target": T_target,
        "q_target": q + rng.uniform(-0.3, 0.3, cfg.nq),
        "pos_cost": rng.uniform(0.5, 2.0, 3),
        "ori_cost": rng.uniform(0.1, 1.0, 3),
        "frame_gain": rng.uniform(0.05, 0.5),
        "posture_cost": rng.uniform(1e-3, 0.1),
        "posture_gain": rng.uniform(0.01, 0.2),
        "damping": 10 ** rng.uniform(-5, -2),
    }


def _solve_mink(world, p, dt):
    configuration = mink.Configuration(world.model, p["q"])
    frame = mink.FrameTask("tcp", "site", position_cost=p["pos_cost"],
                           orientation_cost=p["ori_cost"], gain=p["frame_gain"],
                           lm_damping=0.0)
    frame.set_target(mink.SE3.from_matrix(p["T_target"]))
    posture = mink.PostureTask(world.model, cost=p["posture_cost"], gain=p["posture_gain"])
    posture.set_target(p["q_target"])
    # limits=[] disables limits (None would add mink's default ConfigurationLimit)
    v = mink.solve_ik(configuration, [frame, posture], dt, solver="daqp",
                      damping=p["damping"], limits=[])
    return v, frame, configuration


def _solve_ours(model, p, dt):
    se3 = SE3Task("tcp", position_cost=p["pos_cost"], orientation_cost=p["ori_cost"],
                  gain=p["frame_gain"])
    se3.set_target(p["T_target"])
    posture = PostureTask(p["q_target"], weight=p["posture_cost"],
                          gain=p["posture_gain"] / dt)
    damping = DampingTask(weight=np.sqrt(p["damping"]))
    ctl = Controller(model, [se3, posture, damping], limits=[])
    model.update(p["q"].copy())
    return ctl.solve(np.zeros(model.nq), dt), se3


def test_qp_equals_mink_solve_ik(rig):
    cfg, world, model = rig
    dt = cfg.period
    rng = np.random.default_rng(20240611)
    worst = 0.0
    v_max = 0.0
    for _ in range(N_CONFIGS):
        p = _problem(cfg, model, rng)
        v_mink, mink_frame, configuration = _solve_mink(world, p, dt)
        v_ours, se3 = _solve_ours(model, p, dt)
        # same task error and Jacobian up to mink's sign convention (e_m = −e, J_m = −J)
        e, J = se3.error_and_jacobian(model)
        assert np.allclose(mink_frame.compute_error(configuration), -e, atol=1e-8)
        assert np.allclose(mink_frame.compute_jacobian(configuration), -J, atol=1e-8)
        diff = float(np.max(np.abs(v_mink - v_ours)))
        assert diff <= TOL, (cfg.name, diff, p["q"])
        worst = max(worst, diff)
        v_max = max(v_max, float(np.max(np.abs(v_ours))))
    assert v_max > 1e-3, "trivial comparison: every solution is ~0"
    print(f"{cfg.name}: max |v_mink − v_ours| = {worst:.2e} rad/s, max |v| = {v_max:.3g}")


def test_se3_task_jacobian_is_derivative_of_error(rig):
    """J of SE3Task against central differences of e(q) = log6(T*⁻¹ T(q))."""
    cfg, _, model = rig
    rng = np.random.default_rng(7)
    h = 1e-6
    for _ in range(10):
        p = _problem(cfg, model, rng)
        task = SE3Task("tcp", gain=0.5)
        task.set_target(p["T_target"])
        model.update(p["q"].copy())
        e0, J = task.error_and_jacobian(model)
        J, v = task.compute(model, np.zeros(cfg.nq), cfg.period)
        assert np.allclose(v, -0.5 * e0 / cfg.period)
        J_fd = np.zeros_like(J)
        for j in range(cfg.nq):
            dq = np.zeros(cfg.nq)
            dq[j] = h
            model.update(p["q"] + dq)
            ep, _ = task.error_and_jacobian(model)
            model.update(p["q"] - dq)
            em, _ = task.error_and_jacobian(model)
            J_fd[:, j] = (ep - em) / (2 * h)
        assert np.max(np.abs(J_fd - J)) <= 1e-6
    assert "SE3Task('tcp'" in repr(task)
