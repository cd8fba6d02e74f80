"""The MuJoCo world agrees with the controller's pinocchio model (frames, tool, servo)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from qp_cobot.config import TASKS_DIR, available_robots, load_robot_config
from qp_cobot.robot_model import RobotModel
from qp_cobot.sim.world import FT_SIGN, build_world

ROBOTS = available_robots()
TABLE = TASKS_DIR / "scenes" / "table.xml"


def _site_T(model, data, name):
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    assert sid >= 0, name
    T = np.eye(4)
    T[:3, :3] = data.site_xmat[sid].reshape(3, 3)
    T[:3, 3] = data.site_xpos[sid]
    return T


@pytest.mark.parametrize("robot", ROBOTS)
def test_fk_matches_pinocchio(robot):
    """Site poses in MuJoCo (world = URDF root) equal pinocchio's frames at random q."""
    cfg = load_robot_config(robot)
    w = build_world(cfg)
    rm = RobotModel(cfg)
    rng = np.random.default_rng(1)
    pairs = (("tcp", "tcp"), ("sensor", "sensor_site"), ("sensor", "ft_site"),
             ("flange", "flange_site"))
    for _ in range(20):
        q = rng.uniform(cfg.q_min, cfg.q_max)
        w.data.qpos[w.qpos_adr] = q
        mujoco.mj_kinematics(w.model, w.data)
        rm.update(q)
        for frame, site in pairs:
            T_pin = rm.T_world(frame)
            T_mj = _site_T(w.model, w.data, site)
            assert np.linalg.norm(T_pin[:3, 3] - T_mj[:3, 3]) <= 1e-9, (frame, site, q)
            assert np.linalg.norm(T_pin[:3, :3] - T_mj[:3, :3]) <= 1e-9, (frame, site, q)


@pytest.mark.parametrize("robot", ROBOTS)
def test_world_structure(robot):
    cfg = load_robot_config(robot)
    w = build_world(cfg)
    m = w.model
    assert m.opt.timestep == cfg.sim.timestep
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    np.testing.assert_allclose(m.opt.gravity, [0, 0, -9.81])
    # chain flange -> ft_sensor -> tool, tool carries the configured mass, no gravcomp
    assert m.body_parentid[w.sensor_body_id] == w.flange_body_id
    assert m.body_parentid[w.tool_body_id] == w.sensor_body_id
    assert m.body_mass[w.tool_body_id] == pytest.approx(cfg.tool.mass)
    np.testing.assert_allclose(m.body_ipos[w.tool_body_id], cfg.tool.com_in_sensor)
    assert m.body_gravcomp[w.tool_body_id] == 0.0
    assert m.body_mass[w.sensor_body_id] < 1e-3
    # controlled joints: cfg order, armature, actuator gravcomp, one servo each
    assert [m.joint(int(j)).name for j in w.joint_ids] == list(cfg.joints)
    np.testing.assert_allclose(m.dof_armature[w.dof_adr], cfg.sim.armature)
    assert all(m.jnt_actgravcomp[w.joint_ids])
    assert len(w.actuator_ids) == cfg.nq == m.nu
    assert list(m.actuator_trnid[w.actuator_ids, 0]) == list(w.joint_ids)
    if cfg.command_interface == "velocity":
        assert all(m.actuator_dyntype[w.actuator_ids] == mujoco.mjtDyn.mjDYN_INTEGRATOR)
        np.testing.assert_allclose(m.actuator_actrange[w.actuator_ids],
                                   np.c_[cfg.q_min, cfg.q_max])
    else:
        assert all(m.actuator_dyntype[w.actuator_ids] == mujoco.mjtDyn.mjDYN_NONE)
    np.testing.assert_allclose(m.actuator_gainprm[w.actuator_ids, 0], cfg.sim.servo_kp)
    np.testing.assert_allclose(-m.actuator_biasprm[w.actuator_ids, 2], cfg.sim.servo_kv)
    # the handle collides with nothing, the ball is a low-friction condim-3 contact
    assert m.geom_contype[w.handle_geom_id] == 0 and m.geom_conaffinity[w.handle_geom_id] == 0
    assert m.geom_condim[w.ball_geom_id] == 3
    assert m.geom_friction[w.ball_geom_id, 0] == pytest.approx(0.05)
    assert m.geom_size[w.ball_geom_id, 0] == pytest.approx(cfg.tool.ball_radius)


def test_tool_override():
    cfg = load_robot_config(ROBOTS[0])
    w = build_world(cfg, tool_override={"mass": 1.5, "com_in_sensor": [0.01, 0, 0.05]})
    assert w.model.body_mass[w.tool_body_id] == pytest.approx(1.5)
    np.testing.assert_allclose(w.model.body_ipos[w.tool_body_id], [0.01, 0, 0.05])
    assert w.tool.mass == 1.5 and cfg.tool.mass != 1.5
    with pytest.raises(KeyError):
        build_world(cfg, tool_override={"weight": 1.0})


def test_scene_file_attached():
    cfg = load_robot_config(ROBOTS[0])
    w = build_world(cfg, [TABLE])
    m = w.model
    for obj, name in ((mujoco.mjtObj.mjOBJ_BODY, "table"),
                      (mujoco.mjtObj.mjOBJ_GEOM, "table_surface"),
                      (mujoco.mjtObj.mjOBJ_SITE, "table_top")):
        assert mujoco.mj_name2id(m, obj, name) >= 0, name
    mujoco.mj_kinematics(m, w.data)
    assert _site_T(m, w.data, "table_top")[2, 3] == pytest.approx(0.20)


def test_mujoco_force_sensor_sign():
    """MuJoCo's force/torque sensors at ft_site give the wrench the sensor exerts on the
    tool (site frame): at rest the world-rotated force is −m g (up). FT_SIGN flips it."""
    cfg = load_robot_config(ROBOTS[0])
    w = build_world(cfg)
    m, d = w.model, w.data
    d.qpos[w.qpos_adr] = cfg.home
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    # static case: zero joint accelerations, so the sensor sees only the tool's weight
    d.qacc[:] = 0.0
    mujoco.mj_rnePostConstraint(m, d)
    R = d.site_xmat[w.site_ids["ft_site"]].reshape(3, 3)
    c_world = R @ cfg.tool.com_in_sensor
    mujoco.mj_sensorAcc(m, d)
    f_raw = d.sensordata[w.force_adr:w.force_adr + 3]
    tau_raw = d.sensordata[w.torque_adr:w.torque_adr + 3]
    weight = cfg.tool.mass * np.array([0, 0, -9.81])
    np.testing.assert_allclose(R @ f_raw, -weight, atol=1e-9)
    np.testing.assert_allclose(R @ tau_raw, -np.cross(c_world, weight), atol=1e-9)
    assert FT_SIGN == -1.0
