"""The goal-time joint target q* (mppi.goal_ik.mode; a choice of simppi, not in the paper): solved once per goal.

When the goal changes, a multi-start damped least-squares IK runs for it, one thread per restart
(``goal_ik_kernel``): restart 0 starts from the measured q, the others from fixed configurations drawn uniformly
inside the limits less the margin (the planner draws them once, from ``mppi.goal_ik.seed``, so a lockstep run stays
deterministic). Each iteration is the damped least-squares step of kernels/informed.py,
q += J^T (J J^T + mu^2 I)^-1 e_6d (e_6d = goal position - position, and the rotation vector of R_goal R^T), its
largest joint entry scaled down to ``max_step``, then projected into the limits less ``limit_margin``.

Each restart then scores itself, and ``goal_ik_select_kernel`` (one thread) picks q*: among the restarts whose
final task error is within the tolerances (position [m] and rotation angle [rad]) and which the self-collision
network (eq. 34's) calls free, the lowest score

    sum_j ((q_j - q0_j) / dq_max_j)^2                 joint-space distance from the measured q0, in s^2 at dq_max
    + w_margin * sum_j max(0, 1 - margin_j / margin_ref)^2    margin_j: distance to the nearer limit
    + w_mani * max(0, 1 - m / m_ref)                   m: manipulability sqrt(det(J J^T)) at q (eq. 35's)
    + w_path * (network-colliding points of P on the straight joint line q0 -> q) / P

The path term prefers a q* that the rollouts can reach along a straight joint line without crossing what eq. 34
penalises. Where no restart converged, q* is the restart with the smallest task error (position + angle), flagged
as not converged. The planner keeps q* fixed until the goal changes; the informed samples land on it and the guide
term (kernels/rollout.py) pulls toward it.
"""

from __future__ import annotations

import warp as wp

from shared.config import Config
from .dtypes import scalar, vec3
from .informed import dls_step, rotation_vector
from .kinematics import ONE, ZERO, Chain, joint_axis, link_position, link_rotation
from .layout import goal_position, goal_rotation, measured_q
from .manipulability import jacobian_sums_add, jacobian_sums_zero, manipulability
from .self_collision import NetParams, collision_logit, vec8


# layout of the info array the select kernel writes
INFO_BEST = wp.constant(0)  # index of the chosen restart
INFO_CONVERGED = wp.constant(1)  # 1 when it converged, 0 when it is the smallest-error fallback
INFO_POS_ERR = wp.constant(2)  # its final position error [m]
INFO_ROT_ERR = wp.constant(3)  # its final rotation angle error [rad]
INFO_SCORE = wp.constant(4)  # its score (0 for the fallback)
INFO_PATH_HITS = wp.constant(5)  # network-colliding points on its straight joint line from q0
INFO_CANDIDATES = wp.constant(6)  # restarts that converged and are free by the network
INFO_SIZE = 7


@wp.struct
class GoalIkParams:
    damping: scalar  # mu of the damped least squares [-]
    iterations: int
    max_step: scalar  # largest joint entry of one step [rad]
    limit_margin: scalar  # iterates are kept this far inside the joint limits [rad]
    tol_pos: scalar  # converged: position error below this [m] ...
    tol_rot: scalar  # ... and rotation angle below this [rad]
    w_margin: scalar
    margin_ref: scalar  # [rad]
    w_mani: scalar
    mani_ref: scalar
    w_path: scalar
    path_points: int  # P
    use_net: int  # 1: the network checks q and the path (cost.self_collision.enabled)


def make_goal_ik_params(cfg: Config) -> GoalIkParams:
    m = cfg.mppi
    p = GoalIkParams()
    p.damping = m.goal_ik.damping
    p.iterations = m.goal_ik.iterations
    p.max_step = m.goal_ik.max_step_rad
    p.limit_margin = m.goal_ik.limit_margin_rad
    p.tol_pos = m.goal_ik.tol_m
    p.tol_rot = m.goal_ik.tol_rad
    p.w_margin = m.goal_ik.w_margin
    p.margin_ref = m.goal_ik.margin_ref_rad
    p.w_mani = m.goal_ik.w_mani
    p.mani_ref = m.goal_ik.mani_ref
    p.w_path = m.goal_ik.w_path
    p.path_points = m.goal_ik.path_points
    p.use_net = int(cfg.cost.self_collision.enabled)
    return p


