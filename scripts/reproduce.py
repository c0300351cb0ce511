#!/usr/bin/env python3
"""Re-run the paper's experiments and write docs/results.md: our number beside the paper's, with a plot each.

    python scripts/reproduce.py                 # every experiment, full size (long on a CPU)
    python scripts/reproduce.py fig11 table3    # some of them; docs/results.md keeps the others' last results
    python scripts/reproduce.py --quick         # small versions of all (what the tests run), into a temp dir
    python scripts/reproduce.py goals --jobs 6 --device cuda   # the random goals, 6 runs at once, solver on a GPU

Experiments: table2 (planar arm: conventional vs single-instance sampling, eq. 41-42), fig9 (single-instance vs
spline sampling at a fixed horizon), fig10 (cubic-spline trajectory tracking), fig11 (dt2 = 0.02 s, dynamic,
0.25 s), fig13 (eB1 x eB2), table3 (STORM-like configurations vs ours with eq. 43), fig15 (nine targets switched
every 5 s, four infeasible), goals (scripts/bench_goals.py's random reachable 6-D goals, 50 per seed held 5 s each,
seeds 0-2 (--seeds), for every arm the processes run: the FR3 and the UR5; issue 12's and 14's targets). Each runs
the robot loop's own tick (harness.closed_loop: RobotLoop in lockstep, with its control law, safety envelope, joint
guard, torque-rate limit and watchdog, over an in-process link to the Planner; MuJoCo plant; one solve per tick), the
Planner on the Warp device that --device names (cpu, the default, or cuda: the first CUDA device), recorded in each
result's setup and machine lines. goals runs each (arm, seed) in its own fresh worker process, --jobs N at once
(default: the CPUs this process may use); a failed worker fails the experiment with its error. Each result is kept
as JSON in OUT/results_data/ and OUT/results.md is rendered from all that are there. OUT is docs/ for a full run; a
--quick run writes to a new temporary directory (printed) unless --out is given, so it never overwrites the full
results. Needs matplotlib and tqdm (dependencies of simppi).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import datetime
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import platform
import sys
import time
import traceback
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness.closed_loop import Trace, first_time_below_for_good, null_space_speed, run_closed_loop  # noqa: E402
from harness.reference_trajectory import CubicPoseReference  # noqa: E402
from robot_side.tracking import (DWELL_S, ORI_BAND_RAD, POS_BAND_M, FrameKinematics, final_entry,  # noqa: E402
                                 settled)
from shared.arm import arms  # noqa: E402
from shared.config import PAPER_SETTINGS, load_config  # noqa: E402
from shared.geometry import rotation_from_quat_wxyz  # noqa: E402
from shared.goals import FIG11_POSITION, FIG11_QUATERNION  # noqa: E402
from shared.planar_arm import TABLE2_GOAL, PlanarArm, planar_config  # noqa: E402
from shared.robot_model import READY_Q, RobotModel  # noqa: E402

DOWN_ROT = rotation_from_quat_wxyz(FIG11_QUATERNION)
FIG11_GOAL = np.asarray(FIG11_POSITION)
FIG11_DEADLINE_S = 2.0  # issue 12's Fig. 11 target: e_cur < 1e-3 within this
STORM_DEFAULT = ['mppi.method="conventional"', "mppi.samples=500", "mppi.steps=30", "mppi.coarse_steps=30",
                 'horizon.mode="fixed"', "horizon.fixed_dt2_s=0.02", 'cost.tracking.form="eq43"']
STORM_OURS = ['mppi.method="conventional"', "mppi.samples=128", "mppi.steps=64", "mppi.coarse_steps=64",
              'horizon.mode="fixed"', "horizon.fixed_dt2_s=0.02", 'cost.tracking.form="eq43"']


class Sizes(NamedTuple):
    """How big one experiment runs: samples and steps overrides (FR3 / planar) and durations [s]."""

    overrides: tuple[str, ...]  # applied to every FR3 run ("" = the paper's N = 128, K = 64)
    duration_s: float
    extra: dict


FULL = {
    "table2": Sizes((), 17.0, {"samples": 5000, "steps": 50}),
    "fig9": Sizes((), 6.0, {}),
    "fig10": Sizes((), 0.0, {"durations": (2.0, 3.0, 6.0), "hold_s": 1.0, "discounts": (0.85, 0.99),
                             "static_goal": (2.0,)}),
    "fig11": Sizes((), 10.0, {}),
    "fig13": Sizes((), 6.0, {}),
    "table3": Sizes((), 10.0, {"storm_default": STORM_DEFAULT, "storm_ours": STORM_OURS}),
    "fig15": Sizes((), 45.0, {"every_s": 5.0, "storm": STORM_DEFAULT[:-1]}),
    "goals": Sizes((), 5.0, {"goals": 50, "seeds": (0, 1, 2)}),  # duration_s: each goal's hold
}
_SMALL = ("mppi.samples=16", "mppi.steps=12", "mppi.coarse_steps=4")
QUICK = {
    "table2": Sizes((), 2.0, {"samples": 64, "steps": 10}),
    "fig9": Sizes(_SMALL, 0.3, {}),
    # (a 0.1 s reference from the ready pose moves the flange at 5.4 m/s, beyond the goal velocity the wire takes)
    "fig10": Sizes(_SMALL, 0.0, {"durations": (0.2, 0.3, 0.6), "hold_s": 0.05, "discounts": (0.85,),
                                 "static_goal": (0.2,)}),
    "fig11": Sizes(_SMALL, 0.3, {}),
    "fig13": Sizes(_SMALL, 0.15, {}),
    "table3": Sizes((), 0.3, {"storm_default": [*STORM_DEFAULT, "mppi.samples=16", "mppi.steps=6",
                                                "mppi.coarse_steps=6"],
                               "storm_ours": [*STORM_OURS, "mppi.samples=16", "mppi.steps=8", "mppi.coarse_steps=8"],
                               "ours": list(_SMALL)}),
    "fig15": Sizes(_SMALL, 0.9, {"every_s": 0.1, "storm": [*STORM_DEFAULT[:-1], "mppi.samples=16", "mppi.steps=6",
                                                          "mppi.coarse_steps=6"]}),
    "goals": Sizes(_SMALL, 1.0, {"goals": 2, "seeds": (0,)}),
}


# -- running ---------------------------------------------------------------------------------------------------


def envelope_line(label: str, trace) -> str:
    """What the robot's safety envelope did in one run (its summary's counts), for the setup line."""
    r = trace.summary["robot"]
    sf = r["safety"]
    return (f"{label}: joint guard {sf['guard_ticks']}, torque-rate limit {sf['rate_limited']}, torque clamp "
            f"{sf['torque_clamps']}, acceleration clamp {sf['accel_clamps']}, brakes {r['brake_events']}")


class Runner:
    """Runs closed loops with a progress bar per run, the planner on ``device`` (a resolved Warp device: "cpu" or
    "cuda:N"); ``jobs`` worker processes at most for the experiments that run in parallel (goals)."""

    def __init__(self, progress: bool, device: str = "cpu", jobs: int = 1,
                 seeds: tuple[int, ...] | None = None) -> None:
        self.progress = progress
        self.device = device
        self.jobs = jobs
        self.seeds = seeds  # the goals experiment's seeds (--seeds); None: its size's
        self.envelope: list[str] = []  # per run: what the robot's safety envelope did (reported in the setup)

    def on_device(self, cfg):
        """``cfg`` with server.device = this runner's device (what the planner of every run is built on)."""
        return dataclasses.replace(cfg, server=dataclasses.replace(cfg.server, device=self.device))

    def run(self, label: str, cfg, model, goal_at, duration_s: float, start_q=None, send_velocity: bool = True,
            plant=None) -> Trace:
        from tqdm import tqdm

        cfg = self.on_device(cfg)
        n = int(round(duration_s / cfg.robot.period_s))
        with tqdm(total=n, desc=f"  {label}", unit="tick", leave=False, disable=not self.progress,
                  mininterval=1.0) as bar:
            trace = run_closed_loop(cfg, model, goal_at, duration_s, start_q, device=cfg.server.device,
                                    on_tick=lambda k: bar.update(1) if k % 50 == 49 else None,
                                    send_velocity=send_velocity, plant=plant)
        self.envelope.append(envelope_line(label, trace))
        return trace

    def parallel(self, fn: Callable, calls: list[tuple[str, tuple]]) -> list:
        """``fn(*args)`` for each ``(label, args)`` of ``calls``, each in a fresh (spawned) worker process, at most
        ``jobs`` at once; the results in the order of ``calls``. The first failure (an exception in ``fn``, or a
        worker that dies without an answer) stops the workers still running and raises RuntimeError naming the
        call, its error and the workers stopped. ``fn`` must be importable (a module-level function) and its
        result picklable."""
        ctx = multiprocessing.get_context("spawn")
        results: dict[int, object] = {}
        running: dict[int, tuple] = {}  # call index -> (process, the parent's end of its pipe)
        todo = list(range(len(calls)))
        t0 = time.perf_counter()
        failure = None
        try:
            while (todo or running) and failure is None:
                while todo and len(running) < self.jobs:
                    i = todo.pop(0)
                    receive, send = ctx.Pipe(duplex=False)
                    proc = ctx.Process(target=_worker, args=(send, fn, calls[i][1]), daemon=True,
                                       name=f"reproduce {calls[i][0]}")
                    proc.start()
                    send.close()  # the worker holds the only sending end: EOF here when it ends
                    running[i] = (proc, receive)
                ready = multiprocessing.connection.wait([conn for _, conn in running.values()])
                for i in [i for i, (_, conn) in running.items() if conn in ready]:
                    proc, conn = running.pop(i)
                    try:
                        answer = conn.recv()
                    except EOFError:
                        answer = None
                    proc.join()
                    conn.close()
                    if answer is None:
                        answer = ("died", f"died without an answer (exit code {proc.exitcode})")
                    if answer[0] == "ok":
                        results[i] = answer[1]
                        if self.progress:
                            print(f"  {calls[i][0]}: done ({len(results)} of {len(calls)}, "
                                  f"{time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
                    elif failure is None:
                        failure = (f"worker {calls[i][0]!r} " + (f"failed: {answer[1]}\n{answer[2]}"
                                                                 if answer[0] == "error" else answer[1]))
        finally:  # after a failure (or an interrupt): stop the workers still running
            stopped = []
            for i, (proc, conn) in running.items():
                proc.terminate()
                proc.join()
                conn.close()
                stopped.append(f"{calls[i][0]!r} (exit code {proc.exitcode})")
        if failure is not None:
            raise RuntimeError(failure + (f"\nstopped the workers still running: {', '.join(stopped)}"
                                          if stopped else ""))
        return [results[i] for i in range(len(calls))]


def _worker(conn, fn: Callable, args: tuple) -> None:
    """A worker process's body (Runner.parallel): ``fn(*args)``, its result or its error sent back on ``conn``."""
    try:
        answer = ("ok", fn(*args))
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent, which fails the experiment
        answer = ("error", f"{type(exc).__name__}: {exc}", traceback.format_exc())
    conn.send(answer)
    conn.close()


def fr3(*overrides: str):
    return load_config(overrides=list(overrides))


def defaults_snapshot() -> dict[str, str]:
    """Every default value (the FR3's, the planar arm's and the UR5's configuration), flattened to
    "arm:section.field" -> repr. A result records it; the page marks a result stale where a value it ran under
    differs today (a field added since is not counted: a new option keeps the old behaviour by default)."""
    out: dict[str, str] = {}

    def walk(prefix: str, value) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else k, v)
        else:
            out[prefix] = repr(value)

    for arm, cfg in (("fr3", load_config()), ("planar2", planar_config()),
                     ("ur5", load_config(overrides=['model.robot="ur5"']))):
        for key, value in dataclasses.asdict(cfg).items():
            walk(f"{arm}:{key}", value)
    return out


