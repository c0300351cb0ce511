"""What a sampling method declares, and the stage record a solve runs.

A method (one module each in this package) says how many control steps a rollout samples, which buffers it needs
besides the solve's own, whether the warm start shifts after the update, and builds the stages of the solve that are
its own: the state update (where it writes its predicted trajectories), the collision stage and the cost. The
planner puts them between the shared stages (horizon, sampling, update, the copies: solver_side/stages.py) once, at
construction.

Each stage launches the kernels on the solve's device arrays, a :class:`solver_side.buffers.SolveBuffers` passed in
(its public attributes: nothing of the planner's); the methods keep no state of their own.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import warp as wp

if TYPE_CHECKING:
    from shared.config import MPPIConfig
    from solver_side.buffers import SolveBuffers


class Stage(NamedTuple):
    """One stage of a solve, as the paper's Table I groups them."""

    name: str  # "horizon", "cost", ...
    issue: Callable[[], None]  # launches its kernels (or copies) on the solve's device
    kernels: tuple[str, ...]  # the names of the kernels it launches (how per-kernel timings are grouped)


def reduce(b: SolveBuffers) -> None:
    """Unfused: S_n (eq. 18) and S~_n (eq. 24) of every sample from the stored per-step terms."""
    wp.launch_tiled(b.kernels.update.reduce_kernel, dim=[b.samples],
                    inputs=[b.terms, b.u, b.du, b.control_cost, b.update_params, b.term_totals, b.costs,
                            b.compensated], block_dim=b.block_dim, device=b.device)


class SamplingMethod:
    """The interface every method implements; :class:`TrajectoryMethod` is the one of the two baselines."""

    name: str = ""  # its mppi.method
    shift_warm_start: bool = False  # Algorithm 1's u_k = u*_{k+1} after the update; else u* overwrites u in place

    def control_steps(self, m: MPPIConfig) -> int:
        """Accelerations per joint that one rollout samples (M = control_steps * dof)."""
        raise NotImplementedError

    def buffers(self, samples: int, steps: int, dof: int) -> dict[str, tuple[int, ...]]:
        """Device arrays the method needs besides the solve's own: SolveBuffers attribute name -> shape."""
        return {}

    def state_update(self, b: SolveBuffers) -> Stage | None:
        """The stage between sampling and cost that writes the predicted trajectories (None: the cost does)."""
        return None

    def cost(self, b: SolveBuffers) -> Stage:
        """Eq. 28-37 per predicted state, then eq. 18 and eq. 24 per sample (fused into the rollout with
        ``b.fused``, else :func:`reduce`)."""
        raise NotImplementedError

    def trajectory_alone(self, b: SolveBuffers) -> Stage:
        """The predicted trajectories written out on their own into ``b.theta`` / ``b.dtheta`` (the benchmark's
        Table I breakdown; ``Planner.state_update_only``)."""
        raise NotImplementedError

    def collision(self, b: SolveBuffers) -> Stage:
        """The obstacle collision stage (cost.collision.parallel on), between the state update and the cost: the
        collision term of every (sample, evaluated step), a lane per obstacle, into ``b.collision.stage_cost``."""
        raise NotImplementedError


class TrajectoryMethod(SamplingMethod):
    """A method that writes (theta, dtheta) per sample and step in its state update, which the cost then reads
    (``rollout_trajectory_kernel``, or fused ``rollout_trajectory_reduce_kernel``)."""

    def trajectory_kernel(self, b: SolveBuffers):
        """The kernel of the state update, launched with (state, u, du, step times, theta, dtheta)."""
        raise NotImplementedError

    def trajectory_dim(self, b: SolveBuffers) -> tuple[int, ...]:
        raise NotImplementedError

    def buffers(self, samples: int, steps: int, dof: int) -> dict[str, tuple[int, ...]]:
        return {"theta": (samples, steps, dof), "dtheta": (samples, steps, dof)}

    def state_update(self, b: SolveBuffers) -> Stage:
        kernel, dim = self.trajectory_kernel(b), self.trajectory_dim(b)

        def issue():
            wp.launch(kernel, dim=dim, inputs=[b.state, b.u, b.du, b.step_time, b.theta, b.dtheta], device=b.device,
                      block_dim=b.rollout_block_dim)

        return Stage("state update", issue, (kernel.key,))

    def trajectory_alone(self, b: SolveBuffers) -> Stage:
        return self.state_update(b)

    def collision(self, b: SolveBuffers) -> Stage:
        kernel = b.kernels.collision_stage.collision_trajectory_stage_kernel

        def issue():
            wp.launch_tiled(kernel, dim=[b.samples, b.collision_steps], inputs=[b.chain, b.collision, b.theta],
                            block_dim=b.collision_lanes, device=b.device)

        return Stage("collision", issue, (kernel.key,))

    def cost(self, b: SolveBuffers) -> Stage:
        ks, dev, n = b.kernels, b.device, b.samples
        if b.fused:
            kernel = ks.rollout.rollout_trajectory_reduce_kernel

            def issue():
                wp.launch_tiled(kernel, dim=[n],
                                inputs=[b.chain, b.cost_params, b.net_params, b.collision, b.state, b.theta, b.dtheta,
                                        b.step_time, b.result, b.u, b.du, b.control_cost, b.update_params, b.terms,
                                        b.term_totals, b.costs, b.compensated],
                                block_dim=b.rollout_lanes, device=dev)

            return Stage("cost", issue, (kernel.key,))
        kernel = ks.rollout.rollout_trajectory_kernel

        def issue_unfused():
            wp.launch(kernel, dim=(n, b.steps),
                      inputs=[b.chain, b.cost_params, b.net_params, b.collision, b.state, b.theta, b.dtheta,
                              b.step_time, b.result, b.terms], device=dev, block_dim=b.rollout_block_dim)
            reduce(b)

        return Stage("cost", issue_unfused, (kernel.key, ks.update.reduce_kernel.key))
