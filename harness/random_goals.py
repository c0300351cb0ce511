"""Random reachable 6-D goals: how many does the controller reach, how fast, and does it stay safe on the way?

    simppi-bench-goals --goals 50 --hold 5 --seed 1 --json goals.json
    simppi-bench-goals --goals 10 --set cost.tracking.w_ori=50.0

Each goal is the controlled frame's pose (forward kinematics) of a random configuration q drawn uniformly inside the
arm's joint limits (``model.robot``: the FR3 by default; ``--set 'model.robot="ur5"'`` for the UR5; ``--arm FILE``
for an arm file's) and kept only if it is free of self-collision by the exact check
(shared.self_collision.CollisionChecker, clearance >= --clearance), clear of the joint limits where the arm has no
other way to the pose (--limit-margin; 'auto', the default: :func:`goal_limit_margins`, 0 for the shipped arms), at
least --self-clearance clear by the robot's own self-distance spheres (robot_side/self_guard.py; default 0, no such
check; 'auto': where the solver's self-distance term begins, since a goal inside the robot's self-distance margin is
one its brake would not let the arm settle at), well-conditioned (manipulability sqrt(det(J J^T)) >=
--min-manipulability at q; 'auto', the default: :func:`goal_min_manipulability`, 0.05 for the shipped arms) and
clear of the base (the frame at least --min-radius from the base's z axis and --min-height above the floor). Any
orientation: the goal's rotation is whatever q gives. The goals are held --hold s each, one after the other, in one
lockstep closed loop from the arm's start pose (robot.start_q: the FR3 ready pose by default): each goal starts from
wherever the arm was when the previous one ended.

Printed (and in --json): the fraction of goals reached (settled: in the 1 mm / 0.01 rad band at the end of their
hold and without a break for at least robot_side.tracking.DWELL_S = 0.5 s before it, docs/glossary.md), the median
and p90 time to the band (the start of that stay) of the reached goals, the final
position and orientation errors, joint-limit violations (ticks with some joint beyond its FR3 limit), self-contact
ticks (MuJoCo contacts between links that should not touch), the robot's self-distance brakes (count, ticks and
the smallest clearance at a predicted rest; per goal that clearance recomputed from the trace), and the effective
sample size of eq. 25's weights.

The loop is driven through one function, :func:`drive`: by default the robot loop's own tick (control law,
safety envelope, joint guard, torque-rate limit, watchdog) over an in-process link to the planner
(harness.closed_loop); a driver is any function with drive_robot_loop's signature, chosen by ``--driver``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import sys
import time
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from robot_side.tracking import (DWELL_S, ORI_BAND_RAD, POS_BAND_M, FrameKinematics, final_entry,
                                 settled)
from shared.arms import build_arm
from shared.config import load_config
from shared.arms.fr3 import FR3


class Goal(NamedTuple):
    q: np.ndarray  # the configuration the goal was made from [rad]
    position: np.ndarray  # flange position [m]
    rotation: np.ndarray  # flange rotation matrix
    manipulability: float  # at q
    clearance_m: float  # exact self-collision distance at q


class GoalResult(NamedTuple):
    reached: bool  # settled: in the band for at least DWELL_S up to the hold's last tick
    time_to_band_s: float | None  # reached: from the goal's start to the first tick of that final stay [s]
    final_pos_err_m: float
    final_ori_err_rad: float
    max_joint_excess_rad: float  # furthest any joint went beyond its limit during this goal (0: none)
    limit_ticks: int
    contact_ticks: int
    # the final stay in the band, up to the hold's last tick [s] (None: out of the band at the end); a goal with one
    # shorter than DWELL_S is in the band but not settled, not reached (results written before it: None)
    settled_for_s: float | None = None
    # the smallest self-clearance at the predicted rest over the goal's ticks [m] (the robot's self-distance brake's
    # check, robot_side/self_guard.py, recomputed from the trace; None: an arm without link spheres, or older results)
    min_self_clearance_m: float | None = None


# The goals' manipulability floor over eq. 35's reference (cost.manipulability.reference): the FR3's 0.05 over its
# 0.03, so that the term is 0 at every goal and about it, for an arm whose reference simppi-arm scaled too
GOAL_MANIPULABILITY_OVER_REFERENCE = 0.05 / 0.03


def goal_min_manipulability(cfg) -> float:
    """``--min-manipulability auto``: cost.manipulability.reference x 0.05 / 0.03, exactly 0.05 for the shipped
    arms' reference (0.03), and on the same scale for an arm whose reference simppi-arm derived (the arm's own
    manipulability, docs/arms.md): a goal below eq. 35's reference is one the term pulls the arm away from."""
    return cfg.cost.manipulability.reference * GOAL_MANIPULABILITY_OVER_REFERENCE


