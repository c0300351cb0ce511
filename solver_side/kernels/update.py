"""The per-sample cost sums (eq. 18), the compensated costs (eq. 24) and the path-integral update (eq. 25).

The kernels are block reductions (``wp.launch_tiled``): on CUDA the lanes of a block split the sums and combine
them with tile reductions; on the CPU a block has one lane, which then loops over everything. The control being
optimised is a flat vector of M = control_steps * dof accelerations (M = dof for single-instance sampling).

``reduce_kernel`` sums the per-step terms that a rollout kernel stored (mppi.kernels.fusion = "off"); with fusion the
rollout kernels sum their own steps and finish each sample with :func:`finish_sample` (rollout.py).
``update_host_kernel`` is ``update_kernel`` that also writes the whole result into the host's buffer (pinned on
CUDA), so that no copy follows it.
"""

from __future__ import annotations

import warp as wp

from .costs import N_TERMS
from .dtypes import scalar, vec3
from .kinematics import HALF, ONE, ZERO
from .robots import RobotArrays
from .layout import (RESULT_DT2, RESULT_E_CUR, RESULT_ESS, RESULT_EXTRA, RESULT_FINITE, RESULT_HORIZON,
                     RESULT_LAMBDA, RESULT_MIN_COST)


INF = wp.constant(scalar(float("inf")))
vec2 = wp.types.vector(length=2, dtype=scalar)
vec_terms = wp.types.vector(length=N_TERMS, dtype=scalar)  # one value per cost term (shared/cost_terms.py)
vec_sample = wp.types.vector(length=N_TERMS + 3, dtype=scalar)  # the terms, then eq. 24's three control sums


@wp.struct
class UpdateParams:
    temperature: scalar  # lambda (relative = 0), or kappa of lambda = kappa * spread (relative = 1)
    relative: int  # 1: lambda = temperature * (mean of the finite S~ - min S~), mppi.temperature_mode
    exploration: scalar  # v
    ddq_max: scalar  # clamp of u*
    in_place: int  # 1: u* overwrites the warm start u (no shift; single-instance and spline sampling)


@wp.func
def block_sum(x: scalar) -> scalar:
    """Sum of one value per lane over the block (every lane must call it; every lane gets the sum)."""
    return wp.tile_sum(wp.tile(x))[0]


@wp.func
def block_sum2(x: vec2) -> vec2:
    """Two sums of one value per lane at once (one tile reduction instead of two)."""
    return wp.tile_sum(wp.tile(x, preserve_type=True))[0]


@wp.func
def block_sum3(x: vec3) -> vec3:
    """Three sums of one value per lane at once (one tile reduction instead of three)."""
    return wp.tile_sum(wp.tile(x, preserve_type=True))[0]


@wp.func
def control_partials(n: int, lane: int, width: int, u: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar),
                     control_cost: wp.array(dtype=scalar)) -> vec3:
    """This lane's share of eq. 24's sums over the M sampled accelerations of sample n, R = diag(control_cost)
    repeated per control step: (du^T R du, u^T R du, u^T R u)."""
    dof = control_cost.shape[0]
    quad = ZERO
    cross = ZERO
    prior = ZERO
    m = lane
    while m < du.shape[1]:
        r = control_cost[m % dof]
        quad += du[n, m] * r * du[n, m]
        cross += u[m] * r * du[n, m]
        prior += u[m] * r * u[m]
        m += width
    return vec3(quad, cross, prior)


@wp.func
def compensated_cost(total: scalar, control: vec3, p: UpdateParams) -> scalar:
    """Eq. 24: S~ = S + 1/2 (1 - 1/v) du^T R du + u^T R du + 1/2 u^T R u; a non-finite S~ becomes +inf."""
    s_tilde = total + HALF * (ONE - ONE / p.exploration) * control[0] + control[1] + HALF * control[2]
    if not wp.isfinite(s_tilde):
        s_tilde = INF
    return s_tilde


