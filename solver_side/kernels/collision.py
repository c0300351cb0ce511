"""The obstacle collision cost (issue 15; not in the paper, whose cost of section III-D has no obstacles): the arm as
spheres fixed to its joints (shared.link_spheres), the world's obstacles (shared.world) as signed distances.

For one predicted state at elapsed time t_k (eq. 16's step times) every arm sphere (centre c, radius r) is tested
against every active obstacle predicted at p + v t_k:

    d = signed distance from the sphere to the obstacle (< 0: they overlap)
    cost(d) = w (margin - d)^2 / margin^2 where d < margin (0 beyond), plus contact_cost where d < 0,

summed over all pairs: the state's collision term, which enters eq. 18's sum like the self-collision term (eq. 34),
discounted and on the same stride (costs.strided_weight). Distances (sphere to ...):

    sphere  (centre p, radius R):                  |c - p| - R - r
    box     (centre p, rotation Q, half extents h): the box's signed distance function at Q^T (c - p), minus r
    capsule (segment p +- h z, z = Q's third column, radius R): distance from c to the segment, minus R, minus r

A joint's spheres and an obstacle are skipped together when a sphere around all of the joint's spheres and a sphere
around the obstacle are farther apart than the margin, and one arm sphere when it and that sphere are: every such
pair costs exactly 0 (its distance is at least the spheres' gap). The NumPy twin is
solver_side.reference (collision_cost); docs/collision.md has the reasoning.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from shared.config import Config
from shared.errors import ModelError
from shared.arms.base import KinematicChain, _rotation_z_to
from .dtypes import mat33, np_scalar, scalar, vec3, vec4
from .kinematics import ONE, ZERO, Chain, link_position, link_rotation
from .self_collision import vec8
from .self_distance import SelfDistanceParams, SelfPairs, make_self_distance_params

SPHERE = wp.constant(0)  # shared.world.KINDS
BOX = wp.constant(1)
CAPSULE = wp.constant(2)
TWO = wp.constant(scalar(2.0))


@wp.struct
class CollisionParams:
    """The arm's spheres (constant for a run), the cost's settings, and the planner's world and step-time arrays
    (referenced, not copied: they are filled before each solve)."""

    on: int  # 1: cost.collision.enabled and the arm has spheres
    weight: scalar  # w
    margin: scalar  # [m]
    contact_cost: scalar
    joint_start: wp.array(dtype=int)  # (dof + 1,): chain joint j holds spheres joint_start[j] .. joint_start[j+1]-1
    centre: wp.array(dtype=vec3)  # (S,) [m], in its chain joint's frame (the z-aligned chain of kinematics.py)
    radius: wp.array(dtype=scalar)  # (S,) [m]
    bound_centre: wp.array(dtype=vec3)  # (dof,) [m]: a sphere holding all of joint j's spheres, in its frame
    bound_radius: wp.array(dtype=scalar)  # (dof,) [m] (0 for a joint without spheres)
    count: wp.array(dtype=int)  # (1,): active obstacles (Planner.world_device)
    kind: wp.array(dtype=int)  # (W_MAX,) 0 sphere, 1 box, 2 capsule
    position: wp.array(dtype=vec3)  # (W_MAX,) p [m] at the state's time
    quaternion: wp.array(dtype=vec4)  # (W_MAX,) (w, x, y, z)
    size: wp.array(dtype=vec3)  # (W_MAX,) sphere (R, 0, 0), box (hx, hy, hz), capsule (R, h, 0)
    velocity: wp.array(dtype=vec3)  # (W_MAX,) v [m/s]
    step_time: wp.array(dtype=scalar)  # (K,) t_k [s] of this solve (eq. 16)
    # cost.collision.parallel: 1 when the term is computed by its own stage (collision_stage_kernel and
    # collision_trajectory_stage_kernel in collision_stage.py), which writes each evaluated state's sum into stage_cost;
    # the cost kernels then read it there instead of calling joint_collision_cost
    parallel: int
    evaluated: wp.array(dtype=int)  # (K_eval,) the steps k with strided_weight > 0, ascending (the stage's rows)
    stage_cost: wp.array2d(dtype=scalar)  # (N, K): the stage's collision sum of state (n, k), k in evaluated
    # the self-distance term's spheres and pairs (self_distance.py): the robot's, constant for a run; here so that
    # every cost kernel (and the fleet's, robot_collision_params) carries them
    selfd: SelfDistanceParams


class ArmSpheres:
    """The arm's spheres as the kernels hold them: sorted by chain joint, centres in the z-aligned joint frames,
    and per joint a bounding sphere (host arrays, float64)."""

    def __init__(self, joint_spheres, chain: KinematicChain) -> None:
        dof = chain.dof
        joint = np.asarray(joint_spheres.joint, dtype=np.int64) - 1  # Pinocchio joint 1..nj -> chain joint 0..nj-1
        if joint.size and (joint.min() < 0 or joint.max() >= dof):
            raise ModelError(f"link spheres on joints {sorted(set((joint + 1).tolist()))}: expected joints 1..{dof} "
                             "of the solver's chain (a sphere on the fixed base never moves)")
        order = np.argsort(joint, kind="stable")
        self.order = order  # kernel sphere i is joint_spheres' sphere order[i]
        self.joint = joint[order]
        centre = np.asarray(joint_spheres.centre, dtype=float)[order]
        # the kernels' chain turns joint j's frame by Q_j (KinematicChain.z_aligned): c' = Q_j^T c
        self.centre = np.array([_rotation_z_to(chain.axis[j]).T @ c for j, c in zip(self.joint, centre, strict=True)]
                               ).reshape(-1, 3)
        self.radius = np.asarray(joint_spheres.radius, dtype=float)[order]
        self.joint_start = np.searchsorted(self.joint, np.arange(dof + 1)).astype(np.int32)
        self.bound_centre = np.zeros((dof, 3))
        self.bound_radius = np.zeros(dof)
        for j in range(dof):
            mine = self.joint == j
            if np.any(mine):
                c = 0.5 * (self.centre[mine].min(axis=0) + self.centre[mine].max(axis=0))
                self.bound_centre[j] = c
                self.bound_radius[j] = float(np.max(np.linalg.norm(self.centre[mine] - c, axis=1)
                                                    + self.radius[mine]))

    @property
    def count(self) -> int:
        return len(self.radius)


def make_collision_params(cfg: Config, spheres: ArmSpheres | None, world, step_time: wp.array,
                          device, parallel: bool = False, samples: int = 1,
                          evaluated: np.ndarray | None = None,
                          self_spheres: SelfPairs | None = None) -> CollisionParams:
    """The kernels' collision settings: ``spheres`` (None: the arm has none, the term stays 0), ``world`` the
    solve's WorldDevice and ``step_time`` its (K,) step times, both referenced. ``parallel``: the term comes from
    the collision stage (cost.collision.parallel resolved), whose rows are the ``evaluated`` steps (the k with
    strided_weight > 0) of ``samples`` rollouts; its (samples, K) buffer is allocated here. ``self_spheres``: the
    robot's self-distance spheres and pairs (None: no self-distance term)."""
    c = cfg.cost.collision
    p = CollisionParams()
    p.on = int(c.enabled and spheres is not None and spheres.count > 0)
    p.parallel = int(parallel and p.on != 0)
    rows = np.asarray(evaluated if evaluated is not None else [0], dtype=np.int32)
    p.evaluated = wp.array(rows if p.parallel else np.zeros(1, dtype=np.int32), dtype=int, device=device)
    p.stage_cost = wp.zeros((samples, step_time.shape[0]) if p.parallel else (1, 1), dtype=scalar, device=device)
    p.weight = c.weight
    p.margin = c.margin_m
    p.contact_cost = c.contact_cost
    n = spheres.count if spheres is not None else 0
    dof = len(spheres.bound_radius) if spheres is not None else 1
    centre = spheres.centre if n else np.zeros((1, 3))
    radius = spheres.radius if n else np.zeros(1)
    start = spheres.joint_start if spheres is not None else np.zeros(dof + 1, dtype=np.int32)
    p.joint_start = wp.array(start, dtype=int, device=device)
    p.centre = wp.array(centre.astype(np_scalar), dtype=vec3, device=device)
    p.radius = wp.array(radius, dtype=scalar, device=device)
    p.bound_centre = wp.array((spheres.bound_centre if spheres is not None else np.zeros((1, 3))).astype(np_scalar),
                              dtype=vec3, device=device)
    p.bound_radius = wp.array(spheres.bound_radius if spheres is not None else np.zeros(1), dtype=scalar,
                              device=device)
    p.count, p.kind, p.position = world.count, world.kind, world.position
    p.quaternion, p.size, p.velocity = world.quaternion, world.size, world.velocity
    p.step_time = step_time
    p.selfd = make_self_distance_params(cfg, self_spheres, device)
    return p


