"""Run seeded solves on the CPU for every sampling method and setting, save what they produce, or compare two runs.

A refactoring of the planner must leave every solve bit for bit as it was (issue 25 item 1). This script runs,
through the public interface only (Planner, FleetPlanner: set_world, solve, last_costs, last_samples, goal_target),
N solves in a row per case on seeded random states, goals and worlds, and saves every result (ddq, the PlanResult's
scalars, the warm start, u*, the samples, S_n, S~_n, the per-term totals, the weights, q*) into one .npz:

    PYTHONPATH=/path/to/old/tree python scripts/check_solves_identical.py run old.npz
    PYTHONPATH=/path/to/new/tree python scripts/check_solves_identical.py run new.npz
    python scripts/check_solves_identical.py compare old.npz new.npz     # exit 1 unless every array is equal

The cases: single_instance, conventional and spline; fusion off, on and full; float32 and float64; without and
with obstacles (the collision term inline and in its own stage, cost.collision.parallel); the self-distance term on
and off; and a batched solve of three robots (solver_side.fleet). Small N and K keep it to minutes on the CPU.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

SMALL = ["mppi.samples=24", "mppi.steps=16", "mppi.coarse_steps=4"]
SOLVES = 4  # solves in a row per case (the warm start and the sampler's counter carry over)
ROW = 15  # shared.world.ROW: one obstacle row


def cases() -> dict[str, list[str]]:
    out = {}
    for method in ("single_instance", "conventional", "spline"):
        for fusion in ("off", "on", "full"):
            for precision in ("float32", "float64"):
                for world in ("none", "inline", "stage"):
                    name = f"{method}/{fusion}/{precision}/{world}"
                    o = [*SMALL, f'mppi.method="{method}"', f'mppi.kernels.fusion="{fusion}"',
                         f'mppi.kernels.precision="{precision}"']
                    if world == "stage":
                        o.append('cost.collision.parallel="on"')
                    out[name] = o
    out["single_instance/on/float64/inline/self_distance"] = [*SMALL, 'mppi.kernels.precision="float64"',
                                                             "cost.self_distance.enabled=true"]
    out["single_instance/on/float64/none/no_self_distance"] = [*SMALL, 'mppi.kernels.precision="float64"',
                                                              "cost.self_distance.enabled=false"]
    out["single_instance/off/float32/inline/no_goal_ik"] = [*SMALL, 'mppi.kernels.fusion="off"',
                                                           'mppi.kernels.precision="float32"',
                                                           'mppi.goal_ik.mode="off"', 'mppi.informed.mode="off"']
    return out


def rows_near(chain, q: np.ndarray, q_rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` obstacles (sphere, box, capsule) a few cm from the arm's joints at ``q``, some moving."""
    from solver_side.reference import forward_kinematics_with_joints

    origins = forward_kinematics_with_joints(chain, q)[3]  # (nj, 3)
    rows = np.zeros((count, ROW))
    for i in range(count):
        kind = i % 3
        rows[i, 0], rows[i, 1] = i + 1, kind
        rows[i, 2:5] = origins[q_rng.integers(1, chain.dof)] + q_rng.normal(0.0, 0.08, 3)
        quat = q_rng.normal(size=4)
        rows[i, 5:9] = quat / np.linalg.norm(quat)
        rows[i, 9:12] = [(0.08, 0, 0), (0.06, 0.05, 0.04), (0.04, 0.1, 0)][kind]
        rows[i, 12:15] = q_rng.normal(0.0, 0.1, 3) if i % 2 else 0.0
    return rows


def problem(chain, rng):
    from shared.geometry import rotation_from_quat_wxyz

    q = rng.uniform(chain.lower_rad, chain.upper_rad)
    dq = rng.normal(0.0, 0.5, chain.dof)
    pos = rng.uniform([-0.6, -0.6, 0.1], [0.6, 0.6, 0.9])
    return q, dq, pos, rotation_from_quat_wxyz(rng.normal(size=4))


def record(out: dict, key: str, planner, res) -> None:
    out[f"{key}/ddq"] = res.ddq
    out[f"{key}/scalars"] = np.array([res.e_cur, res.dt2_s, res.horizon_s, res.min_cost, float(res.finite), res.ess,
                                      res.temperature])
    out[f"{key}/warm_start"] = planner.warm_start
    out[f"{key}/u_star"] = planner.last_u_star()
    out[f"{key}/samples"] = planner.last_samples()
    for name, a in zip(("costs", "compensated", "term_totals", "weights"), planner.last_costs(), strict=True):
        out[f"{key}/{name}"] = a
    target = planner.goal_target()
    if target is not None:
        out[f"{key}/goal_q"] = target.q


def run(path: str) -> None:
    from shared.config import load_config
    from shared.arms.fr3 import FR3
    from solver_side.fleet import FleetPlanner
    from solver_side.planner import Planner

    chain = FR3().kinematic_chain()
    out: dict[str, np.ndarray] = {}
    for c, (name, overrides) in enumerate(cases().items()):
        rng = np.random.default_rng(1000 + c)
        planner = Planner(load_config(overrides=overrides), chain, "cpu")
        world = name.split("/")[3]
        for i in range(SOLVES):
            q, dq, pos, rot = problem(chain, rng)
            if world != "none":
                planner.set_world(rows_near(chain, q, rng, 3 + 2 * i), i + 1)
            vel = rng.normal(0.0, 0.05, 6) if i == SOLVES - 1 else None  # the last goal moving
            record(out, f"{name}/{i}", planner, planner.solve(q, dq, pos, rot, vel))
        print(name, flush=True)
    for fused in ("on", "full"):
        rng = np.random.default_rng(7)
        fleet = FleetPlanner(load_config(overrides=[*SMALL, f'mppi.kernels.fusion="{fused}"',
                                                    'mppi.kernels.precision="float64"',
                                                    'cost.collision.parallel="on"']), chain, 3, "cpu")
        for i in range(SOLVES):
            states = {}
            for r in range(3):
                states[r] = problem(chain, rng)
                fleet.set_world(r, rows_near(chain, states[r][0], rng, 2 + r + i), i + 1)
            robots = [0, 1, 2] if i % 2 == 0 else [0, 2]
            results = fleet.solve({r: states[r] for r in robots})
            for r in robots:
                record(out, f"fleet/{fused}/{i}/{r}", fleet.planners[r], results[r])
        print(f"fleet/{fused}", flush=True)
    np.savez(path, **out)
    print(f"{len(out)} arrays into {path}")


def compare(a_path: str, b_path: str) -> int:
    with np.load(a_path) as fa, np.load(b_path) as fb:
        a, b = {k: fa[k] for k in fa.files}, {k: fb[k] for k in fb.files}
    bad = sorted(set(a) ^ set(b))
    for k in sorted(set(a) & set(b)):
        if a[k].dtype != b[k].dtype or not np.array_equal(a[k], b[k]):
            bad.append(k)
    solves = {k.rsplit("/", 1)[0] for k in a}
    print(f"{len(a)} and {len(b)} arrays ({len(solves)} solves); {len(bad)} differ")
    for k in bad[:20]:
        print("  differs:", k)
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the solves, save them to OUT.npz")
    r.add_argument("out")
    c = sub.add_parser("compare", help="exit 1 unless the two files hold the same arrays, bit for bit")
    c.add_argument("a")
    c.add_argument("b")
    args = ap.parse_args(argv)
    if args.cmd == "run":
        run(args.out)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
