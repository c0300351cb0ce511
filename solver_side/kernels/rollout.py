"""Predicted trajectories (eq. 16) and their per-step costs (section III-D), one thread per (sample, step)."""

from __future__ import annotations

import warp as wp

from solver_side.kernels.costs import (TERM_CENTERING, TERM_DAMPING, TERM_LIMIT_POS, TERM_LIMIT_VEL,
                                       TERM_MANIPULABILITY, TERM_SELF_COLLISION, TERM_TRACKING, CostParams,
                                       centering_term, damping_cost, discount_factor, limit_position_cost,
                                       limit_velocity_cost, manipulability_cost, orientation_error_entrywise,
                                       position_error_l1, self_collision_cost, strided_weight, tracking_cost)
from solver_side.kernels.kinematics import HALF, ZERO, Chain, joint_axis, link_position, link_rotation
from solver_side.kernels.layout import RESULT_E_CUR, goal_position, goal_rotation, measured_dq, measured_q
from solver_side.kernels.manipulability import jacobian_sums_add, jacobian_sums_zero, manipulability
from solver_side.kernels.self_collision import NetParams, rollout_collision_logit


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def rollout_kernel(chain: Chain, p: CostParams, net: NetParams, state: wp.array(dtype=wp.float64),
                   u: wp.array(dtype=wp.float64), du: wp.array2d(dtype=wp.float64),
                   step_time: wp.array(dtype=wp.float64), result: wp.array(dtype=wp.float64),
                   net_shared: wp.array2d(dtype=wp.float64), net_per_sample: wp.array2d(dtype=wp.float64),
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
    centering = ZERO
    sums = jacobian_sums_zero()
    for j in range(dof):
        a = u[j] + du[n, j]
        dq0 = measured_dq(state, dof, j)
        theta = measured_q(state, j) + t * dq0 + HALF * t * t * a
        dtheta = dq0 + t * a
        abs_dq += wp.abs(dtheta)
        lim_pos += limit_position_cost(theta, dtheta, chain.lower[j], chain.upper[j], p)
        lim_vel += limit_velocity_cost(dtheta, chain.dq_max[j], p)
        if p.centering_on != 0:
            centering += centering_term(theta, chain.lower[j], chain.upper[j])
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, theta)
        if p.manipulability_on != 0:
            sums = jacobian_sums_add(sums, joint_axis(rot), pos)  # joint j's world axis and origin
    pos = pos + rot * chain.tip_pos
    rot = rot * chain.tip_rot
    e_pos = position_error_l1(pos, goal_position(state, dof))
    e_ori = orientation_error_entrywise(rot, goal_rotation(state, dof))
    g = discount_factor(p, k + 1)
    terms[n, k, TERM_TRACKING] = g * tracking_cost(e_pos, e_ori, p)  # eq. 28
    terms[n, k, TERM_DAMPING] = g * damping_cost(abs_dq, e_cur, p)  # eq. 29
    terms[n, k, TERM_LIMIT_POS] = g * lim_pos  # eq. 32
    terms[n, k, TERM_LIMIT_VEL] = g * lim_vel  # eq. 33
    stride_w = strided_weight(p, k)  # the two expensive terms are evaluated on a stride of the dt1 segment
    self_coll = ZERO
    mani = ZERO
    if stride_w > ZERO:
        if p.self_collision_on != 0:
            logit = rollout_collision_logit(net, net_shared, net_per_sample, n, t)
            self_coll = stride_w * self_collision_cost(logit - net.logit_threshold, p)
        if p.manipulability_on != 0:
            mani = stride_w * manipulability_cost(manipulability(sums, pos), p)
    terms[n, k, TERM_SELF_COLLISION] = g * self_coll  # eq. 34
    terms[n, k, TERM_MANIPULABILITY] = g * mani  # eq. 35
    cen = ZERO
    if p.centering_on != 0:
        cen = p.w_cen * centering
    terms[n, k, TERM_CENTERING] = g * cen  # eq. 36-37