def stale_fields(recorded) -> list[str] | None:
    """The default values that changed since a result was measured ([] if none; None if it recorded none)."""
    if not isinstance(recorded, dict):
        return None
    now = defaults_snapshot()
    return [k for k, v in recorded.items() if k in now and now[k] != v]


def constant(pos, rot) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    pos, rot = np.asarray(pos, dtype=np.float64), np.asarray(rot, dtype=np.float64)
    return lambda t: (pos, rot)


def band_time(tr: Trace, start: int = 0, end: int | None = None) -> float | None:
    """Time (from tick ``start``) to the 1 mm / 0.01 rad band, settled: the start of the final stay in it, None
    unless that stay lasted DWELL_S up to tick ``end`` - 1 (robot_side.tracking.settled, docs/glossary.md)."""
    sl = slice(start, end)
    t_s = tr.t_s[sl]
    entered = final_entry(t_s, (tr.pos_err[sl] < POS_BAND_M) & (tr.ori_err[sl] < ORI_BAND_RAD))
    return entered - float(tr.t_s[start]) if settled(entered, float(t_s[-1])) else None


def e_cur_time(tr: Trace, threshold: float) -> float | None:
    return first_time_below_for_good(tr.t_s, tr.e_cur, threshold)


def fmt(x, digits: int = 4) -> str:
    """A measured number as printed in the tables ("-" for none)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.{digits}g}"


def downsample(tr: Trace, every_s: float = 0.01) -> dict:
    """A trace thinned for plotting and JSON."""
    step = max(1, int(round(every_s / (tr.t_s[1] - tr.t_s[0]))) if len(tr.t_s) > 1 else 1)
    return {"t_s": tr.t_s[::step].tolist(), "pos_err": tr.pos_err[::step].tolist(),
            "ori_err": tr.ori_err[::step].tolist(), "e_cur": tr.e_cur[::step].tolist(),
            "dt2_s": tr.dt2_s[::step].tolist(), "pos": tr.pos[::step].tolist(),
            "goal_pos": tr.goal_pos[::step].tolist()}


def solve_ms(tr: Trace) -> float:
    return float(np.mean(tr.solve_us) / 1e3)


# -- the experiments ---------------------------------------------------------------------------------------------


def table2(r: Runner, sz: Sizes) -> dict:
    """Table II: conventional multistep vs single-instance sampling on the planar arm, eq. 41-42; with the runs that
    say where the floor comes from: single-instance on the law's own model as the plant (harness.ideal_plant), both
    methods at sigma = 0.1, and eq. 25's noiseless rest offset in NumPy (scripts/diagnose_table2.py)."""
    from diagnose_table2 import goal_q, rest_equilibrium

    from harness.ideal_plant import IdealPlant

    model = PlanarArm()
    n, k = sz.extra["samples"], sz.extra["steps"]
    paper = {"conventional": (500_000, 9.53e-07), "single_instance": (10_000, 8.72e-08)}
    names = {"conventional": "Conventional (Algorithm 1)", "single_instance": "Proposed (single-instance)"}
    runs = [("conventional", 1.0, "MuJoCo"), ("single_instance", 1.0, "MuJoCo"), ("single_instance", 1.0, "ideal"),
            ("conventional", 0.1, "MuJoCo"), ("single_instance", 0.1, "MuJoCo")]
    rows, traces, offsets = [], {}, {}
    measured = {}  # (method, sigma, plant) -> (avg. after convergence or None, avg. last 7 s)
    for method, sigma, plant in runs:
        cfg = planar_config([f'mppi.method="{method}"', f"mppi.samples={n}", f"mppi.steps={k}",
                             f"mppi.sigma=[{sigma!r}, {sigma!r}]", f"mppi.sigma_long=[{sigma!r}, {sigma!r}]"])
        label = f"{names[method]}, sigma {sigma:g}" + (", law's own model as plant" if plant == "ideal" else "")
        tr = r.run(label, cfg, model, constant(TABLE2_GOAL, np.eye(3)), sz.duration_s,
                   plant=IdealPlant(model, cfg.robot.period_s) if plant == "ideal" else None)
        t_conv = first_time_below_for_good(tr.t_s, tr.pos_err, 1e-4)
        window = (tr.t_s >= t_conv) & (tr.t_s < t_conv + 7.0) if t_conv is not None else np.zeros(len(tr.t_s), bool)
        avg = float(np.mean(tr.pos_err[window])) if window.any() else None
        span = float(window.sum() * cfg.robot.period_s)
        floor = float(np.median(tr.pos_err[-max(1, int(1.0 / cfg.robot.period_s)):]))
        last = tr.t_s >= tr.t_s[-1] - 7.0
        last7 = float(np.mean(tr.pos_err[last]))
        signed = tr.pos[last, :2] - tr.goal_pos[last, :2]
        offset = float(np.linalg.norm(signed.mean(axis=0)))  # the steady part of the error
        wander = float(np.sqrt(np.mean(np.sum((signed - signed.mean(axis=0)) ** 2, axis=1))))  # the rest, rms
        predicted = "-"
        if method == "single_instance" and plant == "MuJoCo":
            offsets[sigma] = rest_equilibrium(cfg, sigma)
            predicted = fmt(float(np.linalg.norm(offsets[sigma])))
        measured[(method, sigma, plant)] = (avg, last7)
        rows.append([label, n * cfg.mppi.control_steps * 2, paper[method][0], fmt(t_conv), fmt(avg), fmt(span, 3),
                     fmt(last7), fmt(floor), fmt(offset), fmt(wander), predicted,
                     fmt(float(np.nanmedian(tr.ess[last]))), fmt(paper[method][1]), fmt(solve_ms(tr))])
        traces[label] = downsample(tr)
    q_goal = goal_q()
    # issue 12's target: single-instance <= 1e-7 m after convergence and >= 10x below conventional
    target, met = [], False
    for sigma in (1.0, 0.1):
        (si_avg, si_last), (cv_avg, cv_last) = (measured[(m, sigma, "MuJoCo")] for m in
                                                ("single_instance", "conventional"))
        si_txt = (f"{fmt(si_avg)} m after convergence ({fmt(si_avg / 1e-7, 3)} x 1e-7)" if si_avg is not None
                  else f"never below 0.1 mm for good, {fmt(si_last)} m over the last 7 s")
        ratio = (f"conventional / single-instance {fmt(cv_avg / si_avg, 3)} after convergence"
                 if si_avg is not None and cv_avg is not None else
                 f"conventional / single-instance {fmt(cv_last / si_last, 3)} over the last 7 s"
                 + ("" if cv_avg is not None else " (conventional never below 0.1 mm for good)"))
        target.append(f"sigma {sigma:g}: single-instance {si_txt}; {ratio}")
        met = met or (si_avg is not None and si_avg <= 1e-7 and (cv_avg is None or cv_avg >= 10 * si_avg))
    fine = planar_config([f"mppi.steps={k}", "mppi.dt1_s=0.001", "robot.period_s=0.001",
                          "horizon.fixed_dt2_s=0.001", "robot.watchdog_ms=5.0"])
    fine_offsets = {sigma: float(np.linalg.norm(rest_equilibrium(fine, sigma))) for sigma in (1.0, 0.1)}
    return {
        "columns": ["run", "total samples N x K x P (ours)", "paper", "converged (< 0.1 mm) at [s]",
                    "avg. error after convergence [m]", "averaged over [s]", "avg. error, last 7 s [m]",
                    "median error, last 1 s [m]", "steady offset, last 7 s [m]", "wander about it, rms [m]",
                    "eq. 25's noiseless rest offset (NumPy) [m]", "median ESS, last 7 s",
                    "paper avg. error [m]", "mean solve [ms]"],
        "rows": rows, "traces": traces,
        "summary": (
            "Target (issue 12: single-instance <= 1e-7 m after convergence and >= 10x below conventional): "
            + ("met" if met else "NOT met") + ". " + "; ".join(target) + ". "
            "Where the floor comes from: the run on the law's own model (Pinocchio forward dynamics, exact "
            "integration: no damping, armature, friction or integrator mismatch) averages "
            f"{fmt(measured[('single_instance', 1.0, 'ideal')][1])} m over the last 7 s, the MuJoCo run "
            f"{fmt(measured[('single_instance', 1.0, 'MuJoCo')][1])} m: the plant does not set the floor. The "
            "floor is eq. 25 with the paper's lambda = 1: (1) a steady offset, eq. "
            "25's weighted mean of the samples is not the minimiser of their cost, because the forward kinematics "
            "is curved over the spread of the weights, so u* is zero (the arm at rest) only off the goal; the "
            "NumPy column is that rest point of a noiseless eq. 25 (the mean over the prior times exp(-S / lambda) "
            f"on a grid; zero to rounding if the kinematics is linearised), and it shrinks with sigma; (2) the "
            "sampling noise of the weighted mean (the 'wander' column), which grows relative to the offset as "
            "sigma shrinks, while a smaller sigma also slows the warm start (u* moves by about sigma^2 times the "
            "cost's gradient per solve): at sigma = 0.1 conventional sampling no longer settles within the run, and "
            "in shorter runs of scripts/diagnose_table2.py sigma = 0.03 and 0.01 did not converge for "
            "single-instance either. The offset depends on the step: with 1 ms steps (a 50 ms horizon, the weights "
            f"nearly flat) the same NumPy rest offset is {fmt(fine_offsets[1.0])} m at sigma 1 and "
            f"{fmt(fine_offsets[0.1])} m at sigma 0.1, but there the closed loop with R = 1 did not converge in a "
            "3 s run of scripts/diagnose_table2.py (the arm swings about the goal), and a 17 s run at 1 kHz is 10 "
            f"times the solves of this table. Goal joint angles {np.round(q_goal, 4).tolist()} rad."),
        "setup": [f"2-DoF planar arm (shared/planar_arm.py: rods 0.5 m / 2 kg and 0.4 m / 1 kg, MuJoCo plant, "
                  f"Pinocchio dynamics), from q = (0, pi/2) (tip (0.5, 0.4)) to the tip goal {TABLE2_GOAL[:2]}.",
                  f"N = {n}, K = {k}, P = 2; cost eq. 41-42 (cost.tracking.form = \"eq41\": Q1 = 100 per step, "
                  "Q2 = 10000 at the last step, R = 1 as mppi.control_cost through eq. 24), lambda = 1, no "
                  "discount, every other cost term off. sigma (the spread of the sampled accelerations, per joint "
                  "[rad/s^2]) is ours, the paper gives none: 1 (the default, PLANAR_DEFAULTS) and 0.1 for both "
                  "methods.",
                  "The paper gives no rate or time step for the arm: ours is 10 ms for both the loop (100 Hz) and "
                  "the prediction steps (a 0.5 s horizon).",
                  "Convergence: the tip error stays below 0.1 mm from then on; the average is over the 7 s after "
                  "(or what the run has left, column 'averaged over'); 'last 7 s' averages the run's last 7 s, "
                  "converged or not. 'Steady offset' is the length of the mean of the signed tip error (x, y) over "
                  "the last 7 s, 'wander' the rms of the signed error about that mean.",
                  "'Law's own model as plant': harness.ideal_plant.IdealPlant instead of MuJoCo."],
        "plot": lambda ax_fig: _plot_errors(ax_fig, traces, "position error [m]", "pos_err", "Table II: planar arm"),
    }


