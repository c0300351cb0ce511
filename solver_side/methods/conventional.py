"""Conventional MPPI, Algorithm 1: an acceleration per control step and joint (M = K dof), integrated step by step
in the state update (``integrate_sequence_kernel``, thread (n, j)); the warm start shifts by one control step."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .base import TrajectoryMethod

if TYPE_CHECKING:
    from shared.config import MPPIConfig
    from solver_side.buffers import SolveBuffers


class Conventional(TrajectoryMethod):
    name = "conventional"
    shift_warm_start = True

    def control_steps(self, m: MPPIConfig) -> int:
        return m.steps

    def trajectory_kernel(self, b: SolveBuffers):
        return b.kernels.rollout.integrate_sequence_kernel

    def trajectory_dim(self, b: SolveBuffers) -> tuple[int, ...]:
        return (b.samples, b.dof)