def goal_limit_margins(cfg, model) -> np.ndarray:
    """``--limit-margin auto``, per joint [rad]: eq. 32's margin (cost.limits.margin_rad) on every joint whose range
    is under a full turn, for an arm of at most 6 joints; 0 elsewhere. Such an arm reaches a pose by a few
    isolated configurations, so a goal whose joint lies within the margin is one the limit cost holds the arm off
    (the Z1's wrist roll, docs/arms.md: 0.015 rad from its limit, stopped 4.5 mm / 0.023 rad short); a redundant
    arm (the FR3) has its self-motion, and a joint of a full turn or more (the UR5's) the same pose at q +- 2 pi.
    For the shipped arms it is 0 on every joint: their goals are drawn as before."""
    lo, hi = model.limits.lower_rad, model.limits.upper_rad
    if model.dof > 6:
        return np.zeros(model.dof)
    return np.where(hi - lo < 2.0 * math.pi, cfg.cost.limits.margin_rad, 0.0)


def make_goals(model: FR3, count: int, seed: int, min_manipulability: float = 0.05,
               clearance_m: float = 0.0, min_radius_m: float = 0.2, min_height_m: float = 0.1,
               max_tries: int = 100_000, self_guard=None, self_clearance_m: float = 0.0,
               limit_margin_rad=0.0) -> list[Goal]:
    """``count`` goals as described in the module docstring, from ``np.random.default_rng(seed)``. With
    ``self_guard`` (robot_side.self_guard.SelfClearance) a goal's q must also be at least ``self_clearance_m``
    clear by the robot's self-distance spheres (a goal the robot's self-distance brake would not let the arm come
    to rest at is not reachable by an honest solver). ``limit_margin_rad`` (one value or one per joint): a goal's
    q at least this far inside every limit (goal_limit_margins). One draw per try either way: a goal left out
    leaves the others as they were, and the next draw takes its place at the end."""
    from shared.self_collision import CollisionChecker

    rng = np.random.default_rng(seed)
    kin = FrameKinematics(model)
    checker = CollisionChecker(model)
    lo, hi = model.limits.lower_rad, model.limits.upper_rad
    margin = np.broadcast_to(np.asarray(limit_margin_rad, dtype=np.float64), lo.shape)
    goals: list[Goal] = []
    for _ in range(max_tries):
        if len(goals) == count:
            return goals
        q = rng.uniform(lo, hi)
        if np.any(q - lo < margin) or np.any(hi - q < margin):
            continue
        rot, pos, mani = kin.pose_and_manipulability(q)
        if mani < min_manipulability or math.hypot(pos[0], pos[1]) < min_radius_m or pos[2] < min_height_m:
            continue
        distance = checker.distance(q)
        if distance <= clearance_m:
            continue
        if self_guard is not None and self_guard.clearance(q) < self_clearance_m:
            continue
        goals.append(Goal(q, pos.copy(), rot.copy(), mani, distance))
    raise RuntimeError(f"only {len(goals)} of {count} goals found in {max_tries} draws")


def drive_robot_loop(cfg, model, schedule, duration_s: float, start_q,
                     on_tick: Callable[[int], None] | None = None):
    """RobotLoop's tick over an in-process link (harness.closed_loop), the goals as a GoalSchedule: returns its
    Trace (t_s, q, pos_err, ori_err, contacts, ess per tick, ...)."""
    from harness.closed_loop import run_closed_loop

    return run_closed_loop(cfg, model, schedule, duration_s, start_q, device=cfg.server.device if
                           cfg.server.device != "auto" else "cpu", on_tick=on_tick)


