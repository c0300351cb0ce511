"""Single-instance sampling, the paper's Algorithm 2: one constant acceleration per rollout (M = dof), eq. 16
evaluated in place inside the cost kernel, so there is no state-update stage; u* overwrites the warm start."""

from __future__ import annotations

from typing import TYPE_CHECKING

import warp as wp

from .base import SamplingMethod, Stage, reduce

if TYPE_CHECKING:
    from shared.config import MPPIConfig
    from solver_side.buffers import SolveBuffers


def preactivation(b: SolveBuffers) -> None:
    """The network's first layer along single-instance rollouts (self_collision.rollout_preactivation_kernel)."""
    wp.launch(b.kernels.self_collision.rollout_preactivation_kernel, dim=(b.samples, b.net_per_sample.shape[1]),
              inputs=[b.net_params, b.state, b.u, b.du, b.net_shared, b.net_per_sample], device=b.device,
              block_dim=256)


class SingleInstance(SamplingMethod):
    name = "single_instance"

    def control_steps(self, m: MPPIConfig) -> int:
        return 1

    def cost(self, b: SolveBuffers) -> Stage:
        """The network's preactivation (unless ``b.per_state_net``), then ``rollout_reduce_kernel`` (fused) or
        ``rollout_kernel`` and the reduction."""
        ks, dev, n = b.kernels, b.device, b.samples
        pre = b.net_on and not b.per_state_net
        first = (ks.self_collision.rollout_preactivation_kernel.key,) if pre else ()
        if b.fused:
            kernel = ks.rollout.rollout_reduce_kernel

            def issue():
                if pre:
                    preactivation(b)
                wp.launch_tiled(kernel, dim=[n],
                                inputs=[b.chain, b.cost_params, b.net_params, b.collision, b.state, b.u, b.du,
                                        b.step_time, b.result, b.net_shared, b.net_per_sample, b.guide,
                                        int(b.per_state_net), b.control_cost, b.update_params, b.terms,
                                        b.term_totals, b.costs, b.compensated], block_dim=b.rollout_lanes, device=dev)

            return Stage("cost", issue, (*first, kernel.key))
        kernel = ks.rollout.rollout_kernel

        def issue_unfused():
            if pre:
                preactivation(b)
            wp.launch(kernel, dim=(n, b.steps),
                      inputs=[b.chain, b.cost_params, b.net_params, b.collision, b.state, b.u, b.du, b.step_time,
                              b.result, b.net_shared, b.net_per_sample, b.guide, b.terms],
                      device=dev, block_dim=b.rollout_block_dim)
            reduce(b)

        return Stage("cost", issue_unfused, (*first, kernel.key, ks.update.reduce_kernel.key))

    def collision(self, b: SolveBuffers) -> Stage:
        """``collision_stage_kernel``: each block predicts its state by eq. 16 itself, as the cost kernel does."""
        kernel = b.kernels.collision_stage.collision_stage_kernel

        def issue():
            wp.launch_tiled(kernel, dim=[b.samples, b.collision_steps],
                            inputs=[b.chain, b.collision, b.state, b.u, b.du], block_dim=b.collision_lanes,
                            device=b.device)

        return Stage("collision", issue, (kernel.key,))

    def trajectory_alone(self, b: SolveBuffers) -> Stage:
        """Eq. 16 written out per (n, k, j) (``single_instance_trajectory_kernel``), which the solve never runs."""
        kernel = b.kernels.rollout.single_instance_trajectory_kernel

        def issue():
            wp.launch(kernel, dim=(b.samples, b.steps, b.dof),
                      inputs=[b.state, b.u, b.du, b.step_time, b.theta, b.dtheta], device=b.device)

        return Stage("state update (eq. 16 alone)", issue, (kernel.key,))
