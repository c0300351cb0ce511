"""The closed loop in one process, without sockets: Planner + ControlLaw + MujocoPlant, one solve per tick.

It is the loopback simulation's lockstep mode minus the transport (every tick's command is that tick's solve), for
experiments that need many runs (scripts/reproduce.py, scripts/sweep_closed_loop.py's pattern). The goal may move
every tick (a reference trajectory). Every tick is recorded.
"""

from __future__ import annotations

import time
from typing import Callable, NamedTuple

import numpy as np

from robot_side.control_law import ControlLaw
from robot_side.plants.mujoco_plant import MujocoPlant
from robot_side.tracking import FrameKinematics, pose_errors
from shared.config import Config
from solver_side.planner import Planner

GoalFn = Callable[[float], tuple[np.ndarray, np.ndarray]]  # t [s] -> (goal position [m], goal rotation matrix)


class Trace(NamedTuple):
    """Per-tick record of a closed-loop run (tick k: the state read at t_s[k] and the command computed for it)."""

    t_s: np.ndarray  # (T,)
    q: np.ndarray  # (T, dof) [rad]
    dq: np.ndarray  # (T, dof) [rad/s]
    ddq: np.ndarray  # (T, dof) u* [rad/s^2]
    pos: np.ndarray  # (T, 3) controlled frame [m] (Pinocchio)
    goal_pos: np.ndarray  # (T, 3)
    pos_err: np.ndarray  # (T,) |p - p_goal| [m]
    ori_err: np.ndarray  # (T,) angle of R_goal^T R [rad]
    e_cur: np.ndarray  # (T,) eq. 26 on the measured state, as the solver computed it
    dt2_s: np.ndarray  # (T,) eq. 27
    solve_us: np.ndarray  # (T,) wall time of each solve [us]
    contacts: np.ndarray  # (T,) MuJoCo contacts after the tick (links that should not touch)
    manipulability: np.ndarray  # (T,) sqrt(det(J J^T)) (eq. 35's measure)
    finite: np.ndarray  # (T,) bool: some sample had a finite cost
    ess: np.ndarray  # (T,) effective sample size (sum w)^2 / sum w^2 of eq. 25's weights


def run_closed_loop(cfg: Config, model, goal_at: GoalFn, duration_s: float, start_q=None,
                    device: str = "cpu", planner: Planner | None = None,
                    on_tick: Callable[[int], None] | None = None) -> Trace:
    """Run ``duration_s`` of simulated time from rest at ``start_q`` (default ``cfg.robot.start_q``).

    ``model`` is a RobotModel or a PlanarArm; ``on_tick(k)`` is called after every tick (progress bars).
    """
    period = cfg.robot.period_s
    planner = planner or Planner(cfg, model.kinematic_chain(), device)
    planner.reset()
    plant = MujocoPlant(model, cfg.plant, period)
    law = ControlLaw(model, cfg.law, cfg.brake, period)
    kin = FrameKinematics(model)
    tau_max = model.limits.tau_max_nm
    plant.reset(np.asarray(cfg.robot.start_q if start_q is None else start_q, dtype=np.float64))
    q, dq, _ = plant.read()
    law.reset(q, dq)
    n, dof = int(round(duration_s / period)), model.dof
    rec = {name: np.zeros((n, dof)) for name in ("q", "dq", "ddq")}
    rec.update({name: np.zeros((n, 3)) for name in ("pos", "goal_pos")})
    rec.update({name: np.zeros(n) for name in ("pos_err", "ori_err", "e_cur", "dt2_s", "solve_us", "contacts",
                                               "manipulability", "ess")})
    finite = np.zeros(n, dtype=bool)
    for k in range(n):
        t = k * period
        q, dq, _ = plant.read()
        goal_pos, goal_rot = goal_at(t)
        t0 = time.perf_counter_ns()
        result = planner.solve(q, dq, goal_pos, goal_rot)
        rec["solve_us"][k] = (time.perf_counter_ns() - t0) / 1e3
        plant.apply(np.clip(law.torque(q, dq, result.ddq), -tau_max, tau_max))
        rot, pos, mani = kin.pose_and_manipulability(q)
        rec["pos_err"][k], rec["ori_err"][k] = pose_errors(rot, pos, goal_rot, np.asarray(goal_pos))
        rec["q"][k], rec["dq"][k], rec["ddq"][k], rec["pos"][k], rec["goal_pos"][k] = q, dq, result.ddq, pos, goal_pos
        rec["e_cur"][k], rec["dt2_s"][k], rec["manipulability"][k] = result.e_cur, result.dt2_s, mani
        rec["contacts"][k] = plant.contact_count()
        rec["ess"][k] = result.ess
        finite[k] = result.finite
        if on_tick is not None:
            on_tick(k)
    return Trace(t_s=np.arange(n) * period, finite=finite, **rec)


def first_time_below_for_good(t_s: np.ndarray, value: np.ndarray, threshold: float) -> float | None:
    """The time from which ``value`` stays below ``threshold`` until the end (None if it never settles)."""
    above = np.nonzero(np.asarray(value) >= threshold)[0]
    if len(above) == 0:
        return float(t_s[0])
    last = above[-1]
    return None if last + 1 >= len(t_s) else float(t_s[last + 1])
