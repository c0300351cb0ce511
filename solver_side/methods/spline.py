"""Spline sampling with two knots (paper refs. [44], [45]): M = 2 dof, the cubic acceleration profile integrated
in closed form in the state update (``spline_trajectory_kernel``, thread (n, k, j)); u* overwrites the warm start."""

from __future__ import annotations

from typing import TYPE_CHECKING

from shared.config import SPLINE_KNOTS
from .base import TrajectoryMethod

if TYPE_CHECKING:
    from shared.config import MPPIConfig
    from solver_side.buffers import SolveBuffers


class Spline(TrajectoryMethod):
    name = "spline"

    def control_steps(self, m: MPPIConfig) -> int:
        return SPLINE_KNOTS

    def trajectory_kernel(self, b: SolveBuffers):
        return b.kernels.rollout.spline_trajectory_kernel

    def trajectory_dim(self, b: SolveBuffers) -> tuple[int, ...]:
        return (b.samples, b.steps, b.dof)