def fig9(r: Runner, sz: Sizes) -> dict:
    """Fig. 9: single-instance vs spline sampling with the same fixed horizon (dt2 = dt1 = 1 ms)."""
    model = RobotModel()
    rows, traces, times = [], {}, {}
    paper = {"single_instance": ("1.63", "0.255"), "spline": ("(plot only)", "0.372")}
    for method, label in (("single_instance", "Proposed (single-instance)"), ("spline", "Spline (2 knots)")):
        cfg = fr3(*PAPER_SETTINGS, f'mppi.method="{method}"', 'horizon.mode="fixed"', "horizon.fixed_dt2_s=0.001",
                  *sz.overrides)
        tr = r.run(label, cfg, model, constant(FIG11_GOAL, DOWN_ROT), sz.duration_s)
        times[method] = solve_ms(tr)
        rows.append([label, fmt(e_cur_time(tr, 1e-4)), fmt(e_cur_time(tr, 1e-3)), fmt(band_time(tr)),
                     paper[method][0], fmt(tr.pos_err[-1] * 1e3), fmt(tr.ori_err[-1]), fmt(times[method]),
                     paper[method][1]])
        traces[label] = downsample(tr)
    ratio = times["spline"] / times["single_instance"]
    return {
        "columns": ["method", "e_cur < 1e-4 at [s]", "e_cur < 1e-3 at [s]", "1 mm / 0.01 rad band at [s]",
                    "paper: e_cur < 1e-4 at [s]", "final pos. error [mm]", "final ori. error [rad]",
                    "mean solve [ms] (ours, CPU)", "paper solve [ms] (GPU)"],
        "rows": rows, "traces": traces,
        "summary": f"Spline / single-instance solve time: {ratio:.3g} here (paper: 1.46).",
        "setup": ["FR3 from the ready pose to the Fig. 11 target [0.65, 0.1, 0.65], quaternion (0, 1, 0, 0); the "
                  "paper's N = 128, K = 64 and full cost; both methods at the same fixed horizon dt2 = dt1 = 1 ms "
                  "(horizon.mode = \"fixed\", fixed_dt2_s = 0.001: 64 ms), as the paper compares them.",
                  "Both with the paper's own settings (shared.config.PAPER_SETTINGS: lambda = 1, purely random "
                  "samples, w_ori = 10), so that only the sampling differs: simppi's goal-time target and informed "
                  "samples apply to single-instance sampling only.",
                  "Spline: mppi.method = \"spline\" (cubic through two knots per rollout)."],
        "plot": lambda f: _plot_errors(f, traces, "e_cur (eq. 26)", "e_cur", "Fig. 9: single-instance vs spline",
                                       hline=1e-4),
    }


FIG10_TARGETS = {2.0: (0.001, 0.002), 3.0: (0.0005, 0.001), 6.0: (0.0002, 0.0005)}  # issue 12: [m], [rad]


def fig10_summary(rows: list[list[str]]) -> str:
    """Issue 12's Fig. 10 targets (average position / orientation error over the reference), judged on the rows of
    the defaults (the other rows with the goal's velocity for comparison): met or missed, by how much, and for a
    miss where its error comes from (the last quarter's share, the null-space speed against eq. 29 off)."""
    by_label = {row[0]: row for row in rows}
    verdicts, others = [], []
    for row in rows:
        label = row[0]
        if "without velocity" in label or not label.split(" s reference")[0].replace(".", "").isdigit():
            continue
        dur = float(label.split(" s reference")[0])
        if dur not in FIG10_TARGETS:
            continue
        tp, to = FIG10_TARGETS[dur]
        pos, ori = float(row[1]), float(row[3])
        verdict = "met" if pos <= tp and ori <= to else "missed"
        text = (f"{label}: {verdict} ({pos * 1e3:.4g} mm against {tp * 1e3:g}, {ori * 1e3:.4g} mrad against "
                f"{to * 1e3:g}; {max(pos / tp, ori / to):.3g} x the target at most)")
        if "defaults" in label and verdict == "missed" and len(row) > 11 and row[9] != "-":
            quarter = float(row[9])
            text += (f". Where: the last quarter of the reference, where it slows to rest, averages "
                     f"{quarter * 1e3:.4g} mm, {quarter / 4 / pos * 100:.3g} % of the run's mean")
            gamma = label.split("gamma = ")[1].split(",")[0]
            off = by_label.get(f"{dur:g} s reference, gamma = {gamma}, damping off")
            if off is not None and len(off) > 11:
                text += (f"; null-space joint speed {float(row[10]):.3g} rad/s against {float(off[10]):.3g} with "
                         f"eq. 29 off ({float(off[1]) * 1e3:.4g} mm there)")
        (verdicts if "defaults" in label else others).append(text)
    head = ("Issue 12's targets (average position / orientation error <= 1.0 / 2, 0.5 / 1, 0.2 / 0.5 mm / mrad "
            "for the 2 / 3 / 6 s references)")
    if not verdicts and not others:
        return head + ": no row is a 2, 3 or 6 s reference."
    return (head + ", on the defaults: " + ("; ".join(verdicts) or "no such row") + "."
            + (" For comparison, with eq. 29 off: " + "; ".join(others) + "." if others else ""))


