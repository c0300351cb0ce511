#!/usr/bin/env python3
"""Closed-loop parameter sweep in one process: Planner + ControlLaw + MujocoPlant, no sockets, lockstep.

Each configuration (a list of ``section.field=value`` overrides) runs on the same cases; for each case it reports
the time to enter the 1 mm / 0.01 rad band for good, and the worst steady-state errors and u* jitter of the last
second. This is how the defaults in shared/config.py were chosen (BENCHMARKS.md).

    python scripts/sweep_closed_loop.py --config '[]' --config '["mppi.samples=512"]' --workers 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# (goal position, solver seed); all with quaternion (w, x, y, z) = (0, 1, 0, 0), from the ready pose
CASES = [((0.65, 0.1, 0.65), 0), ((0.65, 0.1, 0.65), 1), ((0.45, 0.3, 0.65), 0), ((0.35, -0.3, 0.45), 0)]


def run_case(overrides: list[str], goal_pos, seed: int, duration_s: float) -> dict:
    from robot_side.control_law import ControlLaw
    from robot_side.plants.mujoco_plant import MujocoPlant
    from robot_side.tracking import ConvergenceTracker, FrameKinematics, pose_errors
    from shared.config import load_config
    from shared.geometry import rotation_from_quat_wxyz
    from shared.goals import Goal
    from shared.robot_model import RobotModel
    from solver_side.planner import Planner

    cfg = load_config(overrides=[*overrides, f"mppi.seed={seed}"])
    model = RobotModel(frame=cfg.model.frame, limit_set=cfg.model.limits)
    planner = Planner(cfg, model.kinematic_chain(), "cpu")
    plant = MujocoPlant(model, cfg.plant, cfg.robot.period_s)
    law = ControlLaw(model, cfg.law, cfg.brake, cfg.robot.period_s)
    kin = FrameKinematics(model)
    goal = Goal(0.0, goal_pos, (0.0, 1.0, 0.0, 0.0))
    goal_rot = rotation_from_quat_wxyz(goal.quaternion)
    tracker = ConvergenceTracker()
    lim, tau_max = model.limits, model.limits.tau_max_nm
    plant.reset(np.asarray(cfg.robot.start_q))
    q, dq, _ = plant.read()
    law.reset(q, dq)
    n = int(round(duration_s / cfg.robot.period_s))
    tail = []
    violations = 0
    min_mani = float("inf")
    for k in range(n):
        q, dq, _ = plant.read()
        u = planner.solve(q, dq, goal.position, goal_rot).ddq
        plant.apply(np.clip(law.torque(q, dq, u), -tau_max, tau_max))
        rot, pos, mani = kin.pose_and_manipulability(q)
        min_mani = min(min_mani, mani)
        pos_err, ori_err = pose_errors(rot, pos, goal_rot, np.asarray(goal.position))
        tracker.update(k * cfg.robot.period_s, 0, pos_err, ori_err)
        violations += bool(np.any(q < lim.lower_rad) or np.any(q > lim.upper_rad))
        if k >= n - int(1.0 / cfg.robot.period_s):
            tail.append((float(np.sqrt(np.mean(u ** 2))), pos_err, ori_err))
    t = np.array(tail)
    res = tracker.results([goal])[0]
    return {"convergence_time_s": res["convergence_time_s"],
            "tail_pos_err_mm": round(float(t[:, 1].max()) * 1e3, 3),
            "tail_ori_err_rad": round(float(t[:, 2].max()), 4),
            "tail_jitter": round(float(np.sqrt(np.mean(t[:, 0] ** 2))), 2),
            "joint_limit_violations": violations, "min_manipulability": round(min_mani, 4)}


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
                      f"{[r['joint_limit_violations'] for r in rows]} | min manipulability "
                      f"{min(r['min_manipulability'] for r in rows)} | {list(overrides) or 'defaults'}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps([{"overrides": list(k), "cases": [v[i] for i in range(len(cases))]}
                                               for k, v in results.items()], indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
