#!/usr/bin/env python3
"""Closed-loop parameter sweep in one process: the robot loop's own tick (harness.closed_loop: RobotLoop with its
control law, safety envelope, joint guard, torque-rate limit and watchdog, over an in-process link to the Planner),
MuJoCo plant, no sockets, lockstep.

Each configuration (a list of ``section.field=value`` overrides) runs on the same cases; for each case it reports
the time to enter the 1 mm / 0.01 rad band for good, and the worst steady-state errors and u* jitter of the last
second. This is how the defaults in shared/config/ were chosen (BENCHMARKS.md).

    python scripts/sweep_closed_loop.py --config '[]' --config '["mppi.samples=512"]' --workers 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np

# (goal position, solver seed); all with quaternion (w, x, y, z) = (0, 1, 0, 0), from the ready pose
CASES = [((0.65, 0.1, 0.65), 0), ((0.65, 0.1, 0.65), 1), ((0.45, 0.3, 0.65), 0), ((0.35, -0.3, 0.45), 0)]


def run_case(overrides: list[str], goal_pos, seed: int, duration_s: float) -> dict:
    from harness.closed_loop import run_in_process
    from shared.config import load_config
    from shared.goals import Goal, GoalSchedule
    from shared.arms.fr3 import FR3

    cfg = load_config(overrides=[*overrides, f"mppi.seed={seed}"])
    model = FR3(frame=cfg.model.frame, limit_set=cfg.model.limits)
    goal = Goal(0.0, goal_pos, (0.0, 1.0, 0.0, 0.0))
    run = run_in_process(cfg, model, GoalSchedule([goal]), duration_s, device="cpu")
    tr, s = run.loop.trace, run.summary
    tail = slice(-int(round(1.0 / cfg.robot.period_s)), None)
    u = tr["ddq_ref"][tail]
    res = s["goals"][0]
    safety = s["robot"]["safety"]
    return {"convergence_time_s": res["convergence_time_s"],
            "tail_pos_err_mm": round(float(tr["pos_err"][tail].max()) * 1e3, 3),
            "tail_ori_err_rad": round(float(tr["ori_err"][tail].max()), 4),
            "tail_jitter": round(float(np.sqrt(np.mean(u ** 2))), 2),
            "joint_limit_violations": s["joint_limit_violations"], "min_manipulability": s["min_manipulability"],
            "contact_ticks": s["contact_ticks"], "guard_ticks": safety["guard_ticks"],
            "rate_limited": safety["rate_limited"], "brake_events": s["robot"]["brake_events"]}


def _job(args):
    ci, overrides, duration, cases = args
    pos, seed = cases[ci]
    return ci, tuple(overrides), run_case(list(overrides), pos, seed, duration)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", action="append", default=[], help="JSON list of overrides (repeatable; "
                   "default one run with the defaults)")
    p.add_argument("--duration", type=float, default=6.0, help="seconds per case (default 6)")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    p.add_argument("--json", metavar="PATH", help="write all results as JSON")
    p.add_argument("--case", type=float, nargs=4, action="append", metavar=("X", "Y", "Z", "SEED"),
                   help="replace the four cases by these goal positions (pointing down) and seeds (repeatable)")
    args = p.parse_args(argv)
    cases = [((c[0], c[1], c[2]), int(c[3])) for c in args.case] if args.case else CASES
    configs = [json.loads(c) for c in args.config] or [[]]
    jobs = [(ci, tuple(c), args.duration, cases) for c in configs for ci in range(len(cases))]
    results: dict[tuple, dict[int, dict]] = {}
    print(f"cases: {cases}")
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for ci, overrides, res in pool.imap(_job, jobs):
            results.setdefault(overrides, {})[ci] = res
            if len(results[overrides]) == len(cases):
                rows = [results[overrides][i] for i in range(len(cases))]
                times = " ".join(f"{r['convergence_time_s'] if r['convergence_time_s'] is not None else '-':>6}"
                                 for r in rows)
                worst = (max(r["tail_pos_err_mm"] for r in rows), max(r["tail_ori_err_rad"] for r in rows),
                         max(r["tail_jitter"] for r in rows))
                print(f"{times} | worst {worst[0]} mm {worst[1]} rad jitter {worst[2]} | violations "
                      f"{[r['joint_limit_violations'] for r in rows]} | guard ticks "
                      f"{[r['guard_ticks'] for r in rows]} | min manipulability "
                      f"{min(r['min_manipulability'] for r in rows)} | {list(overrides) or 'defaults'}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps([{"overrides": list(k), "cases": [v[i] for i in range(len(cases))]}
                                               for k, v in results.items()], indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
