"""The robot's stop bound inside the solve (``mppi.stop_bound``; not in the paper, a choice of simppi).

The robot's joint guard (robot_side/safety.py) bounds each joint's acceleration to a box [lo, hi] computed from the
measured state: the next velocity dq + ddq dt stays within [-min(v(s_lower), v_max), min(v(s_upper), v_max)],
v(s) = a (sqrt(T^2 + 2 s / a) - T), s the distance left to the margin-shrunk limit. A sample whose acceleration
leaves that box is not the motion that will happen: the robot bounds it. So after sampling (and the informed rows),
:func:`stop_bound_kernel` projects the first control step of every sample, a = u + du (Algorithm 3-1's
u*_prev + du_n, the constant acceleration of eq. 16 for single-instance sampling; the first step of Algorithm 1's
sequence; the spline's first knot), onto the same box made stricter (shared/stop_bound.py: more margin, a longer
reaction time, a lower speed cap), and stores du = clamp(a, lo, hi) - u. Every later stage (rollout, costs,
eq. 24's control cost, eq. 25's update) sees the projected samples; eq. 25's u* is their weighted mean, inside the
convex box up to rounding, which the stricter box leaves room for. Thread (n, j).

Its NumPy twin: solver_side.reference.stop_bound_box and project_first_step.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .dtypes import scalar
from .kinematics import ZERO
from .layout import measured_dq, measured_q
from .robots import RobotArrays


@wp.struct
class StopBoundParams:
    upper: wp.array(dtype=scalar)  # the limits less the solver's margin [rad]
    lower: wp.array(dtype=scalar)
    v_max: wp.array(dtype=scalar)  # the speed cap [rad/s]
    decel: wp.array(dtype=scalar)  # a [rad/s^2]
    lag: scalar  # T [s]
    dt: scalar  # the robot's control period [s]
    a_max: scalar  # the box lies within +-a_max [rad/s^2]


def make_stop_bound_params(bound, device) -> StopBoundParams:
    """``bound``: shared.stop_bound.StopBound, or None (off: every array one zero; the planner launches nothing)."""
    p = StopBoundParams()
    arrays = (bound.upper, bound.lower, bound.v_max, bound.decel) if bound is not None else (np.zeros(1),) * 4
    p.upper, p.lower, p.v_max, p.decel = (wp.array(np.asarray(a), dtype=scalar, device=device) for a in arrays)
    p.lag = scalar(bound.lag_s if bound is not None else 0.0)
    p.dt = scalar(bound.dt_s if bound is not None else 1.0)
    p.a_max = scalar(bound.a_max if bound is not None else 0.0)
    return p


@wp.func
def stop_speed(s: scalar, a: scalar, lag: scalar) -> scalar:
    """v(s) = a (sqrt(T^2 + 2 s / a) - T) for s clamped to >= 0: the largest speed that still stops within s."""
    d = wp.max(s, ZERO)
    return a * (wp.sqrt(lag * lag + scalar(2.0) * d / a) - lag)


@wp.func
def stop_box_lo(p: StopBoundParams, j: int, q: scalar, dq: scalar) -> scalar:
    """The box's lower end for joint j at (q, dq): ((-min(v(q - lower), v_max)) - dq) / dt within +-a_max."""
    v_low = -wp.min(stop_speed(q - p.lower[j], p.decel[j], p.lag), p.v_max[j])
    return wp.clamp((v_low - dq) / p.dt, -p.a_max, p.a_max)


@wp.func
def stop_box_hi(p: StopBoundParams, j: int, q: scalar, dq: scalar) -> scalar:
    """The box's upper end for joint j at (q, dq): (min(v(upper - q), v_max) - dq) / dt within +-a_max."""
    v_hi = wp.min(stop_speed(p.upper[j] - q, p.decel[j], p.lag), p.v_max[j])
    return wp.clamp((v_hi - dq) / p.dt, -p.a_max, p.a_max)


@wp.func
def project_sample(p: StopBoundParams, state: wp.array(dtype=scalar), u: wp.array(dtype=scalar),
                   du: wp.array2d(dtype=scalar), n: int, j: int):
    """Sample n, joint j: its first acceleration u_j + du_nj projected onto [lo_j, hi_j] at the measured state
    (the upper end wins where the two cross, as the robot's guard), stored back as an offset from u_j."""
    dof = p.upper.shape[0]
    q = measured_q(state, j)
    dq = measured_dq(state, dof, j)
    a = u[j] + du[n, j]
    projected = wp.min(wp.max(a, stop_box_lo(p, j, q, dq)), stop_box_hi(p, j, q, dq))
    if projected != a:
        du[n, j] = projected - u[j]


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def stop_bound_kernel(p: StopBoundParams, state: wp.array(dtype=scalar), u: wp.array(dtype=scalar),
                      du: wp.array2d(dtype=scalar)):
    """Thread (n, j) of one solve: :func:`project_sample`."""
    n, j = wp.tid()
    project_sample(p, state, u, du, n, j)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def stop_bound_batch_kernel(p: StopBoundParams, robots: wp.array(dtype=RobotArrays), active: wp.array(dtype=wp.int32)):
    """stop_bound_kernel with a robot index (solver_side/fleet.py): thread (r, n, j) projects robot r's sample n on
    its own state and warm start (every robot is the same arm: one box's parameters); an inactive robot is left as
    it is."""
    r, n, j = wp.tid()
    if active[r] == 0:
        return
    a = robots[r]
    project_sample(p, a.state, a.u, a.du, n, j)
