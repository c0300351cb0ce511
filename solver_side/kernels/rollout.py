"""Predicted trajectories and their per-step costs (section III-D), one thread per (sample, step).

``step_terms`` is the cost of one predicted state, shared by every sampling method, so that the methods differ only
in how they predict the joint trajectory:

- single-instance sampling (the paper's Algorithm 2): ``rollout_kernel`` evaluates eq. 16 in place, in registers;
- conventional MPPI (Algorithm 1) and spline sampling: a trajectory kernel writes (theta, dtheta) per step first
  (``integrate_sequence_kernel``, ``spline_trajectory_kernel``), then ``rollout_trajectory_kernel`` costs it.

With mppi.kernels.fusion on, ``rollout_reduce_kernel`` and ``rollout_trajectory_reduce_kernel`` replace the last two and
update.reduce_kernel: one block per sample, whose lanes cost its steps (strided), keep their own per-term sums and
finish the sample's eq. 18 and eq. 24 in one tile reduction (update.finish_sample), so the per-step terms are no
longer read back by another kernel (they are still stored, for diagnostics).
"""

from __future__ import annotations

import warp as wp

from .collision import CollisionParams, collision_time, inline_collision_time, joint_collision_cost
from .costs import (N_TERMS, TERM_CENTERING, TERM_COLLISION, TERM_DAMPING, TERM_GUIDE, TERM_LIMIT_POS,
                   TERM_LIMIT_VEL, TERM_MANIPULABILITY, TERM_SELF_COLLISION, TERM_SELF_DISTANCE, TERM_TRACKING,
                   CostParams, centering_term, damping_cost, damping_deviation, discount_factor, goal_lookahead,
                   guide_weight, limit_position_cost, limit_velocity_cost, manipulability_cost, self_collision_cost,
                   strided_weight, terminal_cost, tracking_cost)
from .dtypes import mat33, scalar, vec3
from .kinematics import HALF, ZERO, Chain, joint_axis, link_position, link_rotation
from .layout import RESULT_E_CUR, goal_moving, goal_position_at, goal_rotation_at, measured_dq, measured_q
from .manipulability import jacobian_sums_add, jacobian_sums_zero, manipulability
from .robots import RobotArrays
from .self_collision import NetParams, collision_logit, rollout_collision_logit, vec8
from .self_distance import self_distance_cost
from .update import UpdateParams, control_partials, finish_sample, vec_terms


@wp.func
def step_terms(chain: Chain, p: CostParams, col: CollisionParams, theta: vec8, dtheta: vec8, goal_pos: vec3,
               goal_rot: mat33, e_cur: scalar, n: int, k: int, stride_w: scalar, logit_margin: scalar) -> vec_terms:
    """gamma^k * (each cost term) of rollout n's predicted state at 0-based step k (slots: shared/cost_terms.py).

    ``stride_w`` = strided_weight(p, k); ``logit_margin`` = the self-collision network's logit minus its threshold
    (read only where stride_w > 0 and the term is on). The obstacle collision term (collision.py), on the same
    stride with the obstacles predicted at this step's time, is summed here joint by joint along the chain
    (cost.collision.parallel off), or read from what the collision stage wrote for (n, k) (on).
    """
    dof = chain.dof
    rot = wp.identity(n=3, dtype=scalar)
    pos = vec3(ZERO, ZERO, ZERO)
    abs_dq = ZERO
    lim_pos = ZERO
    lim_vel = ZERO
    centering = ZERO
    sums = jacobian_sums_zero()
    t_col = inline_collision_time(col, k, stride_w)  # < 0: no collision term computed here at this step
    obstacles = ZERO
    for j in range(dof):
        abs_dq += damping_deviation(dtheta[j], j, p)
        lim_pos += limit_position_cost(theta[j], dtheta[j], chain.lower[j], chain.upper[j], p)
        lim_vel += limit_velocity_cost(dtheta[j], chain.dq_max[j], p)
        if p.centering_on != 0:
            centering += centering_term(theta[j], chain.lower[j], chain.upper[j])
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, theta[j])
        if p.manipulability_on != 0:
            sums = jacobian_sums_add(sums, joint_axis(rot), pos)  # joint j's world axis and origin
        if t_col >= ZERO:
            obstacles += joint_collision_cost(col, j, rot, pos, t_col)  # joint j's frame: its spheres
    pos = pos + rot * chain.tip_pos
    rot = rot * chain.tip_rot
    g = discount_factor(p, k + 1)
    out = vec_terms()
    # eq. 28 (or eq. 43, or eq. 41 + eq. 42's terminal cost at the last step)
    out[TERM_TRACKING] = g * (tracking_cost(pos, rot, goal_pos, goal_rot, p) + terminal_cost(pos, goal_pos, k, p))
    out[TERM_DAMPING] = g * damping_cost(abs_dq, e_cur, p)  # eq. 29
    out[TERM_LIMIT_POS] = g * lim_pos  # eq. 32
    out[TERM_LIMIT_VEL] = g * lim_vel  # eq. 33
    if stride_w > ZERO:  # the two expensive terms may be evaluated on a stride of the dt1 segment
        if p.self_collision_on != 0:
            out[TERM_SELF_COLLISION] = g * stride_w * self_collision_cost(logit_margin, p)  # eq. 34
        if p.manipulability_on != 0:
            out[TERM_MANIPULABILITY] = g * stride_w * manipulability_cost(manipulability(sums, pos), p)  # eq. 35
        if col.selfd.on != 0:  # the robot's self-distance at the predicted rest (not in the paper; self_distance.py)
            out[TERM_SELF_DISTANCE] = g * stride_w * self_distance_cost(chain, col.selfd, theta, dtheta)
    if p.centering_on != 0:
        out[TERM_CENTERING] = g * p.w_cen * centering  # eq. 36-37
    if t_col >= ZERO:
        out[TERM_COLLISION] = g * stride_w * obstacles  # obstacles, on eq. 34's stride (collision.py)
    elif col.parallel != 0:
        if collision_time(col, k, stride_w) >= ZERO:  # the collision stage's sum of this state
            out[TERM_COLLISION] = g * stride_w * col.stage_cost[n, k]
    return out


