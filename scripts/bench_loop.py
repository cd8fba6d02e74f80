#!/usr/bin/env python3
"""Loop period jitter at fixed rates (wall clock), idle or with the controller's work.

    python scripts/bench_loop.py [--seconds 60] [--rates 125 500 1000] [--with-controller] [--json]

For each rate: |wake-up − deadline| median / p99 / max [ms] and missed deadlines. With
--with-controller, each cycle also runs one UR5 controller cycle (model, wrench pipeline,
QP) so the jitter includes real work.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from qp_cobot.realtime import measure_loop, try_realtime_priority


def controller_work():
    from qp_cobot.backends.base import WrenchSample
    from qp_cobot.config import load_robot_config
    from qp_cobot.qp import Controller, DampingTask, FrameTask, PostureTask, standard_limits
    from qp_cobot.qp._kernels import warm_up
    from qp_cobot.robot_model import RobotModel
    from qp_cobot.wrench import WrenchPipeline

    warm_up()
    cfg = load_robot_config("ur5")
    model = RobotModel(cfg)
    frame = FrameTask("tcp", position_gain=30, orientation_gain=30)
    ctl = Controller(model, [frame, PostureTask(cfg.home), DampingTask(1e-3)],
                     standard_limits(cfg, tcp_speed=0.25))
    pipe = WrenchPipeline(cfg.tool)
    model.update(cfg.home)
    T = model.T_world("tcp").copy()
    s = WrenchSample(0.0, np.array([0.1, 0.2, -7.8]), np.zeros(3), 1)
    state = {"q": cfg.home.copy(), "dq": np.zeros(cfg.nq)}

    def work():
        model.update(state["q"])
        pipe.process(s, model.R_world("sensor"), cfg.period)
        frame.set_target(T)
        state["dq"] = ctl.solve(state["dq"], cfg.period)
    return work


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[125.0, 500.0, 1000.0])
    ap.add_argument("--with-controller", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    prio = try_realtime_priority()
    print(f"scheduling: {prio}", file=sys.stderr)
    work = controller_work() if args.with_controller else None
    out = {"scheduling": prio, "with_controller": args.with_controller}
    print(f"{'rate':>8s}{'median':>9s}{'p99':>9s}{'max':>9s}  [ms jitter]  missed  cycles")
    for rate in args.rates:
        st = measure_loop(1.0 / rate, args.seconds, work=work).summary()
        out[f"{rate:g}Hz"] = st
        print(f"{rate:8g}{st['jitter_ms_median']:9.3f}{st['jitter_ms_p99']:9.3f}"
              f"{st['jitter_ms_max']:9.3f}  {st['missed_deadlines']:>13d}  {st['cycles']:6d}",
              flush=True)
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