class LoopbackTrace:
    """The per-tick trace of a two-process run (the robot's --trace), with the robot's and solver's summary."""

    def __init__(self, arrays: dict, summary: dict) -> None:
        self._arrays = arrays
        self.summary = summary
        for name, value in arrays.items():
            setattr(self, name, value)

    def _asdict(self) -> dict:
        return dict(self._arrays)


def drive_loopback_realtime(cfg, model, schedule, duration_s: float, start_q,
                            on_tick: Callable[[int], None] | None = None, *, config: str | None = None,
                            overrides: tuple[str, ...] = ()):
    """The goals in realtime (wall clock, 1 kHz) through the two real processes of the loopback simulation
    (harness.loopback: simppi-solver and simppi-robot over ZeroMQ on localhost, or over ``server.endpoint`` where
    that is a unix:// path), the goals as a --goals file; the solver runs on ``server.device``. Returns the robot's
    trace with the run's summary (RTT, deadline misses, brakes) as ``.summary``. ``on_tick`` is not called (the
    robot runs in its own process)."""
    import tempfile

    from harness.loopback import LoopbackOptions, run_loopback
    from shared.unix_link import is_unix

    n = int(round(duration_s / cfg.robot.period_s))
    with tempfile.TemporaryDirectory(prefix="bench-goals-") as tmp:
        goals_file, trace_file = Path(tmp, "goals.toml"), Path(tmp, "trace.npz")
        goals_file.write_text("".join(
            f"[[goal]]\nt = {g.t_s!r}\nposition = {list(g.position)!r}\nquaternion = {list(g.quaternion)!r}\n\n"
            for g in schedule.goals))
        summary = run_loopback(LoopbackOptions(
            mode="realtime", duration_s=duration_s, goals_file=str(goals_file), start_q=tuple(map(float, start_q)),
            device=cfg.server.device, config=config, overrides=list(overrides), trace=str(trace_file),
            quiet=True, **({"endpoint": cfg.server.endpoint} if is_unix(cfg.server.endpoint) else {})))
        if not trace_file.exists():
            raise RuntimeError(f"the robot wrote no trace (exit code {summary.get('robot_exit_code')}, aborted: "
                               f"{summary.get('aborted')})")
        with np.load(trace_file) as npz:
            arrays = {k: npz[k] for k in npz.files}
    if len(arrays["q"]) < n:
        raise RuntimeError(f"the realtime run ended after {len(arrays['q'])} of {n} ticks (aborted: "
                           f"{summary.get('aborted')})")
    return LoopbackTrace(arrays, summary)


DRIVERS: dict[str, Callable] = {"robot_loop": drive_robot_loop, "realtime": drive_loopback_realtime}


def drive(driver: str, cfg, model, goals: list[Goal], hold_s: float, start_q, progress: bool = True,
          **driver_options):
    """Hold each goal ``hold_s`` in turn, in one run; returns the driver's trace."""
    from shared.goals import Goal as ScheduledGoal
    from shared.goals import GoalSchedule
    from shared.geometry import quat_wxyz_from_rotation

    schedule = GoalSchedule([ScheduledGoal(i * hold_s, tuple(float(v) for v in g.position),
                                           tuple(float(v) for v in quat_wxyz_from_rotation(g.rotation)))
                             for i, g in enumerate(goals)])
    ticks_per_goal = int(round(hold_s / cfg.robot.period_s))
    t0 = time.monotonic()

    def on_tick(k: int) -> None:
        if progress and (k + 1) % ticks_per_goal == 0:
            print(f"  goal {(k + 1) // ticks_per_goal}/{len(goals)} done, {time.monotonic() - t0:.0f} s wall",
                  file=sys.stderr, flush=True)

    return DRIVERS[driver](cfg, model, schedule, hold_s * len(goals), start_q, on_tick=on_tick, **driver_options)


