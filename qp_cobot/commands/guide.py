"""``qp-cobot guide``: a hand-guiding scenario with the simulated operator (seed §3.3, §5).

Progress on stderr; with ``--json`` one JSON object as the last stdout line with the
figures (``release_stop_s``, ``speed_gain_err_pct``, ``max_joint_speed_ratio``,
``max_tcp_speed_mm_s``, ``max_tcp_speed_jump_mm_s``, ``corner_err_mm``, ... where they
apply); ``--plot DIR`` writes the seed-like PNG plots.
"""

from __future__ import annotations

import json
import math
import sys


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _clean(x):
    """JSON-safe: NaN/inf → None, numpy → Python."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if hasattr(x, "item"):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def cmd_guide(args) -> int:
    from ..scenarios.guiding import plot_guiding, run_guiding

    _progress(f"guiding scenario '{args.scenario}' on the simulated {args.robot} "
              f"(operator seed {args.seed}) ...")
    run = run_guiding(args.robot, args.scenario, seed=args.seed, solver=args.solver,
                      log_path=args.log)
    f = run.figures
    keys = ("release_stop_s", "speed_gain_err_pct", "max_joint_speed_ratio",
            "max_tcp_speed_mm_s", "max_tcp_speed_jump_mm_s", "corner_err_mm",
            "tip_drift_mm", "min_abs_q5_rad")
    parts = [f"{k}={f[k]:.4g}" for k in keys if isinstance(f.get(k), (int, float))]
    _progress(f"  {f['cycles']} cycles, status {f['status']}; " + ", ".join(parts))
    if args.plot:
        for p in plot_guiding(run, args.plot):
            _progress(f"  plot: {p}")
    if args.json:
        print(json.dumps(_clean(f)))
    ok = run.result.status == "done" and run.result.limit_violations == 0
    return 0 if ok else 1


def register(subparsers) -> None:
    from ..scenarios.guiding import SCENARIOS

    p = subparsers.add_parser("guide", help="hand-guiding scenario with the simulated operator",
                              description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="ur5", help="robot name or path to its config.yaml")
    p.add_argument("--scenario", choices=SCENARIOS, default="circle")
    p.add_argument("--seed", type=int, default=0, help="operator tremor and sensor noise seed")
    p.add_argument("--solver", default="daqp", help="daqp | proxqp | any qpsolvers name")
    p.add_argument("--log", default=None, help="MCAP log path (default: no log)")
    p.add_argument("--plot", default=None, metavar="DIR", help="write PNG plots into DIR")
    p.add_argument("--json", action="store_true", help="print the figures as JSON (last line)")
    p.set_defaults(func=cmd_guide)
