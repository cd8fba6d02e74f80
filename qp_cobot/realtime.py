"""Wall-clock timing for real robots: a fixed-rate timer with deadline monitoring, and a
worker thread for slow planning work (SPEC §2.8).

The control loop must send a command every period whatever else happens; slow work
(spline fitting, time parameterisation) runs in :class:`PlanningWorker` and hands its
result over without ever blocking the loop.

:class:`PeriodicTimer` waits for absolute deadlines t_k = t_0 + k·T (no drift): it sleeps
until ``spin_s`` before the deadline, then spins on ``time.perf_counter``; it records the
jitter (actual wake-up − deadline) and counts missed deadlines (a wake-up later than
``miss_fraction``·T, or work that overran the whole period: those periods are skipped,
never bunched up).
"""

from __future__ import annotations

import gc
import os
import queue
import threading
import time
from dataclasses import dataclass, field

import numpy as np


def try_realtime_priority(priority: int = 50) -> str:
    """Ask for SCHED_FIFO for this thread; returns what was obtained (never raises)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (AttributeError, PermissionError, OSError):
        return "SCHED_OTHER (no real-time priority available)"


@dataclass
class TimingStats:
    period_s: float
    jitter_s: list[float] = field(default_factory=list)    # wake-up − deadline [s]
    work_s: list[float] = field(default_factory=list)      # time spent between waits [s]
    missed: int = 0                                         # deadlines missed
    skipped: int = 0                                        # periods skipped after overruns

    def summary(self) -> dict:
        j = np.abs(np.asarray(self.jitter_s)) * 1e3
        w = np.asarray(self.work_s) * 1e3
        if not len(j):
            return {"period_ms": self.period_s * 1e3, "cycles": 0}
        return {
            "period_ms": self.period_s * 1e3,
            "cycles": len(j),
            "jitter_ms_median": float(np.median(j)),
            "jitter_ms_p99": float(np.percentile(j, 99)),
            "jitter_ms_max": float(j.max()),
            "work_ms_median": float(np.median(w)) if len(w) else 0.0,
            "missed_deadlines": self.missed,
            "skipped_periods": self.skipped,
        }

    def histogram(self, edges_ms=(0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0)) -> dict:
        """Counts of |jitter| per bin [ms] (for the run log)."""
        j = np.abs(np.asarray(self.jitter_s)) * 1e3
        bins = np.r_[0.0, edges_ms, np.inf]
        counts, _ = np.histogram(j, bins=bins)
        return {f"<{hi:g}ms" if np.isfinite(hi) else f">={lo:g}ms": int(c)
                for lo, hi, c in zip(bins[:-1], bins[1:], counts)}


class PeriodicTimer:
    """Absolute-deadline periodic waits with jitter statistics."""

    def __init__(self, period: float, spin_s: float = 0.0003, miss_fraction: float = 0.5,
                 keep_stats: bool = True):
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        self.period = float(period)
        self.spin_s = spin_s
        self.miss_fraction = miss_fraction
        self.keep_stats = keep_stats
        self.stats = TimingStats(self.period)
        self._t0: float | None = None
        self._k = 0
        self._last_wake = None

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self._k = 0
        self._last_wake = self._t0

    @property
    def deadline(self) -> float:
        return self._t0 + self._k * self.period

    def wait(self) -> float:
        """Wait for the next deadline; returns the lateness [s] of this wake-up."""
        if self._t0 is None:
            self.start()
        now = time.perf_counter()
        work = now - self._last_wake
        self._k += 1
        target = self._t0 + self._k * self.period
        if now > target:        # the work overran: skip the periods already gone
            behind = int((now - target) // self.period) + 1
            self._k += behind
            self.stats.skipped += behind
            self.stats.missed += 1
            target = self._t0 + self._k * self.period
        sleep = target - now - self.spin_s
        if sleep > 0:
            time.sleep(sleep)
        while True:
            now = time.perf_counter()
            if now >= target:
                break
        late = now - target
        if late > self.miss_fraction * self.period:
            self.stats.missed += 1
        if self.keep_stats:
            self.stats.jitter_s.append(late)
            self.stats.work_s.append(work)
        self._last_wake = now
        return late


class PlanningWorker:
    """One background thread for slow jobs; results are picked up without blocking.

    ``submit(fn, *args)`` queues a job; ``poll()`` returns (job_id, result or exception)
    tuples that are done, or an empty list. The control loop calls ``poll()`` once per
    cycle and keeps using its previous reference until a new one arrives.
    """

    def __init__(self):
        self._jobs: queue.Queue = queue.Queue()
        self._done: queue.Queue = queue.Queue()
        self._next = 0
        self._thread = threading.Thread(target=self._run, name="qp_cobot-planning", daemon=True)
        self._thread.start()

    def submit(self, fn, *args, **kwargs) -> int:
        self._next += 1
        self._jobs.put((self._next, fn, args, kwargs))
        return self._next

    def poll(self) -> list[tuple[int, object]]:
        out = []
        while True:
            try:
                out.append(self._done.get_nowait())
            except queue.Empty:
                return out

    def _run(self) -> None:
        while True:
            item = self._jobs.get()
            if item is None:
                return
            job, fn, args, kwargs = item
            try:
                self._done.put((job, fn(*args, **kwargs)))
            except Exception as exc:  # noqa: BLE001 (handed to the control loop, which decides)
                self._done.put((job, exc))

    def close(self, timeout: float = 1.0) -> None:
        self._jobs.put(None)
        self._thread.join(timeout)


def measure_loop(period: float, duration: float, work=None, spin_s: float = 0.0003,
                 freeze_gc: bool = True) -> TimingStats:
    """Run an idle (or ``work()``-doing) loop at ``period`` for ``duration`` [s]."""
    timer = PeriodicTimer(period, spin_s=spin_s)
    n = round(duration / period)
    if freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
    try:
        timer.start()
        for _ in range(n):
            if work is not None:
                work()
            timer.wait()
    finally:
        if freeze_gc:
            gc.enable()
            gc.unfreeze()
    return timer.stats