@wp.func
def finish_sample(terms: vec_terms, control: vec3, n: int, lane: int, p: UpdateParams,
                  term_totals: wp.array2d(dtype=scalar), costs: wp.array(dtype=scalar),
                  compensated: wp.array(dtype=scalar)):
    """Sample n's block (every lane calls it with its own share): the per-term totals, S_n (eq. 18) and S~_n
    (eq. 24), summed over the lanes in one tile reduction and written by lane 0."""
    mine = vec_sample()
    for i in range(N_TERMS):
        mine[i] = terms[i]
    for i in range(3):
        mine[N_TERMS + i] = control[i]
    sums = wp.tile_sum(wp.tile(mine, preserve_type=True))[0]
    if lane == 0:
        total = ZERO
        for i in range(N_TERMS):
            term_totals[n, i] = sums[i]
            total += sums[i]
        costs[n] = total
        compensated[n] = compensated_cost(total, vec3(sums[N_TERMS], sums[N_TERMS + 1], sums[N_TERMS + 2]), p)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def reduce_kernel(terms: wp.array3d(dtype=scalar), u: wp.array(dtype=scalar),
                  du: wp.array2d(dtype=scalar), control_cost: wp.array(dtype=scalar),
                  p: UpdateParams, term_totals: wp.array2d(dtype=scalar),
                  costs: wp.array(dtype=scalar), compensated: wp.array(dtype=scalar)):
    """Block n: S_n = sum over steps and terms (eq. 18); S~_n of eq. 24 (compensated_cost)."""
    n, lane = wp.tid()
    width = wp.block_dim()
    steps = terms.shape[1]
    total = ZERO
    for term in range(N_TERMS):
        part = ZERO
        k = lane
        while k < steps:
            part += terms[n, k, term]
            k += width
        s = block_sum(part)
        if lane == 0:
            term_totals[n, term] = s
        total += s
    control = control_partials(n, lane, width, u, du, control_cost)
    control = vec3(block_sum(control[0]), block_sum(control[1]), block_sum(control[2]))
    if lane == 0:
        costs[n] = total
        compensated[n] = compensated_cost(total, control, p)


