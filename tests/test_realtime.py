"""Fixed-rate timer and planning worker (functional checks; figures come from bench_loop)."""

import time

import pytest

from qp_cobot.realtime import PeriodicTimer, PlanningWorker, measure_loop


def test_timer_keeps_absolute_deadlines():
    timer = PeriodicTimer(0.002)
    timer.start()
    t0 = time.perf_counter()
    for _ in range(50):
        timer.wait()
    elapsed = time.perf_counter() - t0
    assert elapsed >= 50 * 0.002 - 1e-4          # never early
    assert len(timer.stats.jitter_s) == 50
    assert min(timer.stats.jitter_s) >= 0.0


def test_overrun_skips_periods_instead_of_bunching():
    timer = PeriodicTimer(0.002)
    timer.start()
    timer.wait()
    time.sleep(0.0075)                             # the work overran ~3 periods
    timer.wait()
    assert timer.stats.missed >= 1 and timer.stats.skipped >= 2
    d1 = timer.deadline
    timer.wait()                                   # the next wait is a full period again:
    assert timer.deadline - d1 >= 0.002 - 1e-9     # a deadline ≥ one period on (no
    assert time.perf_counter() >= timer.deadline   # bunching), never woken before it


def test_summary_and_histogram():
    st = measure_loop(0.001, 0.05)
    s = st.summary()
    assert s["cycles"] == 50 and s["jitter_ms_p99"] >= 0
    assert sum(st.histogram().values()) == 50


def test_bad_period():
    with pytest.raises(ValueError):
        PeriodicTimer(0.0)


def test_planning_worker_results_and_errors():
    w = PlanningWorker()
    a = w.submit(lambda x: x * 2, 21)
    b = w.submit(lambda: 1 / 0)
    done = {}
    t_end = time.time() + 5
    while len(done) < 2 and time.time() < t_end:
        done.update(dict(w.poll()))
        time.sleep(0.001)
    w.close()
    assert done[a] == 42
    assert isinstance(done[b], ZeroDivisionError)


def test_jitter_histogram_bins_and_loop_timing():
    from qp_cobot.realtime import jitter_histogram, loop_timing

    h = jitter_histogram([-30.0, -20.0, 0.0, 19.9, 20.0, 1e6, float("nan")],
                         edges_us=(-20.0, 20.0))
    assert h == {"edges_us": [-20.0, 20.0], "counts": [1, 3, 2]}
    with pytest.raises(ValueError):
        jitter_histogram([0.0], edges_us=(1.0, 1.0))
    T = 0.002
    starts = [0.0, 0.002, 0.004, 0.0075, 0.0095]            # one period 3.5 ms: late
    tm = loop_timing(T, starts, work_s=[0.001, 0.001, 0.0025, 0.001, 0.001], overruns=1)
    assert tm["cycles"] == 5 and tm["late_cycles"] == 1 and tm["work_over_period"] == 1
    assert tm["overruns"] == 1
    assert tm["jitter_us_max"] == pytest.approx(1500.0)
    assert sum(tm["jitter_histogram"]["counts"]) == 4


def test_loop_keeps_sending_while_a_200ms_planning_job_runs():
    """AwaitPlan on a wall-clock-paced simulation (UR5, 8 ms): the command loop keeps
    sending every period while a 200 ms job runs on the planning thread; the robot holds
    still; the job's result is handed over."""
    import numpy as np

    from qp_cobot.config import load_robot_config
    from qp_cobot.realtime import WallClockPaced, plan_while_holding
    from qp_cobot.runtime import Runtime
    from qp_cobot.sim import SimBackend

    cfg = load_robot_config("ur5")
    sim = SimBackend(cfg)
    be = WallClockPaced(sim)
    rt = Runtime(be)
    q0 = sim.read_state().q.copy()
    started = []

    def job(x):
        started.append(time.perf_counter())
        time.sleep(0.2)
        return x * 2

    with PlanningWorker() as w:
        plan_while_holding(rt, w, lambda: None)     # warm-up (first QP set-up, JIT)
        be.send_times.clear()
        result, res = plan_while_holding(rt, w, job, 21, timeout_s=2.0)
    assert result == 42 and res.status == "done", res.reason
    T = cfg.period
    sends = np.asarray(be.send_times)
    during = sends[(sends > started[0]) & (sends < started[0] + 0.2)]
    assert len(during) >= 0.5 * 0.2 / T                  # ~25 periods in 200 ms
    gaps = np.diff(sends)
    assert np.median(gaps) == pytest.approx(T, rel=0.3)
    assert gaps.max() < 0.1                               # never blocked by the job
    assert res.cycles == len(sends) and res.timing["cycles"] == res.cycles
    assert res.limit_violations == 0 and res.nan_commands == 0
    assert np.abs(sim.read_state().q - q0).max() < 1e-3   # [rad] held still


def test_planning_timeout_or_error_is_a_controlled_stop():
    import numpy as np

    from qp_cobot.config import load_robot_config
    from qp_cobot.realtime import AwaitPlan, plan_while_holding
    from qp_cobot.runtime import Runtime, SkillError
    from qp_cobot.sim import SimBackend

    cfg = load_robot_config("ur5")
    sim = SimBackend(cfg)
    rt = Runtime(sim)
    with PlanningWorker() as w:
        plan_while_holding(rt, w, lambda: None)     # warm-up (first QP set-up, JIT)
        with pytest.raises(SkillError, match="not done after 0.05 s"):
            plan_while_holding(rt, w, time.sleep, 0.3, timeout_s=0.05, what="slow fit")
        with pytest.raises(SkillError, match="ZeroDivisionError"):
            plan_while_holding(rt, w, lambda: 1 / 0, timeout_s=1.0)
        sk = AwaitPlan(w.run(time.sleep, 0.05), timeout_s=2.0)
        res = rt.run(sk, max_time=5.0)
    assert res.status == "done" and res.limit_violations == 0
    assert np.abs(rt.dq_cmd).max() < 1e-4 and sk.cycles == res.cycles
    assert repr(sk).startswith("AwaitPlan(")
