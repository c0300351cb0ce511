"""A planner that answers at once: the Planner's interface with a fixed result, for measuring everything but the solve.

``scripts/bench_wire.py`` serves it over real ZeroMQ to time the server's own work per state (decode, sessions,
reply) with a solve of about a microsecond; its answer is a fixed joint acceleration, so it drives nothing anywhere.
"""

from __future__ import annotations

import numpy as np

from shared.world import WorldArrays
from solver_side.planner import PlanResult


class StubPlanner:
    """Planner's ``set_world`` / ``solve`` / ``reset`` / ``term_breakdown`` and the attributes the server reports,
    answering every solve with ``ddq`` (default zeros of ``dof``) at once."""

    device = "stub"
    precision = "float64"

    def __init__(self, dof: int = 7, ddq: np.ndarray | None = None, samples: int = 0, steps: int = 0) -> None:
        ddq = np.zeros(dof) if ddq is None else np.array(ddq, dtype=np.float64).reshape(dof)
        ddq.setflags(write=False)
        self.samples, self.steps = samples, steps
        self.result = PlanResult(ddq=ddq, e_cur=0.0, dt2_s=0.0, horizon_s=0.0, min_cost=0.0, finite=True, ess=1.0)
        self.world = WorldArrays.empty()
        self.world_updates = 0
        self.solves = 0
        self.resets = 0
        self.fine_step_s = 0.001  # what set_fine_step (the server's mppi.slow_step_factor) set; nothing else reads it

    def set_world(self, rows: np.ndarray, rev: int = 0) -> None:
        if len(rows) != self.world.count or rev != self.world.rev:
            self.world = self.world._replace(count=len(rows), rev=int(rev))
            self.world_updates += 1

    def solve(self, q, dq, goal_pos, goal_rot, goal_vel=None) -> PlanResult:
        self.solves += 1
        return self.result

    def reset(self) -> None:
        self.resets += 1

    def set_fine_step(self, dt1_s: float) -> None:
        self.fine_step_s = dt1_s

    def term_breakdown(self) -> dict:
        return {}
