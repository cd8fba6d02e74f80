"""SimBackend: F/T sensor physics and sign, sensor rate, servo tracking, command checks,
external wrenches and scene contacts."""

from __future__ import annotations

import numpy as np
import pytest

from qp_cobot.backends.base import BackendError
from qp_cobot.config import TASKS_DIR, available_robots, load_robot_config
from qp_cobot.robot_model import RobotModel
from qp_cobot.sim.backend import SimBackend

ROBOTS = available_robots()
G_WORLD = np.array([0.0, 0.0, -9.81])
TABLE = TASKS_DIR / "scenes" / "table.xml"


def _hold(b: SimBackend, q_hold: np.ndarray, seconds: float) -> None:
    """Command zero velocity / a constant position target for ``seconds``."""
    z = np.zeros(b.cfg.nq)
    for _ in range(round(seconds / b.period)):
        b.send(z, q_hold)
        b.sync()


def _mean_samples(b: SimBackend, q_hold: np.ndarray, n: int = 50):
    """Average of n distinct F/T samples while holding, minus the configured offset."""
    z = np.zeros(b.cfg.nq)
    f, tau, last = [], [], b.read_wrench().seq
    while len(f) < n:
        b.send(z, q_hold)
        b.sync()
        w = b.read_wrench()
        if w.seq != last:
            f.append(w.force)
            tau.append(w.torque)
            last = w.seq
    return (np.mean(f, axis=0) - b.cfg.sensor.offset_force,
            np.mean(tau, axis=0) - b.cfg.sensor.offset_torque)


def _poses(cfg, n=5, seed=3):
    rng = np.random.default_rng(seed)
    lo = np.maximum(cfg.q_min + 0.1, cfg.home - 0.7)
    hi = np.minimum(cfg.q_max - 0.1, cfg.home + 0.7)
    return [cfg.home] + [rng.uniform(lo, hi) for _ in range(n - 1)]


@pytest.mark.parametrize("robot", ROBOTS)
def test_static_reading_is_tool_weight(robot):
    """At rest the reading (minus offset) is the tool's weight and gravity moment in the
    sensor frame: R_world_sensor @ f = m g_world, tau = c × f."""
    cfg = load_robot_config(robot)
    b = SimBackend(cfg)
    rm = RobotModel(cfg)
    m, c = cfg.tool.mass, cfg.tool.com_in_sensor
    for q in _poses(cfg):
        b.reset(q)
        _hold(b, q, 0.5)
        f, tau = _mean_samples(b, q)
        rm.update(b.read_state().q)
        R = rm.R_world("sensor")
        f_exp = R.T @ (m * G_WORLD)
        np.testing.assert_allclose(f, f_exp, atol=0.05)
        np.testing.assert_allclose(R @ f, m * G_WORLD, atol=0.05)
        np.testing.assert_allclose(tau, np.cross(c, f_exp), atol=0.01)


@pytest.mark.parametrize("robot", ROBOTS)
def test_sensor_rate_and_stamps(robot):
    cfg = load_robot_config(robot)
    b = SimBackend(cfg)
    q = cfg.home
    seen = {}
    t_end = 1.0
    while b.time < t_end - 1e-9:
        w = b.read_wrench()
        assert w.t <= b.time + 1e-12
        seen[w.seq] = w.t
        b.send(np.zeros(cfg.nq), q)
        b.sync()
    w = b.read_wrench()
    seen[w.seq] = w.t
    seqs = sorted(seen)
    assert seqs == list(range(seqs[0], seqs[-1] + 1))          # +1 per new sample
    stamps = np.array([seen[s] for s in seqs])
    np.testing.assert_allclose(np.diff(stamps), 1.0 / cfg.sensor.rate_hz, atol=1e-9)
    assert stamps[0] == 0.0
    assert len(seqs) == pytest.approx(cfg.sensor.rate_hz * t_end + 1, abs=1)
    # zero-order hold: a second read within the same period repeats the sample
    assert b.read_wrench().seq == b.read_wrench().seq


def test_noise_is_seeded():
    cfg = load_robot_config(ROBOTS[0])
    runs = []
    for seed in (5, 5, 6):
        b = SimBackend(cfg, seed=seed)
        _hold(b, cfg.home, 0.1)
        runs.append(b.read_wrench().force)
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


@pytest.mark.parametrize("robot", ROBOTS)
def test_servo_tracks_command(robot):
    """Velocity robots track a constant joint velocity; position robots a target ramp."""
    cfg = load_robot_config(robot)
    b = SimBackend(cfg)
    v = 0.2
    for j in range(cfg.nq):
        b.reset()
        q0 = b.read_state().q
        dq = np.zeros(cfg.nq)
        dq[j] = v
        q_target = cfg.home.copy()
        n = round(0.2 / b.period)
        for _ in range(n):
            q_target = q_target + dq * b.period
            b.send(dq, q_target)
            b.sync()
        s = b.read_state()
        assert s.dq[j] == pytest.approx(v, rel=0.02), (j, s.dq)
        others = np.delete(s.dq, j)
        assert np.max(np.abs(others)) < 0.02 * v, (j, s.dq)
        assert s.q[j] - q0[j] == pytest.approx(v * n * b.period, abs=0.01)
        if cfg.command_interface == "position":
            assert abs(s.q[j] - q_target[j]) < 0.01


