"""Run the solver and the robot as two processes on this host over ZeroMQ on localhost, and merge their summaries.

Used by ``scripts/loopback_sim.py`` and ``simppi-scenario --mode realtime`` (in lockstep the scenarios run in one
process, harness.closed_loop). The solver binds ``tcp://127.0.0.1:*`` (a free port) and reports its endpoint once
its kernels are ready; the robot then connects to it.

The watchdog and the CPU: the robot sizes itself (``robot.scheme = "auto"``, robot_side.loop): before the arm
moves it times 16 round trips; a solver that answers within the tick (CUDA) gets the "wait" scheme and the 5 ms
watchdog, a slower one (Warp's CPU device: about 10 ms a solve on the 2-core machine) gets "latest", with the
watchdog, the age bound and the state lead sized from what it measured, and the choice printed. Lockstep needs
nothing: every tick waits for its own command.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from robot_side.summary_words import FIGURES_HINT, band_words, goal_lines, stay, wrong_line  # noqa: F401

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class LoopbackOptions:
    mode: str = "lockstep"
    duration_s: float = 6.0
    goal: tuple[float, ...] | None = None  # x y z qw qx qy qz
    goals_file: str | None = None
    start_q: tuple[float, ...] | None = None
    device: str = "auto"
    endpoint: str = "tcp://127.0.0.1:*"
    config: str | None = None
    overrides: list[str] = field(default_factory=list)
    trace: str | None = None  # robot per-tick trace (.npz)
    record: str | None = None  # robot per-tick recording (.mcap, robot_side.recording)
    plant: str = "mujoco"  # simppi-robot --plant
    view: bool = False  # simppi-robot --view: MuJoCo's viewer on the robot's plant (needs a display)
    startup_timeout_s: float = 300.0
    quiet: bool = False  # print nothing of the two processes (and no progress line)
    echo: bool = True  # print the two processes' own summaries (loopback_sim.py: with --verbose only)


def child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def _common_flags(o: LoopbackOptions) -> list[str]:
    flags = ["--config", o.config] if o.config else []
    for text in o.overrides:
        flags += ["--set", text]
    return flags


def start_solver(o: LoopbackOptions, json_path: str) -> tuple[subprocess.Popen, str, str]:
    cmd = [sys.executable, "-m", "solver_side.cli", "--endpoint", o.endpoint, "--device", o.device,
           "--json", json_path] + _common_flags(o)
    if o.echo and not o.quiet:  # its own summary is printed: every figure
        cmd.append("--verbose")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=None, text=True, env=child_env(), cwd=ROOT)
    end = time.monotonic() + o.startup_timeout_s
    lines = []
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if "ready on " in line:
            device = line.split("(device ", 1)[1].split(",")[0] if "(device " in line else "?"
            return proc, line.split("ready on ", 1)[1].split()[0], device
    proc.kill()
    raise RuntimeError("the solver did not become ready:\n" + "".join(lines[-20:]))


def run_loopback(o: LoopbackOptions) -> dict:
    """Run one loopback simulation; returns the merged summary (robot part + "solver" + "robot_exit_code")."""
    with tempfile.TemporaryDirectory(prefix="simppi-") as tmp:
        solver_json, robot_json = f"{tmp}/solver.json", f"{tmp}/robot.json"
        solver, endpoint, device = start_solver(o, solver_json)
        try:
            cmd = [sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode", o.mode,
                   "--duration", str(o.duration_s), "--json", robot_json] + _common_flags(o)
            if o.echo and not o.quiet:
                cmd.append("--verbose")
            if o.goal:
                cmd += ["--goal", *map(str, o.goal)]
            if o.goals_file:
                cmd += ["--goals", o.goals_file]
            if o.start_q:
                cmd += ["--start-q", *map(str, o.start_q)]
            if o.trace:
                cmd += ["--trace", o.trace]
            if o.record:
                cmd += ["--record", o.record]
            if o.plant != "mujoco":
                cmd += ["--plant", o.plant]
            if o.view:
                cmd += ["--view"]
            if o.quiet:  # no progress line either
                cmd += ["--quiet"]
            robot = subprocess.run(cmd, env=child_env(), cwd=ROOT, stdout=subprocess.PIPE, text=True)
            if o.echo and not o.quiet:  # (its "wrote" line of the summary in this temporary folder is ours)
                print("".join(ln for ln in robot.stdout.splitlines(True) if tmp not in ln), end="")
        finally:
            solver.send_signal(signal.SIGTERM)
            try:
                out, _ = solver.communicate(timeout=30)
                if o.echo and not o.quiet:
                    print("".join(ln for ln in out.splitlines(True) if tmp not in ln), end="")
            except subprocess.TimeoutExpired:
                solver.kill()
        if not Path(robot_json).exists():
            raise RuntimeError(f"the robot exited with code {robot.returncode} and wrote no summary")
        summary = json.loads(Path(robot_json).read_text())
        summary["solver"] = json.loads(Path(solver_json).read_text())["solver"] if Path(solver_json).exists() \
            else None
        summary["robot_exit_code"] = robot.returncode
        return summary


def short_summary(s: dict, files: list[str] = ()) -> str:
    """A run in a few lines of words: how long, each goal reached (settled: in the band for the dwell up to its end,
    docs/glossary.md) or not (time, final error), the solve time, what went wrong if anything, the files written.
    format_summary (loopback_sim.py --verbose) has every figure."""
    r, sv = s["robot"], s["solver"] or {}
    solve = sv.get("solve_us", {})
    lines = [f"loopback {s['mode']}: {s['duration_s']:.3f} s of simulated time in {r['wall_s']:.1f} s wall; solver "
             f"on {sv.get('device', '?')}, solve p50 {solve.get('p50', float('nan')) / 1e3:.2f} ms"]
    lines += goal_lines(s)
    lines.append(wrong_line(s))
    if files:
        lines.append("wrote " + ", ".join(files))
    lines.append(FIGURES_HINT)
    return "\n".join(lines)


def format_summary(s: dict) -> str:
    """The readable summary printed by the loopback script and the scenarios. "reached": settled, in the band
    without a break for the dwell up to the goal's end (docs/glossary.md); "in band": in it at the end, for less."""
    r, sv = s["robot"], s["solver"] or {}
    kind = "in-process" if sv.get("endpoint") == "in-process" else "loopback"  # harness.closed_loop or two processes
    lines = [f"{kind} {s['mode']}: {s['duration_s']:.3f} s simulated in {r['wall_s']:.1f} s wall",
             f"reached = in the band ({band_words(s)}) up to the goal's end, time = the start of that stay; in band "
             "= in it at the end, for less",
             f"{'goal':<5} {'position [m]':<22} {'reached':<10} {'time [s]':>9} {'pos err [mm]':>13} "
             f"{'ori err [rad]':>14}"]
    for i, g in enumerate(s["goals"]):
        t = g["convergence_time_s"]
        pos = " ".join(f"{v:.3f}" for v in g["position"])
        active = g["final_pos_err_m"] is not None  # a goal whose time the run did not reach has no error
        word = "yes" if g["converged"] else "in band" if g.get("in_band_at_end") else "no"  # in band: not settled
        lines.append(f"{i:<5} {pos:<22} {word:<10} {('%.3f' % t) if t is not None else '-':>9} "
                     + (f"{g['final_pos_err_m'] * 1e3:>13.3f} {g['final_ori_err_rad']:>14.4f}" if active else
                        f"{'never active':>28}"))
    rtt = r["rtt_us"]
    realtime = s["mode"] == "realtime"
    if realtime:
        lines.append(f"robot : rtt p50 {rtt['p50']:.0f} us, p99 {rtt['p99']:.0f} us, max {rtt['max']:.0f} us; "
                     f"deadline misses {r['deadline_misses']} of {r['ticks']} ticks (longest run "
                     f"{r['max_consecutive_misses']}); late commands used {r['late_commands']}; overruns "
                     f"{r['tick_overruns']}; brakes {r['brake_events']} (watchdog {r.get('watchdog_ms', 0):g} ms); "
                     f"rejected {r['rejected']}")
    else:  # each tick waited for its own command: round trips and deadlines say nothing of the controller here
        lines.append(f"robot : {r['ticks']} ticks, each waiting for its own command (lockstep: no timing figures; "
                     f"--mode realtime has them); brakes {r['brake_events']}; rejected {r['rejected']}")
    hops = r.get("rtt_hops_us")
    if realtime and hops and hops["in_solver"]["count"]:
        h = {k: v for k, v in hops.items()}
        ph = r.get("tick_phases_us", {}).get("work", {})
        lines.append(f"rtt by hop p50 / p99 [us]: to solver {h['to_solver']['p50']:.0f} / {h['to_solver']['p99']:.0f}, "
                     f"in solver {h['in_solver']['p50']:.0f} / {h['in_solver']['p99']:.0f}, to robot "
                     f"{h['to_robot']['p50']:.0f} / {h['to_robot']['p99']:.0f}; robot tick work "
                     f"{ph.get('p50', 0):.0f} / {ph.get('p99', 0):.0f}")
    ages, phases = r.get("command_age_ticks"), r.get("tick_phases_us", {})
    if ages and ages["count"] and s["mode"] == "realtime":
        t = phases.get("torque", {})
        lines.append(f"ticks : scheme {r['scheme']} (age bound {r['age_bound_ticks']}), command age p50 "
                     f"{ages['p50']} / p99 {ages['p99']} / max {ages['max']} ticks; read -> torque out p50 "
                     f"{t.get('p50', 0):.0f} / "
                     f"p99 {t.get('p99', 0):.0f} / max {t.get('max', 0):.0f} us")
    if "safety" in r:
        sc = r["safety"]
        lines.append(f"safety: accel clamps {sc['accel_clamps']}, joint guard {sc['guard_ticks']}, torque clamps "
                     f"{sc['torque_clamps']}, rate limited {sc['rate_limited']}, non-finite {sc['non_finite']}")
    if sv:
        solve = sv["solve_us"]
        lines.append(f"solver: {sv['device']}, {sv['solves']} solves, solve p50 {solve['p50']:.0f} us, p99 "
                     f"{solve['p99']:.0f} us, max {solve['max']:.0f} us; stale dropped {sv['stale_dropped']}; "
                     f"rejected {sv['rejected']}; over budget {sv['over_budget']}")
    lines.append(f"joint limit violations: {s['joint_limit_violations']}; min manipulability "
                 f"{s.get('min_manipulability', float('nan')):.4f}; ticks with self-contact "
                 f"{s.get('contact_ticks', 0)}")
    if s.get("aborted"):
        lines.append(f"ABORTED: {s['aborted']}")
    return "\n".join(lines)
