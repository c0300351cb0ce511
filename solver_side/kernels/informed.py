"""Informed samples (a choice of simppi, not in the paper): rows 1..I of the offsets du are overwritten with
constant accelerations computed from the measured state, so that eq. 25 can pick or average them whenever their
predicted cost (the same eq. 16 rollout and eq. 18 cost as every sample) is lower than the random ones'.

- Row 1, braking: a = -dtheta_0 / t_K, at rest at the end of this solve's horizon t_K.
- Row 1 + i, landing: the displacement d = q_IK - theta_0 to a joint target q_IK reached at t_i = f_i t_K by
  eq. 16: theta_0 + t_i dtheta_0 + t_i^2/2 a = theta_0 + d, so a = 2 (d - t_i dtheta_0) / t_i^2 (a PD with
  Kp = 2 / t_i^2, Kd = 2 / t_i, scaled to the horizon). q_IK: from the measured q, ``iterations`` damped
  least-squares steps q += J^T (J J^T + mu^2 I)^-1 e_6d (J the flange Jacobian at q; e_6d = goal position -
  position, and the rotation vector of R_goal R^T, world axes), each projected into the joint limits less
  ``limit_margin``. One step is the linearised task-space PD; more steps correct the linearisation, which over a
  rotation of a radian or more misses the goal by centimetres. With ``mppi.goal_ik.mode = "on"`` q_IK is instead the
  goal-time target q* (kernels/goal_ik.py), solved once per goal and read from ``guide``.

Each acceleration is clamped to +-ddq_max and stored as du = a - u (u the warm start), so the rollout holds a.
"""

from __future__ import annotations

import warp as wp

from shared.config import Config
from .dtypes import mat33, scalar, vec3
from .kinematics import HALF, ONE, ZERO, Chain, joint_axis, link_position, link_rotation
from .layout import RESULT_HORIZON, goal_moving, goal_position, goal_rotation, measured_dq, measured_q
from .manipulability import mat66
from .robots import RobotArrays
from .self_collision import vec8


vec6 = wp.types.vector(length=6, dtype=scalar)
TWO = wp.constant(scalar(2.0))


@wp.struct
class InformedParams:
    damping: scalar  # mu of the damped least squares [-]
    ddq_max: scalar  # clamp of each informed acceleration
    iterations: int  # damped least-squares IK steps
    limit_margin: scalar  # the IK target is kept this far inside the joint limits [rad]
    fixed_target: int  # 1: land on the goal-time q* already in ``guide`` (mppi.goal_ik.mode), no per-solve IK
    moving: int  # 1: also for a moving goal (mppi.goal_ik.moving_goal_guide); 0: a moving goal's rows stay random


def make_informed_params(cfg: Config) -> InformedParams:
    p = InformedParams()
    p.damping = cfg.mppi.informed.damping
    p.ddq_max = cfg.mppi.ddq_max
    p.iterations = cfg.mppi.informed.iterations
    p.limit_margin = cfg.mppi.informed.limit_margin_rad
    p.fixed_target = int(cfg.mppi.goal_ik.mode == "on")
    p.moving = int(cfg.mppi.goal_ik.moving_goal_guide)
    return p


@wp.func
def rotation_vector(r: mat33) -> vec3:
    """log(r) as a rotation vector (angle * axis); near a half turn the axis degrades but stays finite."""
    w = vec3(r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]) * HALF  # sin(angle) * axis
    c = wp.clamp((r[0, 0] + r[1, 1] + r[2, 2] - ONE) * HALF, -ONE, ONE)
    s = wp.length(w)
    angle = wp.atan2(s, c)
    if s < scalar(1e-9):
        return w
    return w * (angle / s)


@wp.func
def cholesky_solve(m: mat66, b: vec6) -> vec6:
    """x with m x = b for a symmetric positive definite 6 x 6 m (Cholesky, forward and back substitution)."""
    lo = mat66()
    for c in range(6):
        piv = m[c, c]
        for k in range(c):
            piv -= lo[c, k] * lo[c, k]
        d = wp.sqrt(wp.max(piv, scalar(1e-30)))
        lo[c, c] = d
        for r in range(c + 1, 6):
            v = m[r, c]
            for k in range(c):
                v -= lo[r, k] * lo[c, k]
            lo[r, c] = v / d
    y = vec6()
    for r in range(6):
        v = b[r]
        for k in range(r):
            v -= lo[r, k] * y[k]
        y[r] = v / lo[r, r]
    x = vec6()
    for i in range(6):
        r = 5 - i
        v = y[r]
        for k in range(r + 1, 6):
            v -= lo[k, r] * x[k]
        x[r] = v / lo[r, r]
    return x


@wp.func
def dls_step(chain: Chain, q: vec8, goal_pos: vec3, goal_rot: mat33, mu: scalar) -> vec8:
    """One damped least-squares step toward the goal at q: J^T (J J^T + mu^2 I)^-1 e_6d."""
    return dls_map(chain, q, goal_pos, goal_rot, vec6(), 1, mu)


@wp.func
def dls_velocity(chain: Chain, q: vec8, v: vec6, mu: scalar) -> vec8:
    """The joint velocity J^T (J J^T + mu^2 I)^-1 v that moves the flange at the twist v (linear, then angular,
    world axes) at q: the damped minimum-norm solution, with no null-space part (cost.damping.about_goal)."""
    return dls_map(chain, q, vec3(ZERO, ZERO, ZERO), wp.identity(n=3, dtype=scalar), v, 0, mu)


