"""Run the solver and the robot as two processes on this host over ZeroMQ on localhost, and merge their summaries.

Used by ``scripts/loopback_sim.py`` and ``simppi-scenario --mode realtime`` (in lockstep the scenarios run in one
process, harness.closed_loop). The solver binds ``tcp://127.0.0.1:*`` (a free port) and reports its endpoint once
its kernels are ready; the robot then connects to it.

The watchdog and the CPU: ``robot.watchdog_ms`` defaults to 5 ms, right for a solver that answers within the tick.
A solve on Warp's CPU device takes about 5-8 ms here, so in realtime the robot sees a new command only every ~6
ticks and a 5 ms watchdog would brake between any two. When the solver reports device ``cpu``, the mode is
realtime and the configuration leaves ``robot.watchdog_ms`` at its default, the robot gets
``robot.watchdog_ms = CPU_WATCHDOG_MS`` (50 ms: a CPU solve takes 4-6 ms, its p99 on the loaded 2-core machine
above 12 ms, with stalls beyond),
and late commands up to ``CPU_MAX_COMMAND_AGE_TICKS`` (30) ticks old are used (default 10); the choice is printed.
Lockstep needs nothing: every tick waits for its own command.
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

ROOT = Path(__file__).resolve().parents[1]
CPU_WATCHDOG_MS = 50.0
CPU_MAX_COMMAND_AGE_TICKS = 30  # a CPU answer is 5-20 ticks old when it lands (round trip p50 ~7 ms, p99 ~20 ms)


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
    startup_timeout_s: float = 300.0
    quiet: bool = False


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


def robot_watchdog_flags(o: LoopbackOptions, solver_device: str) -> list[str]:
    """The robot's extra ``--set`` for a realtime run with a CPU solver (module docstring); [] otherwise."""
    from shared.config import RobotConfig, load_config

    if o.mode != "realtime" or solver_device != "cpu":
        return []
    given = {text.partition("=")[0].strip() for text in o.overrides}
    cfg = load_config(o.config, o.overrides).robot
    flags = []
    if "robot.watchdog_ms" not in given and cfg.watchdog_ms == RobotConfig.watchdog_ms:
        flags += ["--set", f"robot.watchdog_ms={CPU_WATCHDOG_MS}"]
    if "robot.max_command_age_ticks" not in given and cfg.max_command_age_ticks == RobotConfig.max_command_age_ticks:
        flags += ["--set", f"robot.max_command_age_ticks={CPU_MAX_COMMAND_AGE_TICKS}"]
    if flags and not o.quiet:
        print(f"loopback: solver on the CPU in realtime: {' '.join(flags[1::2])} (the defaults, 5 ms and 10 ticks, "
              "are for a solver that answers within the tick)", flush=True)
    return flags


def _start_solver(o: LoopbackOptions, json_path: str) -> tuple[subprocess.Popen, str, str]:
    cmd = [sys.executable, "-m", "solver_side.cli", "--endpoint", o.endpoint, "--device", o.device,
           "--json", json_path] + _common_flags(o)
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
        solver, endpoint, device = _start_solver(o, solver_json)
        try:
            cmd = [sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode", o.mode,
                   "--duration", str(o.duration_s), "--json", robot_json] + _common_flags(o)
            cmd += robot_watchdog_flags(o, device)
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
            robot = subprocess.run(cmd, env=child_env(), cwd=ROOT, stdout=subprocess.PIPE, text=True)
            if not o.quiet:
                print(robot.stdout, end="")
        finally:
            solver.send_signal(signal.SIGTERM)
            try:
                out, _ = solver.communicate(timeout=30)
                if not o.quiet:
                    print(out, end="")
            except subprocess.TimeoutExpired:
                solver.kill()
        if not Path(robot_json).exists():
            raise RuntimeError(f"the robot exited with code {robot.returncode} and wrote no summary")
        summary = json.loads(Path(robot_json).read_text())
        summary["solver"] = json.loads(Path(solver_json).read_text())["solver"] if Path(solver_json).exists() \
            else None
        summary["robot_exit_code"] = robot.returncode
        return summary


def format_summary(s: dict) -> str:
    """The readable summary printed by the loopback script and the scenarios."""
    r, sv = s["robot"], s["solver"] or {}
    kind = "in-process" if sv.get("endpoint") == "in-process" else "loopback"  # harness.closed_loop or two processes
    lines = [f"{kind} {s['mode']}: {s['duration_s']:.3f} s simulated in {r['wall_s']:.1f} s wall",
             f"{'goal':<5} {'position [m]':<22} {'converged':<10} {'time [s]':>9} {'pos err [mm]':>13} "
             f"{'ori err [rad]':>14}"]
    for i, g in enumerate(s["goals"]):
        t = g["convergence_time_s"]
        pos = " ".join(f"{v:.3f}" for v in g["position"])
        lines.append(f"{i:<5} {pos:<22} {str(g['converged']):<10} {('%.3f' % t) if t is not None else '-':>9} "
                     f"{g['final_pos_err_m'] * 1e3:>13.3f} {g['final_ori_err_rad']:>14.4f}")
    rtt = r["rtt_us"]
    lines.append(f"robot : rtt p50 {rtt['p50']:.0f} us, p99 {rtt['p99']:.0f} us, max {rtt['max']:.0f} us; deadline "
                 f"misses {r['deadline_misses']} of {r['ticks']} ticks (longest run {r['max_consecutive_misses']}); "
                 f"late commands used {r['late_commands']}; overruns {r['tick_overruns']}; brakes "
                 f"{r['brake_events']} (watchdog {r.get('watchdog_ms', 0):g} ms); rejected {r['rejected']}")
    hops = r.get("rtt_hops_us")
    if hops and hops["in_solver"]["count"]:
        h = {k: v for k, v in hops.items()}
        ph = r.get("tick_phases_us", {}).get("work", {})
        lines.append(f"rtt by hop p50 / p99 [us]: to solver {h['to_solver']['p50']:.0f} / {h['to_solver']['p99']:.0f}, "
                     f"in solver {h['in_solver']['p50']:.0f} / {h['in_solver']['p99']:.0f}, to robot "
                     f"{h['to_robot']['p50']:.0f} / {h['to_robot']['p99']:.0f}; robot tick work "
                     f"{ph.get('p50', 0):.0f} / {ph.get('p99', 0):.0f}")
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
