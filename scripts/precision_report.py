#!/usr/bin/env python3
"""How far the float32 kernels are from the float64 NumPy reference (solver_side.reference), and the float64 ones.

On fresh random problems of the kernel tests' configurations (tests/test_kernels.py CONFIGS and
tests/test_methods_and_graph.py METHOD_CONFIGS; random states, goals and warm starts), for each precision:

- per solve, over its N samples: the median and 95th percentile of each sample's largest per-term error relative to
  its S_n, without the manipulability term (what the tests' float32 criterion bounds), and the largest over all;
- eq. 35's manipulability over uniform configurations within the limits: absolute error p50 / p99 / max;
- |u* - u*_reference| over the solves (the reference given the kernel's own samples).

    python scripts/precision_report.py --device cpu --solves 25 --seed 5
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from shared.config import load_config
from shared.arms.fr3 import FR3
from solver_side import reference as ref
from solver_side.kernels import kernel_set
from solver_side.device import resolve_device
from solver_side.planner import Planner
from tests.test_kernels import CONFIGS, random_problem
from tests.test_methods_and_graph import METHOD_CONFIGS


def solve_errors(chain, device: str, precision: str, solves: int, rng: np.random.Generator) -> dict:
    mani = ref.TERM_NAMES.index("manipulability")
    others = [i for i in range(len(ref.TERM_NAMES)) if i != mani]
    medians, p95s, worst, du_star = [], [], 0.0, 0.0
    for overrides in CONFIGS + METHOD_CONFIGS:
        cfg = load_config(overrides=[*overrides, f'mppi.kernels.precision="{precision}"'])
        planner = Planner(cfg, chain, device)
        for _ in range(solves):
            q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng, inside_limits=rng.random() < 0.7)
            u = rng.normal(0.0, 1.0, planner.control_len)
            planner.set_warm_start(u)
            planner.solve(q, dq, goal_pos, goal_rot)
            target = planner.goal_target()  # the goal-time q* (mppi.goal_ik.mode, on by default), given to the twin
            expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, planner.last_samples(), planner.net,
                               guide=None if target is None else target.q)
            _, _, terms, _ = planner.last_costs()
            rows = np.isfinite(expect.costs)
            err = (np.abs(terms - expect.term_costs)[rows][:, others] / expect.costs[rows, None]).max(axis=1)
            medians.append(float(np.median(err)))
            p95s.append(float(np.quantile(err, 0.95)))
            worst = max(worst, float(err.max()))
            du_star = max(du_star, float(np.abs(planner.last_u_star() - expect.u).max()))
    return {"solves": len(medians), "median_max": max(medians), "p95_max": max(p95s), "max": worst,
            "u_star_max": du_star}


def manipulability_errors(chain, device: str, precision: str, n: int, rng: np.random.Generator) -> np.ndarray:
    q = rng.uniform(chain.lower_rad, chain.upper_rad, (n, chain.dof))
    _, pos, axes, origins = ref.forward_kinematics_with_joints(chain, q)
    ks = kernel_set(precision)
    got = ks.manipulability.manipulability_of(ks.kinematics.make_chain(chain, device), q, device)
    return np.abs(got - ref.manipulability(axes, origins, pos))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu", help="Warp device (default cpu)")
    p.add_argument("--solves", type=int, default=25, help="random solves per configuration (default 25)")
    p.add_argument("--configurations", type=int, default=20000, help="for the manipulability (default 20000)")
    p.add_argument("--seed", type=int, default=5)
    args = p.parse_args(argv)
    device = resolve_device(args.device)
    chain = FR3().kinematic_chain()
    print(f"device {device}; {len(CONFIGS + METHOD_CONFIGS)} configurations x {args.solves} solves; seed {args.seed}")
    for precision in ("float32", "float64"):
        rng = np.random.default_rng(args.seed)
        s = solve_errors(chain, device, precision, args.solves, rng)
        m = manipulability_errors(chain, device, precision, args.configurations, rng)
        print(f"{precision}: per-term error / S_n over {s['solves']} solves: per-solve median <= {s['median_max']:.1e},"
              f" per-solve p95 <= {s['p95_max']:.1e}, max {s['max']:.1e}; |u* - u*_ref| max {s['u_star_max']:.1e}")
        print(f"{precision}: manipulability |m - m_ref| over {len(m)} configurations: p50 {np.median(m):.1e}, "
              f"p99 {np.quantile(m, 0.99):.1e}, max {m.max():.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