@wp.func
def quat_wxyz_to_matrix(q: vec4) -> mat33:
    """The rotation matrix of a unit quaternion in the project's (w, x, y, z) order."""
    w = q[0]
    x = q[1]
    y = q[2]
    z = q[3]
    return mat33(ONE - TWO * (y * y + z * z), TWO * (x * y - w * z), TWO * (x * z + w * y),
                 TWO * (x * y + w * z), ONE - TWO * (x * x + z * z), TWO * (y * z - w * x),
                 TWO * (x * z - w * y), TWO * (y * z + w * x), ONE - TWO * (x * x + y * y))


@wp.func
def sphere_sphere_distance(c: vec3, r: scalar, p: vec3, big_r: scalar) -> scalar:
    """Signed distance between the sphere (c, r) and the sphere (p, R): |c - p| - R - r."""
    return wp.length(c - p) - big_r - r


@wp.func
def sphere_box_distance(c: vec3, r: scalar, p: vec3, rot: mat33, half: vec3) -> scalar:
    """Signed distance between the sphere (c, r) and the box (centre p, rotation rot, half extents): the box's
    signed distance function (Euclidean outside, minus the depth to the nearest face inside) at c, minus r."""
    local = wp.transpose(rot) * (c - p)
    qx = wp.abs(local[0]) - half[0]
    qy = wp.abs(local[1]) - half[1]
    qz = wp.abs(local[2]) - half[2]
    outside = wp.length(vec3(wp.max(qx, ZERO), wp.max(qy, ZERO), wp.max(qz, ZERO)))
    inside = wp.min(wp.max(qx, wp.max(qy, qz)), ZERO)
    return outside + inside - r


