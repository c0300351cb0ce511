"""The fleet loopback: one solver process serving M robot processes on this host over ZeroMQ on localhost.

``scripts/loopback_sim.py --robots M`` runs it. The solver starts with ``server.robots = M`` (the batched solve,
solver_side/fleet.py); then M ``simppi-robot`` processes, each its own MuJoCo FR3, run id and goal, connect at once
and run for the same duration. The summary has each robot's round trip, command ages, deadline misses, brakes and
convergence, and the same figures over the whole fleet (round trips pooled from the robots' per-tick traces,
command ages from their histograms), plus the solver's batch sizes and solve times.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.loopback import ROOT, LoopbackOptions, _common_flags, child_env, start_solver
from shared.goals import fig11_goal


@dataclass
class FleetOptions(LoopbackOptions):
    robots: int = 2
    # each robot's goal (x y z qw qx qy qz); None: fleet_goals(robots)
    goals: list[tuple[float, ...]] | None = None


def fleet_goals(robots: int) -> list[tuple[float, ...]]:
    """One goal per robot, all different: the paper's Fig. 11 target turned about the base's z axis, robot i by
    an angle spread evenly over [-0.6, 0.6] rad, and alternately 0.1 m lower (each reachable from the ready pose)."""
    g = fig11_goal()
    x, y, z = g.position
    out = []
    for i in range(robots):
        a = 0.0 if robots == 1 else -0.6 + 1.2 * i / (robots - 1)
        c, s = math.cos(a), math.sin(a)
        out.append((round(c * x - s * y, 6), round(s * x + c * y, 6), round(z - 0.1 * (i % 2), 6),
                    *g.quaternion))
    return out


def run_fleet_loopback(o: FleetOptions) -> dict:
    """Run the solver and ``o.robots`` robots; returns {"robots": [per robot summary], "fleet": {...}, "solver":
    the solver's summary, "exit_codes": [...]}."""
    if not isinstance(o.robots, int) or not 1 <= o.robots <= 64:
        raise ValueError(f"--robots {o.robots!r}: expected an integer in 1..64")
    goals = o.goals or fleet_goals(o.robots)
    if len(goals) != o.robots:
        raise ValueError(f"{len(goals)} goals for {o.robots} robots: expected one per robot")
    so = FleetOptions(**{**o.__dict__, "overrides": [*o.overrides, f"server.robots={o.robots}"]})
    with tempfile.TemporaryDirectory(prefix="simppi-fleet-") as tmp:
        solver_json = f"{tmp}/solver.json"
        solver, endpoint, device = start_solver(so, solver_json)
        procs = []
        try:
            for i, goal in enumerate(goals):
                cmd = [sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode", o.mode,
                       "--duration", str(o.duration_s), "--json", f"{tmp}/robot{i}.json", "--trace",
                       f"{tmp}/trace{i}.npz", "--quiet", "--goal", *map(str, goal)] + _common_flags(o)
                if o.start_q:
                    cmd += ["--start-q", *map(str, o.start_q)]
                procs.append(subprocess.Popen(cmd, env=child_env(), cwd=ROOT, stdout=subprocess.PIPE,
                                              stderr=subprocess.PIPE, text=True))
            outputs = [p.communicate() for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
            solver.send_signal(signal.SIGTERM)
            try:
                solver.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                solver.kill()
        robots, rtts = [], []
        for i, (p, (_, err)) in enumerate(zip(procs, outputs, strict=True)):
            path = Path(f"{tmp}/robot{i}.json")
            if not path.exists():
                raise RuntimeError(f"robot {i} exited with code {p.returncode} and wrote no summary:\n"
                                   + err[-2000:])
            robots.append(robot_figures(i, json.loads(path.read_text()), goals[i], p.returncode))
            trace = Path(f"{tmp}/trace{i}.npz")
            if trace.exists():
                rtt = np.load(trace)["rtt_us"].reshape(-1)
                rtts.append(rtt[np.isfinite(rtt)])
        solver_summary = json.loads(Path(solver_json).read_text())["solver"] if Path(solver_json).exists() else None
    return {"mode": o.mode, "duration_s": o.duration_s, "device": device, "robots": robots,
            "fleet": fleet_figures(robots, rtts), "solver": solver_summary,
            "exit_codes": [r["exit_code"] for r in robots]}


def robot_figures(i: int, s: dict, goal, exit_code: int) -> dict:
    """The figures of one robot's run summary that the fleet table shows."""
    r = s["robot"]
    g = s["goals"][0] if s["goals"] else {}
    return {"robot": i, "goal": list(goal), "exit_code": exit_code, "ticks": r["ticks"], "rtt_us": r["rtt_us"],
            "command_age_ticks": r["command_age_ticks"], "deadline_misses": r["deadline_misses"],
            "brake_events": r["brake_events"], "rejected": r["rejected"], "scheme": r["scheme"],
            "converged": bool(g.get("converged")), "convergence_time_s": g.get("convergence_time_s"),
            "final_pos_err_m": g.get("final_pos_err_m"), "final_ori_err_rad": g.get("final_ori_err_rad"),
            "joint_limit_violations": s["joint_limit_violations"]}


def fleet_figures(robots: list[dict], rtts: list[np.ndarray]) -> dict:
    """Over the whole fleet: round trips pooled over every robot's ticks, command ages pooled from each robot's
    by-age counts, the sums of misses and brakes, how many robots converged."""
    pooled = np.concatenate(rtts) if rtts else np.zeros(0)
    rtt = {"count": int(pooled.size), **({k: float(np.percentile(pooled, q)) for k, q in (("p50", 50), ("p99", 99))}
                                        if pooled.size else {"p50": None, "p99": None}),
           "max": float(pooled.max()) if pooled.size else None}
    ages: dict[int, int] = {}
    for r in robots:
        for a, n in r["command_age_ticks"].get("by_age", {}).items():
            ages[int(a)] = ages.get(int(a), 0) + int(n)
    total = sum(ages.values())

    def age_at(p: float):
        if not total:
            return None
        run = 0
        for a in sorted(ages):
            run += ages[a]
            if run >= max(int(p / 100 * total + 0.5), 1):
                return a
        return max(ages)

    return {"robots": len(robots), "rtt_us": rtt,
            "command_age_ticks": {"count": total, "p50": age_at(50), "p99": age_at(99),
                                  "max": max(ages) if ages else None},
            "deadline_misses": sum(r["deadline_misses"] for r in robots),
            "brake_events": sum(r["brake_events"] for r in robots),
            "converged": sum(r["converged"] for r in robots),
            "worst_convergence_time_s": max((r["convergence_time_s"] for r in robots if r["converged"]),
                                            default=None)}


def format_fleet(s: dict) -> str:
    """The fleet summary as a table: one line per robot, then the fleet's and the solver's."""
    realtime = s["mode"] == "realtime"
    lines = [f"fleet loopback {s['mode']}: {len(s['robots'])} robots, {s['duration_s']:g} s each, solver on "
             f"{s['device']}",
             f"{'robot':<6}{'goal x y z [m]':<24}{'rtt p50/p99 [us]':>18}{'age p50/p99/max':>17}{'misses':>8}"
             f"{'brakes':>8}{'reached':>9}{'time [s]':>10}{'err [mm]':>10}"]
    for r in s["robots"]:
        rtt, age, err = r["rtt_us"], r["command_age_ticks"], r["final_pos_err_m"]
        goal = " ".join(f"{v:.3f}" for v in r["goal"][:3])
        rtt_text = f"{rtt['p50']:.0f} / {rtt['p99']:.0f}" if realtime else "-"
        age_text = f"{age['p50']} / {age['p99']} / {age['max']}" if realtime else "-"
        misses = str(r["deadline_misses"]) if realtime else "-"
        reached = "yes" if r["converged"] else "no"
        time_text = f"{r['convergence_time_s']:.3f}" if r["converged"] else "-"
        err_text = f"{err * 1e3:.3f}" if err is not None else "-"
        lines.append(f"{r['robot']:<6}{goal:<24}{rtt_text:>18}{age_text:>17}{misses:>8}{r['brake_events']:>8}"
                     f"{reached:>9}{time_text:>10}{err_text:>10}")
    f = s["fleet"]
    rtt, age = f["rtt_us"], f["command_age_ticks"]
    if realtime and rtt["count"]:
        lines.append(f"fleet : rtt p50 {rtt['p50']:.0f} us, p99 {rtt['p99']:.0f} us, max {rtt['max']:.0f} us over "
                     f"{rtt['count']} commands; command age p50 {age['p50']} / p99 {age['p99']} / max {age['max']} "
                     f"ticks; misses {f['deadline_misses']}; brakes {f['brake_events']}; reached "
                     f"{f['converged']} of {f['robots']}")
    else:
        lines.append(f"fleet : lockstep (each tick waits for its own command: no timing figures); brakes "
                     f"{f['brake_events']}; reached {f['converged']} of {f['robots']}")
    sv = s["solver"]
    if sv:
        solve = sv["solve_us"]
        batches = (f"{sv['batched_solves']} batched solves (robots per solve: {sv['batch_sizes']}), "
                   if "batch_sizes" in sv else "")
        lines.append(f"solver: {sv['device']}, {batches}{sv['solves']} answers; solve p50 {solve['p50']:.0f} us, p99 "
                     f"{solve['p99']:.0f} us, max {solve['max']:.0f} us; rejected {sv['rejected']}, foreign "
                     f"{sv['foreign_client_dropped']}, takeovers {sv['takeovers']}")
    return "\n".join(lines)
