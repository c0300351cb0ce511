"""One robot's device arrays in a batched solve (solver_side/fleet.py): the robot index of a batched kernel picks
its row of an array of :class:`RobotArrays`, whose fields are that robot's own planner's arrays (the same arrays a
single-robot solve of that planner uses, referenced, never copied), so the batched kernels call the very same
functions as the single-robot kernels on them.

Each field is allocated once by its planner and never moves, so a captured graph of the batched solve keeps their
addresses; what changes per solve (the state, the world, the warm start, the sampler's counter) is in them.

The cost's and the collision term's parameters are the same for every robot but for a few arrays: the batched cost
kernels take robot 0's structs as kernel parameters and put robot r's arrays into a local copy of each. (Reading a
whole struct per robot from an array instead costs registers: the fused rollout kernel took 255 registers and spilled
that way, 234 with the shared structs, against the single kernel's 157; float32, sm_90, scripts/cuda_resources.py.
docs/fleet.md says what would take it further.)
"""

from __future__ import annotations

import warp as wp

from .dtypes import scalar, vec3, vec4


@wp.struct
class RobotArrays:
    state: wp.array(dtype=scalar)  # the staged state (layout.py): q, dq, the goal
    seed: wp.array(dtype=wp.int32)  # (2,) base seed, solve counter (sampling.solve_stream)
    step_time: wp.array(dtype=scalar)  # (K,) t_k
    result: wp.array(dtype=scalar)  # (dof + RESULT_EXTRA,) on the device
    result_host: wp.array(dtype=scalar)  # the host's result buffer, written by update_host_batch_kernel
    du: wp.array2d(dtype=scalar)  # (N, M) the sampled offsets
    u: wp.array(dtype=scalar)  # (M,) the warm start
    u_star: wp.array(dtype=scalar)  # (M,) eq. 25's u*
    guide: wp.array(dtype=scalar)  # (dof,) the guide / goal-time target q*
    net_shared: wp.array2d(dtype=scalar)  # (2, hidden) the network's preactivation, shared over samples
    net_per_sample: wp.array2d(dtype=scalar)  # (N, hidden) ... per sample
    terms: wp.array3d(dtype=scalar)  # (N, K, T) per-step terms
    term_totals: wp.array2d(dtype=scalar)  # (N, T)
    costs: wp.array(dtype=scalar)  # (N,) S_n (eq. 18)
    compensated: wp.array(dtype=scalar)  # (N,) S~_n (eq. 24)
    weights: wp.array(dtype=scalar)  # (N,) eq. 25's normalised weights
    # what differs per robot in the cost's and the collision term's parameters (rollout.robot_cost_params,
    # rollout.robot_collision_params put them into the shared structs): eq. 29's dtheta_goal, the world, the
    # collision stage's sums
    damping_ref: wp.array(dtype=scalar)  # (MAX_DOF,)
    world_count: wp.array(dtype=int)  # (1,)
    world_kind: wp.array(dtype=int)  # (W_MAX,)
    world_position: wp.array(dtype=vec3)
    world_quaternion: wp.array(dtype=vec4)
    world_size: wp.array(dtype=vec3)
    world_velocity: wp.array(dtype=vec3)
    stage_cost: wp.array2d(dtype=scalar)  # (N, K) or (1, 1)
