"""Cost terms of section III-D as Warp functions (in the kernel set's scalar type, see .dtypes), one per term.

Each term is a function of one predicted step; the rollout kernel writes each term's discounted value into its
own slot. The slots come from the table of terms (shared/cost_terms.py): a new term is a row there, its
``TERM_<NAME>`` constant below, its function here and its slot written in rollout.py, and its reference twin
(docs/cost_terms.md).
"""

from __future__ import annotations

import warp as wp

from shared import cost_terms
from shared.config import TRACKING_FORMS, Config  # TRACKING_FORMS: CostParams.tracking_form's order
from .dtypes import mat33, scalar, vec3
from .kinematics import HALF, ONE, ZERO
from .self_collision import MAX_DOF

DAMPING_REF_SIZE = MAX_DOF  # dtheta_goal of cost.damping.about_goal, one per joint


# Each term's slot in the per-term arrays (terms, term_totals), from the table; rollout.step_terms writes them.
TERM_TRACKING = wp.constant(cost_terms.term_index("tracking"))
TERM_DAMPING = wp.constant(cost_terms.term_index("damping"))
TERM_LIMIT_POS = wp.constant(cost_terms.term_index("limit_pos"))
TERM_LIMIT_VEL = wp.constant(cost_terms.term_index("limit_vel"))
TERM_SELF_COLLISION = wp.constant(cost_terms.term_index("self_collision"))
TERM_MANIPULABILITY = wp.constant(cost_terms.term_index("manipulability"))
TERM_CENTERING = wp.constant(cost_terms.term_index("centering"))
TERM_GUIDE = wp.constant(cost_terms.term_index("guide"))  # toward the informed / goal-time target (not in the paper)
TERM_COLLISION = wp.constant(cost_terms.term_index("collision"))  # obstacles (kernels/collision.py)
TERM_SELF_DISTANCE = wp.constant(cost_terms.term_index("self_distance"))  # kernels/self_distance.py
N_TERMS = len(cost_terms.COST_TERMS)


def check_term_slots(namespace: dict, table: tuple) -> None:
    """Raise RuntimeError unless ``namespace`` holds exactly one ``TERM_<NAME>`` constant per row of ``table``, equal
    to its index: a row of shared/cost_terms.py without its kernel stops the import of the kernels here."""
    declared = {k: v for k, v in namespace.items() if k.startswith("TERM_") and isinstance(v, int)}
    for term in table:
        key = f"TERM_{term.name.upper()}"
        if key not in declared:
            raise RuntimeError(f"cost term {term.name!r} (slot {term.index}, shared/cost_terms.py) has no kernel: "
                               f"declare {key} in solver_side/kernels/costs.py and write its slot in rollout.py")
        if declared[key] != term.index:
            raise RuntimeError(f"{key} = {declared[key]} in solver_side/kernels/costs.py, but the table gives "
                               f"cost term {term.name!r} slot {term.index}")
    unknown = sorted(set(declared) - {f"TERM_{t.name.upper()}" for t in table})
    if unknown:
        raise RuntimeError(f"{unknown} in solver_side/kernels/costs.py have no row in shared/cost_terms.py")


check_term_slots(globals(), cost_terms.COST_TERMS)


@wp.struct
class CostParams:
    """Weights and thresholds of every term (constant for a run)."""

    tracking_on: int
    tracking_form: int  # 0: eq. 28, 1: eq. 43 (STORM's pose cost), 2: eq. 41-42 (the planar arm's, Table II)
    w_terminal: scalar  # Q2 of eq. 42
    lookahead: scalar  # cost.tracking.lookahead_s: how far ahead a moving goal is extrapolated at most [s]
    w_pos: scalar
    w_ori: scalar
    rho_goal: scalar
    b1: scalar
    b2: scalar
    damping_on: int
    rho_v_damp: scalar
    b3: scalar
    damping_about_goal: int  # cost.damping.about_goal: damp about damping_ref (else about 0)
    damping_ref: wp.array(dtype=scalar)  # (MAX_DOF,) dtheta_goal of this solve, written by the horizon kernels
    limits_on: int
    rho_lim: scalar
    rho_v_lim: scalar
    limit_margin: scalar
    self_collision_on: int
    rho_self_collision: scalar
    manipulability_on: int
    w_mani: scalar
    mani_reference: scalar
    centering_on: int
    w_cen: scalar
    w_guide: scalar  # weight of the joint-space guide term (0: off; kernels/informed.py, kernels/goal_ik.py)
    guide_fade: scalar  # e_cur scale of its fade (0: no fade; guide_weight)
    guide_moving: int  # 1: the guide acts on a moving goal too (mppi.goal_ik.moving_goal_guide); 0: only on one at rest
    discount: scalar
    fine_steps: int  # K1
    steps: int  # K
    fine_stride: int


