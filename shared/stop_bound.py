"""The joint guard's stop bound, for both sides: what the robot's envelope enforces, and the stricter copy of it the
solver plans within (``mppi.stop_bound``).

The robot's joint guard (robot_side/safety.py, "The torque state") keeps every joint's next velocity inside
[-min(v(s_lower), v_max), min(v(s_upper), v_max)], v(s) = a (sqrt(T^2 + 2 s / a) - T) the largest speed that still
stops within the distance s left to the margin-shrunk limit, decelerating at a after a reaction time T. The
parameters of that bound come from the arm's model and the ``safety`` section alone (:func:`guard_parameters`), so
the solver, which has both, computes the same numbers the robot does.

The solver's copy (:func:`solver_bound`; not in the paper, a choice of simppi) is the same bound made stricter, so
that a command inside the solver's box is inside the robot's even though the robot evaluates its box a tick or two
later and with the torque it holds (which the solver does not see):

- the position margin grows by ``mppi.stop_bound_margin_rad``;
- the reaction time grows by ``mppi.stop_bound_lag_s``: the robot adds t_r, the time to unwind the torque it holds
  (a few ms on an honest run), to its T;
- the speed cap drops by ddq_max x stop_bound_lag_s / 2: the speed a joint still gains while that torque unwinds
  (the robot's a_m t_r / 2 at the largest acceleration a_m = ddq_max).

The solver evaluates it without held torque and without measured acceleration (t_r = 0, a_m = 0), at the measured
state of each solve, and projects the first-step acceleration of every sample onto it (solver_side/kernels/
stop_bound.py, its NumPy twin solver_side.reference.stop_bound_box).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


def torque_capability(model, samples: int = 512, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(deceleration each joint can hold while every joint brakes at once [rad/s^2], max_q |M_ij(q)| summed over j
    as an (n, n) matrix of per-row maxima): over ``samples`` seeded uniform configurations inside the limits, the
    smallest (tau_max_i - |g_i(q)|) / sum_j |M_ij(q)|, and for each row i the largest |M_ij(q)| of every column j.
    The envelope plans its stops with these (robot_side/safety.py, "The torque state"). The FR3's joint 2 holds
    about 4.9 rad/s^2 at its worst (outstretched against gravity); the UR5's weakest joint about 15."""
    import pinocchio as pin

    pm = model.pinocchio_model()
    data = pm.createData()
    lim = model.limits
    rng = np.random.default_rng(seed)
    capability = np.full(model.dof, np.inf)
    rows = np.zeros((model.dof, model.dof))
    for _ in range(samples):
        q = rng.uniform(lim.lower_rad, lim.upper_rad)
        m = np.abs(np.asarray(pin.crba(pm, data, q)))
        m = np.maximum(np.triu(m), np.triu(m, 1).T)  # crba fills the upper triangle
        gravity = np.abs(np.asarray(pin.computeGeneralizedGravity(pm, data, q)))
        capability = np.minimum(capability, (lim.tau_max_nm - gravity) / m.sum(axis=1))
        rows = np.maximum(rows, m)
    return np.maximum(capability, 0.0), rows


class GuardParameters(NamedTuple):
    """The robot's joint guard for one arm and ``safety`` section (robot_side/safety.py, "The torque state")."""

    decel: np.ndarray  # a per joint: min(guard_decel, 0.9 x torque_capability) [rad/s^2]
    build_lag_s: float  # t_b: the longest time the torque-rate limit needs to build the braking torque [s]
    lag_s: float  # T without the held torque's t_r: max(guard_lag_s, t_b / 2) [s]


def guard_parameters(model, safety, dt_s: float) -> GuardParameters:
    """The decelerations and the reaction time the robot's guard plans with (``safety``: shared.config's
    SafetyConfig; ``dt_s`` the control period). A deceleration <= 0 (a joint that cannot hold against gravity) is
    the caller's to refuse."""
    capability, inertia_rows = torque_capability(model)
    decel = np.ascontiguousarray(np.minimum(safety.guard_decel, 0.9 * capability), dtype=np.float64)
    build_ticks = float(np.max(inertia_rows @ decel)) / float(safety.torque_rate_nm)  # the braking torque from 0
    build_lag_s = build_ticks * float(dt_s)
    return GuardParameters(decel, build_lag_s, max(float(safety.guard_lag_s), 0.5 * build_lag_s))


class StopBound(NamedTuple):
    """The box the solver keeps each sample's first acceleration in (per joint arrays, float64)."""

    upper: np.ndarray  # the limit less the robot's guard margin and mppi.stop_bound_margin_rad [rad]
    lower: np.ndarray
    v_max: np.ndarray  # the robot's speed cap less ddq_max x stop_bound_lag_s / 2 [rad/s]
    decel: np.ndarray  # the robot's a [rad/s^2]
    lag_s: float  # the robot's T (without t_r) plus mppi.stop_bound_lag_s [s]
    dt_s: float  # the robot's control period: the box bounds dq + ddq dt [s]
    a_max: float  # min(mppi.ddq_max, safety.ddq_max): the box lies within +-a_max [rad/s^2]


def solver_bound(model, safety, mppi, period_s: float) -> StopBound:
    """The solver's stop bound for ``model``, the configuration's ``safety`` and ``mppi`` sections and the robot's
    control period ``period_s``."""
    s, m = safety, mppi
    lim = model.limits
    guard = guard_parameters(model, s, period_s)
    a_max = min(float(m.ddq_max), float(s.ddq_max))
    margin = s.guard_margin_rad + m.stop_bound_margin_rad
    v_max = np.maximum(s.dq_fraction * lim.dq_max_rad_s - 0.5 * a_max * m.stop_bound_lag_s, 0.0)
    return StopBound(upper=np.asarray(lim.upper_rad - margin, dtype=np.float64),
                     lower=np.asarray(lim.lower_rad + margin, dtype=np.float64),
                     v_max=np.asarray(v_max, dtype=np.float64), decel=guard.decel,
                     lag_s=guard.lag_s + float(m.stop_bound_lag_s), dt_s=float(period_s), a_max=a_max)