@wp.func
def sphere_capsule_distance(c: vec3, r: scalar, p: vec3, axis: vec3, big_r: scalar, half_length: scalar) -> scalar:
    """Signed distance between the sphere (c, r) and the capsule of radius R around the segment p +- h axis."""
    d = c - p
    s = wp.clamp(wp.dot(d, axis), -half_length, half_length)
    return wp.length(d - s * axis) - big_r - r


@wp.func
def obstacle_distance(c: vec3, r: scalar, kind: int, p: vec3, rot: mat33, size: vec3) -> scalar:
    """Signed distance from the arm sphere (c, r) to one obstacle at p (shared.world's kinds and sizes)."""
    if kind == BOX:
        return sphere_box_distance(c, r, p, rot, size)
    if kind == CAPSULE:
        return sphere_capsule_distance(c, r, p, vec3(rot[0, 2], rot[1, 2], rot[2, 2]), size[0], size[1])
    return sphere_sphere_distance(c, r, p, size[0])


@wp.func
def bounding_radius(kind: int, size: vec3) -> scalar:
    """The radius of a sphere about the obstacle's centre that holds it."""
    if kind == BOX:
        return wp.length(size)
    if kind == CAPSULE:
        return size[0] + size[1]
    return size[0]


@wp.func
def pair_cost(d: scalar, col: CollisionParams) -> scalar:
    """w (margin - d)^2 / margin^2 where d < margin, plus contact_cost where d < 0 (a contact); 0 beyond the
    margin."""
    if d >= col.margin:
        return ZERO
    x = (col.margin - d) / col.margin
    cost = col.weight * x * x
    if d < ZERO:
        cost += col.contact_cost
    return cost


