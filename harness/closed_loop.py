"""The closed loop in one process: the robot loop's own tick (robot_side.loop.RobotLoop) over an in-process link.

Experiments (scripts/reproduce.py), sweeps (scripts/sweep_closed_loop.py) and the scenarios (harness.scenarios) run
here: RobotLoop in lockstep, with everything the robot runs on every tick (control law eq. 39-40, the safety
envelope: acceleration clamp, joint position/velocity guard, torque-rate limit and clamp; the watchdog), a MuJoCo
plant, and a planner behind :class:`harness.inprocess_link.InProcessLink` (no sockets, no second process). The
lockstep socket loopback (harness.loopback) runs the same tick over ZeroMQ, with the solver in its own process.

The goal is either a :class:`shared.goals.GoalSchedule` or a function of time (a reference trajectory, Fig. 10):
that is streamed into the loop as live "track" points are (robot_side.goal_server), one per tick, before the
tick's state goes out.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import numpy as np
import pinocchio as pin

from harness.inprocess_link import InProcessLink
from robot_side.loop import RobotLoop
from robot_side.plants.mujoco_plant import MujocoPlant
from shared.config import Config
from shared.geometry import quat_wxyz_from_rotation
from shared.goals import Goal, GoalSchedule
from shared.world import W_MAX, World
from solver_side.planner import Planner

GoalFn = Callable[[float], tuple[np.ndarray, np.ndarray]]  # t [s] -> (goal position [m], goal rotation matrix)


def reference_velocity(goal_at: GoalFn, t_s: float, h: float = 1e-4) -> np.ndarray:
    """The velocity (6: linear [m/s], angular [rad/s], base frame) of ``goal_at`` at ``t_s``: its own
    ``velocity(t)`` if it has one, else central differences over +-h (one-sided at t < h)."""
    own = getattr(goal_at, "velocity", None)
    if own is not None:
        return np.asarray(own(t_s), dtype=np.float64)
    t0, t1 = max(0.0, t_s - h), t_s + h
    (p0, r0), (p1, r1) = goal_at(t0), goal_at(t1)
    rel = np.asarray(r1) @ np.asarray(r0).T  # base-frame rotation over [t0, t1]
    return np.concatenate([(np.asarray(p1) - np.asarray(p0)), pin.log3(rel)]) / (t1 - t0)


class StreamedReference:
    """A goal that moves every tick, fed to RobotLoop through its live-goal hook (the ``goal_server`` argument:
    ``poll``, ``on_change``, ``live_index``, ``summary``), as a stream of "track" points would move it. The
    schedule holds one goal (id 0), moved in place to ``goal_at(t)`` at every tick, with the reference's velocity
    (:func:`reference_velocity`; the state's goal_vel) unless ``send_velocity`` is False (then at rest, each tick
    a new static goal); :attr:`positions` keeps each tick's goal position."""

    def __init__(self, goal_at: GoalFn, send_velocity: bool = True) -> None:
        self.goal_at = goal_at
        self.send_velocity = send_velocity
        pos, rot = goal_at(0.0)
        quat = tuple(quat_wxyz_from_rotation(rot))
        self.schedule = GoalSchedule([Goal(0.0, tuple(np.asarray(pos, dtype=float)), quat)])
        self.on_change = lambda index: None  # RobotLoop sets it
        self.live_index = 0
        self.positions: list[np.ndarray] = []

    def poll(self, tick: int, t_s: float, current: int, pose) -> int:
        pos, rot = self.goal_at(t_s)
        pos = np.asarray(pos, dtype=np.float64)
        vel = reference_velocity(self.goal_at, t_s) if self.send_velocity else None
        self.schedule.move(0, Goal(t_s, tuple(pos), tuple(quat_wxyz_from_rotation(rot))), vel)
        self.on_change(0)
        if tick >= len(self.positions):
            self.positions.append(pos.copy())
        return 0

    def summary(self) -> dict:
        return {"streamed_reference": True, "ticks": len(self.positions), "velocity": self.send_velocity}


