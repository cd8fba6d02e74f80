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
    before = time.perf_counter()
    timer.wait()                                   # the next wait is a full period again
    assert time.perf_counter() - before > 0.0015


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
