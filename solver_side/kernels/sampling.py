"""Sampling (section III-A): one constant acceleration offset du_n per rollout (single-instance), or one per
control step (conventional, spline knots); sample 0 is zero.

Two kernels draw the same numbers: ``sample_offsets`` reads this solve's horizon t_K from the result that
horizon.horizon_kernel wrote (mppi.kernels.fusion = "off"); ``horizon_sampling_kernel`` computes eq. 26-27 itself and
then samples, one kernel where there were two (the only thing the samples need from the horizon is t_K, which sets
sigma; every thread computes it, which costs a GPU no time and a one-lane CPU block one FK).
"""

from __future__ import annotations

import warp as wp

from shared.config import Config
from .dtypes import scalar
from .horizon import HorizonParams, dynamic_dt2, horizon_end, measured_e_cur, store_damping_reference, store_step_times
from .kinematics import ONE, ZERO, Chain
from .layout import RESULT_DT2, RESULT_E_CUR, RESULT_HORIZON
from .robots import RobotArrays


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


@wp.func
def solve_stream(seed: wp.array(dtype=wp.int32)) -> int:
    """This solve's stream seed: the solve counter seed[1] (advanced by update_kernel) hashed with the base seed."""
    solve_state = wp.rand_init(seed[0], seed[1])
    return wp.randi(solve_state)


@wp.func
def draw_offset(stream: int, sigma: wp.array(dtype=scalar), sigma_long: wp.array(dtype=scalar), p: SampleParams,
                horizon: scalar, n: int, m: int, width: int) -> scalar:
    """du[n, m] ~ N(0, s_j^2), j = m mod dof, s_j = horizon_sigma(horizon); 0 for n = 0. ``width`` = M, the row
    length: (n, m) picks the random stream n * M + m within this solve's ``stream``."""
    if n == 0:
        return ZERO
    j = m % sigma.shape[0]
    s = horizon_sigma(sigma[j], sigma_long[j], horizon, p)
    state = wp.rand_init(stream, n * width + m)
    return s * scalar(wp.randn(state))


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def sample_offsets(seed: wp.array(dtype=wp.int32), sigma: wp.array(dtype=scalar),
                   sigma_long: wp.array(dtype=scalar), p: SampleParams, result: wp.array(dtype=scalar),
                   du: wp.array2d(dtype=scalar)):
    """du[n, m] (draw_offset) with this solve's horizon read from ``result``; thread (n, m) over the
    M = control_steps * dof sampled accelerations (M = dof for single-instance sampling).

    ``seed`` = [base seed, solve counter] lives on the device, so a captured graph draws new samples each replay:
    the counter (advanced by update_kernel) is hashed into a per-solve seed, and (n, m) picks the stream within it.
    """
    n, m = wp.tid()
    du[n, m] = draw_offset(solve_stream(seed), sigma, sigma_long, p, result[sigma.shape[0] + RESULT_HORIZON], n, m,
                           du.shape[1])


@wp.func
def horizon_sampling_lane(chain: Chain, hp: HorizonParams, state: wp.array(dtype=scalar),
                          seed: wp.array(dtype=wp.int32), sigma: wp.array(dtype=scalar),
                          sigma_long: wp.array(dtype=scalar), p: SampleParams, blocks: int,
                          step_time: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                          du: wp.array2d(dtype=scalar), b: int, lane: int, width: int):
    """Lane ``lane`` of block ``b`` (``width`` lanes) of horizon_sampling_kernel: one robot's eq. 26-27 and its
    share of the samples (the kernel's docstring; batch.py runs it per robot)."""
    e_cur = measured_e_cur(chain, hp, state)
    dt2 = dynamic_dt2(e_cur, hp)
    horizon = horizon_end(hp, dt2)
    if b == 0 and lane == 0:
        store_step_times(hp, dt2, step_time)
        base = chain.dof
        result[base + RESULT_E_CUR] = e_cur
        result[base + RESULT_DT2] = dt2
        result[base + RESULT_HORIZON] = horizon
        store_damping_reference(chain, hp, state)
    stream = solve_stream(seed)
    row = du.shape[1]
    i = b * width + lane
    while i < du.shape[0] * row:
        n = i // row
        m = i - n * row
        du[n, m] = draw_offset(stream, sigma, sigma_long, p, horizon, n, m, row)
        i += blocks * width


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def horizon_sampling_kernel(chain: Chain, hp: HorizonParams, state: wp.array(dtype=scalar),
                            seed: wp.array(dtype=wp.int32), sigma: wp.array(dtype=scalar),
                            sigma_long: wp.array(dtype=scalar), p: SampleParams, blocks: int,
                            step_time: wp.array(dtype=scalar), result: wp.array(dtype=scalar),
                            du: wp.array2d(dtype=scalar)):
    """Eq. 26-27 and the sampling in one kernel (``wp.launch_tiled``, ``blocks`` blocks).

    Every thread computes e_cur (eq. 26), dt2 (eq. 27) and t_K from the measured state, then draws du[n, m]
    (draw_offset, the same numbers as sample_offsets) for the flat indices i = n * M + m assigned to it, strided
    over the launch; thread (0, 0) also writes the step times and e_cur, dt2, t_K into the result. On CUDA every
    thread of a warp does the same FK at once (no extra latency); a CPU block of one lane does it once.
    """
    b, lane = wp.tid()
    horizon_sampling_lane(chain, hp, state, seed, sigma, sigma_long, p, blocks, step_time, result, du, b, lane,
                          wp.block_dim())


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def horizon_sampling_batch_kernel(chain: Chain, hps: wp.array(dtype=HorizonParams),
                                  robots: wp.array(dtype=RobotArrays), active: wp.array(dtype=wp.int32),
                                  sigma: wp.array(dtype=scalar), sigma_long: wp.array(dtype=scalar),
                                  sps: wp.array(dtype=SampleParams), blocks: int):
    """horizon_sampling_kernel with a robot index (solver_side/fleet.py): block (r, b) is block b of robot r's,
    on robot r's own arrays and parameters; a robot with active[r] = 0 is left as it is."""
    r, b, lane = wp.tid()
    if active[r] == 0:
        return
    a = robots[r]
    horizon_sampling_lane(chain, hps[r], a.state, a.seed, sigma, sigma_long, sps[r], blocks, a.step_time, a.result,
                          a.du, b, lane, wp.block_dim())
