"""Predicted trajectories (eq. 16) and their per-step costs (section III-D), one thread per (sample, step)."""

from __future__ import annotations

import warp as wp

from solver_side.kernels.costs import (TERM_DAMPING, TERM_LIMIT_POS, TERM_LIMIT_VEL, TERM_TRACKING, CostParams,
                                       damping_cost, discount_factor, limit_position_cost, limit_velocity_cost,
                                       orientation_error_entrywise, position_error_l1, tracking_cost)
from solver_side.kernels.kinematics import HALF, ZERO, Chain, link_position, link_rotation
from solver_side.kernels.layout import (RESULT_E_CUR, goal_position, goal_rotation, measured_dq, measured_q)


@wp.kernel
def rollout_kernel(chain: Chain, p: CostParams, state: wp.array(dtype=wp.float64),
                   u: wp.array(dtype=wp.float64), du: wp.array2d(dtype=wp.float64),
                   step_time: wp.array(dtype=wp.float64), result: wp.array(dtype=wp.float64),
                   terms: wp.array3d(dtype=wp.float64)):
    """terms[n, k, :] = gamma^k * (each cost term at step k of rollout n).

    Rollout n holds the constant acceleration a_n = u*_prev + du_n (Algorithm 3-1); its state at elapsed time
    t_k is eq. 16: theta = theta_0 + t_k dtheta_0 + t_k^2/2 a_n, dtheta = dtheta_0 + t_k a_n.
    """
    n, k = wp.tid()
    dof = chain.dof
    t = step_time[k]
    e_cur = result[dof + RESULT_E_CUR]
    rot = wp.identity(n=3, dtype=wp.float64)
    pos = wp.vec3d(ZERO, ZERO, ZERO)
    abs_dq = ZERO
    lim_pos = ZERO
    lim_vel = ZERO
    for j in range(dof):
        a = u[j] + du[n, j]
        dq0 = measured_dq(state, dof, j)
        theta = measured_q(state, j) + t * dq0 + HALF * t * t * a
        dtheta = dq0 + t * a
        abs_dq += wp.abs(dtheta)
        lim_pos += limit_position_cost(theta, dtheta, chain.lower[j], chain.upper[j], p)
        lim_vel += limit_velocity_cost(dtheta, chain.dq_max[j], p)
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, theta)
    pos = pos + rot * chain.tip_pos
    rot = rot * chain.tip_rot
    e_pos = position_error_l1(pos, goal_position(state, dof))
    e_ori = orientation_error_entrywise(rot, goal_rotation(state, dof))
    g = discount_factor(p, k + 1)
    terms[n, k, TERM_TRACKING] = g * tracking_cost(e_pos, e_ori, p)  # eq. 28
    terms[n, k, TERM_DAMPING] = g * damping_cost(abs_dq, e_cur, p)  # eq. 29
    terms[n, k, TERM_LIMIT_POS] = g * lim_pos  # eq. 32
    terms[n, k, TERM_LIMIT_VEL] = g * lim_vel  # eq. 33