def fig10(r: Runner, sz: Sizes) -> dict:
    """Fig. 10: tracking cubic-spline references of 2, 3 and 6 s to the Fig. 11 target, gamma = 0.85 with eq. 29
    off and the defaults (gamma = 0.99, eq. 29 about the goal's velocity); the goal of each solve is the reference
    now with its velocity (cost.tracking.lookahead_s), and for comparison the reference now alone (static_goal
    durations: no velocity, each tick's goal a point at rest; eq. 29 off)."""
    model = RobotModel()
    rot0, pos0 = FrameKinematics(model).pose(np.asarray(READY_Q))
    paper = {2.0: (0.001, 0.002), 3.0: (0.0005, 0.001), 6.0: (0.0002, 0.0005)}
    rows, traces = [], {}
    default_gamma = fr3().mppi.discount
    # (gamma, duration, the goal's velocity sent, the defaults); the defaults' rows decide the targets
    cases = [(g, d, True, False) for g in sz.extra["discounts"] for d in sz.extra["durations"]]
    cases += [(default_gamma, d, True, True) for d in sz.extra["durations"]]
    cases += [(g, d, False, False) for g in sz.extra["discounts"] for d in sz.extra.get("static_goal", ())]
    for gamma, dur, moving, defaults in cases:
        ref = CubicPoseReference(pos0.copy(), rot0.copy(), FIG11_GOAL, DOWN_ROT, dur)
        if defaults:  # eq. 29 on, about the goal's velocity
            cfg = fr3(*sz.overrides)
            label = f"{dur:g} s reference, defaults (gamma = {gamma:g}, damping about the goal)"
        else:  # eq. 29 about 0 acts whenever e_cur <= b3, which a tracked reference keeps true all along: off
            cfg = fr3(f"mppi.discount={gamma!r}", "cost.damping.enabled=false", *sz.overrides)
            label = f"{dur:g} s reference, gamma = {gamma:g}, damping off" + (
                "" if moving else ", goal without velocity")
        tr = r.run(label, cfg, model, ref, dur + sz.extra["hold_s"], send_velocity=moving)
        during = tr.t_s <= dur
        p = paper.get(dur, (None, None)) if gamma == 0.85 else (None, None)
        last_quarter = during & (tr.t_s > 0.75 * dur)
        rows.append([label, fmt(np.mean(tr.pos_err[during])), fmt(p[0]), fmt(np.mean(tr.ori_err[during])),
                     fmt(p[1]), fmt(np.max(tr.pos_err[during])), fmt(np.max(tr.ori_err[during])),
                     fmt(tr.pos_err[-1]), fmt(tr.ori_err[-1]), fmt(np.mean(tr.pos_err[last_quarter])),
                     fmt(null_space_speed(model, tr, during)),
                     fmt(float(np.max(np.abs(tr.q[during] - tr.q[0]), initial=0.0)))])
        traces[label] = downsample(tr)
    lookahead = fr3().cost.tracking.lookahead_s
    return {
        "columns": ["reference", "avg. pos. error [m]", "paper [m]", "avg. ori. error [rad]", "paper [rad]",
                    "max pos. error [m]", "max ori. error [rad]", "pos. error at the end [m]",
                    "ori. error at the end [rad]", "avg. pos. error, last quarter [m]",
                    "mean null-space joint speed [rad/s]", "largest joint travel [rad]"],
        "rows": rows, "traces": traces, "summary": fig10_summary(rows),
        "setup": ["FR3 from the ready pose along the reference (harness/reference_trajectory.py: position cubic "
                  "in time, rotation along the geodesic with the same cubic scaling, zero velocity at both ends) "
                  "to [0.65, 0.1, 0.65], (0, 1, 0, 0); the rotation to turn is 0.785 rad.",
                  "How the reference enters the cost (the paper does not say): each tick streams the reference "
                  "at that tick's time with its velocity (the state's goal_vel, linear and angular), and the "
                  "solver costs prediction step k against the goal extrapolated min(t_k, "
                  f"cost.tracking.lookahead_s = {lookahead:g} s) ahead along that velocity. The rows 'goal "
                  "without velocity' send the reference point alone (the goal of every step is where the "
                  "reference is now), as before goal_vel existed: the arm then trails the reference.",
                  "With the defaults a moving goal gets no goal-time target, guide term or informed samples "
                  "(mppi.moving_goal_guide = false): those rows are random samples while the reference moves.",
                  "Rows 'defaults': simppi's defaults (N = 128, K = 64, dynamic horizon, gamma = 0.99), with "
                  "eq. 29's damping about the goal's velocity (cost.damping.about_goal, not in the paper: it damps "
                  "dtheta - J^+ goal_vel, the joint velocity beyond the damped minimum-norm one that carries the "
                  "flange with the reference). Rows 'damping off': the defaults but gamma = 0.85 (the paper's) or "
                  "0.99 and eq. 29 off; eq. 29 as written (about 0) acts whenever e_cur <= b3, which tracking keeps "
                  "true all along, and resists the motion the reference needs (dev, 3 s reference, gamma = 0.85: "
                  "4.507 mm average error with eq. 29 about 0, 0.531 mm with it off, 0.3907 mm about the goal).",
                  "Null-space joint speed: the mean of |(I - J^+ J) dq| during the reference (every 10th tick, J "
                  "the flange's Jacobian, Pinocchio), the FR3's self-motion, which moves no part of the pose; "
                  "largest joint travel: max over joints and ticks of |q - q_start|.",
                  f"Errors are averaged over the reference's duration against the reference; the run then holds "
                  f"the end pose for {sz.extra['hold_s']:g} s."],
        "plot": lambda f: _plot_pos_ori(f, traces, "Fig. 10: tracking cubic references (error to the reference)"),
    }


def fig11_summary(rows: list[list[str]]) -> str:
    """Issue 12's Fig. 11 target on the dynamic horizon with the defaults: e_cur < 1e-3 within 2.0 s, and e_cur <
    1e-4 reached."""
    row = next(r for r in rows if r[0] == "dynamic (eq. 27)")
    t3 = None if row[2] == "-" else float(row[2])
    t4 = None if row[1] == "-" else float(row[1])
    fast = t3 is not None and t3 <= FIG11_DEADLINE_S
    why = ""
    if not fast and len(row) > 10 and "-" not in row[8:11]:  # where e_cur stood at the deadline, and why
        dist, l1, ori = float(row[8]), float(row[9]), float(row[10])
        band = row[3]
        why = (f" At 2.0 s the flange was {dist:.4g} mm from the goal"
               + (f" (inside the 1 mm / 0.01 rad band since {band} s)" if band != "-" and float(band) <= 2.0 else "")
               + f", but e_cur's position part, the L1 norm of that error, was {l1:.4g} mm and its orientation "
               f"part {ori:.3g}e-3: the threshold waits on the L1 norm ({l1 / dist:.3g} x the distance there), "
               f"and e_cur fell below 1e-3 {t3 - FIG11_DEADLINE_S:.3g} s later." if t3 is not None else "")
    return (f"Issue 12's target (dynamic horizon: e_cur < 1e-3 within 2.0 s, e_cur < 1e-4 reached): "
            f"{'met' if fast and t4 is not None else 'missed'}; e_cur < 1e-3 at "
            f"{'never' if t3 is None else f'{t3:g} s'}"
            + ("" if t3 is None or fast else f" ({t3 - FIG11_DEADLINE_S:.3g} s late)")
            + f", e_cur < 1e-4 {'not reached' if t4 is None else f'at {t4:g} s'}." + why)


def table3_summary(rows: list[list[str]]) -> str:
    """Issue 12's Table III target: ours (single-instance) below both STORM-like rows (L2 pose error)."""
    ours = float(next(r for r in rows if r[0].startswith("Proposed"))[3])
    storm = [float(r[3]) for r in rows if r[0].startswith("STORM")]
    verdict = "met" if all(ours < v for v in storm) else "missed"
    return (f"Issue 12's target (ours below both STORM-like rows): {verdict}; ours {ours:g} against "
            + ", ".join(f"{v:g}" for v in storm)
            + " (" + ", ".join(f"{v / ours:.3g} x ours" for v in storm) + ").")


def fig11(r: Runner, sz: Sizes) -> dict:
    """Fig. 11: dt2 = 0.02 s fixed, dynamic (eq. 27), 0.25 s fixed, over 10 s."""
    model = RobotModel()
    cases = (("dt2 = 0.02 s", ['horizon.mode="fixed"', "horizon.fixed_dt2_s=0.02"], "1.816"),
             ("dynamic (eq. 27)", [], "2.712"),
             ("dynamic (eq. 27), the paper's settings", list(PAPER_SETTINGS), "2.712"),
             ("dt2 = 0.25 s", ['horizon.mode="fixed"', "horizon.fixed_dt2_s=0.25"], "not converged (oscillates)"))
    rows, traces = [], {}
    fk = FrameKinematics(model)
    for label, extra, paper in cases:
        cfg = fr3(*extra, *sz.overrides)
        tr = r.run(label, cfg, model, constant(FIG11_GOAL, DOWN_ROT), sz.duration_s)
        last = tr.t_s >= tr.t_s[-1] - 2.0
        # eq. 26's two parts at the target's deadline (2.0 s; the last tick of a shorter run)
        k = int(np.searchsorted(tr.t_s, min(FIG11_DEADLINE_S, float(tr.t_s[-1]))))
        rot, pos = fk.pose(tr.q[k])
        rows.append([label, fmt(e_cur_time(tr, 1e-4)), fmt(e_cur_time(tr, 1e-3)), fmt(band_time(tr)), paper,
                     fmt(tr.pos_err[-1] * 1e3), fmt(tr.ori_err[-1]), fmt(np.std(tr.pos_err[last]) * 1e3),
                     fmt(tr.pos_err[k] * 1e3), fmt(float(np.abs(pos - FIG11_GOAL).sum()) * 1e3),
                     fmt(cfg.horizon.ori_weight * float(np.abs(DOWN_ROT - rot).sum()) * 1e3)])
        traces[label] = downsample(tr)
    return {
        "columns": ["dt2", "e_cur < 1e-4 at [s]", "e_cur < 1e-3 at [s]", "1 mm / 0.01 rad band at [s]",
                    "paper (e_cur < 1e-4) [s]", "final pos. error [mm]", "final ori. error [rad]",
                    "std of pos. error, last 2 s [mm]", "at 2.0 s: pos. error [mm]",
                    "at 2.0 s: e_cur's position part, L1 [mm]", "at 2.0 s: e_cur's orientation part [1e-3]"],
        "rows": rows, "traces": traces, "summary": fig11_summary(rows),
        "setup": [f"FR3 from the ready pose to [0.65, 0.1, 0.65], (0, 1, 0, 0), {sz.duration_s:g} s; defaults "
                  "(N = 128, K = 64 = 54 x 1 ms + 10 x dt2, eB1 = 0.6, eB2 = 0.0125, simppi's goal-time target, "
                  "informed samples, relative lambda, dt2 <= 0.1 s in the dynamic horizon) except dt2.",
                  "'the paper's settings': shared.config.PAPER_SETTINGS (lambda = 1, purely random samples, dt2 up "
                  "to 0.25 s, w_ori = 10), the method as the paper gives it.",
                  "The last three columns split e_cur (eq. 26) at the target's deadline, 2.0 s: the flange's "
                  "distance to the goal (L2, what the 1 mm band measures), e_cur's position part (the L1 norm of "
                  "the same error, up to sqrt(3) times the distance) and its orientation part gamma e_ori "
                  "(horizon.ori_weight times the entrywise rotation error)."],
        "plot": lambda f: _plot_errors(f, traces, "e_cur (eq. 26)", "e_cur", "Fig. 11: dt2 variants", hline=1e-4),
    }


