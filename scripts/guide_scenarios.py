#!/usr/bin/env python3
"""Hand-guiding use case: every scenario (circle, singularity, rectangle, sphere) on every
robot, plots in runs/guide/, one summary line per run.

    python scripts/guide_scenarios.py [--robots ur5 lwa4p vs087] [--scenarios ...]
"""

import argparse
import json
import subprocess
import sys

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--robots", nargs="+", default=["ur5", "lwa4p", "vs087"])
ap.add_argument("--scenarios", nargs="+", default=["circle", "singularity", "rectangle", "sphere"])
args = ap.parse_args()
keys = ("release_stop_s", "speed_gain_err_pct", "max_joint_speed_ratio", "max_tcp_speed_mm_s",
        "max_tcp_speed_jump_mm_s", "corner_err_mm", "limit_violations")
for robot in args.robots:
    for sc in args.scenarios:
        out = subprocess.run([sys.executable, "-m", "qp_cobot.cli", "guide", "--robot", robot,
                              "--scenario", sc, "--json", "--plot", f"runs/guide/{robot}"],
                             capture_output=True, text=True, check=False)
        fig = json.loads(out.stdout.strip().splitlines()[-1]) if out.stdout.strip() else {}
        line = ", ".join(f"{k}={fig[k]:.3g}" if isinstance(fig.get(k), float) else f"{k}={fig[k]}"
                         for k in keys if k in fig)
        print(f"{robot:6s} {sc:12s} {line}" if fig else f"{robot} {sc}: failed\n{out.stderr}")