@wp.func
def dls_map(chain: Chain, q: vec8, goal_pos: vec3, goal_rot: mat33, v: vec6, toward_goal: int, mu: scalar) -> vec8:
    """J^T (J J^T + mu^2 I)^-1 e at q, J the flange Jacobian (world-aligned, at the flange): e = the 6-D error to
    the goal (goal position - position, the rotation vector of R_goal R^T) when toward_goal, else e = v."""
    dof = chain.dof
    rot = wp.identity(n=3, dtype=scalar)
    pos = vec3(ZERO, ZERO, ZERO)
    ax = vec8()
    ay = vec8()
    az = vec8()
    ox = vec8()
    oy = vec8()
    oz = vec8()
    for j in range(dof):
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, q[j])
        z = joint_axis(rot)
        ax[j] = z[0]
        ay[j] = z[1]
        az[j] = z[2]
        ox[j] = pos[0]
        oy[j] = pos[1]
        oz[j] = pos[2]
    tip = pos + rot * chain.tip_pos
    rot = rot * chain.tip_rot
    e = v
    if toward_goal != 0:
        e_pos = goal_pos - tip
        e_rot = rotation_vector(goal_rot * wp.transpose(rot))
        e = vec6(e_pos[0], e_pos[1], e_pos[2], e_rot[0], e_rot[1], e_rot[2])
    jjt = mat66()
    for j in range(dof):  # J J^T = sum_j c_j c_j^T, c_j = (z_j x (tip - o_j), z_j)
        z = vec3(ax[j], ay[j], az[j])
        lin = wp.cross(z, tip - vec3(ox[j], oy[j], oz[j]))
        c = vec6(lin[0], lin[1], lin[2], z[0], z[1], z[2])
        jjt = jjt + wp.outer(c, c)
    for r in range(6):
        jjt[r, r] = jjt[r, r] + mu * mu
    y = cholesky_solve(jjt, e)
    step = vec8()
    for j in range(dof):
        z = vec3(ax[j], ay[j], az[j])
        lin = wp.cross(z, tip - vec3(ox[j], oy[j], oz[j]))
        step[j] = wp.dot(lin, vec3(y[0], y[1], y[2])) + wp.dot(z, vec3(y[3], y[4], y[5]))  # (J^T y)_j
    return step


@wp.func
def informed_rows(chain: Chain, p: InformedParams, state: wp.array(dtype=scalar), u: wp.array(dtype=scalar),
                  result: wp.array(dtype=scalar), fractions: wp.array(dtype=scalar),
                  du: wp.array2d(dtype=scalar), guide: wp.array(dtype=scalar)):
    """One thread: du[1] = braking - u, du[1 + i] = landing at fractions[i] * t_K - u (module docstring);
    guide = the IK target q_IK (read by the rollout's guide term, mppi.informed.guide_w); with p.fixed_target the
    target is read from guide (the goal-time q*) instead. A moving goal leaves du untouched (random samples)
    unless p.moving (mppi.goal_ik.moving_goal_guide)."""
    dof = chain.dof
    if p.moving == 0 and goal_moving(state, dof) != 0:
        return
    t_k = result[dof + RESULT_HORIZON]
    goal_pos = goal_position(state, dof)
    goal_rot = goal_rotation(state, dof)
    q = vec8()
    for j in range(dof):
        q[j] = measured_q(state, j)
    if p.fixed_target != 0:
        for j in range(dof):
            q[j] = guide[j]
    else:
        for _step in range(p.iterations):  # projected damped least-squares IK toward the goal
            step = dls_step(chain, q, goal_pos, goal_rot, p.damping)
            for j in range(dof):
                lo = chain.lower[j] + p.limit_margin
                hi = chain.upper[j] - p.limit_margin
                v = q[j] + step[j]
                if lo < hi:
                    v = wp.clamp(v, lo, hi)
                q[j] = v
    for j in range(dof):
        if p.fixed_target == 0:
            guide[j] = q[j]
        d = q[j] - measured_q(state, j)
        dq0 = measured_dq(state, dof, j)
        du[1, j] = wp.clamp(-dq0 / t_k, -p.ddq_max, p.ddq_max) - u[j]
        for i in range(fractions.shape[0]):
            t_i = fractions[i] * t_k
            a = TWO * (d - t_i * dq0) / (t_i * t_i)
            du[2 + i, j] = wp.clamp(a, -p.ddq_max, p.ddq_max) - u[j]


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def informed_kernel(chain: Chain, p: InformedParams, state: wp.array(dtype=scalar), u: wp.array(dtype=scalar),
                    result: wp.array(dtype=scalar), fractions: wp.array(dtype=scalar),
                    du: wp.array2d(dtype=scalar), guide: wp.array(dtype=scalar)):
    """informed_rows in one thread (its docstring)."""
    informed_rows(chain, p, state, u, result, fractions, du, guide)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def informed_batch_kernel(chain: Chain, p: InformedParams, robots: wp.array(dtype=RobotArrays),
                          active: wp.array(dtype=wp.int32), fractions: wp.array(dtype=scalar)):
    """informed_kernel with a robot index (solver_side/fleet.py): thread r does robot r's rows (inactive: none)."""
    r = wp.tid()
    if active[r] == 0:
        return
    a = robots[r]
    informed_rows(chain, p, a.state, a.u, a.result, fractions, a.du, a.guide)
