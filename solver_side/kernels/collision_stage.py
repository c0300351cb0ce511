"""The obstacle collision term as its own stage (cost.collision.parallel; docs/collision.md, "The parallel stage"):
one block per (sample, evaluated step), its lanes splitting the world's obstacles, each lane walking the chain for
its own; a tile reduction sums the lanes into CollisionParams.stage_cost, which the cost kernels (rollout.py) read
instead of computing the term themselves. A module of its own: it is built for its own block width
(buffers.COLLISION_LANES), and a small module builds fast.
"""

from __future__ import annotations

import warp as wp

from .collision import CollisionParams, state_collision_share
from .dtypes import scalar
from .kinematics import Chain
from .rollout import robot_collision_params, single_instance_angles
from .robots import RobotArrays
from .self_collision import vec8


@wp.func
def store_collision_sum(col: CollisionParams, n: int, k: int, lane: int, share: scalar):
    """The block of state (n, k) sums its lanes' shares (one tile reduction) and lane 0 stores the state's
    collision term (undiscounted, unstrided: the cost kernels apply gamma^k and the stride weight)."""
    total = wp.tile_sum(wp.tile(share))[0]
    if lane == 0:
        col.stage_cost[n, k] = total


@wp.func
def collision_stage_state(chain: Chain, col: CollisionParams, state: wp.array(dtype=scalar),
                          u: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar), n: int, e: int, lane: int,
                          width: int):
    """Lane ``lane`` (of ``width``) of block (n, e) of collision_stage_kernel (its docstring): one robot's state
    (batch.py runs it per robot)."""
    k = col.evaluated[e]
    t = col.step_time[k]
    theta = single_instance_angles(state, u, du, chain.dof, n, t)
    store_collision_sum(col, n, k, lane, state_collision_share(chain, col, theta, t, lane, width))


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def collision_stage_kernel(chain: Chain, col: CollisionParams, state: wp.array(dtype=scalar),
                           u: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar)):
    """The collision stage of single-instance sampling (cost.collision.parallel on; ``wp.launch_tiled`` over
    (N, K_eval), a lane per obstacle slot): block (n, e) predicts rollout n's state at the e-th evaluated step
    k = col.evaluated[e] by eq. 16, and its lanes split the obstacles (collision.state_collision_share); the sum goes
    to col.stage_cost[n, k], which the cost kernels read."""
    n, e, lane = wp.tid()
    collision_stage_state(chain, col, state, u, du, n, e, lane, wp.block_dim())


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def collision_trajectory_stage_kernel(chain: Chain, col: CollisionParams, theta_all: wp.array3d(dtype=scalar)):
    """collision_stage_kernel for a trajectory given per step (conventional and spline sampling): the state of
    block (n, e) is theta_all[n, k], written by the method's state-update stage."""
    n, e, lane = wp.tid()
    k = col.evaluated[e]
    theta = vec8()
    for j in range(chain.dof):
        theta[j] = theta_all[n, k, j]
    store_collision_sum(col, n, k, lane, state_collision_share(chain, col, theta, col.step_time[k], lane,
                                                               wp.block_dim()))


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def collision_stage_batch_kernel(chain: Chain, col: CollisionParams, robots: wp.array(dtype=RobotArrays),
                                 active: wp.array(dtype=wp.int32)):
    """collision_stage_kernel with a robot index (solver_side/fleet.py): block (r, n, e) on robot r's arrays and
    world (rollout.robot_collision_params). A robot without obstacles does nothing, as its single-robot solve runs
    no collision stage (its cost reads no stage sum then: collision.collision_time); nor does an inactive one."""
    r, n, e, lane = wp.tid()
    if active[r] == 0:
        return
    a = robots[r]
    if a.world_count[0] == 0:
        return
    collision_stage_state(chain, robot_collision_params(col, a), a.state, a.u, a.du, n, e, lane, wp.block_dim())
