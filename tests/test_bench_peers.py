"""scripts/bench_peers.py: the same tracking problem in qp_cobot, mink (and placo if
installed) — short runs, like-for-like tracking and the CLI's JSON contract.

No timing is asserted (the machine is shared): only that every library solves the same
problem, i.e. tracks the circle to well under 1 mm with the same error.
"""

import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "scripts" / "bench_peers.py"


def _load():
    spec = importlib.util.spec_from_file_location("bench_peers", _PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_peers"] = mod      # dataclasses look their module up by name
    spec.loader.exec_module(mod)
    return mod


bp = _load()
CYCLES = 200                              # 0.4 s: 0.8 rad of the circle, a 39 mm chord


def _run(robot_name, libs, mink_solvers=("daqp",)):
    prob = bp.Problem(cycles=CYCLES)
    robot = bp.make_robot(bp.ROBOTS[robot_name](), prob)
    runners = bp.make_runners(robot, prob, libs, mink_solver_list=list(mink_solvers),
                              log=lambda msg: None)
    bp.run_robot(robot, prob, runners)
    return robot, runners, bp.summarize(runners)


def _moved_along_circle(robot, runner):
    """The end-effector followed the reference: it ends near the last reference point,
    which is a chord of several cm from the start."""
    data = robot.model.createData()
    p_end = robot.ee_position(data, runner.q)
    chord = np.linalg.norm(robot.p_ref[-1] - robot.p_ref[0])      # [m]
    assert chord > 0.03
    assert np.linalg.norm(p_end - robot.p_ref[-1]) < 1e-3, runner.key


def test_qp_cobot_and_mink_track_the_same_circle():
    robot, runners, stats = _run("ur5", ("qp_cobot", "mink"))
    assert set(stats) == {"qp_cobot:daqp", "qp_cobot:proxqp", "mink:daqp"}
    for r in runners:
        assert r.failures == 0, r.key
        assert len(r.times) == CYCLES and np.all(np.asarray(r.times) > 0)
        _moved_along_circle(robot, r)
    errs = {k: s["track_err_rms_mm"] for k, s in stats.items()}
    for k, e in errs.items():
        assert 0.0 < e < 1.0, (k, e)                               # [mm]
    ref = errs["qp_cobot:daqp"]
    # the same QP: equal tracking to within 1 µm (FrameTask's world log3 vs mink's log6)
    for k, e in errs.items():
        assert abs(e - ref) < 1e-3, (k, e, ref)
    r_mink, r_placo = bp.ratios(stats)
    assert r_mink is not None and r_mink > 0 and math.isfinite(r_mink)
    assert r_placo is None


def test_panda_fingers_locked_and_same_start_pose():
    robot, runners, stats = _run("panda", ("qp_cobot", "mink"))
    assert robot.n == 7
    assert bp.mujoco_model(robot).nq == 7
    errs = [s["track_err_rms_mm"] for s in stats.values()]
    assert max(errs) < 1.0 and max(errs) - min(errs) < 1e-3
    for r in runners:
        _moved_along_circle(robot, r)


def test_binding_velocity_limit_is_the_same_in_both():
    """With a joint speed limit the circle needs more than (0.08 rad/s), both libraries
    hold it and end up on the same (limited) trajectory: the limits are really there."""
    prob = bp.Problem(cycles=CYCLES)
    robot = bp.make_robot(bp.ROBOTS["ur5"](), prob)
    v_max = 0.08                                                   # [rad/s]
    robot.v_max = np.full(robot.n, v_max)
    runners = bp.make_runners(robot, prob, ("qp_cobot", "mink"), mink_solver_list=["daqp"])
    speed = {}
    for r in runners:
        step = r.step

        def wrapped(k, r=r, step=step):
            q_before = r.q.copy()
            t = step(k)
            speed[r.key] = max(speed.get(r.key, 0.0),
                               float(np.max(np.abs(r.q - q_before))) / prob.dt)
            return t
        r.step = wrapped
    bp.run_robot(robot, prob, runners)
    stats = bp.summarize(runners)
    errs = [s["track_err_rms_mm"] for s in stats.values()]
    assert min(errs) > 1.0                          # [mm] the limit binds: it cannot keep up
    assert max(errs) - min(errs) < 0.01 * min(errs)
    for key, v in speed.items():
        # qp_cobot exact; mink's DAQP through qpsolvers within its primal tolerance
        assert v <= v_max * (1 + 1e-2), (key, v)


def test_placo_tracks_like_qp_cobot():
    pytest.importorskip("placo")
    robot, runners, stats = _run("ur5", ("qp_cobot", "placo"))
    assert "placo:eiquadprog" in stats
    e_placo = stats["placo:eiquadprog"]["track_err_rms_mm"]
    e_ours = stats["qp_cobot:daqp"]["track_err_rms_mm"]
    assert e_placo < 1.0 and abs(e_placo - e_ours) < 1e-3
    _, r_placo = bp.ratios(stats)
    assert r_placo is not None and r_placo > 0
    for r in runners:
        _moved_along_circle(robot, r)


def test_cli_json_contract(capsys):
    code = bp.main(["--robots", "ur5,panda", "--cycles", "60", "--libs", "qp_cobot,mink",
                    "--mink-solvers", "daqp", "--json"])
    assert code == 0
    out = capsys.readouterr()
    last = out.out.strip().splitlines()[-1]
    fig = json.loads(last)
    assert set(fig) == {"ur5", "panda", "ratio_mink_best_over_qp_cobot",
                        "ratio_placo_over_qp_cobot"}
    for robot in ("ur5", "panda"):
        assert set(fig[robot]) == {"qp_cobot:daqp", "qp_cobot:proxqp", "mink:daqp"}
        for entry in fig[robot].values():
            assert set(entry) == {"median_us", "p99_us", "track_err_rms_mm"}
            assert all(isinstance(v, float) and v >= 0 for v in entry.values())
        assert fig["ratio_mink_best_over_qp_cobot"][robot] > 0
        assert fig["ratio_placo_over_qp_cobot"][robot] is None     # placo not run
    assert "library:solver" in out.err                             # the table, on stderr


def test_placo_missing_is_skipped_with_a_message(monkeypatch):
    monkeypatch.setattr(bp, "placo_available", lambda: False)
    prob = bp.Problem(cycles=5)
    robot = bp.make_robot(bp.ROBOTS["ur5"](), prob)
    said = []
    runners = bp.make_runners(robot, prob, ("qp_cobot", "placo"), log=said.append)
    assert [r.key for r in runners] == ["qp_cobot:daqp", "qp_cobot:proxqp"]
    assert any("placo not installed" in m for m in said)


def test_unknown_robot_is_named():
    with pytest.raises(ValueError, match="unknown robot 'kuka'"):
        bp.run_bench(["kuka"], bp.Problem(cycles=5), log=lambda msg: None)