@wp.func
def store_terms(terms: wp.array3d(dtype=scalar), n: int, k: int, v: vec_terms):
    for i in range(N_TERMS):
        terms[n, k, i] = v[i]


@wp.func
def single_instance_angles(state: wp.array(dtype=scalar), u: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar),
                           dof: int, n: int, t: scalar) -> vec8:
    """Eq. 16's joint angles of rollout n at elapsed time t: theta_0 + t dtheta_0 + t^2/2 a_n, a_n = u*_prev + du_n
    (the cost kernels and the collision stage predict the same state with it)."""
    theta = vec8()
    for j in range(dof):
        theta[j] = measured_q(state, j) + t * measured_dq(state, dof, j) + HALF * t * t * (u[j] + du[n, j])
    return theta


@wp.func
def single_instance_step(chain: Chain, p: CostParams, net: NetParams, col: CollisionParams,
                         state: wp.array(dtype=scalar),
                         u: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar), step_time: wp.array(dtype=scalar),
                         e_cur: scalar, net_shared: wp.array2d(dtype=scalar),
                         net_per_sample: wp.array2d(dtype=scalar), guide: wp.array(dtype=scalar),
                         per_state_net: int, n: int, k: int) -> vec_terms:
    """Single-instance sampling: the terms of rollout n at step k, its state from eq. 16.

    Rollout n holds the constant acceleration a_n = u*_prev + du_n (Algorithm 3-1); its state at elapsed time
    t_k is eq. 16: theta = theta_0 + t_k dtheta_0 + t_k^2/2 a_n, dtheta = dtheta_0 + t_k a_n.

    The self-collision logit comes from rollout_preactivation_kernel's terms, or with ``per_state_net`` from the
    network evaluated on theta (no preactivation kernel: mppi.kernels.fusion, self_collision.py says what each costs).

    With p.w_guide > 0 (mppi.informed.guide_w, not in the paper) the guide term is
    gamma^k w(e_cur) |theta - q_target|^2, q_target = guide: the informed kernel's IK target of this solve, or the
    goal-time q* (mppi.goal_ik.mode, kernels/goal_ik.py); w(e_cur) = costs.guide_weight; 0 for a moving goal unless
    mppi.goal_ik.moving_goal_guide.
    """
    dof = chain.dof
    t = step_time[k]
    theta = single_instance_angles(state, u, du, dof, n, t)  # eq. 16
    dtheta = vec8()
    for j in range(dof):
        dtheta[j] = measured_dq(state, dof, j) + t * (u[j] + du[n, j])
    stride_w = strided_weight(p, k)
    margin = ZERO
    if stride_w > ZERO and p.self_collision_on != 0:
        if per_state_net != 0:
            margin = collision_logit(net, theta, dof) - net.logit_threshold
        else:
            margin = rollout_collision_logit(net, net_shared, net_per_sample, n, t) - net.logit_threshold
    tau = goal_lookahead(p, t)  # a moving goal, taken where it will be at this step (cost.tracking.lookahead_s)
    v = step_terms(chain, p, col, theta, dtheta, goal_position_at(state, dof, tau), goal_rotation_at(state, dof, tau),
                   e_cur, n, k, stride_w, margin)
    if p.w_guide > ZERO and (p.guide_moving != 0 or goal_moving(state, dof) == 0):  # mppi.goal_ik.moving_goal_guide
        dist = ZERO
        for j in range(dof):
            dist += (theta[j] - guide[j]) * (theta[j] - guide[j])
        v[TERM_GUIDE] = discount_factor(p, k + 1) * guide_weight(p, e_cur) * dist
    return v


