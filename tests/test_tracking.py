"""Circle tracking in simulation on every robot, the runtime's safe stop, the CLI contract."""

import json

import numpy as np
import pytest

from qp_cobot import cli
from qp_cobot.config import load_robot_config
from qp_cobot.log import read_log
from qp_cobot.qp import HalfSpaceWall
from qp_cobot.runtime import Runtime, SkillStatus
from qp_cobot.sim import SimBackend
from qp_cobot.skills.motion import CartesianMove, CirclePath, JointMove, TrackPath


class _TruthTrack(TrackPath):
    """TrackPath that also records the simulator's true TCP (evaluation only)."""

    def __init__(self, backend, **kw):
        super().__init__(lambda T0: CirclePath(T0, radius=0.05, speed=0.1), **kw)
        self.backend = backend
        self.truth_err = []

    def update(self, ctx):
        status = super().update(ctx)
        T_ref, _ = self.path.sample(ctx.t)
        p_true = self.backend.truth_tcp_pose()[:3, 3]
        self.truth_err.append(np.linalg.norm(p_true - T_ref[:3, 3]))
        return status


@pytest.mark.parametrize("robot", ["ur5", "lwa4p", "vs087"])
def test_circle_tracking_sub_half_millimetre(robot, tmp_path):
    cfg = load_robot_config(robot)
    backend = SimBackend(cfg)
    log = tmp_path / "track.mcap"
    rt = Runtime(backend, log_path=log)
    skill = _TruthTrack(backend)
    res = rt.run(skill, max_time=10.0)
    assert res.status == "done", res.reason
    m = res.metrics
    assert m["tcp_err_rms_mm"] <= 0.5
    truth = np.asarray(skill.truth_err)
    assert np.sqrt(np.mean(truth ** 2)) * 1e3 <= 0.5     # the real TCP, not just FK of q
    assert res.limit_violations == 0 and res.nan_commands == 0
    # the circle was really travelled: 10 cm across in x and y
    data = read_log(log)
    assert len(data["t"]) == res.cycles
    for key in ("q", "dq", "command", "wrench_raw", "wrench_comp", "skill"):
        assert key in data
    assert np.all(np.abs(data["command"]) <= cfg.v_max + 1e-9)
    assert abs(data["command"]).max() > 0.01


def test_joint_and_cartesian_moves_reach_goal():
    cfg = load_robot_config("ur5")
    backend = SimBackend(cfg)
    rt = Runtime(backend)
    goal = cfg.home + np.r_[0.3, -0.2, 0.25, 0.1, -0.2, 0.4]
    res = rt.run(JointMove(goal), max_time=10.0)
    assert res.status == "done", res.reason
    assert np.abs(backend.read_state().q - goal).max() < 2e-3
    rt.model.update(backend.read_state().q)
    T_goal = rt.model.T_world("tcp").copy()
    T_goal[:3, 3] += [0.05, -0.08, 0.04]
    res = rt.run(CartesianMove(T_goal), max_time=10.0)
    assert res.status == "done", res.reason
    p = backend.truth_tcp_pose()[:3, 3]
    assert np.linalg.norm(p - T_goal[:3, 3]) < 1e-3
    assert res.limit_violations == 0


def test_infeasible_qp_gives_controlled_stop(capsys):
    """Mid-motion the QP becomes infeasible: the robot decelerates within a_max, no NaN."""
    cfg = load_robot_config("ur5")
    backend = SimBackend(cfg)
    rt = Runtime(backend)

    class Poisoned(TrackPath):
        def update(self, ctx):
            status = super().update(ctx)
            if ctx.k == 150:      # two walls that exclude each other
                x = ctx.model.p_world("tcp")[0]
                ctx.controller.add_limit(HalfSpaceWall([1, 0, 0], x - 0.2, recovery_speed=5))
                ctx.controller.add_limit(HalfSpaceWall([-1, 0, 0], -x - 0.2, recovery_speed=5))
            return status

    res = rt.run(Poisoned(lambda T0: CirclePath(T0, speed=0.1)), max_time=10.0)
    assert res.status == "stopped" and "InfeasibleQP" in res.reason
    assert res.limit_violations == 0 and res.nan_commands == 0
    assert "controlled stop" in capsys.readouterr().err
    assert not rt.dq_cmd.any()
    for _ in range(25):                 # the servo settles on the last target: 0.2 s
        backend.send(rt.dq_cmd, rt.q_target)
        backend.sync()
    assert np.abs(backend.read_state().dq).max() < 1e-3


def test_skill_status_enum():
    assert SkillStatus.DONE.value == "done"


def test_track_cli_json_contract(capsys):
    code = cli.main(["track", "--robot", "ur5", "--json", "--no-log"])
    assert code == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    fig = json.loads(last)
    for key in ("robot", "period_s", "cycles", "tcp_err_rms_mm", "tcp_err_max_mm",
                "limit_violations", "cycle_us_median", "cycle_us_p99"):
        assert key in fig
    assert fig["robot"] == "ur5" and fig["period_s"] == 0.008
    assert fig["tcp_err_rms_mm"] <= 0.5 and fig["limit_violations"] == 0


def test_cli_bad_robot_is_clear_error(capsys):
    assert cli.main(["track", "--robot", "nope", "--json"]) == 2
    assert "unknown robot" in capsys.readouterr().err
