"""One robot's device arrays in a batched solve (solver_side/fleet.py): the robot index of a batched kernel picks
its row of an array of :class:`RobotArrays`, whose fields are that robot's own planner's arrays (the same arrays a
single-robot solve of that planner uses, referenced, never copied), so the batched kernels call the very same
functions as the single-robot kernels on them.

Each field is allocated once by its planner and never moves, so a captured graph of the batched solve keeps their
addresses; what changes per solve (the state, the world, the warm start, the sampler's counter) is in them.
"""

from __future__ import annotations

import warp as wp

from .dtypes import scalar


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