@wp.func
def trajectory_step(chain: Chain, p: CostParams, net: NetParams, col: CollisionParams,
                    state: wp.array(dtype=scalar),
                    theta_all: wp.array3d(dtype=scalar), dtheta_all: wp.array3d(dtype=scalar),
                    step_time: wp.array(dtype=scalar), e_cur: scalar, n: int, k: int) -> vec_terms:
    """The terms of a predicted trajectory given per step (conventional and spline sampling) at step k."""
    dof = chain.dof
    theta = vec8()
    dtheta = vec8()
    for j in range(dof):
        theta[j] = theta_all[n, k, j]
        dtheta[j] = dtheta_all[n, k, j]
    stride_w = strided_weight(p, k)
    margin = ZERO
    if stride_w > ZERO and p.self_collision_on != 0:
        margin = collision_logit(net, theta, dof) - net.logit_threshold
    tau = goal_lookahead(p, step_time[k])  # a moving goal where it will be at this step
    return step_terms(chain, p, col, theta, dtheta, goal_position_at(state, dof, tau),
                      goal_rotation_at(state, dof, tau), e_cur, n, k, stride_w, margin)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def rollout_kernel(chain: Chain, p: CostParams, net: NetParams, col: CollisionParams, state: wp.array(dtype=scalar),
                   u: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar),
                   step_time: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                   net_shared: wp.array2d(dtype=scalar), net_per_sample: wp.array2d(dtype=scalar),
                   guide: wp.array(dtype=scalar), terms: wp.array3d(dtype=scalar)):
    """Single-instance sampling: terms[n, k, :] of rollout n at step k (single_instance_step), thread (n, k)."""
    n, k = wp.tid()
    store_terms(terms, n, k, single_instance_step(chain, p, net, col, state, u, du, step_time,
                                                  result[chain.dof + RESULT_E_CUR], net_shared, net_per_sample,
                                                  guide, 0, n, k))


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def rollout_trajectory_kernel(chain: Chain, p: CostParams, net: NetParams, col: CollisionParams,
                              state: wp.array(dtype=scalar),
                              theta_all: wp.array3d(dtype=scalar), dtheta_all: wp.array3d(dtype=scalar),
                              step_time: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                              terms: wp.array3d(dtype=scalar)):
    """terms[n, k, :] of a predicted trajectory given per step (conventional and spline sampling)."""
    n, k = wp.tid()
    store_terms(terms, n, k, trajectory_step(chain, p, net, col, state, theta_all, dtheta_all, step_time,
                                             result[chain.dof + RESULT_E_CUR], n, k))


