"""The stage list of one solve, built once from a planner's buffers and its sampling method (:func:`build_stages`).

mppi.kernels.fusion "off": copy in, horizon, sampling, (state update), (collision), cost, update, copy out; the sampling
stage also runs the informed rows and the stop bound's projection (mppi.stop_bound). Fused: (copy in, on CUDA),
"horizon + sampling", (state update), (collision), cost (its kernels also reduce each sample: eq. 18, 24), update
(which writes the host's result buffer). The state update, the collision stage and the cost are the sampling
method's (solver_side/methods); the others, shared by every method, are here.
"""

from __future__ import annotations

import warp as wp

from solver_side.buffers import SAMPLING_BLOCK, SolveBuffers
from solver_side.methods.base import SamplingMethod, Stage


def informed_samples(b: SolveBuffers) -> None:
    """Rows 1.. of du: braking and landing accelerations (kernels/informed.py), where mppi.informed.mode is on."""
    if b.informed:
        wp.launch(b.kernels.informed.informed_kernel, dim=1,
                  inputs=[b.chain, b.informed_params, b.state, b.u, b.result, b.informed_fractions, b.du, b.guide],
                  device=b.device)


def bound_samples(b: SolveBuffers) -> None:
    """Every sample's first acceleration into the stop bound (kernels/stop_bound.py), where mppi.stop_bound is on."""
    if b.stop_bound_on:
        wp.launch(b.kernels.stop_bound.stop_bound_kernel, dim=(b.samples, b.dof),
                  inputs=[b.stop_bound_params, b.state, b.u, b.du], device=b.device, block_dim=256)


def shift_warm_start(b: SolveBuffers) -> None:
    """Algorithm 1's warm start: u*, shifted by one control step."""
    wp.launch(b.kernels.rollout.shift_warm_start_kernel, dim=b.control_len, inputs=[b.u_star, b.u, b.dof],
              device=b.device, block_dim=256)


def copy_out(b: SolveBuffers) -> None:
    """The result into the host's buffer (where the update kernel cannot write it itself)."""
    wp.copy(b.result_host, b.result)


def build_stages(b: SolveBuffers, method: SamplingMethod, collision: bool) -> tuple[Stage, ...]:
    """The operations of one solve in order (module docstring); ``collision``: with the method's collision stage
    (cost.collision.parallel, a world with obstacles)."""
    dev, n, ks = b.device, b.samples, b.kernels
    informed = (ks.informed.informed_kernel.key,) if b.informed else ()
    shift = (ks.rollout.shift_warm_start_kernel.key,) if method.shift_warm_start else ()
    bounded = (ks.stop_bound.stop_bound_kernel.key,) if b.stop_bound_on else ()
    stages = []
    copy_in = Stage("copy in", b.staging.copy_in, ())  # the staged state and world, one copy (solver_side/staging.py)
    if b.fused:
        if b.staging.separate:
            stages.append(copy_in)

        def horizon_sampling():  # eq. 26-27 on the measured state, the step times, and the samples
            blocks = b.sampling_blocks
            wp.launch_tiled(ks.sampling.horizon_sampling_kernel, dim=[blocks],
                            inputs=[b.chain, b.horizon_params, b.state, b.seed, b.sigma, b.sigma_long,
                                    b.sample_params, blocks, b.step_time, b.result, b.du], block_dim=SAMPLING_BLOCK,
                            device=dev)
            informed_samples(b)
            bound_samples(b)

        stages.append(Stage("horizon + sampling", horizon_sampling,
                            (ks.sampling.horizon_sampling_kernel.key, *informed, *bounded)))
    else:
        def horizon():  # eq. 26-27 on the measured state, and the step times
            wp.launch(ks.horizon.horizon_kernel, dim=1, inputs=[b.chain, b.horizon_params, b.state, b.step_time,
                                                                b.result], device=dev, block_dim=256)

        def sampling():
            wp.launch(ks.sampling.sample_offsets, dim=(n, b.control_len),
                      inputs=[b.seed, b.sigma, b.sigma_long, b.sample_params, b.result, b.du], device=dev,
                      block_dim=256)
            informed_samples(b)
            bound_samples(b)

        stages += [copy_in, Stage("horizon", horizon, (ks.horizon.horizon_kernel.key,)),
                   Stage("sampling", sampling, (ks.sampling.sample_offsets.key, *informed, *bounded))]
    state_update = method.state_update(b)
    if state_update is not None:
        stages.append(state_update)
    if collision:  # after the state update: the trajectory methods' stage reads their trajectories
        stages.append(method.collision(b))
    stages.append(method.cost(b))
    kernel = ks.update.update_host_kernel if b.fused else ks.update.update_kernel
    # fused: eq. 25, the next warm start, and the result into the host's buffer; unfused: eq. 25 and the warm start
    out = [b.result_host if b.result_direct else b.result] if b.fused else []

    def update():
        wp.launch_tiled(kernel, dim=[b.control_len],
                        inputs=[b.compensated, b.du, b.update_params, b.u, b.u_star, b.weights, b.result, b.seed, *out],
                        block_dim=b.block_dim, device=dev)
        if method.shift_warm_start:
            shift_warm_start(b)

    stages.append(Stage("update", update, (kernel.key, *shift)))
    if not b.result_direct:  # (never with fusion off)
        stages.append(Stage("copy out", lambda: copy_out(b), ()))
    return tuple(stages)
