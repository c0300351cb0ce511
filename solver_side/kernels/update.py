"""Compensated costs (eq. 24) and the path-integral update (eq. 25)."""

from __future__ import annotations

import warp as wp

from solver_side.kernels.kinematics import HALF, ONE, ZERO
from solver_side.kernels.layout import RESULT_FINITE, RESULT_MIN_COST


INF = wp.constant(wp.float64(float("inf")))


@wp.struct
class UpdateParams:
    temperature: wp.float64  # lambda
    exploration: wp.float64  # v
    ddq_max: wp.float64  # clamp of u*


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def reduce_kernel(terms: wp.array3d(dtype=wp.float64), u: wp.array(dtype=wp.float64),
                  du: wp.array2d(dtype=wp.float64), control_cost: wp.array(dtype=wp.float64),
                  p: UpdateParams, term_totals: wp.array2d(dtype=wp.float64),
                  costs: wp.array(dtype=wp.float64), compensated: wp.array(dtype=wp.float64)):
    """Thread n: S_n = sum over steps and terms (eq. 18); S~_n of eq. 24; a non-finite S~_n becomes +inf."""
    n = wp.tid()
    total = ZERO
    for term in range(terms.shape[2]):
        s = ZERO
        for k in range(terms.shape[1]):
            s += terms[n, k, term]
        term_totals[n, term] = s
        total += s
    quad = ZERO  # du^T R du
    cross = ZERO  # u^T R du
    prior = ZERO  # u^T R u
    for j in range(du.shape[1]):
        r = control_cost[j]
        quad += du[n, j] * r * du[n, j]
        cross += u[j] * r * du[n, j]
        prior += u[j] * r * u[j]
    s_tilde = total + HALF * (ONE - ONE / p.exploration) * quad + cross + HALF * prior
    if not wp.isfinite(s_tilde):
        s_tilde = INF
    costs[n] = total
    compensated[n] = s_tilde


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def update_kernel(compensated: wp.array(dtype=wp.float64), du: wp.array2d(dtype=wp.float64), p: UpdateParams,
                  u: wp.array(dtype=wp.float64), weights: wp.array(dtype=wp.float64),
                  result: wp.array(dtype=wp.float64)):
    """Thread j: u*_j = u_j + sum_n w_n du_nj / sum_n w_n, w_n = exp(-(S~_n - min S~) / lambda) (eq. 25).

    The warm start ``u`` is overwritten in place with u* (clamped to +-ddq_max). With no finite sample u stays.
    Thread 0 also writes the normalised weights and the result's diagnostics.
    """
    j = wp.tid()
    n_samples = compensated.shape[0]
    dof = du.shape[1]
    lowest = INF
    for n in range(n_samples):
        lowest = wp.min(lowest, compensated[n])
    finite = wp.isfinite(lowest)
    sum_w = ZERO
    sum_w_du = ZERO
    if finite:
        for n in range(n_samples):
            w = wp.exp(-(compensated[n] - lowest) / p.temperature)  # exp(-inf) = 0 for non-finite samples
            sum_w += w
            sum_w_du += w * du[n, j]
        u[j] = wp.clamp(u[j] + sum_w_du / sum_w, -p.ddq_max, p.ddq_max)
    result[j] = u[j]
    if j == 0:
        for n in range(n_samples):
            if finite:
                weights[n] = wp.exp(-(compensated[n] - lowest) / p.temperature) / sum_w
            else:
                weights[n] = ZERO
        result[dof + RESULT_MIN_COST] = lowest
        result[dof + RESULT_FINITE] = wp.where(finite, ONE, ZERO)
