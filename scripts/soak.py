#!/usr/bin/env python3
"""Soak: the realtime loopback for many minutes, sampling memory and socket queues of both processes over time.

    python scripts/soak.py --minutes 10 --device cpu --json soak.json

Starts the solver and the robot (realtime, MuJoCo FR3) as in ``scripts/loopback_sim.py``, with the goal switching
between the Fig. 11 target and a second pose every ``--goal-period`` seconds so the arm keeps moving. Every
``--every`` seconds it samples, from /proc:

* RSS (VmRSS) and thread count of each process;
* the kernel's TCP queues of the link (``/proc/net/tcp``: bytes waiting in the send and receive queues of both
  ends of the connection to the solver's port), i.e. what piles up between the two processes.

At the end it prints the samples, both summaries, and the RSS growth of each process from the first sample after
``--warmup`` seconds to the last; it fails (exit 1) when a growth reaches ``--max-growth`` (default 5 %), when the
robot did not finish its run (its exit status other than 0, or 3 for a safety brake, which is reported), or when a
joint went past its limit.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from harness.loopback import ROOT, LoopbackOptions, start_solver, band_words, child_env

SECOND_GOAL = (0.5, -0.1, 0.55, 0.0, 1.0, 0.0, 0.0)
FIG11 = (0.65, 0.1, 0.65, 0.0, 1.0, 0.0, 0.0)


def proc_status(pid: int) -> dict:
    """VmRSS [kB] and Threads of a process (empty when it is gone)."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _, value = line.partition(":")
            if key in ("VmRSS", "Threads"):
                out[key] = int(value.split()[0])
    except OSError:
        pass
    return out


def tcp_queues(port: int) -> dict:
    """Bytes queued (tx, rx) in the kernel on the connections to or from ``port`` (IPv4 and IPv6)."""
    tx = rx = conns = 0
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            local_port, remote_port = int(f[1].rsplit(":", 1)[1], 16), int(f[2].rsplit(":", 1)[1], 16)
            if f[3] != "01" or port not in (local_port, remote_port):  # 01 = ESTABLISHED
                continue
            t, r = (int(x, 16) for x in f[4].split(":"))
            tx, rx, conns = tx + t, rx + r, conns + 1
    return {"tx_bytes": tx, "rx_bytes": rx, "connections": conns}