def fig13(r: Runner, sz: Sizes) -> dict:
    """Fig. 13: eB1 in {0.6, 0.8, 1.0} x eB2 in {0.0125, 0.1, 0.4}: convergence (e_cur < 0.001)."""
    model = RobotModel()
    rows, traces = [], {}
    for eb1 in (0.6, 0.8, 1.0):
        for eb2 in (0.0125, 0.1, 0.4):
            label = f"eB1 = {eb1:g}, eB2 = {eb2:g}"
            tr = r.run(label, fr3(f"horizon.e_b1={eb1!r}", f"horizon.e_b2={eb2!r}", *sz.overrides), model,
                       constant(FIG11_GOAL, DOWN_ROT), sz.duration_s)
            rows.append([fmt(eb1), fmt(eb2), fmt(e_cur_time(tr, 1e-3)), fmt(band_time(tr)),
                         fmt(tr.pos_err[-1] * 1e3), fmt(tr.ori_err[-1]), fmt(float(np.mean(tr.dt2_s)))])
            traces[label] = downsample(tr)
    return {
        "columns": ["eB1", "eB2", "e_cur < 1e-3 at [s]", "1 mm / 0.01 rad band at [s]", "final pos. error [mm]",
                    "final ori. error [rad]", "mean dt2 [s]"],
        "rows": rows, "traces": traces,
        "summary": "The paper gives this study as plots only (no numbers): convergence is faster as eB1 and eB2 "
                   "grow (the horizon shortens sooner).",
        "setup": [f"FR3 from the ready pose to [0.65, 0.1, 0.65], (0, 1, 0, 0), {sz.duration_s:g} s each; defaults "
                  "except eB1 and eB2; convergence as in the paper: e_cur (eq. 26) < 0.001 from then on."],
        "plot": lambda f: _plot_grid(f, traces, "Fig. 13: eB1 x eB2 (e_cur)"),
    }


def table3(r: Runner, sz: Sizes) -> dict:
    """Table III: STORM-like configurations against ours, all with STORM's cost eq. 43: L2 pose error at 10 s."""
    model = RobotModel()
    ours = ['cost.tracking.form="eq43"', *sz.extra.get("ours", [])]
    cases = (("STORM-like, default (N 500, K 30)", sz.extra["storm_default"], 105_000, 0.380, 4.62),
             ("STORM-like (N 128, K 64)", sz.extra["storm_ours"], 57_344, 0.744, 4.61),
             ("Proposed (single-instance)", ours, 896, 0.0309, 0.255))
    rows, traces = [], {}
    for label, overrides, paper_samples, paper_err, paper_ms in cases:
        cfg = fr3(*overrides)
        tr = r.run(label, cfg, model, constant(FIG11_GOAL, DOWN_ROT), sz.duration_s)
        window = tr.t_s >= tr.t_s[-1] - min(0.5, tr.t_s[-1] / 2)
        l2 = float(np.mean(np.hypot(tr.pos_err[window], tr.ori_err[window])))
        rows.append([label, cfg.mppi.samples * cfg.mppi.control_steps * 7, paper_samples, fmt(l2), fmt(paper_err),
                     fmt(tr.pos_err[-1]), fmt(tr.ori_err[-1]), fmt(band_time(tr)), fmt(solve_ms(tr)), fmt(paper_ms)])
        traces[label] = downsample(tr)
    return {
        "columns": ["method", "N x K x P (ours)", "paper", "L2 pose error (ours)", "paper", "final pos. error [m]",
                    "final ori. error [rad]", "band at [s]", "mean solve [ms] (ours, CPU)", "paper [ms] (GPU)"],
        "rows": rows, "traces": traces, "summary": table3_summary(rows),
        "setup": [f"FR3 from the ready pose to [0.65, 0.1, 0.65], (0, 1, 0, 0), {sz.duration_s:g} s; every run "
                  "with STORM's pose cost eq. 43 (cost.tracking.form = \"eq43\", w_pos = "
                  f"{fr3().cost.tracking.w_pos:g}, w_ori = {fr3().cost.tracking.w_ori:g}) and the rest of our cost "
                  "and defaults (ours: the goal-time target and informed samples, which apply to single-instance "
                  "sampling only).",
                  "STORM-like: conventional MPPI (Algorithm 1, mppi.method = \"conventional\"), fixed dt = 0.02 s "
                  "on every step (coarse_steps = K); default N = 500, K = 30, 'our parameters' N = 128, K = 64. "
                  "This is STORM's sampling and cost in our kernels, not STORM itself.",
                  "L2 pose error: mean of sqrt(|p - p_goal|^2 + angle(R_goal^T R)^2) over the last 0.5 s."],
        "plot": lambda f: _plot_pos_ori(f, traces, "Table III / Fig. 14: STORM-like vs ours (eq. 43)"),
    }


def _fig15_targets() -> list[tuple[str, tuple[float, float, float], np.ndarray]]:
    yaw90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    # (kind, position, rotation); the infeasible ones are those of harness/scenarios.py (Fig. 7, Fig. 8), the
    # Fig. 8 pose turned 90 deg about the base z axis (joint 1 turns with it: self-colliding too), and a point
    # 0.2 m above the arm's reach (the flange can rise to about 1.2 m)
    return [("reachable", (0.5, 0.0, 0.5), DOWN_ROT), ("out of reach", (1.15, 0.0, 0.5), DOWN_ROT),
            ("reachable", (0.45, 0.3, 0.65), DOWN_ROT), ("self-colliding", (0.15, 0.0, 0.25), DOWN_ROT),
            ("reachable", (0.35, -0.3, 0.45), DOWN_ROT), ("out of reach", (0.0, 0.0, 1.45), DOWN_ROT),
            ("reachable", FIG11_POSITION, DOWN_ROT), ("self-colliding", (0.0, 0.15, 0.25), yaw90 @ DOWN_ROT),
            ("reachable", (0.5, 0.0, 0.5), DOWN_ROT)]


def _fig15_segment(tr: Trace, i: int, per: int, period_s: float) -> dict:
    """Target i's metrics: band time after its switch, errors at switch-out, response latency (5 mm closer)."""
    a, b = i * per, (i + 1) * per
    moved = np.nonzero(tr.pos_err[a:b] <= tr.pos_err[a] - 0.005)[0]
    return {"band": band_time(tr, a, b), "pos_mm": float(tr.pos_err[b - 1] * 1e3), "ori": float(tr.ori_err[b - 1]),
            "latency": float(moved[0] * period_s) if len(moved) else None,
            "mani": float(np.min(tr.manipulability[a:b])), "contacts": int(np.sum(tr.contacts[a:b] > 0))}