def make_cost_params(cfg: Config) -> CostParams:
    c = cfg.cost
    p = CostParams()
    p.tracking_on = int(c.tracking.enabled)
    p.tracking_form = TRACKING_FORMS.index(c.tracking.form)
    p.w_terminal = c.tracking.w_terminal
    p.lookahead = c.tracking.lookahead_s
    p.w_pos = c.tracking.w_pos
    p.w_ori = c.tracking.w_ori
    p.rho_goal = c.tracking.rho_goal
    p.b1 = c.tracking.b1_m
    p.b2 = c.tracking.b2_m
    p.damping_on = int(c.damping.enabled)
    p.rho_v_damp = c.damping.rho_v
    p.b3 = c.damping.b3
    p.damping_about_goal = int(c.damping.about_goal)
    p.damping_ref = wp.zeros(DAMPING_REF_SIZE, dtype=scalar)  # the planner shares one with its HorizonParams
    p.limits_on = int(c.limits.enabled)
    p.rho_lim = c.limits.rho_lim
    p.rho_v_lim = c.limits.rho_v
    p.limit_margin = c.limits.margin_rad
    p.self_collision_on = int(c.self_collision.enabled)
    p.rho_self_collision = c.self_collision.rho
    p.manipulability_on = int(c.manipulability.enabled)
    p.w_mani = c.manipulability.w
    p.mani_reference = c.manipulability.reference
    p.centering_on = int(c.centering.enabled)
    p.w_cen = c.centering.w
    p.w_guide = cfg.mppi.informed.guide_w if "on" in (cfg.mppi.informed.mode, cfg.mppi.goal_ik.mode) else 0.0
    p.guide_fade = cfg.mppi.informed.guide_fade
    p.guide_moving = int(cfg.mppi.goal_ik.moving_goal_guide)
    p.discount = cfg.mppi.discount
    p.fine_steps = cfg.mppi.fine_steps
    p.steps = cfg.mppi.steps
    p.fine_stride = c.fine_stride
    return p


@wp.func
def guide_weight(p: CostParams, e_cur: scalar) -> scalar:
    """Weight of the guide term w_guide |theta - q_target|^2 for the measured e_cur (eq. 26): w_guide
    e^2 / (e^2 + fade^2), or w_guide with guide_fade = 0 (mppi.informed.guide_fade)."""
    if p.guide_fade <= ZERO:
        return p.w_guide
    return p.w_guide * e_cur * e_cur / (e_cur * e_cur + p.guide_fade * p.guide_fade)


@wp.func
def position_error_l1(pos: vec3, goal_pos: vec3) -> scalar:
    """e_pos of eq. 26: |e_x| + |e_y| + |e_z|."""
    d = pos - goal_pos
    return wp.abs(d[0]) + wp.abs(d[1]) + wp.abs(d[2])


@wp.func
def orientation_error_entrywise(rot: mat33, goal_rot: mat33) -> scalar:
    """e_ori of eq. 26: sum_ij |R_goal_ij - R_ij|."""
    e = ZERO
    for a in range(3):
        for b in range(3):
            e += wp.abs(goal_rot[a, b] - rot[a, b])
    return e


@wp.func
def tracking_cost(pos: vec3, rot: mat33, goal_pos: vec3, goal_rot: mat33,
                  p: CostParams) -> scalar:
    """Eq. 28: piecewise in the predicted e_pos (eq. 26's L1 norms), with rho_goal^2 / rho_goal added outside
    b2 / b1. With tracking_form = 1, eq. 43 instead: w_pos ||p_goal - p||^2 + w_ori ||I - R_goal^T R||_F^2; with
    tracking_form = 2, eq. 41's Q1 ||x_k - x_ref||^2 (Q1 = w_pos; eq. 42's terminal term is terminal_cost)."""
    if p.tracking_on == 0:
        return ZERO
    if p.tracking_form == 2:
        d = goal_pos - pos
        return p.w_pos * wp.dot(d, d)
    if p.tracking_form == 1:
        d = goal_pos - pos
        trace = ZERO  # tr(R_goal^T R) = sum_ij R_goal_ij R_ij; ||I - R_e||_F^2 = 3 - 2 tr(R_e) + tr(R_e^T R_e)
        for a in range(3):
            for b in range(3):
                trace += goal_rot[a, b] * rot[a, b]
        return p.w_pos * wp.dot(d, d) + p.w_ori * (scalar(6.0) - scalar(2.0) * trace)
    e_pos = position_error_l1(pos, goal_pos)
    e_ori = orientation_error_entrywise(rot, goal_rot)
    if e_pos > p.b2:
        return p.w_pos * e_pos + p.w_ori * e_ori + p.rho_goal * p.rho_goal
    if e_pos > p.b1:
        return p.w_pos * e_pos + p.w_ori * e_ori + p.rho_goal
    return HALF * p.w_pos * e_pos + p.w_ori * e_ori