def score(trace, model: FR3, goals: list[Goal], hold_s: float, period_s: float,
          self_guard=None) -> list[GoalResult]:
    """Per goal: reached (settled, DWELL_S), time to band, final errors, joint-limit excess and ticks, self-contact
    ticks, the final stay in the band, and with ``self_guard`` (robot_side.self_guard.SelfClearance, the robot's)
    the smallest self-clearance at the predicted rest over its ticks (as the robot's brake checks it after each
    tick: one tick under the command in use, or none while braking, then the brake)."""
    n = int(round(hold_s / period_s))
    t = np.arange(n) * period_s  # a hold's tick times from its start
    lo, hi = model.limits.lower_rad, model.limits.upper_rad
    out = []
    for i in range(len(goals)):
        s = slice(i * n, (i + 1) * n)
        q = trace.q[s]
        excess = np.maximum(np.maximum(lo - q, q - hi), 0.0).max(axis=1)
        entered = final_entry(t, (trace.pos_err[s] < POS_BAND_M) & (trace.ori_err[s] < ORI_BAND_RAD))
        reached = settled(entered, float(t[-1]))
        out.append(GoalResult(reached=reached, time_to_band_s=entered if reached else None,
                              final_pos_err_m=float(trace.pos_err[s][-1]),
                              final_ori_err_rad=float(trace.ori_err[s][-1]),
                              max_joint_excess_rad=float(excess.max()), limit_ticks=int((excess > 0).sum()),
                              contact_ticks=int((trace.contacts[s] > 0).sum()),
                              settled_for_s=None if entered is None else float(t[-1] - entered),
                              min_self_clearance_m=None if self_guard is None else
                              rest_clearance_min(self_guard, trace, s, period_s)))
    return out


def rest_clearance_min(guard, trace, ticks: slice, period_s: float) -> float:
    """The smallest of guard.at_rest over the trace's ``ticks`` [m] (score's docstring)."""
    ddq = trace.ddq if hasattr(trace, "ddq") else trace.ddq_ref  # the in-process Trace's name, or the --trace's
    q, dq, ddq = (np.ascontiguousarray(a[ticks], dtype=np.float64) for a in (trace.q, trace.dq, ddq))
    braking = np.asarray(trace.braking[ticks]).reshape(len(q), -1)[:, 0].astype(bool)
    best = np.inf
    for k in range(len(q)):
        d = guard.at_rest(q[k], dq[k], None if braking[k] else ddq[k], period_s)
        best = min(best, d)
    return float(best)


def self_guard_of(cfg, model):
    """The robot's self-distance check for ``cfg`` (robot_side.self_guard.SelfClearance, whether or not
    safety.self_brake is on), or None for an arm without link spheres."""
    from robot_side.self_guard import SelfClearance
    from shared.link_spheres import ARMS

    if cfg.model.robot not in ARMS:
        return None
    s = cfg.safety
    return SelfClearance(cfg.model.robot, model, s.self_margin_m, s.guard_decel, s.guard_lag_s, cfg.brake.kd,
                         s.ddq_max)


def self_brakes(robot: dict) -> dict:
    """The robot's self-distance brake counters of one run (RobotLoop's summary): brakes, ticks braking, the
    smallest clearance at a predicted rest [m] (None: no check ran)."""
    return {"self_brakes": int(robot.get("self_brakes", 0)), "self_brake_ticks": int(robot.get("self_brake_ticks", 0)),
            "min_self_clearance_m": robot.get("min_self_clearance_m")}


def summarise(results: list[GoalResult], ess: np.ndarray | None, robot: dict | list[dict] | None = None) -> dict:
    """The run's (or several runs') numbers from its per-goal results; ``robot``: the robot's summary (RobotLoop's;
    a list: several runs'), whose self-distance brakes are added (self_brakes: their counts summed, the smallest
    clearance). Without it the smallest predicted clearance is the goals' (GoalResult.min_self_clearance_m)."""
    times = np.array([r.time_to_band_s for r in results if r.reached])
    pos = np.array([r.final_pos_err_m for r in results])
    ori = np.array([r.final_ori_err_rad for r in results])
    s = {
        "goals": len(results),
        "dwell_s": DWELL_S,  # reached: in the band for at least this long up to the hold's end
        "reached": int(sum(r.reached for r in results)),
        "fraction_reached": sum(r.reached for r in results) / len(results),
        "time_to_band_s": {"median": float(np.median(times)) if len(times) else None,
                           "p90": float(np.percentile(times, 90)) if len(times) else None},
        "final_pos_err_m": {"median": float(np.median(pos)), "max": float(pos.max())},
        "final_ori_err_rad": {"median": float(np.median(ori)), "max": float(ori.max())},
        "joint_limit_violation_ticks": int(sum(r.limit_ticks for r in results)),
        "max_joint_excess_rad": float(max(r.max_joint_excess_rad for r in results)),
        "self_contact_ticks": int(sum(r.contact_ticks for r in results)),
    }
    per_goal = [r.min_self_clearance_m for r in results if r.min_self_clearance_m is not None]
    if robot is not None:
        runs = [self_brakes(x) for x in (robot if isinstance(robot, list) else [robot])]
        known = [x["min_self_clearance_m"] for x in runs if x["min_self_clearance_m"] is not None]
        s["self_brakes"] = sum(x["self_brakes"] for x in runs)
        s["self_brake_ticks"] = sum(x["self_brake_ticks"] for x in runs)
        s["min_self_clearance_m"] = min(known) if known else None
    elif per_goal:
        s["min_self_clearance_m"] = min(per_goal)
    if ess is not None and len(ess):
        s["ess"] = {"p5": float(np.percentile(ess, 5)), "p50": float(np.percentile(ess, 50)),
                    "below_1_5": float(np.mean(ess < 1.5))}
    return s