@pytest.mark.parametrize("robot", ROBOTS)
def test_nonfinite_command_rejected(robot):
    cfg = load_robot_config(robot)
    b = SimBackend(cfg)
    _hold(b, cfg.home, 0.05)
    s0 = b.read_state()
    ctrl0 = b.data.ctrl.copy()
    bad = np.zeros(cfg.nq)
    bad[2] = np.nan
    for dq, qt in ((bad, cfg.home), (np.zeros(cfg.nq), cfg.home + bad),
                   (np.full(cfg.nq, np.inf), cfg.home), (np.zeros(cfg.nq - 1), cfg.home)):
        with pytest.raises(BackendError):
            b.send(dq, qt)
    np.testing.assert_array_equal(b.data.ctrl, ctrl0)
    s1 = b.read_state()
    assert s1.t == s0.t
    np.testing.assert_array_equal(s1.q, s0.q)
    np.testing.assert_array_equal(s1.dq, s0.dq)
    b.sync()                                   # the last good command still holds
    assert np.all(np.isfinite(b.data.qpos))
    np.testing.assert_allclose(b.read_state().q, s0.q, atol=1e-4)


@pytest.mark.parametrize("robot", ROBOTS)
def test_external_push_reads_in_world(robot):
    """+10 N along x_world on the held tool reads ≈ +10 N x after rotation to world; a push
    at the TCP adds its moment about the sensor."""
    cfg = load_robot_config(robot)
    b = SimBackend(cfg)
    rm = RobotModel(cfg)
    q = cfg.home
    m, c = cfg.tool.mass, cfg.tool.com_in_sensor
    F = np.array([10.0, 0.0, 0.0])

    _hold(b, q, 0.3)
    b.apply_wrench(F)
    _hold(b, q, 0.4)
    f, tau = _mean_samples(b, q)
    rm.update(b.read_state().q)
    R, p_s = rm.R_world("sensor"), rm.p_world("sensor")
    np.testing.assert_allclose(R @ f - m * G_WORLD, F, atol=0.1)
    np.testing.assert_allclose(R @ tau, np.cross(R @ c, m * G_WORLD + F), atol=0.02)

    p_tcp = b.truth_tcp_pose()[:3, 3]
    b.apply_wrench(F, point_world=p_tcp)
    _hold(b, q, 0.4)
    f, tau = _mean_samples(b, q)
    rm.update(b.read_state().q)
    R, p_s = rm.R_world("sensor"), rm.p_world("sensor")
    np.testing.assert_allclose(R @ f - m * G_WORLD, F, atol=0.1)
    expected = np.cross(R @ c, m * G_WORLD) + np.cross(rm.p_world("tcp") - p_s, F)
    np.testing.assert_allclose(R @ tau, expected, atol=0.02)

    b.clear_wrench()
    _hold(b, q, 0.4)
    f, _ = _mean_samples(b, q)
    np.testing.assert_allclose(R @ f, m * G_WORLD, atol=0.1)


@pytest.mark.parametrize("robot", ROBOTS)
def test_table_contact(robot):
    """The table scene loads; pressing the ball onto it gives a positive contact force that
    the F/T sensor sees along +z_world."""
    cfg = load_robot_config(robot)
    b = SimBackend(cfg, scene_files=[TABLE])
    rm = RobotModel(cfg)
    # put the table top 3 mm below the ball at home
    p_ball = b.truth_tcp_pose()[:3, 3]
    table = b.model.body("table").id
    top_over_body = b.model.site("table_top").pos[2]
    b.model.body_pos[table] = [p_ball[0], p_ball[1],
                               p_ball[2] - cfg.tool.ball_radius - 0.003 - top_over_body]
    _hold(b, cfg.home, 0.1)
    assert b.truth_contact_force("table") == 0.0

    # descend 4 mm at 1 cm/s with the TCP Jacobian, then hold
    v_tcp = np.array([0, 0, -0.01, 0, 0, 0])
    q_target = cfg.home.copy()
    for _ in range(round(0.4 / b.period)):
        rm.update(b.read_state().q)
        dq = np.linalg.pinv(rm.jacobian("tcp")) @ v_tcp
        q_target = q_target + dq * b.period
        b.send(dq, q_target)
        b.sync()
    _hold(b, q_target, 0.3)
    fn = b.truth_contact_force("table")
    assert fn > 1.0
    assert b.truth_contact_force("table_surface") == pytest.approx(fn)
    f, _ = _mean_samples(b, q_target, n=20)
    rm.update(b.read_state().q)
    f_ext = rm.R_world("sensor") @ f - cfg.tool.mass * G_WORLD
    # the table pushes the tool up, so the tool pushes the sensor up (+z_world)
    assert f_ext[2] == pytest.approx(fn, rel=0.03, abs=0.3)
    assert np.linalg.norm(f_ext[:2]) < 0.05 * fn + 0.3          # low-friction ball
    with pytest.raises(KeyError):
        b.truth_contact_force("no_such_thing")


def test_truth_poses_match_pinocchio():
    cfg = load_robot_config(ROBOTS[0])
    b = SimBackend(cfg)
    _hold(b, cfg.home, 0.1)
    rm = RobotModel(cfg)
    rm.update(b.read_state().q)
    np.testing.assert_allclose(b.truth_tcp_pose(), rm.T_world("tcp"), atol=1e-9)
    np.testing.assert_allclose(b.truth_site_pose("flange_site"), rm.T_world("flange"),
                               atol=1e-9)
    assert b.truth_time == b.time == b.read_state().t