@wp.func
def terminal_cost(pos: vec3, goal_pos: vec3, k: int, p: CostParams) -> scalar:
    """Eq. 42, phi(x) = Q2 ||x_K - x_ref||^2 at the last step (0-based k = K - 1) of tracking_form 2, else 0."""
    if p.tracking_on == 0 or p.tracking_form != 2 or k != p.steps - 1:
        return ZERO
    d = goal_pos - pos
    return p.w_terminal * wp.dot(d, d)


@wp.func
def damping_cost(abs_dq_sum: scalar, e_cur: scalar, p: CostParams) -> scalar:
    """Eq. 29: rho_v * sum_i |dtheta_i - dtheta_goal_i| (abs_dq_sum, damping_deviation) once the measured e_cur <=
    b3."""
    if p.damping_on == 0 or e_cur > p.b3:
        return ZERO
    return p.rho_v_damp * abs_dq_sum


@wp.func
def damping_deviation(dtheta: scalar, j: int, p: CostParams) -> scalar:
    """|dtheta_j - dtheta_goal_j| of eq. 29 (dtheta_goal = 0 unless cost.damping.about_goal)."""
    if p.damping_about_goal != 0:
        return wp.abs(dtheta - p.damping_ref[j])
    return wp.abs(dtheta)


@wp.func
def limit_position_cost(theta: scalar, dtheta: scalar, lower: scalar, upper: scalar,
                        p: CostParams) -> scalar:
    """Eq. 32 for one joint, direction-aware (docs/paper_readings.md): rho_lim + rho_v * (velocity pushing further
    out), with the limits taken ``limit_margin`` inside."""
    if p.limits_on == 0:
        return ZERO
    if theta >= upper - p.limit_margin:
        return p.rho_lim + p.rho_v_lim * wp.max(dtheta, ZERO)
    if theta <= lower + p.limit_margin:
        return p.rho_lim + p.rho_v_lim * wp.max(-dtheta, ZERO)
    return ZERO


@wp.func
def limit_velocity_cost(dtheta: scalar, dq_max: scalar, p: CostParams) -> scalar:
    """Eq. 33 for one joint: rho_lim when |dtheta| >= dtheta_max."""
    if p.limits_on == 0:
        return ZERO
    if wp.abs(dtheta) >= dq_max:
        return p.rho_lim
    return ZERO


@wp.func
def self_collision_cost(logit_margin: scalar, p: CostParams) -> scalar:
    """Eq. 34: rho_self-coll when the network's logit margin says "colliding" (computed only when enabled)."""
    if logit_margin >= ZERO:
        return p.rho_self_collision
    return ZERO


@wp.func
def manipulability_cost(m: scalar, p: CostParams) -> scalar:
    """Eq. 35, generalised: w_mani max(0, 1 - m / reference); reference = 1 is w_mani (1 - m) as written."""
    return p.w_mani * wp.max(ONE - m / p.mani_reference, ZERO)


@wp.func
def centering_term(theta: scalar, lower: scalar, upper: scalar) -> scalar:
    """One joint of eq. 36 with eq. 37's theta_cen = (theta_max + theta_min) / 2, unweighted."""
    d = HALF * (upper + lower) - theta
    return d * d


@wp.func
def strided_weight(p: CostParams, k: int) -> scalar:
    """How many steps the expensive terms' value at 0-based step k stands for (0: not evaluated there).

    A dt2 step stands for itself; in the dt1 segment every fine_stride-th step (1-based) stands for fine_stride
    steps and its last step for the remainder (CostConfig.fine_stride; reference.strided_weights)."""
    if k >= p.fine_steps:
        return ONE
    step = k + 1
    if step % p.fine_stride == 0:
        return scalar(p.fine_stride)
    if step == p.fine_steps:
        return scalar(p.fine_steps % p.fine_stride)
    return ZERO


@wp.func
def discount_factor(p: CostParams, k: int) -> scalar:
    """gamma^k for the 1-based step index k (section IV-B)."""
    return wp.pow(p.discount, scalar(k))



@wp.func
def goal_lookahead(p: CostParams, t: scalar) -> scalar:
    """How far ahead [s] the goal of a step at elapsed time t is taken along the goal's velocity:
    min(t, cost.tracking.lookahead_s)."""
    return wp.min(t, p.lookahead)
