"""The NumPy twin of the Warp kernels: the same rollout, costs and update, written plainly and vectorised.

It exists to check the kernels (tests compare both on fresh random inputs) and to read the method in one place.
It takes the sampled offsets ``du`` as an input, so that kernel and reference see the same samples.
Equation numbers are the paper's (Kim, Im et al., IEEE T-RO 2025); the readings of garbled or open equations are
in docs/paper_readings.md.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from shared import cost_terms
from shared.config import Config
from shared.arms.base import KinematicChain
from shared.self_collision import SelfCollisionNet
from shared.self_spheres import SelfSpheres, self_distance_spheres  # the robot brake's spheres and pairs
from solver_side.goal_target import goal_ik_seeds  # the restarts' start configurations: an input, as the kernel's

# The per-term totals' order: the table of terms, as the kernels (shared/cost_terms.py).
TERM_NAMES = cost_terms.TERM_NAMES
N_TERMS = cost_terms.N_TERMS


class ReferenceResult(NamedTuple):
    u: np.ndarray  # (M,) new optimal accelerations u* [rad/s^2] (eq. 25, clamped); the command is u[:nj]
    costs: np.ndarray  # (N,) S_n, discounted sum of step costs (eq. 18)
    compensated: np.ndarray  # (N,) S~_n (eq. 24), non-finite as +inf
    term_costs: np.ndarray  # (N, N_TERMS) per-term share of S_n
    weights: np.ndarray  # (N,) normalised w_n
    e_cur: float  # eq. 26 on the measured state
    dt2_s: float  # eq. 27
    horizon_s: float  # t_K, the predicted time span
    finite: bool  # False when no sample had a finite cost (u is then the warm start unchanged)
    ess: float = 0.0  # effective sample size (sum w)^2 / sum w^2 of eq. 25's weights (0 when none is finite)
    temperature: float = 0.0  # the lambda eq. 25 used


def joint_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation by ``angle`` (any shape) about the unit ``axis``: Rodrigues' formula, shape angle.shape+(3, 3)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def forward_kinematics(chain: KinematicChain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the controlled frame for joint angles ``q`` (..., nj): rotation (..., 3, 3), position (..., 3)."""
    rot, pos, _, _ = forward_kinematics_with_joints(chain, q)
    return rot, pos


def forward_kinematics_with_joints(chain: KinematicChain, q: np.ndarray):
    """Frame pose plus every joint's world axis and origin, (..., nj, 3) each."""
    batch = q.shape[:-1]
    rot = np.broadcast_to(np.eye(3), batch + (3, 3)).copy()
    pos = np.zeros(batch + (3,))
    axes, origins = [], []
    for j in range(chain.dof):
        pos = pos + np.einsum("...ab,b->...a", rot, chain.placement_pos_m[j])
        rot = rot @ chain.placement_rot[j] @ joint_rotation(chain.axis[j], q[..., j])
        axes.append(np.einsum("...ab,b->...a", rot, chain.axis[j]))
        origins.append(pos)
    pos = pos + np.einsum("...ab,b->...a", rot, chain.tip_pos_m)
    return rot @ chain.tip_rot, pos, np.stack(axes, axis=-2), np.stack(origins, axis=-2)


