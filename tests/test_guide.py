"""The virtual tool law (3.7)–(3.8) and the guide skill: threshold, steady gain K1/K2,
integration from the commanded value, precision mode, enabling input, save API."""

import numpy as np
import pytest

from qp_cobot.config import load_robot_config
from qp_cobot.runtime import Runtime, SkillError
from qp_cobot.sim import SimBackend
from qp_cobot.sim.operator import Grab, OperatedSkill, Push, Release, SimOperator, Wait
from qp_cobot.skills.guide import EnablingInput, GuideSkill, VirtualTool

DT = 0.008


def _settle(law, wrench, n=2000, dt=DT, **kw):
    v = np.zeros(6)
    for _ in range(n):
        v = law.step(wrench, v, dt, **kw)
    return v


def test_threshold_is_a_deadband():
    law = VirtualTool()
    v0 = np.full(6, 0.1)
    # inside the thresholds (1.99 N, 0.64 N·m): the free branch, K3 decay only
    w_in = np.r_[1.99, -1.99, 0.0, 0.64, -0.64, 0.0]
    v = law.step(w_in, v0, DT)
    assert np.allclose(v, v0 * (1 - 8.0 * DT))
    # just outside: pushed, the threshold is taken off towards zero
    w_out = np.r_[2.5, -2.5, 0.0, 1.15, -1.15, 0.0]
    v = law.step(w_out, np.zeros(6), DT)
    assert np.allclose(v, 0.05 * np.r_[0.5, -0.5, 0.0, 0.5, -0.5, 0.0] * DT)
    # no push at all from rest: nothing moves
    assert not np.any(law.step(np.zeros(6), np.zeros(6), DT))


@pytest.mark.parametrize("axis, push", [(0, 6.0), (1, -10.0), (2, 3.0), (3, 2.65), (5, -4.0)])
def test_steady_speed_is_k1_over_k2_per_unit_above_threshold(axis, push):
    law = VirtualTool()
    w = np.zeros(6)
    w[axis] = push
    v = _settle(law, w)
    thr = 2.0 if axis < 3 else 0.65
    expected = 0.05 / 2.0 * np.sign(push) * (abs(push) - thr)
    assert v[axis] == pytest.approx(expected, rel=1e-6)
    assert np.count_nonzero(v) == 1
    assert np.allclose(law.steady_gain(), 0.025)


def test_precision_mode_scales_k1():
    law = VirtualTool()
    w = np.r_[6.0, 0, 0, 0, 0, 0]
    v = _settle(law, w, k1_scale=0.1)
    assert v[0] == pytest.approx(0.0025 * 4.0, rel=1e-6)     # 2.5 mm/s per N
    g = GuideSkill(precision=True)
    assert g.steady_gain()[0] == pytest.approx(0.0025)
    g.set_precision(False)
    assert g.steady_gain()[0] == pytest.approx(0.025)


def test_integration_starts_from_the_commanded_value():
    law = VirtualTool()
    ref = np.r_[0.30, -0.30, 0.0, 0.1, 0.0, 0.0]
    # a limit cut the command short: integrate from what was commanded
    cmd = np.r_[0.25, -0.20, 0.0, 0.05, 0.0, 0.0]
    assert np.allclose(law.integration_start(cmd, ref), cmd)
    # the QP added motion beyond the reference (regularisation): not fed back
    cmd2 = np.r_[0.31, -0.35, 1e-5, 0.1, -1e-5, 0.0]
    assert np.allclose(law.integration_start(cmd2, ref), ref)
    # so a clipped axis does not wind up: the step starts from 0.25, not 0.30
    w = np.r_[30.0, 0, 0, 0, 0, 0]
    v = law.step(w, law.integration_start(cmd, ref), DT)
    assert v[0] == pytest.approx(0.25 + (0.05 * 28.0 - 2.0 * 0.25) * DT)


def test_released_enabling_input_stops_in_finite_time_whatever_the_force():
    law = VirtualTool()
    v = np.r_[0.25, 0, 0, 0.2, 0, 0]
    w = np.r_[40.0, 0, 0, 5.0, 0, 0]                        # still pushing hard
    n = 0
    while np.any(v) and n < 1000:
        v_new = law.step(w, v, DT, enabled=False)
        assert np.all(np.abs(v_new) <= np.abs(v))           # never speeds up
        v = v_new
        n += 1
    # K3 decay plus the 0.5 m/s² floor: ln(1 + K3 v0/a)/K3 = 0.20 s from 250 mm/s
    assert n * DT == pytest.approx(np.log(1 + 8 * 0.25 / 0.5) / 8, abs=3 * DT)
    # without the floor the seed's K3 decay alone would still be above 1 mm/s at 0.5 s
    seed = VirtualTool(stop_decel=0.0)
    v = np.r_[0.25, 0, 0, 0, 0, 0]
    for _ in range(int(0.5 / DT)):
        v = seed.step(np.zeros(6), v, DT, enabled=False)
    assert v[0] > 1e-3


