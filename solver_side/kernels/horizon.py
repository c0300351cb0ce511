"""Dynamic time horizon (section III-C): e_cur of eq. 26 on the measured pose, dt2 of eq. 27, the step times."""

from __future__ import annotations

import warp as wp

from shared.config import Config
from .costs import DAMPING_REF_SIZE, orientation_error_entrywise, position_error_l1
from .dtypes import scalar, vec3
from .informed import dls_velocity, vec6
from .kinematics import ZERO, Chain, link_position, link_rotation
from .layout import (RESULT_DT2, RESULT_E_CUR, RESULT_HORIZON, goal_angular_velocity, goal_linear_velocity,
                     goal_moving, goal_position, goal_rotation, measured_q)
from .self_collision import vec8


@wp.struct
class HorizonParams:
    fixed: int  # 1: dt2 = fixed_dt2 (no eq. 27)
    steps: int  # K
    fine_steps: int  # K1
    dt1: scalar
    dt2_max: scalar
    fixed_dt2: scalar
    e_b1: scalar
    e_b2: scalar
    ori_weight: scalar  # gamma of eq. 26
    damping_about_goal: int  # cost.damping.enabled and about_goal: write dtheta_goal into damping_ref
    damping_mu: scalar  # cost.damping.mu
    damping_ref: wp.array(dtype=scalar)  # (MAX_DOF,) CostParams.damping_ref itself (make_horizon_params)


def make_horizon_params(cfg: Config, damping_ref: wp.array | None = None) -> HorizonParams:
    """The horizon kernels' parameters; ``damping_ref``: the array the cost reads eq. 29's dtheta_goal from
    (CostParams.damping_ref, the planner's one), else a fresh one (a kernel run alone)."""
    h, m = cfg.horizon, cfg.mppi
    p = HorizonParams()
    p.fixed = int(h.mode == "fixed")
    p.steps = m.steps
    p.fine_steps = m.fine_steps
    p.dt1 = m.dt1_s
    p.dt2_max = h.dt2_max_s
    p.fixed_dt2 = h.fixed_dt2_s
    p.e_b1 = h.e_b1
    p.e_b2 = h.e_b2
    p.ori_weight = h.ori_weight
    d = cfg.cost.damping
    p.damping_about_goal = int(d.enabled and d.about_goal)
    p.damping_mu = d.mu
    p.damping_ref = wp.zeros(DAMPING_REF_SIZE, dtype=scalar) if damping_ref is None else damping_ref
    return p


@wp.func
def dynamic_dt2(e_cur: scalar, p: HorizonParams) -> scalar:
    """Eq. 27 (as docs/paper_readings.md reads it): dt2_max above eB1, a parabola down to dt1 at eB2, dt1 below."""
    if p.fixed == 1:
        return p.fixed_dt2
    if e_cur > p.e_b1:
        return p.dt2_max
    if e_cur > p.e_b2:
        d = e_cur - p.e_b1
        w = p.e_b2 - p.e_b1
        return p.dt2_max - (p.dt2_max - p.dt1) / (w * w) * d * d
    return p.dt1


@wp.func
def measured_e_cur(chain: Chain, p: HorizonParams, state: wp.array(dtype=scalar)) -> scalar:
    """Eq. 26 on the measured state: FK of q, then the L1 position error plus gamma times the entrywise orientation
    error against the goal."""
    rot = wp.identity(n=3, dtype=scalar)
    pos = vec3(ZERO, ZERO, ZERO)
    for j in range(chain.dof):
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, measured_q(state, j))
    pos = pos + rot * chain.tip_pos
    rot = rot * chain.tip_rot
    return position_error_l1(pos, goal_position(state, chain.dof)) + p.ori_weight * orientation_error_entrywise(
        rot, goal_rotation(state, chain.dof))


@wp.func
def store_damping_reference(chain: Chain, p: HorizonParams, state: wp.array(dtype=scalar)):
    """dtheta_goal of eq. 29 about the goal (cost.damping.about_goal) into p.damping_ref: for a moving goal the
    damped minimum-norm joint velocity J^T (J J^T + mu^2 I)^-1 goal_vel at the measured q, else 0."""
    if p.damping_about_goal == 0:
        return
    dof = chain.dof
    ref = vec8()
    if goal_moving(state, dof) != 0:
        q = vec8()
        for j in range(dof):
            q[j] = measured_q(state, j)
        lin = goal_linear_velocity(state, dof)
        ang = goal_angular_velocity(state, dof)
        ref = dls_velocity(chain, q, vec6(lin[0], lin[1], lin[2], ang[0], ang[1], ang[2]), p.damping_mu)
    for j in range(dof):
        p.damping_ref[j] = ref[j]


@wp.func
def horizon_end(p: HorizonParams, dt2: scalar) -> scalar:
    """t_K, summed step by step exactly as store_step_times sums it (the same roundings)."""
    t = ZERO
    for k in range(p.steps):
        if k < p.fine_steps:
            t += p.dt1
        else:
            t += dt2
    return t


@wp.func
def store_step_times(p: HorizonParams, dt2: scalar, step_time: wp.array(dtype=scalar)) -> scalar:
    """step_time[k] = t_k, the elapsed time at step k (K1 steps of dt1, then dt2); returns t_K."""
    t = ZERO
    for k in range(p.steps):
        if k < p.fine_steps:
            t += p.dt1
        else:
            t += dt2
        step_time[k] = t
    return t


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def horizon_kernel(chain: Chain, p: HorizonParams, state: wp.array(dtype=scalar),
                   step_time: wp.array(dtype=scalar), result: wp.array(dtype=scalar)):
    """One thread: FK of the measured state, e_cur (eq. 26), dt2 (eq. 27), t_k = elapsed time of step k.
    (mppi.kernels.fusion = "off"; otherwise sampling.horizon_sampling_kernel does this in the sampling kernel.)"""
    e_cur = measured_e_cur(chain, p, state)
    dt2 = dynamic_dt2(e_cur, p)
    t = store_step_times(p, dt2, step_time)
    base = chain.dof
    result[base + RESULT_E_CUR] = e_cur
    result[base + RESULT_DT2] = dt2
    result[base + RESULT_HORIZON] = t
    store_damping_reference(chain, p, state)
