#!/usr/bin/env python3
"""The robot's 1 kHz tick against a solver stub that answers at once (harness.stub_solver): the robot's own work.

Runs the product's robot loop (robot_side.loop.RobotLoop: control law, safety envelope, watchdog, accounting) in
realtime over the MuJoCo FR3 and a real ZeroMQ link on 127.0.0.1, for ``--duration`` seconds, and prints the
tick's phases (read, send, control, apply, track; torque = read -> torque out; work = all but the wait for the
command) as p50 / p99 / max
[us], with the deadline misses, overruns and brakes. No GPU and no planner are involved, so anyone can run it.

    python scripts/bench_tick.py --duration 20 [--json out.json] [--profile out.prof] [--set robot.X=...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

PHASES = ("read", "send", "control", "apply", "track", "torque", "work")


def start_stub(dof: int, endpoint: str = "tcp://127.0.0.1:*") -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "harness.stub_solver", "--dof", str(dof), "--auth", "none",
                             "--endpoint", endpoint],
                            stdout=subprocess.PIPE, text=True, cwd=str(Path(__file__).resolve().parents[1]))
    line = proc.stdout.readline().split()
    if len(line) != 2 or line[0] != "endpoint":
        proc.kill()
        raise RuntimeError(f"the stub solver did not start: {line}")
    return proc, line[1]


def run(duration_s: float, overrides: list[str], profile: str | None, endpoint: str = "tcp://127.0.0.1:*") -> dict:
    from robot_side.link import open_link
    from robot_side.loop import RobotLoop
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.arms import build_arm
    from shared.config import load_config
    from shared.goals import FIG11_POSITION, FIG11_QUATERNION, Goal, GoalSchedule

    cfg0 = load_config(overrides=overrides)
    stub, endpoint = start_stub(cfg0.model.dof, endpoint)
    try:
        cfg = load_config(overrides=[*overrides, f'robot.endpoint="{endpoint}"', 'robot.mode="realtime"'])
        model = build_arm(cfg.model)
        plant = MujocoPlant(model, cfg.plant, cfg.robot.period_s)
        link = open_link(endpoint, cfg.server.max_message_bytes, wait_spin_us=cfg.robot.wait_spin_us,
                          dof=cfg.model.dof)
        loop = RobotLoop(cfg, model, plant, link, GoalSchedule([Goal(0.0, FIG11_POSITION, FIG11_QUATERNION)]))
        t0 = time.perf_counter()
        if profile:
            import cProfile

            prof = cProfile.Profile()
            summary = prof.runcall(loop.run, duration_s)
            prof.dump_stats(profile)
        else:
            summary = loop.run(duration_s)
        summary["bench_wall_s"] = time.perf_counter() - t0
        link.close()
    finally:
        stub.terminate()
        stub.wait(10)
    return summary


def table(summary: dict) -> str:
    r = summary["robot"]
    lines = [f"{'phase':<8} {'p50 us':>8} {'p99 us':>8} {'max us':>9} {'mean us':>8}"]
    for name in PHASES:
        if name not in r["tick_phases_us"]:  # an older loop (a baseline run) without this phase
            continue
        st = r["tick_phases_us"][name]
        lines.append(f"{name:<8} {st['p50']:>8.1f} {st['p99']:>8.1f} {st['max']:>9.1f} {st['mean']:>8.1f}")
    rtt = r["rtt_us"]
    lines.append(f"rtt      {rtt['p50']:>8.1f} {rtt['p99']:>8.1f} {rtt['max']:>9.1f} {rtt['mean']:>8.1f}")
    lines.append(f"ticks {r['ticks']}, deadline misses {r['deadline_misses']}, overruns {r['tick_overruns']}, "
                 f"brakes {r['brake_events']}, late commands {r['late_commands']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=20.0, help="realtime seconds (default 20)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    p.add_argument("--endpoint", default="tcp://127.0.0.1:*",
                   help="where the stub binds (default tcp://127.0.0.1:*; unix:///tmp/simppi-tick.sock: one host, "
                        "Unix sockets)")
    p.add_argument("--json", metavar="PATH", help="write the robot's summary as JSON")
    p.add_argument("--profile", metavar="PATH", help="run the loop under cProfile and write its stats here")
    a = p.parse_args(argv)
    summary = run(a.duration, a.overrides, a.profile, a.endpoint)
    print(f"bench_tick: {a.duration:g} s realtime against the stub solver on {a.endpoint}, host "
          f"{os.uname().nodename}, {os.cpu_count()} cores")
    print(table(summary))
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