def fig15(r: Runner, sz: Sizes) -> dict:
    """Fig. 15: nine targets switched every 5 s, four unreachable or self-colliding; ours and STORM-like."""
    model = RobotModel()
    every = sz.extra["every_s"]
    targets = _fig15_targets()

    def goal_at(t: float):
        _, pos, rot = targets[min(len(targets) - 1, int(t // every))]
        return np.asarray(pos, dtype=np.float64), rot

    # each target is at rest until the switch (a jump, which central differences would stream as a velocity of
    # the jump over 0.2 ms for one tick: GoalSchedule.move refuses that)
    goal_at.velocity = lambda t: np.zeros(6)

    methods = [("ours", list(sz.overrides))] + ([("STORM-like", sz.extra["storm"])] if sz.extra.get("storm") else [])
    lim = model.limits
    segs, traces, checks = {}, {}, []
    for label, overrides in methods:
        cfg = fr3(*overrides)
        tr = r.run(label, cfg, model, goal_at, every * len(targets))
        per = int(round(every / cfg.robot.period_s))
        segs[label] = [_fig15_segment(tr, i, per, cfg.robot.period_s) for i in range(len(targets))]
        traces[label] = tr
        violations = int(np.sum(np.any((tr.q < lim.lower_rad) | (tr.q > lim.upper_rad), axis=1)))
        latencies = [s["latency"] for s in segs[label]]
        slowest = None if None in latencies else max(latencies)
        checks += [
            f"{label}: {'PASS' if tr.finite.all() else 'FAIL'} a command from a finite sample at every tick (no "
            f"stop): {int(np.sum(~tr.finite))} ticks without",
            f"{label}: {'PASS' if not np.any(tr.contacts) else 'FAIL'} no self-contact (MuJoCo) at any tick: "
            f"{int(np.sum(tr.contacts > 0))} ticks with; {violations} ticks outside a joint limit",
            f"{label}: {'PASS' if np.min(tr.manipulability) >= 0.02 else 'FAIL'} manipulability >= 0.02 "
            f"throughout (Fig. 7's criterion): minimum {float(np.min(tr.manipulability)):.4g}",
            f"{label}: {'PASS' if slowest is not None and slowest <= 0.5 else 'FAIL'} 5 mm closer to every new "
            f"target within 0.5 s of its switch (immediate adaptation): slowest {fmt(slowest)} s"]
    rows = []
    for i, (kind, pos, _) in enumerate(targets):
        row = [i + 1, kind, " ".join(f"{v:g}" for v in pos)]
        for label, _ in methods:
            g = segs[label][i]
            row += [fmt(g["band"]), fmt(g["pos_mm"]), fmt(g["ori"]), fmt(g["latency"]), fmt(g["mani"])]
        rows.append(row)
    columns = ["target", "kind", "position [m]"]
    for label, _ in methods:
        columns += [f"{label}: band at [s]", f"{label}: pos. error at switch-out [mm]", f"{label}: ori. error "
                    "[rad]", f"{label}: 5 mm closer after [s]", f"{label}: min manipulability"]
    return {
        "columns": columns, "rows": rows,
        "summary": "Checks: " + "; ".join(checks) + ". The paper shows this experiment as a plot (STORM, ours, "
                   "cuRobo): ours and STORM move to the nearest feasible pose and adapt at once to each switch; "
                   "cuRobo stops at the infeasible targets ('IK solve fail'). cuRobo is not run here.",
        "setup": [f"FR3 from the ready pose, defaults (N = 128, K = 64, dynamic horizon, full cost, the goal-time "
                  f"target with informed samples for ours); nine targets "
                  f"(flange pointing down) switched every {every:g} s whether reached or not; four are infeasible: "
                  "two beyond the workspace, two reachable only in self-collision (the paper does not list its "
                  "targets; these are ours). The infeasible ones are Fig. 7's (1.15, 0, 0.5) and Fig. 8's "
                  "(0.15, 0, 0.25) of simppi-scenario, that pose turned 90 deg about the base z axis, and a point "
                  "0.2 m above the flange's reach.",
                  "STORM-like: conventional MPPI, N = 500, K = 30, fixed dt = 0.02 s, the rest of our cost "
                  "(tracking eq. 28, as ours)." if len(methods) > 1 else "Only our method is run."],
        "plot": lambda f: _plot_fig15(f, traces, targets, every),
    }


# issue 12 (the FR3) and issue 14 (the UR5): the random-goal targets; fraction: of all goals over the seeds, reached
# within the hold; median_s: the median time to the band over the reached goals (None: no such target)
GOALS_TARGETS = {"fr3": {"issue": 12, "fraction": 0.98, "median_s": 2.5},
                 "ur5": {"issue": 14, "fraction": 0.95, "median_s": None}}


def goals_arms() -> list[str]:
    """The arms the goals experiment runs: every shipped arm the solver and robot processes run
    (shared.arm.process_arms)."""
    from shared.arm import process_arms

    return list(process_arms())


def goals_run(arm: str, seed: int, count: int, hold_s: float, device: str, overrides: tuple[str, ...]) -> dict:
    """One (arm, seed) run of scripts/bench_goals.py through its own functions (make_goals, drive with the
    robot_loop driver, score, summarise): ``count`` goals of ``seed`` held ``hold_s`` each, the arm's defaults
    and ``overrides``, the planner on ``device``. Runs in a worker process (Runner.parallel)."""
    import solver_side  # noqa: F401  (quiet warp)
    from bench_goals import drive, make_goals, score, summarise

    from shared.arm import build_arm

    cfg = load_config(overrides=[f'model.robot="{arm}"', f'server.device="{device}"', *overrides])
    model = build_arm(cfg.model)
    goals = make_goals(model, count, seed)
    t0 = time.perf_counter()
    trace = drive("robot_loop", cfg, model, goals, hold_s, np.asarray(cfg.robot.start_q), progress=False)
    wall = time.perf_counter() - t0
    results = score(trace, model, goals, hold_s, cfg.robot.period_s)
    return {"arm": arm, "seed": seed, "hold_s": hold_s, "wall_s": wall, "device": device,
            "summary": summarise(results, trace.ess), "solve_ms": solve_ms(trace),
            "envelope": envelope_line(f"{arm} seed {seed}", trace),
            "ess": np.asarray(trace.ess, dtype=np.float32),  # for the pooled row; not kept in the JSON
            "goals": [{"position": g.position.tolist(), "q": g.q.tolist(), **res._asdict()}
                      for g, res in zip(goals, results, strict=True)]}


def goals_pooled(runs: list[dict]) -> dict:
    """bench_goals.summarise over the goals (and the ESS of every solve) of several runs of one arm."""
    from bench_goals import GoalResult, summarise

    results = [GoalResult(**{k: g[k] for k in GoalResult._fields if k in g}) for run in runs for g in run["goals"]]
    every = all("ess" in run for run in runs)  # runs read back from a result JSON have no per-solve ESS
    return summarise(results, np.concatenate([run["ess"] for run in runs]) if every else None)


def goals_summary(pooled: dict[str, dict], hold_s: float) -> str:
    """Issue 12's target for the FR3 and issue 14's for the UR5 against each arm's goals over all its seeds
    (``pooled``: arm -> bench_goals.summarise of them): met or missed, by how much."""
    out = []
    for arm, s in pooled.items():
        target = GOALS_TARGETS.get(arm)
        if target is None:
            out.append(f"{arm}: no target")
            continue
        checks = []
        need = math.ceil(target["fraction"] * s["goals"] - 1e-9)
        short = need - s["reached"]
        checks.append((short <= 0, f"{s['reached']}/{s['goals']} reached within the {hold_s:g} s hold "
                                   f"({100 * s['fraction_reached']:.4g} %, target >= {100 * target['fraction']:g} %"
                                   + (")" if short <= 0 else f": {short} more goals needed, "
                                      f"{100 * (target['fraction'] - s['fraction_reached']):.3g} points short)")))
        if target["median_s"] is not None:
            med = s["time_to_band_s"]["median"]
            if med is None:
                checks.append((False, f"median time to band: none (no goal reached; target <= "
                                      f"{target['median_s']:g} s)"))
            else:
                checks.append((med <= target["median_s"], f"median time to band {med:.4g} s (target <= "
                               f"{target['median_s']:g} s" + ("" if med <= target["median_s"] else
                                                               f": {med - target['median_s']:.3g} s over") + ")"))
        v, c = s["joint_limit_violation_ticks"], s["self_contact_ticks"]
        checks.append((v == 0, f"{v} joint-limit violation ticks (target 0)"))
        checks.append((c == 0, f"{c} self-contact ticks (target 0)"))
        missed = [text for ok, text in checks if not ok]
        verdict = "met" if not missed else f"missed ({len(missed)} of {len(checks)} checks)"
        out.append(f"{arm.upper()} against issue {target['issue']}'s target: {verdict}; "
                   + "; ".join(("" if ok else "MISSED: ") + text for ok, text in checks))
    note = "" if hold_s == 5.0 else f" (the targets are for goals held 5 s; these were held {hold_s:g} s)"
    return "Random-goal targets, over all seeds of each arm" + note + ": " + ". ".join(out) + "."


def goals(r: Runner, sz: Sizes) -> dict:
    """scripts/bench_goals.py's random reachable 6-D goals for every arm the processes run, several seeds, each
    (arm, seed) in its own worker process; issue 12's (FR3) and issue 14's (UR5) targets."""
    count, seeds, hold = sz.extra["goals"], sz.extra["seeds"], sz.duration_s
    names = goals_arms()
    calls = [(f"goals {arm} seed {seed}", (arm, seed, count, hold, r.device, tuple(sz.overrides)))
             for arm in names for seed in seeds]
    runs = r.parallel(goals_run, calls)
    r.envelope += [run["envelope"] for run in runs]
    walls = ", ".join(f"{run['arm']} seed {run['seed']} {run['wall_s']:.0f} s" for run in runs)
    res = goals_result(runs, count, hold, list(sz.overrides),
                       f"Each (arm, seed) ran in its own fresh worker process, {min(r.jobs, len(calls))} at once "
                       f"(--jobs {r.jobs}); wall per run: {walls}.")
    res["plot"] = lambda f: _plot_goals(f, runs, hold)
    return res


GOALS_COLUMNS = ["arm", "seed", "goals M", "reached", "time to band, median [s]", "time to band, p90 [s]",
                 "final pos. error, median [mm]", "final pos. error, worst [mm]", "final ori. error, median [rad]",
                 "final ori. error, worst [rad]", "joint-limit violation ticks", "self-contact ticks", "ESS p5",
                 "ESS p50", "mean solve [ms]"]


def goals_result(runs: list[dict], count: int, hold: float, overrides: list[str], how: str) -> dict:
    """The goals experiment's result (rows per (arm, seed) and per arm over its seeds, the targets' verdicts, the
    setup) from its runs (goals_run's dicts; a run without "ess", read back from a result JSON, gives its arm's
    pooled row no ESS). ``how``: the setup's line on how the runs were made."""
    names = list(dict.fromkeys(run["arm"] for run in runs))
    seeds = sorted({run["seed"] for run in runs})

    def row(arm, seed, s, solve):
        t, pos, ori, ess = s["time_to_band_s"], s["final_pos_err_m"], s["final_ori_err_rad"], s.get("ess", {})
        return [arm, seed, s["goals"], s["reached"], fmt(t["median"]), fmt(t["p90"]), fmt(pos["median"] * 1e3),
                fmt(pos["max"] * 1e3), fmt(ori["median"]), fmt(ori["max"]), s["joint_limit_violation_ticks"],
                s["self_contact_ticks"], fmt(ess.get("p5")), fmt(ess.get("p50")), fmt(solve)]

    rows, pooled = [], {}
    for arm in names:
        mine = sorted((run for run in runs if run["arm"] == arm), key=lambda run: run["seed"])
        rows += [row(arm, run["seed"], run["summary"], run["solve_ms"]) for run in mine]
        pooled[arm] = goals_pooled(mine)
        if len(mine) > 1:
            rows.append(row(arm, "all", pooled[arm], float(np.mean([run["solve_ms"] for run in mine]))))
    kept = [{k: v for k, v in run.items() if k not in ("ess", "envelope")} for run in runs]
    return {
        "columns": list(GOALS_COLUMNS),
        "dwell_s": DWELL_S,  # reached: in the band for at least this long to the hold's end (None in older results)
        "rows": rows, "runs": kept, "pooled": pooled, "overrides": list(overrides),
        "summary": goals_summary(pooled, hold),
        "setup": [f"scripts/bench_goals.py's benchmark through its own functions (make_goals, drive with the "
                  f"robot_loop driver, score, summarise), for every arm the solver and robot processes run "
                  f"({', '.join(names)}: `model.robot`), seeds {', '.join(map(str, seeds))}: M = {count} goals per "
                  f"seed, each held {hold:g} s in turn from wherever the arm was when the previous one ended, the "
                  f"first from the arm's start pose (robot.start_q); each arm's defaults"
                  + (f" and {overrides}" if overrides else "") + ".",
                  "A goal is the controlled frame's pose at a random q drawn uniformly inside the arm's joint limits, "
                  "kept if free of self-collision by the exact check, well-conditioned (manipulability >= 0.05) and "
                  "clear of the base (>= 0.2 m from its z axis, >= 0.1 m above the floor); any orientation. Reached "
                  f"(settled): inside the 1 mm / 0.01 rad band at the end of its hold and without a break for at "
                  f"least {DWELL_S:g} s before; time to band (the start of that stay) over the reached goals; final "
                  "errors at the end of each hold; joint-limit violation ticks: some joint "
                  "beyond its limit; self-contact ticks: MuJoCo contacts between links that should not touch; ESS: "
                  "(sum w)^2 / sum w^2 of eq. 25's weights, per solve. Rows 'all': every seed of the arm together "
                  "(what the targets are judged on).",
                  how],
    }


def merge_goals(dirs: list[Path], out: Path) -> dict:
    """One goals result in OUT/results_data (and its plot in OUT/img) from the goals results of several
    ``reproduce.py goals --seeds ...`` runs (DIR/results_data/goals.json each): their runs together, the rows, the
    pooled rows and the verdicts recomputed from the per-goal results. Refused (ValueError, naming what differs)
    unless every part is a run of the same size (full or --quick), goal count, hold, device, overrides and
    defaults, with no (arm, seed) twice. The pooled rows' ESS needs every solve's value, which a result JSON does
    not keep: it is left out."""
    parts = []
    for d in dirs:
        path = Path(d) / "results_data" / "goals.json"
        if not path.exists():
            raise ValueError(f"--merge-goals: {path} does not exist (run reproduce.py goals --out {d} first)")
        parts.append((path, json.loads(path.read_text())))
    first_path, first = parts[0]

    def same(key, what):
        for path, res in parts[1:]:
            if res.get(key) != first.get(key):
                raise ValueError(f"--merge-goals: {path} and {first_path} differ in {what}: "
                                 f"{res.get(key)!r} against {first.get(key)!r}")

    same("quick", "their size (a --quick run merges only with --quick runs)")
    same("defaults", "the defaults they ran under")
    same("dwell_s", "what 'reached' means (the dwell in the band; None: a result from before the dwell)")
    runs = [run for _, res in parts for run in res["runs"]]
    for key, what in (("hold_s", "the hold"), ("device", "the solver's device")):
        values = {run[key] for run in runs}
        if len(values) > 1:
            raise ValueError(f"--merge-goals: the runs differ in {what}: {sorted(values)}")
    counts = {len(run["goals"]) for run in runs}
    if len(counts) > 1:
        raise ValueError(f"--merge-goals: the runs differ in their goal count M: {sorted(counts)}")
    seen = set()
    for run in runs:
        if (run["arm"], run["seed"]) in seen:
            raise ValueError(f"--merge-goals: {run['arm']} seed {run['seed']} is in more than one part")
        seen.add((run["arm"], run["seed"]))

    def line(res, start):  # the part's setup line that starts with (or, for the goals line, holds) ``start``
        return next((text for text in res["setup"] if text.startswith(start) or start in text), "")

    def overrides(res) -> list[str]:  # the --set overrides the part ran with
        if "overrides" in res:
            return list(res["overrides"])
        # a result written before the field: its goals line names them after "each arm's defaults and "
        tail = line(res, "each arm's defaults").split("each arm's defaults", 1)[-1]
        return ast.literal_eval(tail[len(" and "):].rstrip(".")) if tail.startswith(" and ") else []

    for path, res in parts[1:]:
        if overrides(res) != overrides(first):
            raise ValueError(f"--merge-goals: {path} and {first_path} ran with different overrides: "
                             f"{overrides(res)!r} against {overrides(first)!r}")
    how = ("Merged (`reproduce.py --merge-goals`) from " + "; ".join(
        f"`{res['command']}` ({res['date']}, {res['machine']}; {res['wall_s']:.0f} s wall; "
        f"{line(res, 'Each (arm, seed) ran')})"
        for _, res in parts) + " The rows 'all' give no ESS: a result file keeps each run's ESS quantiles, not "
           "every solve's value; each seed's row has its own.")
    hold = runs[0]["hold_s"]
    res = goals_result(runs, len(runs[0]["goals"]), hold, overrides(first), how)
    if first.get("quick"):
        res["setup"].insert(0, line(first, "Quick sizes:"))
    envelope = [line(r, "Every run goes through") for _, r in parts]
    envelope = [e for e in envelope if "per run: " in e]
    if len(envelope) == len(parts):  # run_experiment's line on the robot loop and its envelope, the parts' together
        res["setup"].append(envelope[0].split("per run: ", 1)[0] + "per run: "
                            + "; ".join(e.split("per run: ", 1)[1].rstrip(".") for e in envelope) + ".")
    res.update({"name": "goals", "title": EXPERIMENTS["goals"][0], "quick": bool(first.get("quick")),
                "wall_s": sum(r["wall_s"] for _, r in parts), "defaults": first["defaults"],
                "device": first["device"], "command": " + ".join(r["command"] for _, r in parts),
                "machine": first["machine"] if all(r["machine"] == first["machine"] for _, r in parts)
                else "; ".join(dict.fromkeys(r["machine"] for _, r in parts)),
                "date": max(r["date"] for _, r in parts)})
    _plot_goals(str(out / "img" / "results_goals.png"), runs, hold)
    (out / "results_data").mkdir(parents=True, exist_ok=True)
    (out / "results_data" / "goals.json").write_text(json.dumps(res, indent=1) + "\n")
    return res


EXPERIMENTS: dict[str, tuple[str, Callable]] = {
    "table2": ("Table II: sampling methods on a 2-DoF planar arm", table2),
    "fig10": ("Fig. 10: trajectory tracking", fig10),
    "fig9": ("Fig. 9: single-instance vs spline sampling at a fixed horizon", fig9),
    "fig11": ("Fig. 11: fixed vs dynamic dt2", fig11),
    "fig13": ("Fig. 13: the dynamic horizon's eB1 and eB2", fig13),
    "table3": ("Table III: against STORM-like configurations (cost eq. 43)", table3),
    "fig15": ("Fig. 15: nine targets, four infeasible, switched every 5 s", fig15),
    "goals": ("Random reachable 6-D goals, both arms (issues 12 and 14)", goals),
}


# -- plots -------------------------------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_errors(path: str, traces: dict, ylabel: str, key: str, title: str, hline: float | None = None) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, tr in traces.items():
        ax.semilogy(tr["t_s"], np.maximum(tr[key], 1e-9), label=label)
    if hline is not None:
        ax.axhline(hline, color="k", ls="--", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.legend()
    _save(fig, path, title)


def _plot_pos_ori(path: str, traces: dict, title: str) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, tr in traces.items():
        ax[0].semilogy(tr["t_s"], np.maximum(tr["pos_err"], 1e-9), label=label)
        ax[1].semilogy(tr["t_s"], np.maximum(tr["ori_err"], 1e-9), label=label)
    ax[0].set_ylabel("position error [m]")
    ax[1].set_ylabel("orientation error [rad]")
    ax[1].set_xlabel("time [s]")
    ax[0].legend()
    _save(fig, path, title)


def _plot_grid(path: str, traces: dict, title: str) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(3, 3, figsize=(10, 8), sharex=True, sharey=True)
    for ax, (label, tr) in zip(axes.flat, traces.items(), strict=True):
        ax.semilogy(tr["t_s"], np.maximum(tr["e_cur"], 1e-9))
        ax.axhline(1e-3, color="k", ls="--", lw=0.8)
        ax.set_title(label, fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    _save(fig, path, title)


def _plot_fig15(path: str, traces: dict, targets: list, every: float) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    first = next(iter(traces.values()))
    styles = ["-.", ":"]
    for j, name in enumerate("xyz"):
        ax[j].plot(first.t_s, first.goal_pos[:, j], label="target")
        for (label, tr), style in zip(traces.items(), styles, strict=False):
            ax[j].plot(tr.t_s, tr.pos[:, j], style, label=label)
        ax[j].set_ylabel(f"{name} [m]")
    for (label, tr), style in zip(traces.items(), styles, strict=False):
        ax[3].semilogy(tr.t_s, np.maximum(tr.ori_err, 1e-6), style, label=label)
    ax[3].set_ylabel("orientation error [rad]")
    for i, (kind, _, _) in enumerate(targets):
        if kind != "reachable":
            for a in ax:
                a.axvspan(i * every, (i + 1) * every, color="tab:blue" if kind == "out of reach" else "tab:green",
                          alpha=0.12)
    ax[0].legend()
    ax[3].set_xlabel("time [s] (blue: out of reach, green: self-colliding)")
    _save(fig, path, "Fig. 15: nine targets switched in turn")


def _plot_goals(path: str, runs: list[dict], hold_s: float) -> None:
    """Per arm, each seed's time to band of every goal, sorted; a goal not reached marked with a cross at the hold."""
    plt = _pyplot()
    names = list(dict.fromkeys(run["arm"] for run in runs))
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4), squeeze=False, sharey=True)
    for ax, arm in zip(axes[0], names, strict=True):
        for run in (run for run in runs if run["arm"] == arm):
            times = sorted(g["time_to_band_s"] for g in run["goals"] if g["reached"])
            misses = sum(not g["reached"] for g in run["goals"])
            (line,) = ax.plot(range(1, len(times) + 1), times, ".-", label=f"seed {run['seed']}"
                              + (f" ({misses} not reached)" if misses else ""))
            if misses:
                ax.plot(range(len(times) + 1, len(times) + misses + 1), [hold_s] * misses, "x", ms=9, mew=2,
                        color=line.get_color())
        median = GOALS_TARGETS.get(arm, {}).get("median_s")
        if median is not None:
            ax.axhline(median, color="k", ls="--", lw=0.8, label=f"target median {median:g} s")
        ax.axhline(hold_s, color="tab:red", ls=":", lw=0.8, label=f"hold {hold_s:g} s (x: not reached)")
        ax.set_title(arm)
        ax.set_xlabel("goal, sorted by time to band")
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("time to the 1 mm / 0.01 rad band [s]")
    axes[0][0].set_ylim(bottom=0.0)
    _save(fig, path, "Random reachable 6-D goals: time to band per goal")


def _save(fig, path: str, title: str) -> None:
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    _pyplot().close(fig)


# -- results page ------------------------------------------------------------------------------------------------


def gpu_name(device: str) -> str:
    """The name Warp gives the CUDA device ``device`` (e.g. "cuda:0")."""
    import warp as wp

    import solver_side  # noqa: F401  (quiet warp)

    wp.init()
    return wp.get_device(device).name


def machine(device: str = "cpu") -> str:
    """The machine line of a result: the CPU, and the solver's device (the GPU's name when it is one)."""
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    solver = "Warp CPU solver" if device == "cpu" else f"Warp CUDA solver on {gpu_name(device)} ({device})"
    return f"{os.cpu_count()}-core {model}, {solver} (Python {platform.python_version()})"


def render(out: Path) -> str:
    """docs/results.md from every result JSON under OUT/results_data."""
    lines = ["# Reproducing the paper's experiments", "",
             "Written by `scripts/reproduce.py` from the results in `results_data/`; each section says how it was "
             "run. Every number was measured by that command on the machine named; none is rounded up, and "
             "where our setup differs from the paper's, the section says so. The paper's numbers are from its "
             "text and tables (section IV); its own runs used a GPU solver (RTX 3080 simulation, RTX 2070 Super "
             "robot), ours the Warp device each section's machine line names (the CPU unless it names a GPU).", "",
             "Where our runs differ from the paper's, in short (each section gives the details):", "",
             "- Solve times are of the Warp device on the machine named (the CPU unless it names a GPU); only their "
             "ratios compare with the paper's. "
             "The full results here were made by several `reproduce.py` processes at once on a 2-core machine "
             "shared with other work, so absolute solve times are inflated (compare the uncontended numbers in "
             "BENCHMARKS.md); the closed-loop numbers do not depend on it (one solve per simulated tick).",
             "- Table II: the paper gives no dimensions, rate, time step or sampling spread for the planar arm; ours "
             "are in the section. Fig. 15: the paper does not list its nine targets; ours are in the section.",
             "- Table III and Fig. 15: 'STORM-like' is STORM's sampling (conventional MPPI, N = 500, K = 30, "
             "dt = 0.02 s) and pose cost (eq. 43) run in our kernels with the rest of our cost, not STORM's code; "
             "cuRobo is not run.",
             "- The paper's convergence criterion for Fig. 9 and 11 (e_cur < 1e-4) is tighter than our steady "
             "state reaches in some runs, so the tables also give e_cur < 1e-3 (Fig. 13's criterion) and the "
             f"1 mm / 0.01 rad band used elsewhere in simppi, settled: a band time is the start of the final stay "
             f"in the band, given only where that stay lasted at least {DWELL_S:g} s to the run's (or the target's, "
             f"the goal's) end (docs/glossary.md, 'reached (settled)').", ""]
    for name, (title, _) in EXPERIMENTS.items():
        path = out / "results_data" / f"{name}.json"
        lines += [f"## {title}", ""]
        if not path.exists():
            lines += [f"Not run yet: `python scripts/reproduce.py {name}`.", ""]
            continue
        res = json.loads(path.read_text())
        changed = stale_fields(res.get("defaults"))
        if changed is None or changed:
            what = ("the defaults it ran under were not recorded" if changed is None else
                    "defaults changed since: " + ", ".join(f"`{k}`" for k in changed[:8]) +
                    (f" and {len(changed) - 8} more" if len(changed) > 8 else ""))
            lines += [f"**Stale** ({what}). Rerun: `python scripts/reproduce.py {name}`.", ""]
        if res["quick"]:
            lines += ["**Quick run** (`--quick`: small sizes, short durations; the numbers say only that the "
                      "pipeline works).", ""]
        lines += [f"Command: `{res['command']}` ({res['date']}, {res['machine']}; {res['wall_s']:.0f} s wall).", ""]
        lines += [f"- {s}" for s in res["setup"]] + [""]
        lines += ["| " + " | ".join(res["columns"]) + " |", "|" + "---|" * len(res["columns"])]
        lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in res["rows"]]
        lines += [""]
        if res.get("summary"):
            lines += [res["summary"], ""]
        lines += [f"![{name}](img/results_{name}.png)", ""]
    return "\n".join(lines)


def run_experiment(name: str, quick: bool, out: Path, runner: Runner, command: str) -> dict:
    """Run one experiment at its quick or full size, its plot into OUT/img and its JSON into OUT/results_data."""
    title, fn = EXPERIMENTS[name]
    sizes = (QUICK if quick else FULL)[name]
    if name == "goals" and runner.seeds is not None:  # --seeds
        sizes = sizes._replace(extra={**sizes.extra, "seeds": tuple(runner.seeds)})
    t0 = time.perf_counter()
    runner.envelope = []
    res = fn(runner, sizes)
    res["setup"].append("Every run goes through the robot loop's own tick (harness.closed_loop: RobotLoop in lockstep, "
                        f"in-process link to the planner), the planner on the Warp device {runner.device} "
                        f"(server.device, --device). Ticks on which the robot's envelope acted, per run: "
                        + "; ".join(runner.envelope) + ".")
    plot = res.pop("plot")
    res.pop("traces", None)
    plot(str(out / "img" / f"results_{name}.png"))
    if quick:
        res["setup"].insert(0, f"Quick sizes: overrides {list(sizes.overrides) or 'none'} on the FR3 runs, "
                               f"duration {sizes.duration_s:g} s, {sizes.extra}.")
    res.update({"name": name, "title": title, "quick": quick, "wall_s": time.perf_counter() - t0,
                "defaults": defaults_snapshot(),
                "device": runner.device, "command": command, "machine": machine(runner.device),
                "date": datetime.date.today().isoformat()})
    (out / "results_data").mkdir(parents=True, exist_ok=True)
    (out / "results_data" / f"{name}.json").write_text(json.dumps(res, indent=1) + "\n")
    return res


def default_jobs() -> int:
    """--jobs' default: the CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no sched_getaffinity (macOS, Windows)
        return os.cpu_count() or 1


def _jobs(text: str) -> int:
    """--jobs' type: an integer >= 1 (argparse names the flag in its error)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of worker processes >= 1, got {text!r}")
    return value


def _seed(text: str) -> int:
    """--seeds' type: a whole number >= 0 (numpy's generators take no negative seed)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiments", nargs="*", metavar="EXPERIMENT",
                   help=f"which to run (default all): {', '.join(EXPERIMENTS)}")
    p.add_argument("--quick", action="store_true", help="small versions (seconds each; what the tests run)")
    p.add_argument("--out", help="where results.md, img/ and results_data/ go (default docs/; with --quick a new "
                   "temporary directory, so that a quick run never overwrites the full results)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--render-only", action="store_true", help="run nothing: rewrite results.md from the results "
                   "already in OUT/results_data")
    p.add_argument("--jobs", type=_jobs, default=default_jobs(), metavar="N", help="worker processes at once for "
                   "the goals experiment, one fresh process per (arm, seed) run (default: the CPUs this process "
                   f"may use, {default_jobs()} here)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="the Warp device of every run's "
                   "planner (server.device): cpu (default) or cuda (the first CUDA device); recorded in each "
                   "result's setup and machine lines")
    p.add_argument("--seeds", type=_seed, nargs="+", metavar="S", help="the goals experiment's seeds (default "
                   f"{' '.join(map(str, FULL['goals'].extra['seeds']))}; "
                   f"{' '.join(map(str, QUICK['goals'].extra['seeds']))} with --quick); only with goals named")
    p.add_argument("--merge-goals", nargs="+", metavar="DIR", help="run nothing: one goals result in OUT from the "
                   "goals results in DIR/results_data of several `goals --seeds` runs (same goals, hold, device, "
                   "defaults; each (arm, seed) once), then rewrite OUT/results.md")
    args = p.parse_args(argv)
    unknown = [e for e in args.experiments if e not in EXPERIMENTS]
    if unknown:
        print(f"error: unknown experiment {unknown[0]!r}: expected some of {', '.join(EXPERIMENTS)}",
              file=sys.stderr)
        return 2
    if args.seeds is not None and "goals" not in args.experiments:
        print("error: argument --seeds: only the goals experiment has seeds; name it (e.g. reproduce.py goals "
              "--seeds 0)", file=sys.stderr)
        return 2
    if args.seeds is not None and len(set(args.seeds)) != len(args.seeds):
        print(f"error: argument --seeds: each seed once, got {args.seeds}", file=sys.stderr)
        return 2
    try:
        import matplotlib  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError as exc:
        print(f"error: scripts/reproduce.py needs matplotlib and tqdm ({exc.name} is missing): "
              "pip install -e .", file=sys.stderr)
        return 2
    from tqdm import tqdm

    device = args.device
    if device == "cuda" and not args.render_only:
        from shared.errors import ConfigError
        from solver_side.planner import resolve_device

        try:
            device = resolve_device("cuda")
        except ConfigError as exc:
            print(f"error: argument --device: cuda is not usable here: {exc}", file=sys.stderr)
            return 2
    if args.out is not None:
        out = Path(args.out)
    elif args.quick:
        import tempfile

        out = Path(tempfile.mkdtemp(prefix="simppi-reproduce-quick-"))
        print(f"--quick without --out: writing to {out} (docs/ keeps the full results)")
    else:
        out = ROOT / "docs"
    if args.merge_goals:
        try:
            merge_goals([Path(d) for d in args.merge_goals], out)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"merged {len(args.merge_goals)} goals results into {out / 'results_data' / 'goals.json'}")
    if args.render_only or args.merge_goals:
        (out / "results.md").write_text(render(out))
        print(f"wrote {out / 'results.md'}")
        return 0
    names = args.experiments or list(EXPERIMENTS)
    command = "python scripts/reproduce.py" + (" --quick" if args.quick else "") + \
        (f" --device {args.device}" if args.device != "cpu" else "") + \
        (" " + " ".join(args.experiments) if args.experiments else "") + \
        (" --seeds " + " ".join(map(str, args.seeds)) if args.seeds is not None else "")
    runner = Runner(not args.no_progress, device=device, jobs=args.jobs,
                    seeds=tuple(args.seeds) if args.seeds is not None else None)
    for name in tqdm(names, desc="experiments", unit="exp", disable=args.no_progress):
        res = run_experiment(name, args.quick, out, runner, command)
        print(f"{name}: {res['wall_s']:.1f} s", flush=True)
    (out / "results.md").write_text(render(out))
    print(f"wrote {out / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