class InProcessRun(NamedTuple):
    """A finished in-process run: the loop (its ``trace`` and ``summary()``), the link (its ``solves``) and the
    per-tick goal positions."""

    loop: RobotLoop
    link: InProcessLink
    summary: dict
    goal_pos: np.ndarray  # (ticks, 3)


def with_start_q(cfg: Config, start_q) -> Config:
    """``cfg`` starting at ``start_q`` instead (None: unchanged)."""
    if start_q is None:
        return cfg
    return dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, start_q=tuple(float(v) for v in start_q)))


def run_in_process(cfg: Config, model, goals: GoalSchedule | GoalFn, duration_s: float, device: str = "cpu",
                   planner: Planner | None = None, trace: bool = True,
                   on_tick: Callable[[int], None] | None = None, send_velocity: bool = True,
                   world: World | None = None, plant=None) -> InProcessRun:
    """Run RobotLoop in lockstep for ``duration_s`` of simulated time from ``cfg.robot.start_q`` over an in-process
    link; ``model`` is a FR3 or a PlanarArm; ``on_tick(seq)`` after every solve; a reference (a function of
    time) streams with its velocity unless ``send_velocity`` is False (StreamedReference). ``world``: the obstacles
    (shared.world.World; the robot owns their time, as simppi-robot --scene does); given, the MuJoCo plant gets its
    W_MAX mocap slots, so arm-obstacle contacts are physical and counted (``obstacle_contact_ticks``). ``plant``:
    what moves (default: the MuJoCo plant of ``model`` with cfg.plant; harness.ideal_plant.IdealPlant for the
    law's own model)."""
    cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, mode="lockstep"))
    planner = planner or Planner(cfg, model.kinematic_chain(), device)
    link = InProcessLink(cfg, planner, on_solve=on_tick)
    if plant is None:
        plant = MujocoPlant(model, cfg.plant, cfg.robot.period_s, obstacle_slots=W_MAX if world is not None else 0)
    stream = None
    if isinstance(goals, GoalSchedule):
        schedule = goals
    else:
        stream = StreamedReference(goals, send_velocity)
        schedule = stream.schedule
    loop = RobotLoop(cfg, model, plant, link, schedule, trace=trace, goal_server=stream, world=world)
    try:
        summary = loop.run(duration_s)
    finally:
        link.close()
    summary["solver"] = link.summary()
    ticks = loop.counters.ticks
    if stream is not None:
        goal_pos = np.array(stream.positions[:ticks]).reshape(-1, 3)
        if len(goal_pos) < ticks:  # exit-brake ticks after the stream stopped: the last goal
            goal_pos = np.vstack([goal_pos, np.repeat(goal_pos[-1:], ticks - len(goal_pos), axis=0)])
    elif trace:  # the goal in force at each tick, from the loop's per-tick record
        goal_pos = loop.trace["goal_pos"]
    else:
        goal_pos = np.zeros((0, 3))
    return InProcessRun(loop, link, summary, goal_pos)


