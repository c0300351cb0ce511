"""Single-instance sampling, the paper's Algorithm 2: one constant acceleration per rollout (M = dof), eq. 16
evaluated in place inside the cost kernel, so there is no state-update stage; u* overwrites the warm start."""

from __future__ import annotations

from typing import TYPE_CHECKING

import warp as wp

from .base import SamplingMethod, Stage

if TYPE_CHECKING:
    from shared.config import MPPIConfig
    from solver_side.planner import Planner


class SingleInstance(SamplingMethod):
    name = "single_instance"

    def control_steps(self, m: MPPIConfig) -> int:
        return 1

    def cost(self, p: Planner) -> Stage:
        """The network's preactivation (unless ``p.per_state_net``), then ``rollout_reduce_kernel`` (fused) or
        ``rollout_kernel`` and the reduction."""
        ks, dev, n = p.kernels, p.device, p.samples
        pre = p.net is not None and not p.per_state_net
        first = (ks.self_collision.rollout_preactivation_kernel.key,) if pre else ()
        if p.fused:
            kernel, lanes = ks.rollout.rollout_reduce_kernel, p._rollout_lanes()

            def issue():
                if pre:
                    p._preactivation()
                wp.launch_tiled(kernel, dim=[n],
                                inputs=[p._chain, p._cost_params, p._net_params, p._collision, p._state, p._u, p._du,
                                        p._step_time, p._result, p._net_shared, p._net_per_sample, p._guide,
                                        int(p.per_state_net), p._control_cost, p._update_params, p._terms,
                                        p._term_totals, p._costs, p._compensated], block_dim=lanes, device=dev)

            return Stage("cost", issue, (*first, kernel.key))
        kernel = ks.rollout.rollout_kernel

        def issue_unfused():
            if pre:
                p._preactivation()
            wp.launch(kernel, dim=(n, p.steps),
                      inputs=[p._chain, p._cost_params, p._net_params, p._collision, p._state, p._u, p._du,
                              p._step_time, p._result, p._net_shared, p._net_per_sample, p._guide, p._terms],
                      device=dev, block_dim=p.cfg.mppi.rollout_block_dim)
            p._reduce()

        return Stage("cost", issue_unfused, (*first, kernel.key, ks.update.reduce_kernel.key))

    def collision(self, p: Planner) -> Stage:
        """``collision_stage_kernel``: each block predicts its state by eq. 16 itself, as the cost kernel does."""
        kernel = p.kernels.collision_stage.collision_stage_kernel

        def issue():
            wp.launch_tiled(kernel, dim=[p.samples, p.collision_steps],
                            inputs=[p._chain, p._collision, p._state, p._u, p._du], block_dim=p.collision_lanes,
                            device=p.device)

        return Stage("collision", issue, (kernel.key,))

    def trajectory_alone(self, p: Planner) -> Stage:
        """Eq. 16 written out per (n, k, j) (``single_instance_trajectory_kernel``), which the solve never runs."""
        kernel = p.kernels.rollout.single_instance_trajectory_kernel

        def issue():
            wp.launch(kernel, dim=(p.samples, p.steps, p.dof),
                      inputs=[p._state, p._u, p._du, p._step_time, p._theta, p._dtheta], device=p.device)

        return Stage("state update (eq. 16 alone)", issue, (kernel.key,))