@wp.func
def rollout_reduce_sample(chain: Chain, p: CostParams, net: NetParams, col: CollisionParams,
                          state: wp.array(dtype=scalar),
                          u: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar),
                          step_time: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                          net_shared: wp.array2d(dtype=scalar), net_per_sample: wp.array2d(dtype=scalar),
                          guide: wp.array(dtype=scalar), per_state_net: int, control_cost: wp.array(dtype=scalar),
                          up: UpdateParams, terms: wp.array3d(dtype=scalar), term_totals: wp.array2d(dtype=scalar),
                          costs: wp.array(dtype=scalar), compensated: wp.array(dtype=scalar), n: int, lane: int,
                          width: int):
    """Lane ``lane`` of sample n's block (``width`` lanes) of rollout_reduce_kernel (its docstring): one robot's
    sample (batch.py runs it per robot)."""
    e_cur = result[chain.dof + RESULT_E_CUR]
    mine = vec_terms()
    k = lane
    while k < step_time.shape[0]:
        v = single_instance_step(chain, p, net, col, state, u, du, step_time, e_cur, net_shared, net_per_sample,
                                 guide, per_state_net, n, k)
        store_terms(terms, n, k, v)
        mine = mine + v
        k += width
    finish_sample(mine, control_partials(n, lane, width, u, du, control_cost), n, lane, up, term_totals, costs,
                  compensated)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def rollout_reduce_kernel(chain: Chain, p: CostParams, net: NetParams, col: CollisionParams,
                          state: wp.array(dtype=scalar),
                          u: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar),
                          step_time: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                          net_shared: wp.array2d(dtype=scalar), net_per_sample: wp.array2d(dtype=scalar),
                          guide: wp.array(dtype=scalar), per_state_net: int, control_cost: wp.array(dtype=scalar),
                          up: UpdateParams, terms: wp.array3d(dtype=scalar), term_totals: wp.array2d(dtype=scalar),
                          costs: wp.array(dtype=scalar), compensated: wp.array(dtype=scalar)):
    """Single-instance sampling, block n (``wp.launch_tiled``): lane l costs steps l, l + width, ... of rollout n
    (single_instance_step; eq. 16, eq. 28-37), stores them, sums them per term, and the block finishes S_n
    (eq. 18) and S~_n (eq. 24) (update.finish_sample). One kernel for rollout_kernel + update.reduce_kernel."""
    n, lane = wp.tid()
    rollout_reduce_sample(chain, p, net, col, state, u, du, step_time, result, net_shared, net_per_sample, guide,
                          per_state_net, control_cost, up, terms, term_totals, costs, compensated, n, lane,
                          wp.block_dim())


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def rollout_trajectory_reduce_kernel(chain: Chain, p: CostParams, net: NetParams, col: CollisionParams,
                                     state: wp.array(dtype=scalar),
                                     theta_all: wp.array3d(dtype=scalar), dtheta_all: wp.array3d(dtype=scalar),
                                     step_time: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                                     u: wp.array(dtype=scalar),
                                     du: wp.array2d(dtype=scalar), control_cost: wp.array(dtype=scalar),
                                     up: UpdateParams, terms: wp.array3d(dtype=scalar),
                                     term_totals: wp.array2d(dtype=scalar), costs: wp.array(dtype=scalar),
                                     compensated: wp.array(dtype=scalar)):
    """rollout_reduce_kernel for a trajectory given per step (conventional and spline sampling): one kernel for
    rollout_trajectory_kernel + update.reduce_kernel."""
    n, lane = wp.tid()
    width = wp.block_dim()
    e_cur = result[chain.dof + RESULT_E_CUR]
    mine = vec_terms()
    k = lane
    while k < theta_all.shape[1]:
        v = trajectory_step(chain, p, net, col, state, theta_all, dtheta_all, step_time, e_cur, n, k)
        store_terms(terms, n, k, v)
        mine = mine + v
        k += width
    finish_sample(mine, control_partials(n, lane, width, u, du, control_cost), n, lane, up, term_totals, costs,
                  compensated)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def single_instance_trajectory_kernel(state: wp.array(dtype=scalar), u: wp.array(dtype=scalar),
                                      du: wp.array2d(dtype=scalar), step_time: wp.array(dtype=scalar),
                                      theta_all: wp.array3d(dtype=scalar),
                                      dtheta_all: wp.array3d(dtype=scalar)):
    """Eq. 16 written out per (n, k, j): the state-update stage alone (the benchmark's Table I breakdown; the
    solve itself evaluates eq. 16 inside rollout_kernel)."""
    n, k, j = wp.tid()
    dof = du.shape[1]
    t = step_time[k]
    a = u[j] + du[n, j]
    dq0 = measured_dq(state, dof, j)
    theta_all[n, k, j] = measured_q(state, j) + t * dq0 + HALF * t * t * a
    dtheta_all[n, k, j] = dq0 + t * a


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def integrate_sequence_kernel(state: wp.array(dtype=scalar), u: wp.array(dtype=scalar),
                              du: wp.array2d(dtype=scalar), step_time: wp.array(dtype=scalar),
                              theta_all: wp.array3d(dtype=scalar), dtheta_all: wp.array3d(dtype=scalar)):
    """Conventional MPPI (Algorithm 1): sample n holds its own acceleration a_{n,k} = u_k + du_{n,k} on each step;
    thread (n, j) integrates joint j step by step, exactly for a piecewise-constant acceleration:
    theta_k = theta_{k-1} + dt_k dtheta_{k-1} + dt_k^2/2 a_k, dtheta_k = dtheta_{k-1} + dt_k a_k."""
    n, j = wp.tid()
    dof = theta_all.shape[2]
    theta = measured_q(state, j)
    dtheta = measured_dq(state, dof, j)
    t_prev = ZERO
    for k in range(theta_all.shape[1]):
        dt = step_time[k] - t_prev
        t_prev = step_time[k]
        a = u[k * dof + j] + du[n, k * dof + j]
        theta += dt * dtheta + HALF * dt * dt * a
        dtheta += dt * a
        theta_all[n, k, j] = theta
        dtheta_all[n, k, j] = dtheta


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def spline_trajectory_kernel(state: wp.array(dtype=scalar), u: wp.array(dtype=scalar),
                             du: wp.array2d(dtype=scalar), step_time: wp.array(dtype=scalar),
                             theta_all: wp.array3d(dtype=scalar), dtheta_all: wp.array3d(dtype=scalar)):
    """Spline sampling with two knots (paper refs. [44], [45]): sample n's acceleration is the cubic through its
    knots a0 (t = 0) and a1 (t = t_K) with zero slope at both, a(t) = a0 + (a1 - a0) (3 s^2 - 2 s^3), s = t / t_K,
    integrated in closed form: dtheta = dtheta_0 + a0 t + (a1 - a0) t_K (s^3 - s^4/2),
    theta = theta_0 + dtheta_0 t + a0 t^2/2 + (a1 - a0) t_K^2 (s^4/4 - s^5/10). Thread (n, k, j)."""
    n, k, j = wp.tid()
    dof = theta_all.shape[2]
    t = step_time[k]
    t_k = step_time[step_time.shape[0] - 1]
    s = t / t_k
    s3 = s * s * s
    a0 = u[j] + du[n, j]
    da = u[dof + j] + du[n, dof + j] - a0
    dq0 = measured_dq(state, dof, j)
    dtheta_all[n, k, j] = dq0 + a0 * t + da * t_k * (s3 - HALF * s3 * s)
    theta_all[n, k, j] = (measured_q(state, j) + dq0 * t + HALF * a0 * t * t
                          + da * t_k * t_k * (s3 * s * scalar(0.25) - s3 * s * s * scalar(0.1)))


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def shift_warm_start_kernel(u_star: wp.array(dtype=scalar), u: wp.array(dtype=scalar), dof: int):
    """Algorithm 1's warm start: u_k = u*_{k+1}, u_K = 0 (thread m of the flattened (K, dof) sequence)."""
    m = wp.tid()
    if m + dof < u.shape[0]:
        u[m] = u_star[m + dof]
    else:
        u[m] = ZERO


