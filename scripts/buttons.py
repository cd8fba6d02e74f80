#!/usr/bin/env python3
"""Button-testing use case on every robot: teach by guiding, press the 9 buttons, reports
and plots in runs/buttons_<robot>/.

    python scripts/buttons.py [--robots ur5 lwa4p vs087]
"""

import argparse
import json
import subprocess
import sys

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--robots", nargs="+", default=["ur5", "lwa4p", "vs087"])
args = ap.parse_args()
for robot in args.robots:
    out = subprocess.run([sys.executable, "-m", "qp_cobot.cli", "buttons", "--robot", robot,
                          "--json", "--plot", f"runs/buttons_{robot}/plots"],
                         capture_output=True, text=True, check=False)
    fig = json.loads(out.stdout.strip().splitlines()[-1]) if out.stdout.strip() else {}
    if not fig:
        print(f"{robot}: failed\n{out.stderr}")
        continue
    print(f"{robot:6s} passed {fig['buttons_passed']}/{fig['buttons']}  "
          f"max click error {fig['click_err_max_n']:.3f} N  peak {fig['peak_force_n']:.2f} N")
