#!/usr/bin/env python3
"""Obstacles that sweep into the arm (issue 24, item 6): what holds the joint limits and speeds, the obstacle's stop
at contact (``plant.stop_obstacles_on_contact``) or the contact brake (``safety.contact_brake``).

    python scripts/bench_obstacle_sweeps.py [--seed 1] [--sweeps 16] [--json sweeps.json]

Each sweep: the FR3 holds its start pose (the ready pose, goal its own flange pose) while a sphere (radius 3-10 cm)
starts 35 cm from one of links 3-7 or the hand, clear of the arm, and moves straight into it at 0.25, 0.5, 1 or
2 m/s (all within the 2 m/s bound); RobotLoop in lockstep over the in-process planner (N = 16, K = 8: the loop's
own envelope, not the solver, is what is compared), for the time the obstacle needs to reach the link plus 0.8 s.
Every sweep runs four times: both features on (the defaults), the brake alone, the stop alone, neither. Printed
per sweep and in total: ticks with a joint past its limit, the largest |dq| / dq_max, arm-obstacle contact ticks.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from harness.closed_loop import run_in_process
from robot_side.tracking import FrameKinematics
from shared.arm_clearance import ArmClearance
from shared.config import load_config
from shared.geometry import quat_wxyz_from_rotation
from shared.goals import Goal, GoalSchedule
from shared.arms.fr3 import READY_Q, FR3
from shared.world import World, obstacle

LINKS = ("panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7", "panda_hand")
SPEEDS = (0.25, 0.5, 1.0, 2.0)
START_M = 0.35  # from the link sphere's centre
MODES = {"both": [], "brake only": ["plant.stop_obstacles_on_contact=false"],
         "stop only": ["safety.contact_brake=false"],
         "neither": ["plant.stop_obstacles_on_contact=false", "safety.contact_brake=false"]}
FAST = ["mppi.samples=16", "mppi.steps=8", "mppi.coarse_steps=2"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--sweeps", type=int, default=16)
    p.add_argument("--json", help="write every run's numbers here")
    args = p.parse_args()
    logging.disable(logging.WARNING)  # one contact warning per run
    model = FR3()
    rng = np.random.default_rng(args.seed)
    clearance = ArmClearance("fr3")
    centres, _ = clearance.spheres_at(READY_Q)
    rot, pos = FrameKinematics(model).pose(np.array(READY_Q))
    quat = quat_wxyz_from_rotation(rot)
    goal = GoalSchedule([Goal(0.0, tuple(pos), tuple(quat))])
    rows, totals = [], {m: {"limit_ticks": 0, "max_speed": 0.0, "runs_exceeded": 0} for m in MODES}
    done = 0
    while done < args.sweeps:
        link = LINKS[int(rng.integers(len(LINKS)))]
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        speed, radius = float(rng.choice(SPEEDS)), float(rng.uniform(0.03, 0.1))
        start = centres[clearance.link.index(link)] - START_M * d
        ob = obstacle({"id": 1, "kind": "sphere", "position": start.tolist(), "radius": radius,
                       "velocity": (speed * d).tolist()})
        if clearance.nearest(ob, READY_Q)[0] < clearance.margin_m:  # would be refused: not a sweep
            continue
        row = {"link": link, "speed_m_s": speed, "radius_m": round(radius, 4)}
        for mode, overrides in MODES.items():
            cfg = load_config(overrides=[*FAST, *overrides])
            run = run_in_process(cfg, model, goal, START_M / speed + 0.8, world=World([ob]))
            s = run.summary
            ratio = float(np.max(np.abs(run.loop.trace["dq"]) / model.limits.dq_max_rad_s))
            row[mode] = {"limit_ticks": s["joint_limit_violations"], "max_speed": round(ratio, 3),
                         "contact_ticks": s["obstacle_contact_ticks"]}
            t = totals[mode]
            t["limit_ticks"] += s["joint_limit_violations"]
            t["max_speed"] = max(t["max_speed"], round(ratio, 3))
            t["runs_exceeded"] += int(s["joint_limit_violations"] > 0 or ratio > 1.0)
        rows.append(row)
        done += 1
        print(f"{done:2d} {link:12s} {speed:4.2f} m/s r {radius:.3f} | " + " | ".join(
            f"{m}: limit {row[m]['limit_ticks']:4d} |dq|/dq_max {row[m]['max_speed']:5.2f} contact "
            f"{row[m]['contact_ticks']:4d}" for m in MODES), flush=True)
    print("totals: " + "; ".join(f"{m}: {t['limit_ticks']} ticks past a limit, |dq|/dq_max at most "
                                 f"{t['max_speed']:.2f}, {t['runs_exceeded']} of {args.sweeps} sweeps past a limit or "
                                 f"dq_max" for m, t in totals.items()))
    if args.json:
        Path(args.json).write_text(json.dumps({"seed": args.seed, "sweeps": rows, "totals": totals}, indent=1))


if __name__ == "__main__":
    main()