@wp.func
def sphere_world_centre(col: CollisionParams, s: int, rot: mat33, pos: vec3) -> vec3:
    """World centre of arm sphere s, its chain joint's frame at (rot, pos) in the world."""
    return pos + rot * col.centre[s]


@wp.func
def joint_obstacle_cost(col: CollisionParams, j: int, o: int, rot: mat33, pos: vec3, bound_c: vec3, t: scalar,
                        total: scalar) -> scalar:
    """``total`` plus the cost of chain joint j's spheres (its frame at (rot, pos) in the world, bound_c the world
    centre of its bounding sphere) against obstacle o predicted at elapsed time t (p + v t): the pairs added one by
    one in sphere order, so that the inline and the parallel path add the same numbers in the same order."""
    kind = col.kind[o]
    size = col.size[o]
    p = col.position[o] + t * col.velocity[o]
    reach = bounding_radius(kind, size) + col.margin  # a pair farther apart than r + reach costs 0
    gap = bound_c - p
    near = col.bound_radius[j] + reach
    if wp.dot(gap, gap) < near * near:  # else every pair of this joint costs 0
        orot = wp.identity(n=3, dtype=scalar)
        if kind != SPHERE:
            orot = quat_wxyz_to_matrix(col.quaternion[o])
        for s in range(col.joint_start[j], col.joint_start[j + 1]):
            c = sphere_world_centre(col, s, rot, pos)
            r = col.radius[s]
            e = c - p
            if wp.dot(e, e) < (r + reach) * (r + reach):
                total += pair_cost(obstacle_distance(c, r, kind, p, orot, size), col)
    return total


@wp.func
def joint_collision_cost(col: CollisionParams, j: int, rot: mat33, pos: vec3, t: scalar) -> scalar:
    """The collision cost of chain joint j's spheres, its frame at (rot, pos) in the world, against every active
    obstacle predicted at elapsed time t (p + v t): the inline path, obstacle after obstacle in one thread."""
    total = ZERO
    if col.joint_start[j] == col.joint_start[j + 1]:
        return total
    bound_c = pos + rot * col.bound_centre[j]
    for o in range(col.count[0]):
        total = joint_obstacle_cost(col, j, o, rot, pos, bound_c, t, total)
    return total


@wp.func
def state_collision_share(chain: Chain, col: CollisionParams, theta: vec8, t: scalar, lane: int,
                          width: int) -> scalar:
    """The parallel path: lane ``lane`` of ``width``'s share of one predicted state's collision term, the
    obstacles o = lane, lane + width, ... < count against every joint's spheres (the chain walked once per lane,
    as step_terms walks it). With one lane (the CPU without Warp's CPU blocks) this adds exactly what the inline
    path adds, in its order; with a lane per obstacle (CUDA) each lane does one obstacle and the block sums the
    lanes (tile_sum)."""
    total = ZERO
    if lane < col.count[0]:
        rot = wp.identity(n=3, dtype=scalar)
        pos = vec3(ZERO, ZERO, ZERO)
        for j in range(chain.dof):
            pos = link_position(rot, pos, chain, j)
            rot = link_rotation(rot, chain, j, theta[j])
            if col.joint_start[j] != col.joint_start[j + 1]:
                bound_c = pos + rot * col.bound_centre[j]
                part = ZERO  # joint j's share, added to the total as joint_collision_cost's result is
                o = lane
                while o < col.count[0]:
                    part = joint_obstacle_cost(col, j, o, rot, pos, bound_c, t, part)
                    o += width
                total += part
    return total