@wp.func
def robot_cost_params(p: CostParams, a: RobotArrays) -> CostParams:
    """The cost parameters (every robot's the same) with robot a's own dtheta_goal (eq. 29)."""
    mine = p
    mine.damping_ref = a.damping_ref
    return mine


@wp.func
def robot_collision_params(col: CollisionParams, a: RobotArrays) -> CollisionParams:
    """The collision term's parameters (the arm's spheres and the settings: every robot's the same) with robot a's
    own world, step times and collision-stage sums."""
    mine = col
    mine.count = a.world_count
    mine.kind = a.world_kind
    mine.position = a.world_position
    mine.quaternion = a.world_quaternion
    mine.size = a.world_size
    mine.velocity = a.world_velocity
    mine.step_time = a.step_time
    mine.stage_cost = a.stage_cost
    return mine


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def rollout_reduce_batch_kernel(chain: Chain, p: CostParams, net: NetParams, col: CollisionParams,
                                robots: wp.array(dtype=RobotArrays), active: wp.array(dtype=wp.int32),
                                per_state_net: int, control_cost: wp.array(dtype=scalar), up: UpdateParams):
    """rollout_reduce_kernel with a robot index (solver_side/fleet.py): block (r, n) is robot r's sample n, on its
    own arrays, dtheta_goal and world (robot_cost_params, robot_collision_params; inactive: nothing)."""
    r, n, lane = wp.tid()
    if active[r] == 0:
        return
    a = robots[r]
    rollout_reduce_sample(chain, robot_cost_params(p, a), net, robot_collision_params(col, a), a.state, a.u, a.du,
                          a.step_time, a.result, a.net_shared, a.net_per_sample, a.guide, per_state_net, control_cost,
                          up, a.terms, a.term_totals, a.costs, a.compensated, n, lane, wp.block_dim())
