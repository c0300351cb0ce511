"""The robot against each hostile solver policy (harness/hostile_solver.py), for each arm: a table of what got
through the envelope (ticks past a position limit, over a speed limit, with two links in contact), the
self-distance brake's events and smallest predicted clearance, and how the robot ended. Lockstep, MuJoCo plant,
real processes on the real wire.

    python scripts/probe_hostile.py [--arms fr3 ur5] [--policies limits far ...] [--duration 3] [--set KEY=VALUE]
"""

from __future__ import annotations

import argparse
import sys
import tempfile

from harness.hostile_solver import POLICIES, run_robot_against
from shared.arms import process_arms


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arms", nargs="+", default=list(process_arms()),
                   help="arms to probe (default every shipped arm the two processes run: shared.arms.process_arms)")
    p.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    p.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="the robot's config overrides")
    a = p.parse_args(argv)
    print(f"command : python scripts/probe_hostile.py {' '.join(argv if argv is not None else sys.argv[1:])}")
    print(f"{'policy':10s} {'arm':4s} {'past limit':>10s} {'over speed':>10s} {'self-contact':>12s} {'brakes':>6s} "
          f"{'self brakes':>11s} {'min self clearance':>18s} {'exit':>4s} {'ticks':>6s}")
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        for arm in a.arms:
            for policy in a.policies:
                r = run_robot_against(policy, arm, a.duration, tmp, tuple(a.overrides))
                bad = r["ticks_past_limit"] + r["ticks_over_speed"] + r["contact_ticks"]
                failed += bool(bad)
                robot = r["summary"].get("robot", {})
                clearance = robot.get("min_self_clearance_m")
                shown = f"{clearance * 1e3:.1f} mm" if clearance is not None else "-"
                print(f"{policy:10s} {arm:4s} {r['ticks_past_limit']:10d} {r['ticks_over_speed']:10d} "
                      f"{r['contact_ticks']:12d} {r['brake_events']:6d} {robot.get('self_brakes', 0):11d} "
                      f"{shown:>18s} {r['exit']:4d} {r['ticks']:6d}", flush=True)
    print(f"{failed} of {len(a.arms) * len(a.policies)} runs let something through")
    return 0


if __name__ == "__main__":
    sys.exit(main())