def jacobian(axes: np.ndarray, origins: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """6 x nj geometric Jacobian at the frame origin, world-aligned: columns (z_j x (tip - o_j), z_j)."""
    linear = np.cross(axes, tip[..., None, :] - origins)
    return np.concatenate([linear, axes], axis=-1).swapaxes(-1, -2)


def manipulability(axes: np.ndarray, origins: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """sqrt(det(J J^T)) (eq. 35), 0 where J J^T is singular."""
    j = jacobian(axes, origins, tip)
    return np.sqrt(np.maximum(np.linalg.det(j @ j.swapaxes(-1, -2)), 0.0))


def pose_errors(rot: np.ndarray, pos: np.ndarray, goal_rot: np.ndarray, goal_pos: np.ndarray):
    """Eq. 26: e_pos = L1 norm of the position error, e_ori = sum_ij |R_goal_ij - R_ij|."""
    e_pos = np.abs(pos - goal_pos).sum(axis=-1)
    e_ori = np.abs(goal_rot - rot).sum(axis=(-2, -1))
    return e_pos, e_ori


def dynamic_dt2(e_cur: float, cfg: Config) -> float:
    """Eq. 27 as docs/paper_readings.md reads it: dt2_max above eB1, dt1 below eB2, a parabola between (continuous)."""
    h, dt1 = cfg.horizon, cfg.mppi.dt1_s
    if h.mode == "fixed":
        return h.fixed_dt2_s
    if e_cur > h.e_b1:
        return h.dt2_max_s
    if e_cur > h.e_b2:
        return h.dt2_max_s - (h.dt2_max_s - dt1) / (h.e_b2 - h.e_b1) ** 2 * (e_cur - h.e_b1) ** 2
    return dt1


def step_times(dt2: float, cfg: Config) -> np.ndarray:
    """Elapsed prediction time t_k, k = 1..K: K1 steps of dt1, then K - K1 steps of dt2 (eq. 16; see
    docs/paper_readings.md)."""
    m = cfg.mppi
    steps = np.where(np.arange(m.steps) < m.fine_steps, m.dt1_s, dt2)
    return np.cumsum(steps)


def sample_sigma(horizon_s: float, cfg: Config) -> np.ndarray:
    """Per-joint standard deviation of du for this solve (a choice of simppi; the paper gives no sigma).

    sigma at the shortest horizon t_min = K dt1, sigma_long at the longest t_max = K1 dt1 + (K - K1) dt2_max,
    geometric in between: log sigma is linear in log t_K.
    """
    m, h = cfg.mppi, cfg.horizon
    t_min = m.steps * m.dt1_s
    t_max = m.fine_steps * m.dt1_s + (m.steps - m.fine_steps) * h.dt2_max_s
    f = 0.0 if t_max <= t_min else min(1.0, max(0.0, np.log(horizon_s / t_min) / np.log(t_max / t_min)))
    return np.asarray(m.sigma) ** (1.0 - f) * np.asarray(m.sigma_long) ** f


def rollout(q0: np.ndarray, dq0: np.ndarray, accel: np.ndarray, t: np.ndarray):
    """Eq. 16: theta_k = theta_0 + t_k dtheta_0 + t_k^2/2 a_n, dtheta_k = dtheta_0 + t_k a_n.

    accel: (N, nj) constant accelerations a_n = u + du_n; t: (K,). Returns (N, K, nj) positions and velocities.
    """
    tk = t[None, :, None]
    a = accel[:, None, :]
    theta = q0 + tk * dq0 + 0.5 * tk * tk * a
    dtheta = dq0 + tk * a
    return theta, dtheta


def rollout_sequence(q0: np.ndarray, dq0: np.ndarray, accel: np.ndarray, t: np.ndarray):
    """Algorithm 1's prediction: accel (N, K, nj) held constant over each step [t_{k-1}, t_k], integrated exactly
    step by step. Returns (N, K, nj) positions and velocities."""
    dt = np.diff(t, prepend=0.0)
    theta = np.empty(accel.shape)
    dtheta = np.empty(accel.shape)
    q = np.broadcast_to(q0, accel[:, 0].shape).copy()
    v = np.broadcast_to(dq0, accel[:, 0].shape).copy()
    for k in range(len(t)):
        q = q + dt[k] * v + 0.5 * dt[k] ** 2 * accel[:, k]
        v = v + dt[k] * accel[:, k]
        theta[:, k], dtheta[:, k] = q, v
    return theta, dtheta


def spline_acceleration(knots: np.ndarray, t: np.ndarray, t_end: float) -> np.ndarray:
    """The spline sampling's acceleration profile: the cubic through knots (N, 2, nj) at t = 0 and t = t_end with
    zero slope at both ends, at times t (any shape): (N, *t.shape, nj)."""
    s = (t / t_end)[None, ..., None]
    a0, a1 = knots[:, 0], knots[:, 1]
    shape = (knots.shape[0],) + (1,) * t.ndim + (knots.shape[2],)
    return a0.reshape(shape) + (a1 - a0).reshape(shape) * (3.0 * s**2 - 2.0 * s**3)


def rollout_spline(q0: np.ndarray, dq0: np.ndarray, knots: np.ndarray, t: np.ndarray):
    """Positions and velocities under spline_acceleration, by quadrature rather than the kernel's closed form:
    dtheta(t) = dtheta_0 + int_0^t a, theta(t) = theta_0 + t dtheta_0 + int_0^t (t - tau) a(tau) dtau; the
    integrands are polynomials of degree <= 4, which Boole's 5-point rule integrates exactly."""
    nodes = np.linspace(0.0, 1.0, 5)
    weights = np.array([7.0, 32.0, 12.0, 32.0, 7.0]) / 90.0
    tau = t[:, None] * nodes[None, :]  # (K, 5)
    a = spline_acceleration(knots, tau, t[-1])  # (N, K, 5, nj)
    w = (weights[None, :] * t[:, None])[None, :, :, None]
    dtheta = dq0 + (w * a).sum(axis=2)
    theta = q0 + t[None, :, None] * dq0 + (w * (t[:, None] - tau)[None, :, :, None] * a).sum(axis=2)
    return theta, dtheta


def predicted_trajectory(method: str, q0, dq0, accel, t):
    """(theta, dtheta), (N, K, nj) each, for a sampling method given the rollouts' accelerations (N, M)."""
    n, nj = accel.shape[0], q0.shape[0]
    if method == "single_instance":
        return rollout(q0, dq0, accel, t)
    if method == "conventional":
        return rollout_sequence(q0, dq0, accel.reshape(n, len(t), nj), t)
    return rollout_spline(q0, dq0, accel.reshape(n, -1, nj), t)


def tracking_cost(e_pos: np.ndarray, e_ori: np.ndarray, cfg: Config) -> np.ndarray:
    """Eq. 28, piecewise in the predicted e_pos."""
    c = cfg.cost.tracking
    if not c.enabled:
        return np.zeros(e_pos.shape)
    base = c.w_pos * e_pos + c.w_ori * e_ori
    return np.where(e_pos > c.b2_m, base + c.rho_goal**2,
                    np.where(e_pos > c.b1_m, base + c.rho_goal, 0.5 * c.w_pos * e_pos + c.w_ori * e_ori))


def storm_tracking_cost(rot: np.ndarray, pos: np.ndarray, goal_rot: np.ndarray, goal_pos: np.ndarray,
                        cfg: Config) -> np.ndarray:
    """Eq. 43 (STORM's pose cost): w_pos ||p_goal - p||_2^2 + w_ori ||I - R_goal^T R||_F^2."""
    c = cfg.cost.tracking
    if not c.enabled:
        return np.zeros(pos.shape[:-1])
    r_err = np.swapaxes(goal_rot, -1, -2) @ rot
    return c.w_pos * ((goal_pos - pos) ** 2).sum(axis=-1) + c.w_ori * ((np.eye(3) - r_err) ** 2).sum(axis=(-2, -1))


def quadratic_tracking_cost(pos: np.ndarray, goal_pos: np.ndarray, cfg: Config) -> np.ndarray:
    """Eq. 41-42 (the planar arm's cost, Table II), (N, K): Q1 ||x_k - x_ref||^2 at every step, plus
    Q2 ||x_K - x_ref||^2 at the last; Q1 = w_pos, Q2 = w_terminal."""
    c = cfg.cost.tracking
    if not c.enabled:
        return np.zeros(pos.shape[:-1])
    sq = ((pos - goal_pos) ** 2).sum(axis=-1)
    cost = c.w_pos * sq
    cost[..., -1] += c.w_terminal * sq[..., -1]
    return cost


def damping_cost(dtheta: np.ndarray, e_cur: float, cfg: Config, dtheta_goal: np.ndarray | None = None) -> np.ndarray:
    """Eq. 29: rho_v * sum_i |dtheta_i - dtheta_goal_i| once the measured e_cur <= b3, else 0 (dtheta_goal:
    damping_reference; None = 0, eq. 29 as written)."""
    c = cfg.cost.damping
    if not c.enabled or e_cur > c.b3:
        return np.zeros(dtheta.shape[:-1])
    return c.rho_v * np.abs(dtheta - (0.0 if dtheta_goal is None else dtheta_goal)).sum(axis=-1)


def damping_reference(chain: KinematicChain, cfg: Config, q0: np.ndarray,
                      goal_vel: np.ndarray | None) -> np.ndarray | None:
    """dtheta_goal of eq. 29 (cost.damping.about_goal): for a moving goal J^T (J J^T + mu^2 I)^-1 goal_vel, J the
    flange Jacobian at the measured q0 (world-aligned); None for a goal at rest or with about_goal off."""
    c = cfg.cost.damping
    if not (c.enabled and c.about_goal) or goal_vel is None or not np.any(np.asarray(goal_vel) != 0.0):
        return None
    _, tip, axes, origins = forward_kinematics_with_joints(chain, np.asarray(q0, dtype=np.float64))
    jac = jacobian(axes, origins, tip)
    return jac.T @ np.linalg.solve(jac @ jac.T + c.mu ** 2 * np.eye(6), np.asarray(goal_vel, dtype=np.float64))


def limit_costs(theta: np.ndarray, dtheta: np.ndarray, chain: KinematicChain, cfg: Config):
    """Eq. 32 (direction-aware, docs/paper_readings.md; limits taken margin_rad inside) and eq. 33, each summed
    over joints."""
    c = cfg.cost.limits
    shape = theta.shape[:-1]
    if not c.enabled:
        return np.zeros(shape), np.zeros(shape)
    above = theta >= chain.upper_rad - c.margin_rad
    below = theta <= chain.lower_rad + c.margin_rad
    pos = np.where(above, c.rho_lim + c.rho_v * np.maximum(dtheta, 0.0),
                   np.where(below, c.rho_lim + c.rho_v * np.maximum(-dtheta, 0.0), 0.0))
    vel = np.where(np.abs(dtheta) >= chain.dq_max_rad_s, c.rho_lim, 0.0)
    return pos.sum(axis=-1), vel.sum(axis=-1)


def self_collision_cost(theta: np.ndarray, net: SelfCollisionNet | None, cfg: Config) -> np.ndarray:
    """Eq. 34: rho where the network predicts a collision."""
    c = cfg.cost.self_collision
    if not c.enabled:
        return np.zeros(theta.shape[:-1])
    return np.where(net.colliding(theta), c.rho, 0.0)


def manipulability_cost(m: np.ndarray, cfg: Config) -> np.ndarray:
    """Eq. 35, generalised: w_mani max(0, 1 - m / reference) (reference = 1: w_mani (1 - m) as written)."""
    c = cfg.cost.manipulability
    return c.w * np.maximum(1.0 - m / c.reference, 0.0) if c.enabled else np.zeros(m.shape)


def centering_cost(theta: np.ndarray, chain: KinematicChain, cfg: Config) -> np.ndarray:
    """Eq. 36-37: w_cen sum_i (theta_cen_i - theta_i)^2, theta_cen = (theta_max + theta_min) / 2."""
    c = cfg.cost.centering
    if not c.enabled:
        return np.zeros(theta.shape[:-1])
    center = 0.5 * (chain.upper_rad + chain.lower_rad)
    return c.w * ((center - theta) ** 2).sum(axis=-1)


def joint_frames(chain: KinematicChain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every joint's frame in the world (Pinocchio's oMi, the chain as given, not z-aligned): rotations
    (..., nj, 3, 3) and origins (..., nj, 3)."""
    batch = q.shape[:-1]
    rot = np.broadcast_to(np.eye(3), batch + (3, 3)).copy()
    pos = np.zeros(batch + (3,))
    rots, origins = [], []
    for j in range(chain.dof):
        pos = pos + np.einsum("...ab,b->...a", rot, chain.placement_pos_m[j])
        rot = rot @ chain.placement_rot[j] @ joint_rotation(chain.axis[j], q[..., j])
        rots.append(rot)
        origins.append(pos)
    return np.stack(rots, axis=-3), np.stack(origins, axis=-2)


def quat_wxyz_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) in (w, x, y, z) order."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def sphere_sphere_distance(c: np.ndarray, r: np.ndarray, p: np.ndarray, big_r: float) -> np.ndarray:
    """|c - p| - R - r: sphere (c, r) to sphere (p, R), c and p (..., 3)."""
    return np.linalg.norm(c - p, axis=-1) - big_r - r


def sphere_box_distance(c: np.ndarray, r: np.ndarray, p: np.ndarray, rot: np.ndarray, half: np.ndarray
                        ) -> np.ndarray:
    """The box's signed distance function at the sphere's centre (in the box's frame, rot^T (c - p)), minus r:
    Euclidean distance to the box outside, minus the depth to the nearest face inside."""
    local = np.einsum("ba,...b->...a", rot, c - p)
    q = np.abs(local) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0) - r


def sphere_capsule_distance(c: np.ndarray, r: np.ndarray, p: np.ndarray, axis: np.ndarray, big_r: float,
                            half_length: float) -> np.ndarray:
    """Distance from the sphere's centre to the segment p +- h axis, minus R, minus r."""
    d = c - p
    s = np.clip(d @ axis, -half_length, half_length)
    return np.linalg.norm(d - s[..., None] * axis, axis=-1) - big_r - r


def obstacle_distance(c: np.ndarray, r: np.ndarray, kind: int, p: np.ndarray, quaternion: np.ndarray,
                      size: np.ndarray) -> np.ndarray:
    """Signed distance of arm spheres (c (..., 3), r (...)) to one obstacle (shared.world: kind 0 sphere, 1 box,
    2 capsule; p broadcastable to c)."""
    rot = quat_wxyz_matrix(quaternion)
    if kind == 1:
        return sphere_box_distance(c, r, p, rot, np.asarray(size))
    if kind == 2:
        return sphere_capsule_distance(c, r, p, rot[:, 2], size[0], size[1])
    return sphere_sphere_distance(c, r, p, size[0])


def collision_pair_cost(d: np.ndarray, cfg: Config) -> np.ndarray:
    """w (margin - d)^2 / margin^2 for d < margin (0 beyond), plus contact_cost for d < 0."""
    c = cfg.cost.collision
    x = np.maximum(c.margin_m - d, 0.0) / c.margin_m
    return c.weight * x * x + np.where(d < 0.0, c.contact_cost, 0.0)


def arm_sphere_centres(chain: KinematicChain, spheres, theta: np.ndarray) -> np.ndarray:
    """World centres (..., S, 3) of the link spheres (shared.link_spheres.JointSpheres: centres in their parent
    joints' frames, Pinocchio joint 1..nj) at joint angles theta (..., nj)."""
    rots, origins = joint_frames(chain, theta)
    j = np.asarray(spheres.joint) - 1
    return np.einsum("...sab,sb->...sa", rots[..., j, :, :], spheres.centre) + origins[..., j, :]


def collision_cost(chain: KinematicChain, spheres, world, theta: np.ndarray, t: np.ndarray, cfg: Config
                   ) -> np.ndarray:
    """The obstacle collision term of each predicted state (N, K) (kernels/collision.py; not in the paper): the
    sum over arm spheres and active obstacles, each obstacle at p + v t_k, of collision_pair_cost. ``world`` is a
    shared.world.WorldArrays; theta (N, K, nj), t (K,)."""
    centres = arm_sphere_centres(chain, spheres, theta)  # (N, K, S, 3)
    total = np.zeros(theta.shape[:-1])
    for o in range(world.count):
        p = world.position[o] + t[:, None] * world.velocity[o]  # (K, 3): predicted at each step's time
        d = obstacle_distance(centres, spheres.radius, int(world.kind[o]), p[None, :, None, :],
                              world.quaternion[o], world.size[o])
        total += collision_pair_cost(d, cfg).sum(axis=-1)
    return total


def self_distance_cost(chain: KinematicChain, spheres: SelfSpheres, theta: np.ndarray, dtheta: np.ndarray,
                       cfg: Config) -> np.ndarray:
    """The self-distance term of each predicted state (...) (kernels/self_distance.py; not in the paper): at the
    rest configuration q + dq (T_lag + 1 / k_d) + dq |dq| / (2 a) clipped to the limits, the sum over the robot's
    sphere pairs of weight ((m - d) / e)^2 for d < m, m = safety.self_margin_m + e, e = extra_margin_m."""
    c, s = cfg.cost.self_distance, cfg.safety
    rest = theta + dtheta * (s.guard_lag_s + 1.0 / cfg.brake.kd) + dtheta * np.abs(dtheta) * (0.5 / s.guard_decel)
    rest = np.clip(rest, chain.lower_rad, chain.upper_rad)
    rots, origins = joint_frames(chain, rest)  # (..., nj, 3, 3), (..., nj, 3)
    eye = np.broadcast_to(np.eye(3), rots.shape[:-3] + (1, 3, 3))
    rots = np.concatenate([eye, rots], axis=-3)  # frame 0: the base
    origins = np.concatenate([np.zeros(origins.shape[:-2] + (1, 3)), origins], axis=-2)
    f = np.asarray(spheres.frame)
    world = np.einsum("...sab,sb->...sa", rots[..., f, :, :], spheres.centre) + origins[..., f, :]
    a, b = spheres.pairs[:, 0], spheres.pairs[:, 1]
    d = np.linalg.norm(world[..., a, :] - world[..., b, :], axis=-1) - spheres.radius[a] - spheres.radius[b]
    x = np.maximum(s.self_margin_m + c.extra_margin_m - d, 0.0) / c.extra_margin_m
    return (c.weight * x * x).sum(axis=-1)


def strided_weights(cfg: Config) -> np.ndarray:
    """(K,) how many steps the self-collision and manipulability values at each step stand for (CostConfig)."""
    k1, stride = cfg.mppi.fine_steps, cfg.cost.fine_stride
    step = np.arange(1, cfg.mppi.steps + 1)
    fine = np.where(step % stride == 0, stride, np.where(step == k1, k1 % stride, 0))
    return np.where(step > k1, 1, fine).astype(np.float64)


def guide_weight(cfg: Config, e_cur: float, goal_vel: np.ndarray | None = None) -> float:
    """The guide term's weight at the measured e_cur (kernels/costs.py guide_weight): w_guide e^2 / (e^2 + fade^2),
    w_guide without a fade, 0 when neither the informed samples nor the goal-time target is on, and 0 for a moving
    goal (``goal_vel`` not zero) unless mppi.goal_ik.moving_goal_guide."""
    m = cfg.mppi
    w = m.informed.guide_w if "on" in (m.informed.mode, m.goal_ik.mode) else 0.0
    if goal_vel is not None and np.any(np.asarray(goal_vel) != 0.0) and not m.goal_ik.moving_goal_guide:
        w = 0.0
    if m.informed.guide_fade <= 0.0:
        return w
    return w * e_cur * e_cur / (e_cur * e_cur + m.informed.guide_fade ** 2)


def goal_along_velocity(goal_pos: np.ndarray, goal_rot: np.ndarray, goal_vel: np.ndarray | None, t: np.ndarray,
                        cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """The goal of each prediction step (K,) of a moving goal: tau = min(t_k, cost.tracking.lookahead_s) ahead along
    its velocity (6: linear, angular, base frame), p + v tau and Exp(w tau) R (Rodrigues); (K, 3), (K, 3, 3)."""
    vel = np.zeros(6) if goal_vel is None else np.asarray(goal_vel, dtype=np.float64)
    tau = np.minimum(t, cfg.cost.tracking.lookahead_s)
    pos = goal_pos[None, :] + tau[:, None] * vel[None, :3]
    r = tau[:, None] * vel[None, 3:]  # (K, 3) rotation vectors
    angle = np.linalg.norm(r, axis=-1)
    k = np.zeros((len(t), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = r[:, 2], -r[:, 1], r[:, 0]
    safe = np.where(angle > 0.0, angle, 1.0)
    a = np.where(angle > 0.0, np.sin(safe) / safe, 0.0)
    c = np.where(angle > 0.0, (1.0 - np.cos(safe)) / safe ** 2, 0.0)
    exp = np.eye(3)[None] + a[:, None, None] * k + c[:, None, None] * (k @ k)
    return pos, exp @ goal_rot


def solve(chain: KinematicChain, cfg: Config, q0: np.ndarray, dq0: np.ndarray, goal_pos: np.ndarray,
          goal_rot: np.ndarray, u: np.ndarray, du: np.ndarray, net: SelfCollisionNet | None = None,
          guide: np.ndarray | None = None, world=None, spheres=None,
          goal_vel: np.ndarray | None = None, self_spheres: SelfSpheres | None | str = "auto") -> ReferenceResult:
    """One solve given the sampled offsets ``du`` (N, M) and, when the self-collision term is on, the network:
    paper Algorithm 2 for ``mppi.method = "single_instance"`` (M = nj), Algorithm 1 for "conventional" (M = K nj)
    and the two-knot spline for "spline" (M = 2 nj). ``u`` (M,) is the warm start. ``guide``: the goal-time
    target q* (mppi.goal_ik.mode = "on"; solved when the goal changed, so not a function of this state). The obstacle
    collision term needs the world (shared.world.WorldArrays) and the arm's link spheres
    (shared.link_spheres.JointSpheres); without either it is 0. ``goal_vel`` (6): a moving goal's velocity; each
    step's tracking cost takes the goal along it (goal_along_velocity); e_cur, the informed IK and q* the goal now.
    ``self_spheres``: the self-distance term's spheres and pairs ("auto": the robot's, self_distance_spheres; None:
    no such term)."""
    m = cfg.mppi
    rot0, pos0 = forward_kinematics(chain, q0)
    e_pos0, e_ori0 = pose_errors(rot0, pos0, goal_rot, goal_pos)
    e_cur = float(e_pos0 + cfg.horizon.ori_weight * e_ori0)  # eq. 26
    dt2 = dynamic_dt2(e_cur, cfg)  # eq. 27
    t = step_times(dt2, cfg)

    # eq. 16 with Algorithm 3-1's u* + du_n (or the baselines' trajectories)
    theta, dtheta = predicted_trajectory(m.method, q0, dq0, u[None, :] + du, t)
    rot, pos, axes, origins = forward_kinematics_with_joints(chain, theta)
    step_pos, step_rot = goal_along_velocity(goal_pos, goal_rot, goal_vel, t, cfg)  # (K, 3), (K, 3, 3)
    e_pos, e_ori = pose_errors(rot, pos, step_rot, step_pos)
    if cfg.cost.tracking.form == "eq43":
        tracking = storm_tracking_cost(rot, pos, step_rot, step_pos, cfg)
    elif cfg.cost.tracking.form == "eq41":
        tracking = quadratic_tracking_cost(pos, step_pos, cfg)
    else:
        tracking = tracking_cost(e_pos, e_ori, cfg)
    w_guide = guide_weight(cfg, e_cur, goal_vel)
    guide_term = np.zeros(e_pos.shape)
    if w_guide > 0.0:  # the joint-space pull toward the informed IK target or the goal-time q* (not in the paper)
        if m.goal_ik.mode == "on" and guide is None:
            raise ValueError("mppi.goal_ik.mode is on: pass the goal-time target q* as guide")
        target = guide if m.goal_ik.mode == "on" else informed_target(chain, cfg, q0, goal_pos, goal_rot)
        guide_term = w_guide * ((theta - target) ** 2).sum(axis=-1)
    lim_pos, lim_vel = limit_costs(theta, dtheta, chain, cfg)
    mani = manipulability(axes, origins, pos) if cfg.cost.manipulability.enabled else np.zeros(e_pos.shape)
    stride_w = strided_weights(cfg)[None, :]
    obstacles = np.zeros(e_pos.shape)
    if cfg.cost.collision.enabled and world is not None and spheres is not None and world.count > 0:
        on = stride_w[0] > 0  # evaluated on the strided steps only, as the expensive terms
        obstacles[:, on] = collision_cost(chain, spheres, world, theta[:, on], t[on], cfg)
    self_distance = np.zeros(e_pos.shape)
    if self_spheres == "auto":
        self_spheres = self_distance_spheres(cfg)
    if cfg.cost.self_distance.enabled and self_spheres is not None:
        on = stride_w[0] > 0  # on the strided steps, as the other expensive terms
        self_distance[:, on] = self_distance_cost(chain, self_spheres, theta[:, on], dtheta[:, on], cfg)
    terms = np.stack(cost_terms.in_order({  # (N, K, T) in the table's order
        "tracking": tracking,  # eq. 28 (or eq. 43, or eq. 41-42)
        "damping": damping_cost(dtheta, e_cur, cfg, damping_reference(chain, cfg, q0, goal_vel)),  # eq. 29
        "limit_pos": lim_pos,  # eq. 32
        "limit_vel": lim_vel,  # eq. 33
        "self_collision": stride_w * self_collision_cost(theta, net, cfg),  # eq. 34
        "manipulability": stride_w * manipulability_cost(mani, cfg),  # eq. 35
        "centering": centering_cost(theta, chain, cfg),  # eq. 36-37
        "guide": guide_term,  # not in the paper
        "collision": stride_w * obstacles,  # not in the paper (obstacles)
        "self_distance": stride_w * self_distance,  # not in the paper (the robot's self-distance brake)
    }), axis=-1)  # their sum is c_{n,t_k} of eq. 12 (plus the guide and the obstacles, not in the paper)
    discount = m.discount ** np.arange(1, m.steps + 1)  # gamma^k, k = 1..K
    term_costs = (terms * discount[None, :, None]).sum(axis=1)  # (N, T)
    costs = term_costs.sum(axis=1)  # eq. 18

    r = np.tile(np.asarray(m.control_cost), du.shape[1] // len(m.control_cost))  # R per control step
    comp = (0.5 * (1.0 - 1.0 / m.exploration) * np.einsum("nj,j,nj->n", du, r, du)
            + du @ (r * u) + 0.5 * u @ (r * u))
    compensated = costs + comp  # eq. 24
    compensated = np.where(np.isfinite(compensated), compensated, np.inf)  # NaN never wins

    u_new, w, finite, lam = update(compensated, u, du, cfg)
    ess = float(1.0 / (w @ w)) if finite else 0.0  # effective sample size of eq. 25's weights
    return ReferenceResult(u_new, costs, compensated, term_costs, w, e_cur, dt2, float(t[-1]), finite, ess, lam)


def stop_bound_box(bound, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) per joint: the solver's stop bound (``bound``: shared.stop_bound.StopBound; mppi.stop_bound, not in
    the paper) at the measured (q, dq): dq + a dt within [-min(v(q - lower), v_max), min(v(upper - q), v_max)],
    v(s) = a (sqrt(T^2 + 2 s / a) - T), each end within +-a_max (kernels/stop_bound.py)."""
    def speed(s):
        s = np.maximum(s, 0.0)
        return bound.decel * (np.sqrt(bound.lag_s ** 2 + 2.0 * s / bound.decel) - bound.lag_s)

    v_hi = np.minimum(speed(bound.upper - q), bound.v_max)
    v_low = -np.minimum(speed(q - bound.lower), bound.v_max)
    a = bound.a_max
    return np.clip((v_low - dq) / bound.dt_s, -a, a), np.clip((v_hi - dq) / bound.dt_s, -a, a)


def project_first_step(bound, q: np.ndarray, dq: np.ndarray, u: np.ndarray, du: np.ndarray) -> np.ndarray:
    """``du`` (N, M) with each sample's first-step acceleration u_j + du_nj (j < nj) projected onto
    stop_bound_box (the upper end winning where the ends cross) and stored back as an offset from u_j; the other
    control steps as they were."""
    nj = len(q)
    lo, hi = stop_bound_box(bound, q, dq)
    a = u[None, :nj] + du[:, :nj]
    projected = np.minimum(np.maximum(a, lo), hi)
    out = du.copy()
    out[:, :nj] = np.where(projected != a, projected - u[None, :nj], du[:, :nj])
    return out


def update(compensated: np.ndarray, u: np.ndarray, du: np.ndarray, cfg: Config
           ) -> tuple[np.ndarray, np.ndarray, bool, float]:
    """Eq. 25 from the compensated costs S~ (N,): (u* clamped to +-ddq_max, normalised weights, finite, the lambda
    used). With no finite S~, u* = u and the weights are 0."""
    m = cfg.mppi
    compensated = np.where(np.isfinite(compensated), compensated, np.inf)
    finite = bool(np.isfinite(compensated).any())
    lam = m.temperature  # mppi.temperature_mode = "fixed": the paper's lambda
    if m.temperature_mode == "relative":  # lambda = kappa * (mean of the finite S~ - min S~), 1 when that is 0
        gap = compensated[np.isfinite(compensated)] - compensated.min() if finite else np.zeros(0)
        lam = m.temperature_relative * gap.mean() if finite and gap.sum() > 0 else 1.0
    if finite:
        w = np.exp(-(compensated - compensated.min()) / lam)  # eq. 25
        w = w / w.sum()
        u_new = np.clip(u + w @ du, -m.ddq_max, m.ddq_max)
    else:
        w = np.zeros(du.shape[0])
        u_new = u.copy()
    return u_new, w, finite, lam



def rotation_vector(r: np.ndarray) -> np.ndarray:
    """log(r) of a rotation matrix as angle * axis (kernels/informed.py's rotation_vector)."""
    w = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    c = np.clip(0.5 * (np.trace(r) - 1.0), -1.0, 1.0)
    s = np.linalg.norm(w)
    return w if s < 1e-9 else w * (np.arctan2(s, c) / s)


def dls_step(chain: KinematicChain, q: np.ndarray, goal_pos: np.ndarray, goal_rot: np.ndarray,
             mu: float) -> np.ndarray:
    """One damped least-squares step J^T (J J^T + mu^2 I)^-1 e_6d toward the goal at q (kernels/informed.py)."""
    rot, tip, axes, origins = forward_kinematics_with_joints(chain, q)
    e = np.concatenate([goal_pos - tip, rotation_vector(goal_rot @ rot.T)])
    jac = jacobian(axes, origins, tip)
    return jac.T @ np.linalg.solve(jac @ jac.T + mu ** 2 * np.eye(6), e)


def informed_target(chain: KinematicChain, cfg: Config, q0: np.ndarray, goal_pos: np.ndarray,
                    goal_rot: np.ndarray) -> np.ndarray:
    """q_IK: mppi.informed.iterations damped least-squares steps from q0, each projected into the limits less
    mppi.informed.limit_margin_rad."""
    m = cfg.mppi
    q = np.asarray(q0, dtype=np.float64).copy()
    lo, hi = chain.lower_rad + m.informed.limit_margin_rad, chain.upper_rad - m.informed.limit_margin_rad
    for _ in range(m.informed.iterations):
        q = q + dls_step(chain, q, goal_pos, goal_rot, m.informed.damping)
        q = np.where(lo < hi, np.clip(q, lo, hi), q)
    return q


def informed_accelerations(chain: KinematicChain, cfg: Config, q0: np.ndarray, dq0: np.ndarray,
                           goal_pos: np.ndarray, goal_rot: np.ndarray, horizon_s: float,
                           target: np.ndarray | None = None) -> np.ndarray:
    """The informed samples' constant accelerations (mppi.informed.mode), (1 + len(mppi.informed.fractions), nj):
    braking -dq0 / t_K, then for each fraction f the landing a = 2 (d - t dq0) / t^2 at t = f t_K on d = q_IK - q0,
    q_IK after mppi.informed.iterations projected damped least-squares steps, or ``target`` (the goal-time q* with
    mppi.goal_ik.mode = "on"); each clamped to +-ddq_max."""
    m = cfg.mppi
    if m.goal_ik.mode == "on" and target is None:
        raise ValueError("mppi.goal_ik.mode is on: pass the goal-time target q* as target")
    q_ik = target if m.goal_ik.mode == "on" else informed_target(chain, cfg, q0, goal_pos, goal_rot)
    d = q_ik - q0
    rows = [-dq0 / horizon_s]
    for f in m.informed.fractions:
        t = f * horizon_s
        rows.append(2.0 * (d - t * dq0) / (t * t))
    return np.clip(np.array(rows), -m.ddq_max, m.ddq_max)


# -- the goal-time joint target q* (mppi.goal_ik.mode; kernels/goal_ik.py) ---------------------------------------------

class GoalIkResult(NamedTuple):
    q: np.ndarray  # (R, nj) every restart's final configuration
    pos_err: np.ndarray  # (R,) its position error [m]
    rot_err: np.ndarray  # (R,) its rotation angle error [rad]
    scores: np.ndarray  # (R,) the selection score, 1e30 where not a candidate
    best: int  # the chosen restart
    converged: bool  # False: no candidate, q* is the smallest-error restart
    target: np.ndarray  # (nj,) q*
    path_hits: int  # network-colliding points on the straight joint line q0 -> q*
    candidates: int  # restarts that converged and are free by the network


def rotation_vectors(r: np.ndarray) -> np.ndarray:
    """rotation_vector for a stack of rotations (..., 3, 3) -> (..., 3)."""
    w = 0.5 * np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    c = np.clip(0.5 * (np.trace(r, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    s = np.linalg.norm(w, axis=-1)
    scale = np.where(s < 1e-9, 1.0, np.arctan2(s, c) / np.where(s < 1e-9, 1.0, s))
    return w * scale[..., None]


def _clamp_into_limits(chain: KinematicChain, q: np.ndarray, margin: float) -> np.ndarray:
    lo, hi = chain.lower_rad + margin, chain.upper_rad - margin
    return np.where(lo < hi, np.clip(q, lo, hi), q)


def dls_ik(chain: KinematicChain, q: np.ndarray, goal_pos: np.ndarray, goal_rot: np.ndarray, iterations: int,
           damping: float, max_step: float, limit_margin: float) -> np.ndarray:
    """The damped least-squares IK of kernels/goal_ik.py from the start configurations q (..., nj) to the pose
    (goal_pos (..., 3) or (3,), goal_rot (3, 3)): ``iterations`` steps q += J^T (J J^T + mu^2 I)^-1 e_6d (mu =
    ``damping``), the largest joint entry of each step scaled down to ``max_step``, q projected into the limits
    less ``limit_margin`` (first too). Returns the final q (..., nj). The goal-time target (:func:`goal_ik`) and
    the scenarios' nearest-safe-pose search (harness.scenarios) both run it."""
    q = _clamp_into_limits(chain, q, limit_margin)
    eye = np.eye(6)
    for _ in range(iterations):
        rot, tip, axes, origins = forward_kinematics_with_joints(chain, q)
        e = np.concatenate([goal_pos - tip, rotation_vectors(goal_rot @ rot.swapaxes(-1, -2))], axis=-1)
        jac = jacobian(axes, origins, tip)  # (..., 6, nj)
        y = np.linalg.solve(jac @ jac.swapaxes(-1, -2) + damping ** 2 * eye, e[..., None])
        step = (jac.swapaxes(-1, -2) @ y)[..., 0]
        biggest = np.abs(step).max(axis=-1, keepdims=True)
        step = step * np.where(biggest > max_step, max_step / np.maximum(biggest, 1e-300), 1.0)
        q = _clamp_into_limits(chain, q + step, limit_margin)
    return q


def goal_ik(chain: KinematicChain, cfg: Config, q0: np.ndarray, goal_pos: np.ndarray, goal_rot: np.ndarray,
            net: SelfCollisionNet | None = None, seeds: np.ndarray | None = None) -> GoalIkResult:
    """The multi-start damped least-squares IK of kernels/goal_ik.py and its choice of q* (the score in that
    module's docstring), vectorised over the restarts."""
    m = cfg.mppi
    seeds = goal_ik_seeds(chain, cfg) if seeds is None else np.array(seeds, dtype=np.float64)
    seeds[0] = q0
    q = dls_ik(chain, seeds, goal_pos, goal_rot, m.goal_ik.iterations, m.goal_ik.damping, m.goal_ik.max_step_rad,
               m.goal_ik.limit_margin_rad)
    rot, tip, axes, origins = forward_kinematics_with_joints(chain, q)
    pos_err = np.linalg.norm(goal_pos - tip, axis=-1)
    rot_err = np.linalg.norm(rotation_vectors(goal_rot @ rot.swapaxes(-1, -2)), axis=-1)

    use_net = cfg.cost.self_collision.enabled and net is not None
    candidate = (pos_err < m.goal_ik.tol_m) & (rot_err < m.goal_ik.tol_rad)
    if use_net:
        candidate &= ~net.colliding(q)
    d = (q - q0) / chain.dq_max_rad_s
    margin = np.minimum(q - chain.lower_rad, chain.upper_rad - q)
    short = np.maximum(0.0, 1.0 - margin / m.goal_ik.margin_ref_rad)
    score = ((d * d).sum(axis=-1) + m.goal_ik.w_margin * (short * short).sum(axis=-1)
             + m.goal_ik.w_mani * np.maximum(0.0, 1.0 - manipulability(axes, origins, tip) / m.goal_ik.mani_ref))
    hits = np.zeros(len(q), dtype=int)
    if use_net:
        f = np.arange(1, m.goal_ik.path_points + 1) / m.goal_ik.path_points
        line = q0 + f[None, :, None] * (q - q0)[:, None, :]  # (R, P, nj)
        hits = net.colliding(line.reshape(-1, chain.dof)).reshape(len(q), -1).sum(axis=-1)
        score = score + m.goal_ik.w_path * hits / m.goal_ik.path_points
    scores = np.where(candidate, score, 1e30)
    if candidate.any():
        best, converged = int(np.argmin(scores)), True
    else:
        best, converged = int(np.argmin(pos_err + rot_err)), False
    return GoalIkResult(q, pos_err, rot_err, scores, best, converged, q[best].copy(),
                        int(hits[best]) if converged else 0, int(candidate.sum()))
