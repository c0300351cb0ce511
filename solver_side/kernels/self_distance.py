"""The self-distance cost (not in the paper): the solver keeps the arm clear of the robot's self-distance brake
(robot_side/self_guard.py), so that with an honest solver that brake stays a last resort.

The robot brakes when the clearance between its link spheres, taken where the arm would come to rest if it braked
now, falls below safety.self_margin_m. This term asks the same question of every strided predicted state
(theta, dtheta) of a rollout, with the robot's own numbers: per joint

    q_rest = theta + dtheta (T_lag + 1 / k_d) + dtheta |dtheta| / (2 a)          clipped to the joint limits

(a = safety.guard_decel, T_lag = safety.guard_lag_s, k_d = brake.kd), the spheres placed there, and over the
robot's sphere pairs (the links that can meet: shared/self_spheres.py, so the two sides check the same pairs) it adds

    weight ((m - d) / e)^2 for each pair of clearance d = |c_a - c_b| - r_a - r_b < m,  m = self_margin_m + e

with e = cost.self_distance.extra_margin_m: 0 beyond m, ``weight`` at the robot's margin, growing inside it. The
state's sum enters eq. 18 like eq. 34's term, discounted and on the same stride (costs.strided_weight).

Per state: one walk of the chain at q_rest placing the spheres that are in some pair (frame 0 the fixed base,
frame j + 1 the chain's joint j) and each frame's bounding sphere; then the pairs, grouped by the two frames their
spheres ride on. What is skipped costs exactly 0 (no pair can be closer than the bounding spheres): a group whose
two bounding spheres are more than m apart; within a group, a sphere more than m from the other frame's bounding
sphere, with all its pairs; a pair whose squared distance is beyond (m + r_a + r_b)^2 (no square root). The NumPy
twin is solver_side.reference.self_distance_cost (every pair, nothing skipped).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from shared.errors import ModelError
from shared.arms.base import KinematicChain, _rotation_z_to
from .dtypes import np_scalar, scalar, vec3
from .kinematics import ZERO, Chain, link_position, link_rotation
from .self_collision import MAX_DOF, vec8

MAX_SPHERES = 64  # spheres the kernel places per state (those in some pair: the FR3 36 of its 44, the UR5 30)
vec_centres = wp.types.vector(length=MAX_SPHERES * 3, dtype=scalar)  # the spheres' world centres at one state
vec_bounds = wp.types.vector(length=(MAX_DOF + 1) * 3, dtype=scalar)  # each frame's bounding centre, in the world


@wp.struct
class SelfDistanceParams:
    """The robot's spheres and pairs (constant for a run) and the term's settings."""

    on: int  # 1: cost.self_distance.enabled and the arm has link spheres
    weight: scalar
    margin: scalar  # m = safety.self_margin_m + extra_margin_m [m]
    extra: scalar  # e = extra_margin_m [m]
    stop_s: scalar  # T_lag + 1 / k_d [s]
    inv_2a: scalar  # 1 / (2 guard_decel) [s^2/rad]
    frame_start: wp.array(dtype=int)  # (dof + 2,): frame f holds spheres frame_start[f] .. frame_start[f + 1] - 1
    centre: wp.array(dtype=vec3)  # (S,) [m] in its frame (the z-aligned chain of kinematics.py), sorted by frame
    radius: wp.array(dtype=scalar)  # (S,) [m]
    bound_centre: wp.array(dtype=vec3)  # (dof + 1,) a sphere holding all of a frame's spheres, in that frame [m]
    bound_radius: wp.array(dtype=scalar)  # (dof + 1,) [m]
    group_start: wp.array(dtype=int)  # (G + 1,): group g holds pairs group_start[g] .. group_start[g + 1] - 1
    group_a: wp.array(dtype=int)  # (G,) the lower frame of group g's pairs
    group_b: wp.array(dtype=int)  # (G,) the higher frame
    pair_a: wp.array(dtype=int)  # (P,) the sphere on group_a's frame
    pair_b: wp.array(dtype=int)  # (P,) the sphere on group_b's frame


class SelfPairs:
    """The robot's self-distance spheres and pairs as the kernel holds them (host arrays, float64).

    Args:
        frame: (S,) each sphere's Pinocchio joint (0: the fixed base), as shared.self_spheres.SelfSpheres.frame.
        centre: (S, 3) [m] in that joint's frame (Pinocchio's); radius: (S,) [m].
        pairs: (P, 2) the sphere pairs the robot's guard checks (shared.self_spheres: SelfClearance.pairs).
        chain: the solver's chain (whose joint frames the kernel turns onto z: the centres are turned with them).
    """

    def __init__(self, frame, centre, radius, pairs, chain: KinematicChain) -> None:
        frame = np.asarray(frame, dtype=np.int64)
        dof = chain.dof
        if frame.size and (frame.min() < 0 or frame.max() > dof):
            raise ModelError(f"self-distance spheres on joints {sorted(set(frame.tolist()))}: expected 0 (the base) "
                             f"..{dof} of the solver's chain")
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        used = np.zeros(len(frame), dtype=bool)
        used[pairs.ravel()] = True  # a sphere in no pair is not placed (the FR3's links 3 and 4: 8 of 44)
        order = np.flatnonzero(used)[np.argsort(frame[used], kind="stable")]  # kernel sphere i: given order[i]
        if len(order) > MAX_SPHERES:
            raise ModelError(f"{len(order)} self-distance spheres: the kernel places at most {MAX_SPHERES}")
        position = np.full(len(frame), -1)
        position[order] = np.arange(len(order))
        frame = frame[order]
        self.frame = frame
        self.frame_start = np.searchsorted(frame, np.arange(dof + 2)).astype(np.int32)
        centre = np.asarray(centre, dtype=float).reshape(-1, 3)[order]
        self.centre = np.array([c if f == 0 else _rotation_z_to(chain.axis[f - 1]).T @ c
                                for f, c in zip(frame, centre, strict=True)]).reshape(-1, 3)
        self.radius = np.asarray(radius, dtype=float)[order]
        pairs = position[pairs]
        a, b = pairs[:, 0], pairs[:, 1]
        swap = frame[a] > frame[b]
        a, b = np.where(swap, b, a), np.where(swap, a, b)  # pair_a on the lower frame
        order = np.lexsort((b, a, frame[b], frame[a]))
        self.pair_a, self.pair_b = a[order], b[order]
        keys = np.stack([frame[self.pair_a], frame[self.pair_b]], axis=1)
        first = np.ones(len(keys), dtype=bool)
        first[1:] = np.any(keys[1:] != keys[:-1], axis=1)
        starts = np.flatnonzero(first)
        self.group_start = np.append(starts, len(keys)).astype(np.int32)
        self.group_a, self.group_b = keys[starts, 0].astype(np.int32), keys[starts, 1].astype(np.int32)
        self.bound_centre = np.zeros((dof + 1, 3))
        self.bound_radius = np.zeros(dof + 1)
        for f in range(dof + 1):
            mine = frame == f
            if np.any(mine):
                c = 0.5 * (self.centre[mine].min(axis=0) + self.centre[mine].max(axis=0))
                self.bound_centre[f] = c
                self.bound_radius[f] = float(np.max(np.linalg.norm(self.centre[mine] - c, axis=1) + self.radius[mine]))

    @property
    def pairs(self) -> int:
        return len(self.pair_a)


def make_self_distance_params(cfg, spheres: SelfPairs | None, device) -> SelfDistanceParams:
    """The kernel's settings (``spheres`` None: the arm has none or the term is off; the term stays 0)."""
    c, s = cfg.cost.self_distance, cfg.safety
    p = SelfDistanceParams()
    p.on = int(c.enabled and spheres is not None and spheres.pairs > 0)
    p.weight = c.weight
    p.extra = c.extra_margin_m
    p.margin = s.self_margin_m + c.extra_margin_m
    p.stop_s = s.guard_lag_s + 1.0 / cfg.brake.kd
    p.inv_2a = 0.5 / s.guard_decel
    on = spheres is not None and spheres.pairs > 0

    def arr(values, fallback, dtype):
        host = np.asarray(values if on else fallback)
        if dtype is vec3:
            host = host.astype(np_scalar)
        return wp.array(host, dtype=dtype, device=device)

    p.frame_start = arr(spheres.frame_start if on else None, np.zeros(1, dtype=np.int32), int)
    p.centre = arr(spheres.centre if on else None, np.zeros((1, 3)), vec3)
    p.radius = arr(spheres.radius if on else None, np.zeros(1), scalar)
    p.bound_centre = arr(spheres.bound_centre if on else None, np.zeros((1, 3)), vec3)
    p.bound_radius = arr(spheres.bound_radius if on else None, np.zeros(1), scalar)
    p.group_start = arr(spheres.group_start if on else None, np.zeros(1, dtype=np.int32), int)
    p.group_a = arr(spheres.group_a if on else None, np.zeros(1, dtype=np.int32), int)
    p.group_b = arr(spheres.group_b if on else None, np.zeros(1, dtype=np.int32), int)
    p.pair_a = arr(spheres.pair_a.astype(np.int32) if on else None, np.zeros(1, dtype=np.int32), int)
    p.pair_b = arr(spheres.pair_b.astype(np.int32) if on else None, np.zeros(1, dtype=np.int32), int)
    return p