def goal_self_clearance(cfg) -> float:
    """How clear of itself (by the robot's self-distance spheres) a drawn goal's q must be with ``--self-clearance
    auto`` [m]: where the solver's self-distance term begins (safety.self_margin_m +
    cost.self_distance.extra_margin_m), whether or not the term is on, so that a run with it and one without draw the
    same goals. By default (and on the results page) goals are drawn as before, with no such check, until the pages
    are rerun with it."""
    return cfg.safety.self_margin_m + cfg.cost.self_distance.extra_margin_m


def mm(d: float | None) -> str:
    """A clearance [m] as printed: "12.345 mm", or "n/a"."""
    return "n/a" if d is None else f"{d * 1e3:.3f} mm"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--goals", type=int, default=50, metavar="M", help="number of goals (default 50)")
    p.add_argument("--hold", type=float, default=5.0, metavar="T", help="seconds each goal is held (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the goal draw (default 0)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="configuration override, "
                   "e.g. --set cost.tracking.w_ori=50.0 (repeatable)")
    p.add_argument("--config", help="a TOML configuration file")
    p.add_argument("--arm", metavar="FILE", help="an arm file (TOML, docs/arms.md): the arm whose goals are drawn and "
                   "driven (model.arm; default model.robot's, the FR3)")
    p.add_argument("--driver", default="robot_loop", choices=sorted(DRIVERS), help="which loop runs the goals: "
                   "robot_loop (lockstep, the robot tick over an in-process link to the planner; default) or "
                   "realtime (the two processes over ZeroMQ on localhost, wall clock, the solver on "
                   "server.device, e.g. --set 'server.device=\"cuda:0\"')")
    p.add_argument("--min-manipulability", default="auto", metavar="M", help="the goal's sqrt(det(J J^T)) at "
                   "least this, or 'auto' (default): cost.manipulability.reference x 0.05 / 0.03 (0.05 for the "
                   "shipped arms; an arm simppi-arm derived has its own reference)")
    p.add_argument("--limit-margin", default="auto", metavar="RAD", help="the goal's q at least this far inside "
                   "every joint limit [rad], or 'auto' (default): cost.limits.margin_rad on the joints of less than "
                   "a turn of an arm of at most 6 joints, else 0 (0 for the shipped arms)")
    p.add_argument("--clearance", type=float, default=0.0, help="exact self-collision distance at the goal's "
                   "q must exceed this [m] (default 0: collision-free)")
    p.add_argument("--self-clearance", default="0", metavar="M", help="the goal's q must be at least this clear "
                   "by the robot's self-distance spheres [m], or 'auto': safety.self_margin_m + "
                   "cost.self_distance.extra_margin_m, where the solver's self-distance term begins (default 0: no "
                   "check, the goals drawn as before)")
    p.add_argument("--min-radius", type=float, default=0.2, help="flange distance from the base's z axis [m]")
    p.add_argument("--min-height", type=float, default=0.1, help="flange height above the floor [m]")
    p.add_argument("--json", help="write the summary, the per-goal results and the settings here")
    p.add_argument("--trace", help="write the per-tick trace here (.npz, for diagnosis)")
    p.add_argument("--quiet", action="store_true", help="no per-goal progress on stderr")
    args = p.parse_args(argv)
    if args.goals < 1 or not args.hold > 0:
        p.error("--goals must be >= 1 and --hold > 0")

    import solver_side  # noqa: F401  (quiet warp)

    if args.arm:  # as an override, so that the realtime driver's two processes read the same file
        args.set.append(f"model.arm={json.dumps(str(Path(args.arm).expanduser().resolve()))}")
    cfg = load_config(args.config, args.set)
    from shared.cli import say_arm_notes

    say_arm_notes(cfg)
    model = build_arm(cfg.model)
    guard = self_guard_of(cfg, model)
    if args.self_clearance == "auto":
        self_clearance = goal_self_clearance(cfg)
    else:
        try:
            self_clearance = float(args.self_clearance)
        except ValueError:
            p.error(f"--self-clearance {args.self_clearance!r}: expected a distance in metres or 'auto'")
    try:
        min_mani = goal_min_manipulability(cfg) if args.min_manipulability == "auto" else float(
            args.min_manipulability)
    except ValueError:
        p.error(f"--min-manipulability {args.min_manipulability!r}: expected a number or 'auto'")
    try:
        limit_margin = goal_limit_margins(cfg, model) if args.limit_margin == "auto" else float(args.limit_margin)
    except ValueError:
        p.error(f"--limit-margin {args.limit_margin!r}: expected an angle in radians or 'auto'")
    try:
        goals = make_goals(model, args.goals, args.seed, min_mani, args.clearance, args.min_radius,
                           args.min_height, self_guard=guard if self_clearance > 0 else None,  # 0: no check
                           self_clearance_m=self_clearance, limit_margin_rad=limit_margin)
    except RuntimeError as exc:
        p.error(f"{exc} with --min-manipulability {min_mani:.4g}: an arm file without eq. 35's scale has the FR3's "
                "(cost.manipulability.reference 0.03); derive its own with simppi-arm (docs/arms.md), or lower "
                "--min-manipulability")
    start_q = np.asarray(cfg.robot.start_q)
    t0 = time.monotonic()
    options = {"config": args.config, "overrides": tuple(args.set)} if args.driver == "realtime" else {}
    trace = drive(args.driver, cfg, model, goals, args.hold, start_q, progress=not args.quiet, **options)
    wall = time.monotonic() - t0
    results = score(trace, model, goals, args.hold, cfg.robot.period_s, self_guard=guard)
    if args.trace:
        np.savez_compressed(args.trace, **trace._asdict())
    summary = summarise(results, getattr(trace, "ess", None), robot=trace.summary["robot"])
    r = trace.summary["robot"]  # the robot's brakes and envelope: an honest solver on reachable goals should cause
    # none, and the guards (robot_side/safety.py) should stay a last resort
    summary["brakes"] = {"watchdog": r["brake_events"], "contact": r["contact_brakes"], "self": r["self_brakes"],
                         "self_brake_ticks": r["self_brake_ticks"], "min_self_clearance_m": r["min_self_clearance_m"]}
    envelope = summary["envelope"] = r["safety"]
    loop = trace.summary if args.driver == "realtime" else None  # the two processes' run summary
    if loop is not None:
        r, sv = loop["robot"], loop.get("solver") or {}
        summary["realtime"] = {"rtt_us": r["rtt_us"], "rtt_hops_us": r.get("rtt_hops_us"),
                               "deadline_misses": r["deadline_misses"], "ticks": r["ticks"],
                               "tick_overruns": r["tick_overruns"], "brake_events": r["brake_events"],
                               "late_commands": r["late_commands"], "jitter_us": r["jitter_us"],
                               "tick_phases_us": r.get("tick_phases_us"), "scheme": r.get("scheme"),
                               "command_age_ticks": r.get("command_age_ticks"), "probe": r.get("probe"),
                               "solver_device": sv.get("device"), "solve_us": sv.get("solve_us"),
                               "robot_exit_code": loop.get("robot_exit_code")}
    t = summary["time_to_band_s"]
    fmt = lambda v: "n/a" if v is None else f"{v:.3f} s"  # noqa: E731
    print(f"bench_goals: {summary['reached']}/{summary['goals']} reached ({100 * summary['fraction_reached']:.1f} "
          f"%; in the band for >= {DWELL_S:g} s to the hold's end), time to band median {fmt(t['median'])} p90 "
          f"{fmt(t['p90'])}; final error median "
          f"{summary['final_pos_err_m']['median'] * 1e3:.3f} mm / {summary['final_ori_err_rad']['median']:.4f} rad, "
          f"max {summary['final_pos_err_m']['max'] * 1e3:.3f} mm / {summary['final_ori_err_rad']['max']:.4f} rad; "
          f"joint-limit violation ticks {summary['joint_limit_violation_ticks']}, self-contact ticks "
          f"{summary['self_contact_ticks']}, self brakes {summary['self_brakes']} ({summary['self_brake_ticks']} "
          f"ticks; smallest predicted clearance {mm(summary['min_self_clearance_m'])})"
          + (f"; ESS p5 {summary['ess']['p5']:.2f} p50 {summary['ess']['p50']:.2f}" if "ess" in summary else "")
          + f" ({wall:.0f} s wall)")
    print(f"  envelope: joint guard {envelope['guard_ticks']} ticks, velocity guard "
          f"{envelope['velocity_guard_ticks']}, acceleration clamp {envelope['accel_clamps']}, torque-rate limit "
          f"{envelope['rate_limited']}, torque clamp {envelope['torque_clamps']}, non-finite {envelope['non_finite']}")
    if "realtime" in summary:
        rt = summary["realtime"]
        print(f"  realtime: solver on {rt['solver_device']}, rtt p50 {rt['rtt_us']['p50']:.0f} / p99 "
              f"{rt['rtt_us']['p99']:.0f} / max {rt['rtt_us']['max']:.0f} us, deadline misses {rt['deadline_misses']} "
              f"of {rt['ticks']}, overruns {rt['tick_overruns']}, brakes {rt['brake_events']}, robot exit code "
              f"{rt['robot_exit_code']}")
        if rt.get("command_age_ticks"):
            ages, ph = rt["command_age_ticks"], rt["tick_phases_us"]
            print(f"  realtime: scheme {rt['scheme']}, command age p50 {ages['p50']} / p99 {ages['p99']} / max "
                  f"{ages['max']} ticks; read -> torque out p50 {ph['torque']['p50']:.0f} / p99 "
                  f"{ph['torque']['p99']:.0f} / max {ph['torque']['max']:.0f} us; tick work p50 "
                  f"{ph['work']['p50']:.0f} / p99 {ph['work']['p99']:.0f} / max {ph['work']['max']:.0f} us")
    near = [(i, r.min_self_clearance_m) for i, r in enumerate(results) if r.min_self_clearance_m is not None
            and r.min_self_clearance_m < cfg.safety.self_margin_m + cfg.cost.self_distance.extra_margin_m]
    if guard is not None:
        print(f"  self-distance: goals closer than {mm(goal_self_clearance(cfg))} at a predicted rest: "
              + (", ".join(f"goal {i} {mm(d)}" for i, d in near) if near else "none")
              + (f" (goals drawn at least {mm(self_clearance)} clear)" if self_clearance > 0 else
                 " (goals drawn without that check)"))
    for i, r in enumerate(results):
        if not r.reached:
            print(f"  goal {i}: not reached, final {r.final_pos_err_m * 1e3:.3f} mm / {r.final_ori_err_rad:.4f} rad"
                  + (f" (in the band for the last {r.settled_for_s:.3f} s only)" if r.settled_for_s is not None
                     else ""))
    if args.json:
        Path(args.json).write_text(json.dumps({
            "summary": summary, "seed": args.seed, "hold_s": args.hold, "driver": args.driver, "set": args.set,
            "config_file": args.config, "min_manipulability": min_mani,
            "limit_margin_rad": np.broadcast_to(limit_margin, (model.dof,)).tolist(),
            "wall_s": wall, "machine": platform.node(), "processor": platform.processor(),
            "goals": [{"q": g.q.tolist(), "position": g.position.tolist(), "rotation": g.rotation.tolist(),
                       "manipulability": g.manipulability, "clearance_m": g.clearance_m, **r._asdict()}
                      for g, r in zip(goals, results, strict=True)],
            "config": dataclasses.asdict(cfg)}, indent=1))
    return 0


def entry() -> None:
    """Console entry point ``simppi-bench-goals``."""
    raise SystemExit(main())