def write_goals(path: Path, minutes: float, period_s: float) -> None:
    n = max(1, int(np.ceil(minutes * 60 / period_s)))  # goals that become active before the end
    blocks = []
    for i in range(n):
        g = FIG11 if i % 2 == 0 else SECOND_GOAL
        blocks.append(f"[[goal]]\nt = {i * period_s}\nposition = {list(g[:3])}\nquaternion = {list(g[3:])}\n")
    path.write_text("\n".join(blocks))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=10.0, help="run length [min] (default 10)")
    p.add_argument("--device", default="auto", help="solver device (default auto)")
    p.add_argument("--every", type=float, default=10.0, help="sampling interval [s] (default 10)")
    p.add_argument("--warmup", type=float, default=60.0, help="RSS growth is measured from the first sample after "
                   "this many seconds (default 60)")
    p.add_argument("--goal-period", type=float, default=10.0, help="switch goals every this many seconds (default 10)")
    p.add_argument("--max-growth", type=float, default=5.0, help="fail at this RSS growth [%%] (default 5)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="configuration override for both sides (repeatable)")
    p.add_argument("--json", metavar="PATH", help="write samples and summaries as JSON")
    a = p.parse_args(argv)
    if not a.minutes > 0 or not a.every > 0 or a.warmup < 0:
        print("error: --minutes and --every must be > 0 and --warmup >= 0", file=sys.stderr)
        return 2
    duration_s = a.minutes * 60.0
    with tempfile.TemporaryDirectory(prefix="simppi-soak-") as tmp:
        goals, solver_json, robot_json = Path(tmp) / "goals.toml", f"{tmp}/solver.json", f"{tmp}/robot.json"
        write_goals(goals, a.minutes, a.goal_period)
        o = LoopbackOptions(mode="realtime", duration_s=duration_s, device=a.device, overrides=a.overrides)
        solver, endpoint, device = start_solver(o, solver_json)
        port = int(endpoint.rsplit(":", 1)[1])
        sets = [x for text in a.overrides for x in ("--set", text)]
        robot = subprocess.Popen([sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode",
                                  "realtime", "--duration", str(duration_s), "--goals", str(goals), "--json",
                                  robot_json, *sets],
                                 env=child_env(), cwd=ROOT, stdout=subprocess.PIPE, text=True)
        samples = []
        t0 = time.monotonic()
        print(f"soak: {a.minutes:g} min realtime, solver on {device}, sampling every {a.every:g} s", flush=True)
        print(f"{'t [s]':>7} {'robot RSS [MB]':>15} {'solver RSS [MB]':>16} {'threads r/s':>12} "
              f"{'tcp tx [B]':>11} {'tcp rx [B]':>11}", flush=True)
        try:
            while robot.poll() is None:
                time.sleep(min(a.every, max(0.1, duration_s + 30 - (time.monotonic() - t0))))
                rs, ss, q = proc_status(robot.pid), proc_status(solver.pid), tcp_queues(port)
                if "VmRSS" not in rs or "VmRSS" not in ss:  # the robot has finished (or is a zombie)
                    break
                sample = {"t_s": round(time.monotonic() - t0, 1), "robot_rss_kb": rs.get("VmRSS"),
                          "solver_rss_kb": ss.get("VmRSS"), "robot_threads": rs.get("Threads"),
                          "solver_threads": ss.get("Threads"), **{f"tcp_{k}": v for k, v in q.items()}}
                samples.append(sample)
                print(f"{sample['t_s']:>7.1f} {rs['VmRSS'] / 1024:>15.1f} {ss.get('VmRSS', 0) / 1024:>16.1f} "
                      f"{rs.get('Threads', 0):>5}/{ss.get('Threads', 0):<6} {q['tx_bytes']:>11} {q['rx_bytes']:>11}",
                      flush=True)
            robot_out, _ = robot.communicate(timeout=120)
        finally:
            if robot.poll() is None:
                robot.send_signal(signal.SIGTERM)
                robot.communicate(timeout=60)
            solver.send_signal(signal.SIGTERM)
            solver_out, _ = solver.communicate(timeout=60)
        print(robot_out, end="")
        print(solver_out, end="")
        robot_summary = json.loads(Path(robot_json).read_text()) if Path(robot_json).exists() else None
        solver_summary = json.loads(Path(solver_json).read_text())["solver"] if Path(solver_json).exists() else None

    warm = [s for s in samples if s["t_s"] >= a.warmup and s["robot_rss_kb"] and s["solver_rss_kb"]]
    growth = {}
    if len(warm) >= 2:
        for side in ("robot", "solver"):
            first, last = warm[0][f"{side}_rss_kb"], warm[-1][f"{side}_rss_kb"]
            growth[side] = {"from_kb": first, "to_kb": last, "growth_pct": round(100.0 * (last - first) / first, 3),
                            "max_kb": max(s[f"{side}_rss_kb"] for s in warm)}
    max_q = max(((s["tcp_tx_bytes"] + s["tcp_rx_bytes"]) for s in samples), default=0)
    for side, g in growth.items():
        print(f"soak: {side} RSS {g['from_kb'] / 1024:.1f} MB at {warm[0]['t_s']:.0f} s -> {g['to_kb'] / 1024:.1f} MB "
              f"at {warm[-1]['t_s']:.0f} s: {g['growth_pct']:+.2f} % (max {g['max_kb'] / 1024:.1f} MB)")
    print(f"soak: largest TCP backlog on the link {max_q} bytes over {len(samples)} samples")
    # The soak is about memory and queues: the robot must finish its run (exit 0, or 3 when a watchdog brake
    # happened, which the CPU solver in realtime on a loaded machine can cause: counted and printed below) with no
    # joint-limit violation; an early stop (1), a bad input (2) or a crash fails it.
    finished = robot.returncode in (0, 3) and robot_summary is not None
    ok = (len(growth) == 2 and all(g["growth_pct"] < a.max_growth for g in growth.values()) and finished
          and robot_summary["joint_limit_violations"] == 0)
    if robot_summary:
        r = robot_summary["robot"]
        reached = sum(1 for g in robot_summary["goals"] if g["converged"])  # settled: in the band for the dwell
        print(f"soak: robot {r['ticks']} ticks, misses {r['deadline_misses']}, late {r['late_commands']}, brakes "
              f"{r['brake_events']}, overruns {r['tick_overruns']}, goals reached {reached} of "
              f"{len(robot_summary['goals'])} ({band_words(robot_summary)}), joint limit violations "
              f"{robot_summary['joint_limit_violations']}")
    print(f"soak: robot exit status {robot.returncode}")
    print(f"soak: {'PASS' if ok else 'FAIL'} (RSS growth < {a.max_growth:g} % on both sides, the robot's run finished "
          "(exit 0, or 3 for a watchdog brake), no joint-limit violation)")
    if a.json:
        Path(a.json).write_text(json.dumps({"minutes": a.minutes, "device": device, "samples": samples,
                                            "rss_growth": growth, "max_tcp_backlog_bytes": max_q,
                                            "robot": robot_summary, "solver": solver_summary, "passed": ok},
                                           indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
