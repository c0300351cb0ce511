#!/usr/bin/env python3
"""The loopback simulation: the solver and the robot as two processes on this host, over ZeroMQ on localhost.

Starts ``simppi-solver`` (it binds a free port and reports it when its kernels are ready), then ``simppi-robot``
with the MuJoCo FR3 for the given goals, waits for the robot to finish, stops the solver with SIGTERM, and prints
one summary (``--json PATH`` writes it).

    python scripts/loopback_sim.py --mode lockstep --duration 6 --json out.json
    python scripts/loopback_sim.py --mode realtime --duration 10 --device cpu
    python scripts/loopback_sim.py --view        # and watch the arm in MuJoCo's viewer (needs a display)
    python scripts/loopback_sim.py --robots 2 --mode lockstep --duration 3   # one solver, two robots

With ``--robots M`` one solver serves M robot processes (server.robots = M, the batched solve), each its own goal
(the Fig. 11 target turned about the base, harness.fleet_loopback.fleet_goals), and the summary has each robot's
and the whole fleet's round trips, command ages, misses, brakes and convergence.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from harness.fleet_loopback import FleetOptions, format_fleet, run_fleet_loopback
from harness.loopback import LoopbackOptions, format_summary, run_loopback, short_summary


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mode", choices=["realtime", "lockstep"], default="lockstep",
                   help="robot clock (default lockstep)")
    p.add_argument("--duration", type=float, default=6.0, help="simulated seconds (default 6)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--goal", type=float, nargs=7, metavar=("X", "Y", "Z", "QW", "QX", "QY", "QZ"),
                   help="goal pose (default the paper's Fig. 11 target 0.65 0.1 0.65 0 1 0 0)")
    g.add_argument("--goals", metavar="FILE", help="TOML goal sequence")
    p.add_argument("--start-q", type=float, nargs="+", metavar="Q", help="start configuration [rad], one per joint "
                   "(default the arm's start pose: the FR3's ready pose)")
    p.add_argument("--device", default="auto", help="solver device: auto, cpu, cuda, cuda:N (default auto)")
    p.add_argument("--endpoint", default="tcp://127.0.0.1:*",
                   help="endpoint the solver binds (default tcp://127.0.0.1:* = any free port)")
    p.add_argument("--config", metavar="FILE", help="TOML configuration for both sides")
    p.add_argument("--arm", metavar="FILE", help="an arm file (TOML, docs/arms.md) both sides drive (model.arm; "
                   "default the FR3); give a --goal it can reach")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="configuration override for both sides (repeatable)")
    p.add_argument("--robots", type=int, metavar="M", help="M robot processes against one solver (server.robots = "
                   "M), each its own goal; prints per-robot and fleet figures (docs/fleet.md)")
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    p.add_argument("--trace", metavar="PATH", help="write the robot's per-tick trace (.npz)")
    p.add_argument("--plant", choices=["mujoco", "franka_sim"], default="mujoco",
                   help="the robot's plant: mujoco (default) or franka_sim (the real-robot adapter on the simulation)")
    p.add_argument("--record", metavar="PATH", help="record every tick as MCAP (Foxglove; `simppi-report PATH`)")
    p.add_argument("--view", action="store_true", help="show the robot's simulated arm, the goal and the obstacles "
                   "in MuJoCo's viewer (simppi-robot --view; needs a display: without one, a line says so and the run "
                   "goes on without it; in realtime mode the drawing can cost deadline misses)")
    p.add_argument("--startup-timeout", type=float, default=300.0, help="seconds to wait for the solver to be "
                   "ready (first start compiles the kernels)")
    p.add_argument("--verbose", action="store_true", help="print both processes' own summaries and every figure "
                   "(default: a few lines in words)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(argv)
    from shared.cli import check_writable
    from shared.errors import ConfigError

    try:
        check_writable(a.json, "--json")  # before anything moves (the robot checks --trace and --record itself)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.robots is not None:
        return fleet_main(a)
    view = a.view
    if view:
        from robot_side.viewer import no_display

        why = no_display()
        if why is not None:
            print(f"loopback_sim: --view needs a display for MuJoCo's viewer, and this host has {why}: running "
                  "without the viewer", file=sys.stderr)
            view = False
    overrides = list(a.overrides)
    if a.arm:  # both sides read the same file; the children run in the repository root, so the path is absolute
        overrides.append(f"model.arm={json.dumps(str(Path(a.arm).expanduser().resolve()))}")
    summary = run_loopback(LoopbackOptions(
        mode=a.mode, duration_s=a.duration, goal=a.goal, goals_file=a.goals, start_q=a.start_q, device=a.device,
        endpoint=a.endpoint, config=a.config, overrides=overrides, trace=a.trace, record=a.record, plant=a.plant,
        startup_timeout_s=a.startup_timeout, echo=a.verbose, view=view))
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=2) + "\n")
    files = [f"{path} ({what})" for path, what in ((a.json, "summary"), (a.trace, "per-tick trace"),
                                                   (a.record, "recording")) if path and Path(path).exists()]
    print()
    print(format_summary(summary) + ("\nwrote " + ", ".join(files) if files else "") if a.verbose else
          short_summary(summary, files))
    code = summary["robot_exit_code"]  # simppi-robot's exit status (docs/safety.md, "Exit status"): 0, 1 or 3 here
    return code if code in (0, 1, 3) else 1


def fleet_main(a: argparse.Namespace) -> int:
    """--robots M: the fleet loopback (harness.fleet_loopback)."""
    if not 1 <= a.robots <= 64:
        print(f"error: --robots {a.robots}: expected an integer in 1..64", file=sys.stderr)
        return 2
    for flag, value in (("--goal", a.goal), ("--goals", a.goals), ("--trace", a.trace), ("--record", a.record),
                        ("--view", a.view), ("--plant", a.plant != "mujoco")):
        if value:
            print(f"error: {flag} is for one robot; with --robots each robot gets its own goal (drop {flag})",
                  file=sys.stderr)
            return 2
    summary = run_fleet_loopback(FleetOptions(
        mode=a.mode, duration_s=a.duration, start_q=a.start_q, device=a.device, endpoint=a.endpoint,
        config=a.config, overrides=a.overrides, startup_timeout_s=a.startup_timeout, robots=a.robots))
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=2) + "\n")
    print(format_fleet(summary) + (f"\nwrote {a.json} (summary)" if a.json else ""))
    codes = summary["exit_codes"]
    return max(codes) if all(c in (0, 1, 3) for c in codes) else 1


if __name__ == "__main__":
    sys.exit(main())
