"""Sampling (section III-A): one constant acceleration offset du_n per rollout (single-instance), or one per
control step (conventional, spline knots); sample 0 is zero."""

from __future__ import annotations

import warp as wp

from shared.config import Config
from .dtypes import scalar
from .kinematics import ONE, ZERO
from .layout import RESULT_HORIZON


@wp.struct
class SampleParams:
    t_min: scalar  # shortest horizon K dt1 [s]
    t_max: scalar  # longest horizon K1 dt1 + (K - K1) dt2_max [s]


def make_sample_params(cfg: Config) -> SampleParams:
    m, h = cfg.mppi, cfg.horizon
    p = SampleParams()
    p.t_min = m.steps * m.dt1_s
    p.t_max = m.fine_steps * m.dt1_s + (m.steps - m.fine_steps) * h.dt2_max_s
    return p


@wp.func
def horizon_sigma(sigma: scalar, sigma_long: scalar, horizon: scalar, p: SampleParams) -> scalar:
    """sigma at t_min, sigma_long at t_max, log-linear in the horizon between (reference.sample_sigma)."""
    f = ZERO
    if p.t_max > p.t_min:
        f = wp.clamp(wp.log(horizon / p.t_min) / wp.log(p.t_max / p.t_min), ZERO, ONE)
    return wp.pow(sigma, ONE - f) * wp.pow(sigma_long, f)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def sample_offsets(seed: wp.array(dtype=wp.int32), sigma: wp.array(dtype=scalar),
                   sigma_long: wp.array(dtype=scalar), p: SampleParams, result: wp.array(dtype=scalar),
                   du: wp.array2d(dtype=scalar)):
    """du[n, m] ~ N(0, s_j^2), j = m mod dof, s_j = horizon_sigma(this solve's horizon); du[0, :] = 0. Thread
    (n, m) over the M = control_steps * dof sampled accelerations (M = dof for single-instance sampling).

    ``seed`` = [base seed, solve counter] lives on the device, so a captured graph draws new samples each replay:
    the counter (advanced by update_kernel) is hashed into a per-solve seed, and (n, m) picks the stream within it.
    """
    n, m = wp.tid()
    if n == 0:
        du[n, m] = ZERO
        return
    dof = sigma.shape[0]
    j = m % dof
    s = horizon_sigma(sigma[j], sigma_long[j], result[dof + RESULT_HORIZON], p)
    solve_state = wp.rand_init(seed[0], seed[1])
    state = wp.rand_init(wp.randi(solve_state), n * du.shape[1] + m)
    du[n, m] = s * scalar(wp.randn(state))