class Trace(NamedTuple):
    """Per-tick record of a closed-loop run (tick k: the state read at t_s[k] and the command used for it), from
    the RobotLoop's trace and the link's solves."""

    t_s: np.ndarray  # (T,)
    q: np.ndarray  # (T, dof) [rad]
    dq: np.ndarray  # (T, dof) [rad/s]
    ddq: np.ndarray  # (T, dof) the command in use (u*) [rad/s^2]
    tau: np.ndarray  # (T, dof) the torque applied, after the safety envelope [Nm]
    pos: np.ndarray  # (T, 3) controlled frame [m] (Pinocchio)
    goal_pos: np.ndarray  # (T, 3)
    pos_err: np.ndarray  # (T,) |p - p_goal| [m]
    ori_err: np.ndarray  # (T,) angle of R_goal^T R [rad]
    e_cur: np.ndarray  # (T,) eq. 26 on the measured state, as the solver computed it (NaN: no solve that tick)
    dt2_s: np.ndarray  # (T,) eq. 27
    solve_us: np.ndarray  # (T,) wall time of each solve [us]
    contacts: np.ndarray  # (T,) MuJoCo contacts after the tick (links that should not touch)
    manipulability: np.ndarray  # (T,) sqrt(det(J J^T)) (eq. 35's measure)
    finite: np.ndarray  # (T,) bool: some sample had a finite cost
    braking: np.ndarray  # (T,) bool: the loop braked (watchdog) on this tick
    ess: np.ndarray  # (T,) effective sample size of eq. 25's weights of the command in use (NaN: none yet)
    summary: dict  # RobotLoop's summary, with "solver" (the link's)


def trace_of(run: InProcessRun) -> Trace:
    """The :class:`Trace` of an in-process run (made with ``trace=True``)."""
    tr, ticks = run.loop.trace, run.loop.counters.ticks
    per_tick = {name: np.full(ticks, np.nan) for name in ("e_cur", "solve_us")}
    finite = np.zeros(ticks, dtype=bool)
    for s in run.link.solves:
        if s.seq < ticks:
            per_tick["e_cur"][s.seq], per_tick["solve_us"][s.seq] = s.result.e_cur, s.solve_us
            finite[s.seq] = s.result.finite
    return Trace(t_s=tr["t_s"], q=tr["q"], dq=tr["dq"], ddq=tr["ddq_ref"], tau=tr["tau"], pos=tr["pos"],
                 goal_pos=run.goal_pos, pos_err=tr["pos_err"], ori_err=tr["ori_err"], dt2_s=tr["dt2_s"],
                 contacts=tr["contacts"], manipulability=tr["manipulability"], finite=finite,
                 braking=tr["braking"].astype(bool), ess=tr["ess"], summary=run.summary, **per_tick)


def run_closed_loop(cfg: Config, model, goal_at: GoalSchedule | GoalFn, duration_s: float, start_q=None,
                    device: str = "cpu", planner: Planner | None = None,
                    on_tick: Callable[[int], None] | None = None, send_velocity: bool = True,
                    plant=None) -> Trace:
    """Run ``duration_s`` of simulated time from rest at ``start_q`` (default ``cfg.robot.start_q``) through the
    robot loop's tick; ``goal_at`` is a schedule or a function of time; ``on_tick(k)`` after every solve;
    ``plant`` as run_in_process's."""
    run = run_in_process(with_start_q(cfg, start_q), model, goal_at, duration_s, device, planner, True, on_tick,
                         send_velocity=send_velocity, plant=plant)
    return trace_of(run)


def first_time_below_for_good(t_s: np.ndarray, value: np.ndarray, threshold: float) -> float | None:
    """The time from which ``value`` stays below ``threshold`` until the end (None if it never settles)."""
    above = np.nonzero(np.asarray(value) >= threshold)[0]
    if len(above) == 0:
        return float(t_s[0])
    last = above[-1]
    return None if last + 1 >= len(t_s) else float(t_s[last + 1])


def null_space_speed(model, tr: Trace, during: np.ndarray, every: int = 10) -> float:
    """Mean |(I - J^+ J) dq| over the ticks ``during`` (every ``every``-th): the joint speed that moves no part of
    the flange's 6-D pose (J the flange's world-aligned Jacobian, Pinocchio), the redundant arm's self-motion."""
    from robot_side.tracking import FrameKinematics

    fk = FrameKinematics(model)
    speeds = []
    for k in np.flatnonzero(during)[::every]:
        jac = fk.jacobian(tr.q[k])
        dq = tr.dq[k]
        speeds.append(np.linalg.norm(dq - np.linalg.pinv(jac) @ (jac @ dq)))
    return float(np.mean(speeds)) if speeds else float("nan")
