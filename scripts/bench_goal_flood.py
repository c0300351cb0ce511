#!/usr/bin/env python3
"""A realtime robot's tick overruns and jitter with and without 10k live goals sent at full rate (issue 13).

    python scripts/bench_goal_flood.py --json goal_flood.json [--goals 10000] [--duration 8]

Runs the realtime loopback twice, each as two real processes on 127.0.0.1 (``simppi-solver`` on the CPU unless
``--device``, ``simppi-robot --mode realtime --goal-endpoint``, watchdog 50 ms and late commands up to 30 ticks as
scripts/loopback_sim.py picks for a CPU solver): once with no goal traffic, once with a client that sends
``--goals`` goal requests as fast as the robot takes them (a DEALER keeping ``--window`` requests in flight;
goals alternate between two poses 2 cm apart near the start goal). Printed per run: the robot's tick overruns,
jitter p50/p99/max, deadline misses, brakes, and for the flood run the goals accepted, how long they took, and the
ticks on which the per-tick bound (``robot.goal_requests_per_tick``) left requests waiting.
``--unbounded`` adds a flood run with ``robot.goal_requests_per_tick = 1024``, for comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from shared.goal_protocol import decode_reply, encode_request  # noqa: E402


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def flood_goals(endpoint: str, n: int, window: int) -> dict:
    import zmq

    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(endpoint)
    s.send_multipart([b"", encode_request("query")])  # wait until the loop polls the endpoint
    if not s.poll(120_000):
        raise SystemExit("bench_goal_flood: the robot's goal endpoint does not answer")
    s.recv_multipart()
    poses = ([0.55, 0.1, 0.6], [0.55, 0.12, 0.6])
    sent = answered = ok = 0
    t0 = time.monotonic()
    while answered < n:
        while sent < n and sent - answered < window:
            s.send_multipart([b"", encode_request("goal", poses[sent % 2], [0.0, 1.0, 0.0, 0.0])])
            sent += 1
        if not s.poll(10_000):
            break
        while s.poll(0):
            ok += bool(decode_reply(s.recv_multipart()[-1])["ok"])
            answered += 1
    wall = time.monotonic() - t0
    s.close()
    ctx.term()
    return {"sent": sent, "answered": answered, "ok": ok, "wall_s": round(wall, 3),
            "goals_per_s": round(answered / wall, 1) if wall else None}


def one_run(a, flood: bool, sets: list[str]) -> dict:
    port, goal_port = free_port(), free_port()
    endpoint, goal_ep = f"tcp://127.0.0.1:{port}", f"tcp://127.0.0.1:{goal_port}"
    tag = f"{os.getpid()}_{time.monotonic_ns()}"
    sj, rj = Path(a.workdir) / f"gf_solver_{tag}.json", Path(a.workdir) / f"gf_robot_{tag}.json"
    solver = subprocess.Popen([sys.executable, "-m", "solver_side.cli", "--device", a.device, "--endpoint", endpoint,
                               "--json", str(sj), "--log-level", "ERROR"], cwd=ROOT, stdout=subprocess.PIPE,
                              text=True)
    try:
        if "ready on" not in solver.stdout.readline():
            raise SystemExit("bench_goal_flood: the solver did not start")
        # the flood reaches the endpoint's read path only in plain mode: with CURVE (the default) a client without
        # a listed key is refused at the handshake and never read
        robot_sets = ["robot.watchdog_ms=50", "robot.max_command_age_ticks=30", 'robot.goal_auth="none"', *sets]
        robot = subprocess.Popen([sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode", "realtime",
                                  "--duration", str(a.duration), "--goal-endpoint", goal_ep, "--json", str(rj),
                                  "--log-level", "ERROR"] + [x for o in robot_sets for x in ("--set", o)],
                                 cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        sent = flood_goals(goal_ep, a.goals, a.window) if flood else None
        robot.communicate(timeout=a.duration + 300)
    finally:
        solver.terminate()
        solver.communicate(timeout=60)
    s = json.loads(rj.read_text())
    rj.unlink()
    sj.unlink()
    r, live = s["robot"], s["live_goals"]
    return {"flood": flood, "sets": sets, "client": sent, "robot_exit": robot.returncode,
            "ticks": r["ticks"], "tick_overruns": r["tick_overruns"], "jitter_us": r["jitter_us"],
            "deadline_misses": r["deadline_misses"], "brake_events": r["brake_events"],
            "accepted": live["accepted"], "deferred_ticks": live["deferred_ticks"],
            "live_goals_total": live["live_goals_total"], "requests_per_tick": live["requests_per_tick"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--goals", type=int, default=10_000)
    p.add_argument("--window", type=int, default=64, help="requests in flight (default 64)")
    p.add_argument("--duration", type=float, default=8.0, help="robot run length [s] (default 8)")
    p.add_argument("--unbounded", action="store_true")
    p.add_argument("--workdir", default="/tmp")
    p.add_argument("--json", metavar="PATH")
    a = p.parse_args(argv)
    if not (a.goals >= 1 and a.window >= 1 and 1.0 <= a.duration <= 600):
        print("error: --goals and --window must be >= 1, --duration in [1, 600] s", file=sys.stderr)
        return 2
    load = os.getloadavg()[0]
    runs = [one_run(a, False, []), one_run(a, True, [])]
    if a.unbounded:
        runs.append(one_run(a, True, ["robot.goal_requests_per_tick=1024"]))
    print(f"bench_goal_flood: {os.cpu_count()} CPUs, load average {load:.2f} at start, {os.getloadavg()[0]:.2f} at end")
    for r in runs:
        j = r["jitter_us"]
        c = r["client"]
        print(f"  {'flood' if r['flood'] else 'quiet'} ({' '.join(r['sets']) or 'defaults'}): {r['ticks']} ticks, "
              f"overruns {r['tick_overruns']}, jitter p50 {j['p50']:.0f} us p99 {j['p99']:.0f} us max "
              f"{j['max']:.0f} us, misses {r['deadline_misses']}, brakes {r['brake_events']}"
              + (f"; goals accepted {r['accepted']['goal']} of {c['sent']} in {c['wall_s']} s "
                 f"({c['goals_per_s']}/s), deferred ticks {r['deferred_ticks']}" if c else ""), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"device": a.device, "goals": a.goals, "window": a.window,
                                            "duration_s": a.duration, "load_1min_start": load, "runs": runs},
                                           indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
