"""The per-sample cost sums (eq. 18), the compensated costs (eq. 24) and the path-integral update (eq. 25).

Both kernels are block reductions (``wp.launch_tiled``): on CUDA the lanes of a block split the sums and combine
them with tile reductions; on the CPU a block has one lane, which then loops over everything. The control being
optimised is a flat vector of M = control_steps * dof accelerations (M = dof for single-instance sampling).
"""

from __future__ import annotations

import warp as wp

from .costs import N_TERMS
from .dtypes import scalar
from .kinematics import HALF, ONE, ZERO
from .layout import RESULT_ESS, RESULT_EXTRA, RESULT_FINITE, RESULT_LAMBDA, RESULT_MIN_COST


INF = wp.constant(scalar(float("inf")))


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


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def reduce_kernel(terms: wp.array3d(dtype=scalar), u: wp.array(dtype=scalar),
                  du: wp.array2d(dtype=scalar), control_cost: wp.array(dtype=scalar),
                  p: UpdateParams, term_totals: wp.array2d(dtype=scalar),
                  costs: wp.array(dtype=scalar), compensated: wp.array(dtype=scalar)):
    """Block n: S_n = sum over steps and terms (eq. 18); S~_n of eq. 24; a non-finite S~_n becomes +inf.

    Eq. 24 over the M sampled accelerations, R = diag(control_cost) repeated per control step:
    S~ = S + 1/2 (1 - 1/v) du^T R du + u^T R du + 1/2 u^T R u.
    """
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
    dof = control_cost.shape[0]
    quad = ZERO  # du^T R du
    cross = ZERO  # u^T R du
    prior = ZERO  # u^T R u
    m = lane
    while m < du.shape[1]:
        r = control_cost[m % dof]
        quad += du[n, m] * r * du[n, m]
        cross += u[m] * r * du[n, m]
        prior += u[m] * r * u[m]
        m += width
    quad = block_sum(quad)
    cross = block_sum(cross)
    prior = block_sum(prior)
    if lane == 0:
        s_tilde = total + HALF * (ONE - ONE / p.exploration) * quad + cross + HALF * prior
        if not wp.isfinite(s_tilde):
            s_tilde = INF
        costs[n] = total
        compensated[n] = s_tilde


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
    sample size ESS = (sum w)^2 / sum w^2 = 1 / sum w_hat^2 of the normalised weights; 0 with no finite sample),
    and advances the sampler's solve counter (the next solve draws new samples).
    """
    m, lane = wp.tid()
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
        gap = block_sum(gap)
        count = block_sum(count)
        if finite and gap > ZERO:
            lam = p.temperature * gap / count
        else:
            lam = ONE
    sum_w = ZERO
    sum_w_du = ZERO
    if finite:
        n = lane
        while n < n_samples:
            w = wp.exp(-(compensated[n] - lowest) / lam)  # exp(-inf) = 0 for non-finite samples
            sum_w += w
            sum_w_du += w * du[n, m]
            n += width
    sum_w = block_sum(sum_w)
    sum_w_du = block_sum(sum_w_du)
    dof = result.shape[0] - RESULT_EXTRA
    if lane == 0:
        value = u[m]
        if finite:
            value = wp.clamp(u[m] + sum_w_du / sum_w, -p.ddq_max, p.ddq_max)
        u_star[m] = value
        if p.in_place != 0:
            u[m] = value
        if m < dof:
            result[m] = value
    if m == 0:
        sum_w2 = ZERO  # sum of the squared normalised weights
        n = lane
        while n < n_samples:
            if finite:
                w_hat = wp.exp(-(compensated[n] - lowest) / lam) / sum_w
                weights[n] = w_hat
                sum_w2 += w_hat * w_hat
            else:
                weights[n] = ZERO
            n += width
        sum_w2 = block_sum(sum_w2)
        if lane == 0:
            result[dof + RESULT_ESS] = wp.where(finite, ONE / sum_w2, ZERO)
            result[dof + RESULT_LAMBDA] = lam
            result[dof + RESULT_MIN_COST] = lowest
            result[dof + RESULT_FINITE] = wp.where(finite, ONE, ZERO)
            seed[1] = seed[1] + 1