@wp.func
def collision_time(col: CollisionParams, k: int, stride_w: scalar) -> scalar:
    """t_k when step k's collision term is evaluated (on, obstacles present, a strided step), else -1."""
    if stride_w > ZERO and col.on != 0:
        if col.count[0] > 0:
            return col.step_time[k]
    return -ONE


@wp.func
def inline_collision_time(col: CollisionParams, k: int, stride_w: scalar) -> scalar:
    """collision_time where step_terms computes the term itself (cost.collision.parallel off), else -1."""
    if col.parallel != 0:
        return -ONE
    return collision_time(col, k, stride_w)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def obstacle_distance_kernel(centre: wp.array(dtype=vec3), radius: wp.array(dtype=scalar),
                             kind: wp.array(dtype=int), position: wp.array(dtype=vec3),
                             quaternion: wp.array(dtype=vec4), size: wp.array(dtype=vec3),
                             out: wp.array(dtype=scalar)):
    """obstacle_distance of row i's sphere to row i's obstacle (tests and diagnostics)."""
    i = wp.tid()
    out[i] = obstacle_distance(centre[i], radius[i], kind[i], position[i], quat_wxyz_to_matrix(quaternion[i]),
                               size[i])


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def pair_cost_kernel(col: CollisionParams, d: wp.array(dtype=scalar), out: wp.array(dtype=scalar)):
    """pair_cost of each distance (tests and diagnostics)."""
    i = wp.tid()
    out[i] = pair_cost(d[i], col)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def sphere_centres_kernel(chain: Chain, col: CollisionParams, q: wp.array2d(dtype=scalar),
                          out: wp.array2d(dtype=vec3)):
    """World centre of every arm sphere (the kernels' order) at row i of q, placed as step_terms places them:
    joint by joint along the chain, each joint's spheres in its frame (tests and diagnostics)."""
    i = wp.tid()
    rot = wp.identity(n=3, dtype=scalar)
    pos = vec3(ZERO, ZERO, ZERO)
    for j in range(chain.dof):
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, q[i, j])
        for s in range(col.joint_start[j], col.joint_start[j + 1]):
            out[i, s] = sphere_world_centre(col, s, rot, pos)


def sphere_centres(chain: Chain, col: CollisionParams, spheres: ArmSpheres, q: np.ndarray, device) -> np.ndarray:
    """Run sphere_centres_kernel on host rows q (n, dof): (n, S, 3) world centres in the order of the
    JointSpheres ``spheres`` was built from (float64 out, whatever the set)."""
    q = np.atleast_2d(np.asarray(q, dtype=np_scalar))
    out = wp.zeros((q.shape[0], spheres.count), dtype=vec3, device=device)
    wp.launch(sphere_centres_kernel, dim=q.shape[0], inputs=[chain, col, wp.array(q, dtype=scalar, device=device),
                                                             out], device=device)
    kernel_order = out.numpy().astype(np.float64)
    result = np.empty_like(kernel_order)
    result[:, spheres.order] = kernel_order
    return result


def obstacle_distances(centre, radius, kind, position, quaternion, size, device) -> np.ndarray:
    """Run obstacle_distance_kernel on host rows (n, ...); float64 out, whatever the set."""
    n = len(radius)
    arrays = [wp.array(np.asarray(centre, dtype=np_scalar).reshape(n, 3), dtype=vec3, device=device),
              wp.array(np.asarray(radius, dtype=np_scalar), dtype=scalar, device=device),
              wp.array(np.asarray(kind, dtype=np.int32), dtype=int, device=device),
              wp.array(np.asarray(position, dtype=np_scalar).reshape(n, 3), dtype=vec3, device=device),
              wp.array(np.asarray(quaternion, dtype=np_scalar).reshape(n, 4), dtype=vec4, device=device),
              wp.array(np.asarray(size, dtype=np_scalar).reshape(n, 3), dtype=vec3, device=device)]
    out = wp.empty(n, dtype=scalar, device=device)
    wp.launch(obstacle_distance_kernel, dim=n, inputs=[*arrays, out], device=device)
    return out.numpy().astype(np.float64)