@wp.func
def clamp_into_limits(chain: Chain, j: int, v: scalar, margin: scalar) -> scalar:
    lo = chain.lower[j] + margin
    hi = chain.upper[j] - margin
    if lo < hi:
        return wp.clamp(v, lo, hi)
    return v


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def goal_ik_kernel(chain: Chain, p: GoalIkParams, net: NetParams, state: wp.array(dtype=scalar),
                   seeds: wp.array2d(dtype=scalar), q_out: wp.array2d(dtype=scalar),
                   err_out: wp.array2d(dtype=scalar), scores: wp.array(dtype=scalar),
                   hits_out: wp.array(dtype=wp.int32)):
    """Restart r: ``iterations`` step-limited, projected damped least-squares steps from seeds[r] (restart 0: the
    measured q); q_out[r] the result, err_out[r] = (position error [m], rotation angle [rad]) there, scores[r] its
    score (module docstring; 1e30 where it is not a candidate: not converged, or colliding by the network),
    hits_out[r] the network-colliding points on its straight joint line from q0."""
    r = wp.tid()
    dof = chain.dof
    goal_pos = goal_position(state, dof)
    goal_rot = goal_rotation(state, dof)
    q = vec8()
    for j in range(dof):
        v = seeds[r, j]
        if r == 0:
            v = measured_q(state, j)
        q[j] = clamp_into_limits(chain, j, v, p.limit_margin)
    for _it in range(p.iterations):
        step = dls_step(chain, q, goal_pos, goal_rot, p.damping)
        biggest = ZERO
        for j in range(dof):
            biggest = wp.max(biggest, wp.abs(step[j]))
        scale = ONE
        if biggest > p.max_step:
            scale = p.max_step / biggest
        for j in range(dof):
            q[j] = clamp_into_limits(chain, j, q[j] + scale * step[j], p.limit_margin)
    rot = wp.identity(n=3, dtype=scalar)
    pos = vec3(ZERO, ZERO, ZERO)
    sums = jacobian_sums_zero()
    for j in range(dof):
        q_out[r, j] = q[j]
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, q[j])
        sums = jacobian_sums_add(sums, joint_axis(rot), pos)
    tip = pos + rot * chain.tip_pos
    e_pos = wp.length(goal_pos - tip)
    e_rot = wp.length(rotation_vector(goal_rot * wp.transpose(rot * chain.tip_rot)))
    err_out[r, 0] = e_pos
    err_out[r, 1] = e_rot
    scores[r] = scalar(1e30)  # not a candidate
    hits_out[r] = 0
    candidate = e_pos < p.tol_pos and e_rot < p.tol_rot
    if candidate and p.use_net != 0:
        candidate = collision_logit(net, q, dof) - net.logit_threshold < ZERO
    if candidate:
        s = ZERO
        for j in range(dof):
            d = (q[j] - measured_q(state, j)) / chain.dq_max[j]
            s += d * d
            margin = wp.min(q[j] - chain.lower[j], chain.upper[j] - q[j])
            short = wp.max(ZERO, ONE - margin / p.margin_ref)
            s += p.w_margin * short * short
        s += p.w_mani * wp.max(ZERO, ONE - manipulability(sums, tip) / p.mani_ref)
        hits = int(0)
        if p.use_net != 0:
            for i in range(p.path_points):  # the points (i + 1) / P of the way from q0 to q (q itself is free)
                f = scalar(i + 1) / scalar(p.path_points)
                x = vec8()
                for j in range(dof):
                    q0 = measured_q(state, j)
                    x[j] = q0 + f * (q[j] - q0)
                if collision_logit(net, x, dof) - net.logit_threshold >= ZERO:
                    hits += 1
            s += p.w_path * scalar(hits) / scalar(p.path_points)
        scores[r] = s
        hits_out[r] = hits


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def goal_ik_select_kernel(chain: Chain, q_all: wp.array2d(dtype=scalar), err_all: wp.array2d(dtype=scalar),
                          scores: wp.array(dtype=scalar), hits: wp.array(dtype=wp.int32),
                          target: wp.array(dtype=scalar), info: wp.array(dtype=scalar)):
    """One thread: q* = the candidate of the lowest score (the first of equals), or the restart of the smallest
    position + angle error when there is none; q* -> target, the info array (INFO_*)."""
    best = int(-1)
    best_score = scalar(0.0)
    candidates = int(0)
    fallback = int(0)
    fallback_err = scalar(1e30)
    for r in range(q_all.shape[0]):
        err = err_all[r, 0] + err_all[r, 1]
        if err < fallback_err:
            fallback_err = err
            fallback = r
        if scores[r] < scalar(1e29):
            candidates += 1
            if best < 0 or scores[r] < best_score:
                best = r
                best_score = scores[r]
    converged = ONE
    best_hits = int(0)
    if best < 0:
        best = fallback
        best_score = ZERO
        converged = ZERO
    else:
        best_hits = hits[best]
    for j in range(chain.dof):
        target[j] = q_all[best, j]
    info[INFO_BEST] = scalar(best)
    info[INFO_CONVERGED] = converged
    info[INFO_POS_ERR] = err_all[best, 0]
    info[INFO_ROT_ERR] = err_all[best, 1]
    info[INFO_SCORE] = best_score
    info[INFO_PATH_HITS] = scalar(best_hits)
    info[INFO_CANDIDATES] = scalar(candidates)