@wp.func
def path_integral_update(m: int, lane: int, compensated: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar),
                         p: UpdateParams, u: wp.array(dtype=scalar), u_star: wp.array(dtype=scalar),
                         weights: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                         seed: wp.array(dtype=wp.int32), result_host: wp.array(dtype=scalar)):
    """Block m of update_kernel (its docstring); ``result_host`` receives every field of the result as well
    (``result`` itself where no host copy is wanted)."""
    width = wp.block_dim()
    n_samples = compensated.shape[0]
    low = INF
    n = lane
    while n < n_samples:
        low = wp.min(low, compensated[n])
        n += width
    lowest = wp.tile_min(wp.tile(low))[0]
    finite = wp.isfinite(lowest)
    lam = p.temperature
    if p.relative != 0:
        gap = ZERO  # sum of S~_n - min S~ over the finite samples, and their count
        count = ZERO
        n = lane
        while n < n_samples:
            if wp.isfinite(compensated[n]):
                gap += compensated[n] - lowest
                count += ONE
            n += width
        spread = block_sum2(vec2(gap, count))
        if finite and spread[0] > ZERO:
            lam = p.temperature * spread[0] / spread[1]
        else:
            lam = ONE
    sum_w = ZERO
    sum_w_du = ZERO
    sum_w2 = ZERO  # for the effective sample size (block 0)
    if finite:
        n = lane
        while n < n_samples:
            w = wp.exp(-(compensated[n] - lowest) / lam)  # exp(-inf) = 0 for non-finite samples
            sum_w += w
            sum_w_du += w * du[n, m]
            sum_w2 += w * w
            n += width
    sums = block_sum3(vec3(sum_w, sum_w_du, sum_w2))  # one tile reduction for all three
    sum_w = sums[0]
    dof = result.shape[0] - RESULT_EXTRA
    if lane == 0:
        value = u[m]
        if finite:
            value = wp.clamp(u[m] + sums[1] / sum_w, -p.ddq_max, p.ddq_max)
        u_star[m] = value
        if p.in_place != 0:
            u[m] = value
        if m < dof:
            result[m] = value
            result_host[m] = value
    if m == 0:
        n = lane
        while n < n_samples:
            if finite:
                weights[n] = wp.exp(-(compensated[n] - lowest) / lam) / sum_w
            else:
                weights[n] = ZERO
            n += width
        if lane == 0:
            ess = wp.where(finite, sum_w * sum_w / sums[2], ZERO)  # (sum w)^2 / sum w^2
            flag = wp.where(finite, ONE, ZERO)
            result[dof + RESULT_ESS] = ess
            result[dof + RESULT_LAMBDA] = lam
            result[dof + RESULT_MIN_COST] = lowest
            result[dof + RESULT_FINITE] = flag
            result_host[dof + RESULT_ESS] = ess
            result_host[dof + RESULT_LAMBDA] = lam
            result_host[dof + RESULT_MIN_COST] = lowest
            result_host[dof + RESULT_FINITE] = flag
            # e_cur, dt2, t_K: written by the horizon (+ sampling) kernel into the device's result
            result_host[dof + RESULT_E_CUR] = result[dof + RESULT_E_CUR]
            result_host[dof + RESULT_DT2] = result[dof + RESULT_DT2]
            result_host[dof + RESULT_HORIZON] = result[dof + RESULT_HORIZON]
            seed[1] = seed[1] + 1


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def update_kernel(compensated: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar), p: UpdateParams,
                  u: wp.array(dtype=scalar), u_star: wp.array(dtype=scalar),
                  weights: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                  seed: wp.array(dtype=wp.int32)):
    """Block m: u*_m = u_m + sum_n w_n du_nm / sum_n w_n, w_n = exp(-(S~_n - min S~) / lambda) (eq. 25), clamped
    to +-ddq_max; with no finite sample u* = u. The command is u*_0..dof-1 (the first control step).

    lambda is p.temperature (the paper's fixed lambda), or with p.relative it is p.temperature times this solve's
    spread of the costs, mean(S~ finite) - min S~ (1 if every finite cost is the same), so that a sample
    kappa * spread above the best one weighs 1/e of it whatever the cost scale.

    Block 0 also writes the normalised weights, the result's diagnostics (min S~, the finite flag, the effective
    sample size ESS = (sum w)^2 / sum w^2 = 1 / sum w_hat^2 of the normalised weights, its sums taken with eq.
    25's; 0 with no finite sample), and advances the sampler's solve counter (the next solve draws new samples).
    """
    m, lane = wp.tid()
    path_integral_update(m, lane, compensated, du, p, u, u_star, weights, result, seed, result)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def update_host_kernel(compensated: wp.array(dtype=scalar), du: wp.array2d(dtype=scalar), p: UpdateParams,
                       u: wp.array(dtype=scalar), u_star: wp.array(dtype=scalar),
                       weights: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                       seed: wp.array(dtype=wp.int32), result_host: wp.array(dtype=scalar)):
    """update_kernel, and every field of the result (u*_0..dof-1, e_cur, dt2, t_K, the diagnostics) also written
    into ``result_host``: the host's buffer (pinned host memory, which a CUDA kernel writes directly; a CPU array
    on the CPU), so that the solve ends with this kernel instead of a device-to-host copy."""
    m, lane = wp.tid()
    path_integral_update(m, lane, compensated, du, p, u, u_star, weights, result, seed, result_host)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def update_host_batch_kernel(robots: wp.array(dtype=RobotArrays), active: wp.array(dtype=wp.int32),
                             p: UpdateParams):
    """update_host_kernel with a robot index (solver_side/fleet.py): block (r, m) is block m of robot r's update,
    on its own arrays, into its own host result buffer (inactive: nothing, its sampler's counter stays)."""
    r, m, lane = wp.tid()
    if active[r] == 0:
        return
    a = robots[r]
    path_integral_update(m, lane, a.compensated, a.du, p, a.u, a.u_star, a.weights, a.result, a.seed, a.result_host)
