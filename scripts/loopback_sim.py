#!/usr/bin/env python3
"""The loopback simulation: the solver and the robot as two processes on this host, over ZeroMQ on localhost.

Starts ``simppi-solver`` (it binds a free port and reports it when its kernels are ready), then ``simppi-robot``
with the MuJoCo FR3 for the given goals, waits for the robot to finish, stops the solver with SIGTERM, and prints
one summary (``--json PATH`` writes it).

    python scripts/loopback_sim.py --mode lockstep --duration 6 --json out.json
    python scripts/loopback_sim.py --mode realtime --duration 10 --device cpu
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mode", choices=["realtime", "lockstep"], default="lockstep",
                   help="robot clock (default lockstep)")
    p.add_argument("--duration", type=float, default=6.0, help="simulated seconds (default 6)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--goal", type=float, nargs=7, metavar=("X", "Y", "Z", "QW", "QX", "QY", "QZ"),
                   help="goal pose (default the paper's Fig. 11 target 0.65 0.1 0.65 0 1 0 0)")
    g.add_argument("--goals", metavar="FILE", help="TOML goal sequence")
    p.add_argument("--start-q", type=float, nargs=7, metavar="Q", help="start configuration [rad] (default ready)")
    p.add_argument("--device", default="auto", help="solver device: auto, cpu, cuda, cuda:N (default auto)")
    p.add_argument("--endpoint", default="tcp://127.0.0.1:*",
                   help="endpoint the solver binds (default tcp://127.0.0.1:* = any free port)")
    p.add_argument("--config", metavar="FILE", help="TOML configuration for both sides")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="configuration override for both sides (repeatable)")
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    p.add_argument("--startup-timeout", type=float, default=300.0, help="seconds to wait for the solver to be "
                   "ready (first start compiles the kernels)")
    return p.parse_args(argv)


def child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def common_flags(args) -> list[str]:
    flags = []
    if args.config:
        flags += ["--config", args.config]
    for o in args.overrides:
        flags += ["--set", o]
    return flags


def start_solver(args, json_path: str) -> tuple[subprocess.Popen, str]:
    """Start the solver and wait for its 'ready on ENDPOINT' line; returns the process and the endpoint."""
    cmd = [sys.executable, "-m", "solver_side.cli", "--endpoint", args.endpoint, "--device", args.device,
           "--json", json_path] + common_flags(args)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=None, text=True, env=child_env(), cwd=ROOT)
    end = time.monotonic() + args.startup_timeout
    lines = []
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if "ready on " in line:
            endpoint = line.split("ready on ", 1)[1].split()[0]
            return proc, endpoint
    proc.kill()
    raise SystemExit("the solver did not become ready:\n" + "".join(lines[-20:]))


def run(args) -> dict:
    with tempfile.TemporaryDirectory(prefix="simppi-") as tmp:
        solver_json, robot_json = f"{tmp}/solver.json", f"{tmp}/robot.json"
        solver, endpoint = start_solver(args, solver_json)
        try:
            cmd = [sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode", args.mode,
                   "--duration", str(args.duration), "--json", robot_json] + common_flags(args)
            if args.goal:
                cmd += ["--goal", *map(str, args.goal)]
            if args.goals:
                cmd += ["--goals", args.goals]
            if args.start_q:
                cmd += ["--start-q", *map(str, args.start_q)]
            robot = subprocess.run(cmd, env=child_env(), cwd=ROOT, stdout=subprocess.PIPE, text=True)
            print(robot.stdout, end="")
        finally:
            solver.send_signal(signal.SIGTERM)
            try:
                out, _ = solver.communicate(timeout=30)
                print(out, end="")
            except subprocess.TimeoutExpired:
                solver.kill()
        if not Path(robot_json).exists():
            raise SystemExit(f"the robot exited with code {robot.returncode} and wrote no summary")
        summary = json.loads(Path(robot_json).read_text())
        summary["solver"] = json.loads(Path(solver_json).read_text())["solver"] if Path(solver_json).exists() \
            else None
        summary["robot_exit_code"] = robot.returncode
        return summary


def print_summary(s: dict) -> None:
    r, sv = s["robot"], s["solver"] or {}
    print()
    print(f"loopback {s['mode']}: {s['duration_s']:.3f} s simulated in {r['wall_s']:.1f} s wall")
    print(f"{'goal':<5} {'position [m]':<22} {'converged':<10} {'time [s]':>9} {'pos err [mm]':>13} "
          f"{'ori err [rad]':>14}")
    for i, g in enumerate(s["goals"]):
        t = g["convergence_time_s"]
        pos = " ".join(f"{v:.3f}" for v in g["position"])
        print(f"{i:<5} {pos:<22} {str(g['converged']):<10} {('%.3f' % t) if t is not None else '-':>9} "
              f"{g['final_pos_err_m'] * 1e3:>13.3f} {g['final_ori_err_rad']:>14.4f}")
    rtt, solve = r["rtt_us"], sv.get("solve_us", {})
    print(f"robot : rtt p50 {rtt['p50']:.0f} us, p99 {rtt['p99']:.0f} us, max {rtt['max']:.0f} us; deadline misses "
          f"{r['deadline_misses']} of {r['ticks']} ticks (longest run {r['max_consecutive_misses']}); late commands "
          f"used {r['late_commands']}; overruns {r['tick_overruns']}; brakes {r['brake_events']}; rejected "
          f"{r['rejected']}")
    if sv:
        print(f"solver: {sv['device']}, {sv['solves']} solves, solve p50 {solve['p50']:.0f} us, p99 {solve['p99']:.0f}"
              f" us, max {solve['max']:.0f} us; stale dropped {sv['stale_dropped']}; rejected {sv['rejected']}; "
              f"over budget {sv['over_budget']}")
    print(f"joint limit violations: {s['joint_limit_violations']}")
    if s.get("aborted"):
        print(f"ABORTED: {s['aborted']}")


def main(argv=None) -> int:
    args = parse_args(argv)
    summary = run(args)
    print_summary(summary)
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    return 0 if summary["robot_exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