def test_bad_gains_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="k2"):
        VirtualTool(k2=-1.0)
    with pytest.raises(ValueError, match="k1"):
        VirtualTool(k1=0.0)
    with pytest.raises(ValueError, match="k3"):
        VirtualTool(k3=200.0).check_period(DT)             # K3·Δt ≥ 1 would overshoot
    with pytest.raises(ValueError, match="tcp_speed"):
        GuideSkill(tcp_speed=0.3)                          # above the hand-guiding cap
    with pytest.raises(ValueError, match="torque_about"):
        GuideSkill(torque_about="flange")
    with pytest.raises(SkillError, match="save_pose"):
        GuideSkill().save_pose()                           # before any cycle


def _guided(script, robot="ur5", **guide_kw):
    cfg = load_robot_config(robot)
    backend = SimBackend(cfg)
    enabling = EnablingInput()
    guide = GuideSkill(enabling, **guide_kw)
    op = SimOperator(backend, enabling, script, on_save=guide.save_pose)
    p = []
    res = Runtime(backend).run(
        OperatedSkill(guide, op, on_cycle=lambda ctx: p.append(backend.truth_tcp_pose()[:3, 3])),
        max_time=20.0)
    assert res.status == "done", res.reason
    assert res.limit_violations == 0
    return guide, op, np.asarray(p), res


def test_no_motion_without_the_enabling_input():
    """20 N on the handle with the enabling input released: the robot stays put; held:
    it moves. The torque about the TCP of a push at the TCP is ~0 (about the sensor it
    is 20 N × 0.132 m)."""
    guide, _op, p, _ = _guided([Wait(0.3), Push(force=[20.0, 0, 0], duration=1.0)])
    assert np.linalg.norm(p - p[0], axis=1).max() < 5e-4
    tr = guide.trace.arrays()
    pushing = np.abs(tr["wrench"][:, 0]) > 15.0
    assert pushing.sum() > 50 and not tr["enabled"].any()
    assert np.abs(tr["wrench"][pushing, 3:]).max() < 0.15
    guide, _op, p, _ = _guided([Wait(0.3), Grab(), Push(force=[20.0, 0, 0], duration=0.5),
                                Release(0.5)])
    assert p[:, 0].max() - p[0, 0] > 0.05


def test_clipped_by_the_speed_cap_the_law_does_not_wind_up():
    """30 N asks for 0.7 m/s; the cap holds 0.25 m/s and the reference stays at the cap
    (integrated from the clipped command), so the release stops it as fast as from 0.25."""
    guide, op, p, res = _guided([Wait(0.3), Grab(), Push(force=[0, 0, 30.0], duration=1.0),
                                 Release(0.6)])
    tr = guide.trace.arrays()
    v_ref = np.linalg.norm(tr["v_ref"][:, :3], axis=1)
    v_cmd = np.linalg.norm(tr["v_cmd"][:, :3], axis=1)
    assert v_cmd.max() <= 0.25 + 1e-9
    assert v_cmd.max() > 0.249
    assert v_ref.max() < 0.25 + 0.05 * 30 * 0.008 + 1e-6     # one step above the cap
    t_rel = op.event_times("release")[0]
    dt = res.sim_time_s / res.cycles
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    t = np.arange(1, len(p)) * dt
    assert speed[t > t_rel + 0.5].max() < 1e-3


def test_save_pose_records_the_measured_pose():
    from qp_cobot.sim.operator import Do
    holder = {}
    script = [Wait(0.3), Grab(), Push(force=[0, 8.0, 0], duration=0.6), Wait(0.8),
              Do(action=lambda: holder.update(a=holder["g"].save_pose("A"))),
              Push(force=[0, -8.0, 0], duration=0.6), Wait(0.8),
              Do(action=lambda: holder.update(b=holder["g"].save_pose()))]
    cfg = load_robot_config("ur5")
    backend = SimBackend(cfg)
    enabling = EnablingInput()
    guide = holder["g"] = GuideSkill(enabling)
    op = SimOperator(backend, enabling, script)
    Runtime(backend).run(OperatedSkill(guide, op), max_time=10.0)
    poses = guide.saved_poses
    assert [sp.label for sp in poses] == ["A", "P2"] and [sp.index for sp in poses] == [0, 1]
    a, b = poses
    assert a.p_world[1] - b.p_world[1] > 0.02              # moved +y, then back
    from qp_cobot.robot_model import RobotModel
    assert np.allclose(RobotModel(cfg).fk(a.q), a.T_world_tcp, atol=1e-9)
    d = a.as_dict()
    assert set(d) == {"index", "label", "t", "q", "T_world_tcp"} and len(d["q"]) == 6
    guide.clear_saved()
    assert guide.saved_poses == []
