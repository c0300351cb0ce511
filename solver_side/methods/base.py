"""What a sampling method declares, and the stage record the planner runs.

A method (one module each in this package) says how many control steps a rollout samples, which buffers it needs
besides the planner's own, whether the warm start shifts after the update, and the stages of the solve that are
its own: the state update (where it writes its predicted trajectories) and the cost. The planner puts them between
its shared stages (horizon, sampling, update, the copies) once, at construction (``Planner.stages``).

The stages launch the kernels on the planner's device arrays (the ``_``-named attributes of
:class:`solver_side.planner.Planner`), the planner being passed in; the methods keep no state of their own.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import warp as wp

if TYPE_CHECKING:
    from shared.config import MPPIConfig
    from solver_side.planner import Planner


class Stage(NamedTuple):
    """One stage of a solve, as the paper's Table I groups them."""

    name: str  # "horizon", "cost", ...
    issue: Callable[[], None]  # launches its kernels (or copies) on the planner's device
    kernels: tuple[str, ...]  # the names of the kernels it launches (how per-kernel timings are grouped)


class SamplingMethod:
    """The interface every method implements; :class:`TrajectoryMethod` is the one of the two baselines."""

    name: str = ""  # its mppi.method
    shift_warm_start: bool = False  # Algorithm 1's u_k = u*_{k+1} after the update; else u* overwrites u in place

    def control_steps(self, m: MPPIConfig) -> int:
        """Accelerations per joint that one rollout samples (M = control_steps * dof)."""
        raise NotImplementedError

    def buffers(self, samples: int, steps: int, dof: int) -> dict[str, tuple[int, ...]]:
        """Device arrays the method needs besides the planner's own: attribute name (without its ``_``) -> shape."""
        return {}

    def state_update(self, p: Planner) -> Stage | None:
        """The stage between sampling and cost that writes the predicted trajectories (None: the cost does)."""
        return None

    def cost(self, p: Planner) -> Stage:
        """Eq. 28-37 per predicted state, then eq. 18 and eq. 24 per sample (fused into the rollout with
        ``p.fused``, else ``p._reduce``)."""
        raise NotImplementedError

    def trajectory_alone(self, p: Planner) -> Stage:
        """The predicted trajectories written out on their own into ``p._theta`` / ``p._dtheta`` (the benchmark's
        Table I breakdown; ``Planner.state_update_only``)."""
        raise NotImplementedError

    def collision(self, p: Planner) -> Stage:
        """The obstacle collision stage (cost.collision.parallel on), between the state update and the cost: the
        collision term of every (sample, evaluated step), a lane per obstacle, into ``p._collision.stage_cost``."""
        raise NotImplementedError


class TrajectoryMethod(SamplingMethod):
    """A method that writes (theta, dtheta) per sample and step in its state update, which the cost then reads
    (``rollout_trajectory_kernel``, or fused ``rollout_trajectory_reduce_kernel``)."""

    def trajectory_kernel(self, p: Planner):
        """The kernel of the state update, launched with (state, u, du, step times, theta, dtheta)."""
        raise NotImplementedError

    def trajectory_dim(self, p: Planner) -> tuple[int, ...]:
        raise NotImplementedError

    def buffers(self, samples: int, steps: int, dof: int) -> dict[str, tuple[int, ...]]:
        return {"theta": (samples, steps, dof), "dtheta": (samples, steps, dof)}

    def state_update(self, p: Planner) -> Stage:
        kernel, dim = self.trajectory_kernel(p), self.trajectory_dim(p)

        def issue():
            wp.launch(kernel, dim=dim, inputs=[p._state, p._u, p._du, p._step_time, p._theta, p._dtheta],
                      device=p.device, block_dim=p.cfg.mppi.rollout_block_dim)

        return Stage("state update", issue, (kernel.key,))

    def trajectory_alone(self, p: Planner) -> Stage:
        return self.state_update(p)

    def collision(self, p: Planner) -> Stage:
        kernel = p.kernels.collision_stage.collision_trajectory_stage_kernel

        def issue():
            wp.launch_tiled(kernel, dim=[p.samples, p.collision_steps],
                            inputs=[p._chain, p._collision, p._theta], block_dim=p.collision_lanes, device=p.device)

        return Stage("collision", issue, (kernel.key,))

    def cost(self, p: Planner) -> Stage:
        ks, dev, n = p.kernels, p.device, p.samples
        if p.fused:
            kernel, lanes = ks.rollout.rollout_trajectory_reduce_kernel, p._rollout_lanes()

            def issue():
                wp.launch_tiled(kernel, dim=[n],
                                inputs=[p._chain, p._cost_params, p._net_params, p._collision, p._state, p._theta,
                                        p._dtheta, p._step_time, p._result, p._u, p._du, p._control_cost,
                                        p._update_params,
                                        p._terms, p._term_totals, p._costs, p._compensated],
                                block_dim=lanes, device=dev)

            return Stage("cost", issue, (kernel.key,))
        kernel = ks.rollout.rollout_trajectory_kernel

        def issue_unfused():
            wp.launch(kernel, dim=(n, p.steps),
                      inputs=[p._chain, p._cost_params, p._net_params, p._collision, p._state, p._theta, p._dtheta,
                              p._step_time, p._result, p._terms], device=dev, block_dim=p.cfg.mppi.rollout_block_dim)
            p._reduce()

        return Stage("cost", issue_unfused, (kernel.key, ks.update.reduce_kernel.key))
