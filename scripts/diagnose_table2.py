"""Why Table II's planar arm settles where it does: one closed-loop run per variant, with the numbers that separate
a plant / law mismatch from the sampling's own noise floor.

Each variant is the planar arm's configuration (shared.config.PLANAR_DEFAULTS) with extra ``section.field=value``
overrides, run through the robot loop's own tick (harness.closed_loop), on either plant:

- ``mujoco``: the MuJoCo plant of every experiment (robot_side.plants.mujoco_plant, cfg.plant's joint dynamics);
- ``ideal``: the Pinocchio model itself (forward dynamics ABA at the start of the period, the acceleration held
  over the period, exact integration): no mismatch at all between the plant and the law's model.

Printed per run: the position error (median over windows, the last seconds' mean), the time to stay below 0.1 mm,
eq. 25's ESS, |u*|, and the plant's realised acceleration per tick against the command in use,
a_real = 2 (q[k+1] - q[k] - dq[k] dt) / dt^2 (what a constant acceleration over the period would have to be).

    python scripts/diagnose_table2.py --duration 8 --variant si: --variant si_sig0.1:mppi.sigma=[0.1,0.1]
    python scripts/diagnose_table2.py --plant ideal --variant si:

A variant is NAME:OVERRIDE;OVERRIDE... (overrides separated by ';'; mppi.method defaults to single_instance).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from harness.closed_loop import first_time_below_for_good, run_closed_loop
from harness.ideal_plant import IdealPlant
from harness.experiments.planar_rest import goal_q
from shared.arms.planar import TABLE2_GOAL, PlanarArm
from shared.config import planar_config


def realised_accel(t: np.ndarray, q: np.ndarray, dq: np.ndarray, dt: float) -> np.ndarray:
    """Per tick k (all but the last): the constant acceleration that takes (q[k], dq[k]) to q[k+1] in dt."""
    return 2.0 * (q[1:] - q[:-1] - dq[:-1] * dt) / (dt * dt)


def run_variant(name: str, overrides: list[str], duration: float, plant: str, device: str) -> dict:
    model = PlanarArm()
    if not any(o.startswith("mppi.method=") for o in overrides):
        overrides = ['mppi.method="single_instance"', *overrides]
    cfg = planar_config(overrides)
    dt = cfg.robot.period_s
    goal = (np.asarray(TABLE2_GOAL), np.eye(3))
    wall = time.monotonic()
    tr = run_closed_loop(cfg, model, lambda t: goal, duration, device=device,
                         plant=IdealPlant(model, dt) if plant == "ideal" else None)
    wall = time.monotonic() - wall
    t, e = tr.t_s, tr.pos_err
    n = len(t)
    a_real = realised_accel(t, tr.q, tr.dq, dt)
    a_cmd = tr.ddq[:-1]
    mismatch = a_real - a_cmd
    late = t[:-1] >= t[-1] / 2  # the second half of the run
    windows = {}
    for lo in np.arange(0.0, t[-1], max(1.0, round(t[-1] / 8))):
        sel = (t >= lo) & (t < lo + 1.0)
        windows[f"{lo:g}"] = float(np.median(e[sel]))
    t_conv = first_time_below_for_good(t, e, 1e-4)
    last = t >= t[-1] - min(3.0, t[-1] / 2)
    out = {
        "name": name, "plant": plant, "overrides": overrides, "duration_s": duration, "wall_s": round(wall, 1),
        "converged_1e-4_at_s": t_conv,
        "converged_1e-5_at_s": first_time_below_for_good(t, e, 1e-5),
        "converged_1e-6_at_s": first_time_below_for_good(t, e, 1e-6),
        "median_err_per_1s_window": windows,
        "mean_err_last": float(np.mean(e[last])), "median_err_last": float(np.median(e[last])),
        "min_err": float(np.min(e)), "final_err": float(e[-1]),
        "ess_median_last": float(np.nanmedian(tr.ess[last])),
        "u_rms_last": float(np.sqrt(np.mean(tr.ddq[last] ** 2))),
        "dq_rms_last": float(np.sqrt(np.mean(tr.dq[last] ** 2))),
        "accel_mismatch_rms_all": float(np.sqrt(np.mean(mismatch ** 2))),
        "accel_mismatch_rms_late": float(np.sqrt(np.mean(mismatch[late] ** 2))),
        "accel_mismatch_mean_late": np.mean(mismatch[late], axis=0).tolist(),
        "cmd_rms_late": float(np.sqrt(np.mean(a_cmd[late] ** 2))),
        # the signed tip error (p - p_goal) over the last seconds: a steady offset (bias) or a zero-mean wander (noise)
        "signed_err_mean_last": np.mean(tr.pos[last] - tr.goal_pos[last], axis=0)[:2].tolist(),
        "signed_err_std_last": np.std(tr.pos[last] - tr.goal_pos[last], axis=0)[:2].tolist(),
        "ticks": n,
        "envelope": tr.summary["robot"]["safety"],
    }
    return out


def solve_noise(name: str, overrides: list[str], solves: int, offset_m: float) -> dict:
    """The solver alone, the arm at rest ``offset_m`` off the goal along x (0: at it): ``solves`` solves from a zero
    warm start each (u* of one solve: its spread is eq. 25's sampling noise, its mean the noiseless answer), then
    ``solves`` solves carrying the warm start at the same state (u*_prev = last u*, as the loop does)."""
    from solver_side.planner import Planner

    if not any(o.startswith("mppi.method=") for o in overrides):
        overrides = ['mppi.method="single_instance"', *overrides]
    cfg = planar_config(overrides)
    model = PlanarArm()
    planner = Planner(cfg, model.kinematic_chain(), "cpu")
    q, dq = goal_q(), np.zeros(2)
    goal = np.asarray(TABLE2_GOAL, dtype=np.float64) + np.array([offset_m, 0.0, 0.0])
    zero = np.zeros_like(planner.warm_start)
    fresh, carried, ess = [], [], []
    for _ in range(solves):
        planner.set_warm_start(zero)
        r = planner.solve(q, dq, goal, np.eye(3))
        fresh.append(r.ddq)
        ess.append(r.ess)
    planner.set_warm_start(zero)
    for _ in range(solves):
        carried.append(planner.solve(q, dq, goal, np.eye(3)).ddq)
    fresh, carried = np.array(fresh), np.array(carried)
    return {"name": name, "overrides": overrides, "offset_m": offset_m, "solves": solves,
            "fresh_mean": fresh.mean(axis=0).tolist(), "fresh_std": fresh.std(axis=0).tolist(),
            "carried_mean_second_half": carried[solves // 2:].mean(axis=0).tolist(),
            "carried_std_second_half": carried[solves // 2:].std(axis=0).tolist(),
            "ess_median": float(np.median(ess))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", action="append", required=True, help="NAME:OVERRIDE;OVERRIDE...")
    p.add_argument("--duration", type=float, default=8.0)
    p.add_argument("--plant", choices=("mujoco", "ideal"), default="mujoco")
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", help="append each run's result as one JSON line")
    p.add_argument("--solver-only", type=int, metavar="SOLVES",
                   help="no closed loop: SOLVES solves at a fixed state (solve_noise) per variant")
    p.add_argument("--offset", type=float, default=0.0, help="with --solver-only: the goal this far off [m]")
    a = p.parse_args()
    for v in a.variant:
        name, _, rest = v.partition(":")
        overrides = [o for o in rest.split(";") if o]
        if a.solver_only:
            res = solve_noise(name, overrides, a.solver_only, a.offset)
        else:
            res = run_variant(name, overrides, a.duration, a.plant, a.device)
        line = json.dumps(res)
        print(line, flush=True)
        if a.json:
            with open(a.json, "a") as f:
                f.write(line + "\n")


if __name__ == "__main__":
    main()