@wp.func
def rest_angle(theta: scalar, dtheta: scalar, lower: scalar, upper: scalar, stop_s: scalar, inv_2a: scalar) -> scalar:
    """One joint's q_rest (module docstring): where it stops if the robot brakes from (theta, dtheta)."""
    return wp.clamp(theta + dtheta * stop_s + dtheta * wp.abs(dtheta) * inv_2a, lower, upper)


@wp.func
def self_pair_cost(d: scalar, margin: scalar, extra: scalar, weight: scalar) -> scalar:
    """weight ((m - d) / e)^2 where d < m, else 0."""
    if d >= margin:
        return ZERO
    x = (margin - d) / extra
    return weight * x * x


@wp.func
def self_distance_cost(chain: Chain, sd: SelfDistanceParams, theta: vec8, dtheta: vec8) -> scalar:
    """The self-distance term of one predicted state (module docstring), undiscounted and unstrided."""
    total = ZERO
    if sd.on == 0:
        return total
    # the spheres' world centres at the rest configuration (frame 0, the base, is the world), and each frame's
    # bounding centre
    centres = vec_centres()
    bounds = vec_bounds()
    stop_s = sd.stop_s
    inv_2a = sd.inv_2a
    margin = sd.margin
    weight = sd.weight
    extra = sd.extra
    rot = wp.identity(n=3, dtype=scalar)
    pos = vec3(ZERO, ZERO, ZERO)
    for f in range(chain.dof + 1):
        if f > 0:
            j = f - 1
            pos = link_position(rot, pos, chain, j)
            rot = link_rotation(rot, chain, j, rest_angle(theta[j], dtheta[j], chain.lower[j], chain.upper[j],
                                                          stop_s, inv_2a))
        if sd.frame_start[f] < sd.frame_start[f + 1]:
            c = pos + rot * sd.bound_centre[f]
            for r in range(3):
                bounds[3 * f + r] = c[r]
            for i in range(sd.frame_start[f], sd.frame_start[f + 1]):
                c = pos + rot * sd.centre[i]
                for r in range(3):
                    centres[3 * i + r] = c[r]
    for g in range(sd.group_a.shape[0]):
        fa = sd.group_a[g]
        fb = sd.group_b[g]
        gx = bounds[3 * fa] - bounds[3 * fb]
        gy = bounds[3 * fa + 1] - bounds[3 * fb + 1]
        gz = bounds[3 * fa + 2] - bounds[3 * fb + 2]
        near = margin + sd.bound_radius[fa] + sd.bound_radius[fb]
        if gx * gx + gy * gy + gz * gz < near * near:  # else every pair of the group costs 0
            # a group's pairs come sorted by their sphere on fa: one check of that sphere against fb's bounding
            # sphere skips all its pairs at once (each costs 0)
            skip = int(0)
            last = int(-1)
            for i in range(sd.group_start[g], sd.group_start[g + 1]):
                a = sd.pair_a[i]
                if a != last:
                    last = a
                    ex = centres[3 * a] - bounds[3 * fb]
                    ey = centres[3 * a + 1] - bounds[3 * fb + 1]
                    ez = centres[3 * a + 2] - bounds[3 * fb + 2]
                    far = margin + sd.radius[a] + sd.bound_radius[fb]
                    skip = int(ex * ex + ey * ey + ez * ez >= far * far)
                if skip == 0:
                    b = sd.pair_b[i]
                    dx = centres[3 * a] - centres[3 * b]
                    dy = centres[3 * a + 1] - centres[3 * b + 1]
                    dz = centres[3 * a + 2] - centres[3 * b + 2]
                    reach = margin + sd.radius[a] + sd.radius[b]
                    dd = dx * dx + dy * dy + dz * dz
                    if dd < reach * reach:  # else d >= m: 0
                        total += self_pair_cost(wp.sqrt(dd) - sd.radius[a] - sd.radius[b], margin, extra, weight)
    return total


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def self_distance_kernel(chain: Chain, sd: SelfDistanceParams, theta: wp.array2d(dtype=scalar),
                         dtheta: wp.array2d(dtype=scalar), out: wp.array(dtype=scalar)):
    """self_distance_cost of row i's state (tests and diagnostics)."""
    i = wp.tid()
    t = vec8()
    dt = vec8()
    for j in range(chain.dof):
        t[j] = theta[i, j]
        dt[j] = dtheta[i, j]
    out[i] = self_distance_cost(chain, sd, t, dt)


def self_distance_costs(chain: Chain, sd: SelfDistanceParams, theta: np.ndarray, dtheta: np.ndarray,
                        device) -> np.ndarray:
    """Run self_distance_kernel on host rows (n, dof); float64 out, whatever the set."""
    theta = np.atleast_2d(np.asarray(theta, dtype=np_scalar))
    dtheta = np.atleast_2d(np.asarray(dtheta, dtype=np_scalar))
    out = wp.zeros(theta.shape[0], dtype=scalar, device=device)
    wp.launch(self_distance_kernel, dim=theta.shape[0], inputs=[chain, sd, wp.array(theta, dtype=scalar, device=device),
                                                                wp.array(dtheta, dtype=scalar, device=device), out],
              device=device)
    return out.numpy().astype(np.float64)
