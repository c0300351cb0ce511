"""The robot loop's link to a planner in the same process: no sockets, lockstep.

:class:`InProcessLink` has the interface of :class:`robot_side.link.SolverLink` (``send``, ``collect``, ``close``,
and the counters ``received``, ``send_failed``, ``rejects`` that the loop's summary reads), so
:class:`robot_side.loop.RobotLoop` runs its own tick over it unchanged: control law, safety envelope, joint guard,
torque-rate limit, watchdog. ``send(state)`` solves that state at once with a :class:`solver_side.planner.Planner`
and queues the command; ``collect`` hands over what is queued and never waits, since in one process the answer is
there as soon as the state was sent (the socket loopback's lockstep mode, minus the transport).

What the solver process does with a state, this link does too (solver_side/server.py): a state of a new robot run
starts a session and resets the warm start, so does a seq that jumped by more than ``mppi.warm_start_max_gap``; the
command echoes the run id, carries this link's ``solver_run`` id and the status flags (warm-start reset, over
budget, no finite sample). Every solve is kept (:attr:`solves`: seq, solve time and the planner's result, u*
copied), so experiments can read what the solver computed for each tick (e_cur, dt2, ...).

This module lives outside ``robot_side`` because it imports ``solver_side``; the robot side itself never does.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Callable, NamedTuple

from robot_side.link import Collected
from shared.config import Config
from shared.protocol import ST_OK, ST_OVER_BUDGET, ST_WARM_START_RESET, CommandMsg, RejectCounter, StateMsg, new_run_id
from shared.stats import EffectiveSampleStats, LatencyStats
from solver_side.planner import Planner, PlanResult
from solver_side.server import answer, warm_start_reset


class Solve(NamedTuple):
    """One solve of the link: the state's seq, its wall time, the planner's result (u* copied)."""

    seq: int
    solve_us: float
    result: PlanResult


class InProcessLink:
    """A lockstep link to ``planner``; ``on_solve(seq)`` is called after every solve (progress bars)."""

    def __init__(self, cfg: Config, planner: Planner, on_solve: Callable[[int], None] | None = None) -> None:
        self.cfg = cfg
        self.planner = planner
        self.on_solve = on_solve
        self.rejects = RejectCounter("robot")  # nothing is decoded here, so it stays empty; the loop reports it
        self.send_failed = 0
        self.received = 0
        self.solver_run = new_run_id()
        self.solve_us = LatencyStats()
        self.ess = EffectiveSampleStats()  # eq. 25's effective sample size per solve
        self.solves: list[Solve] = []
        self.over_budget = 0
        self.warm_start_resets = 0
        self.sessions = 0
        self._queue: deque[CommandMsg] = deque()
        self._run: int | None = None
        self._last_seq = -1
        self.closed = False

    def close(self) -> None:
        self.closed = True
        self._queue.clear()

    def _status(self, state: StateMsg) -> int:
        """The solver's session and warm-start rule (solver_side.server.warm_start_reset)."""
        new_session = state.run != self._run
        if new_session:
            self.sessions += 1
        reset = warm_start_reset(self.cfg.mppi.warm_start_max_gap, new_session, state.seq, self._last_seq)
        self._run, self._last_seq = state.run, state.seq
        if reset:
            self.planner.reset()
            self.warm_start_resets += 1
            return ST_WARM_START_RESET
        return ST_OK

    def send(self, state: StateMsg) -> bool:
        """Solve ``state`` now and queue its command; False (counted) once closed."""
        if self.closed:
            self.send_failed += 1
            return False
        t_recv = time.monotonic_ns()
        cmd, result, solve_us = answer(self.planner, state, t_recv, self._status(state), self.cfg.server.budget_us,
                                       self.solver_run)
        self.solve_us.record_us(solve_us)
        self.ess.record(result.ess)
        self.over_budget += bool(cmd.status & ST_OVER_BUDGET)
        self.solves.append(Solve(state.seq, solve_us, result._replace(ddq=result.ddq.copy())))
        self._queue.append(cmd)
        if self.on_solve is not None:
            self.on_solve(state.seq)
        return True

    def collect(self, seq: int, deadline_ns: int, on_receive) -> Collected:
        """The queued command for ``seq`` (and the newest usable earlier one); never waits: in lockstep in one
        process a command is queued by ``send`` or not at all. ``on_receive`` as for SolverLink.collect."""
        late = None
        while self._queue:
            cmd = self._queue.popleft()
            self.received += 1
            if not on_receive(cmd, time.monotonic_ns()):
                continue
            if cmd.seq == seq:
                return Collected(cmd, late)
            if cmd.seq < seq and (late is None or cmd.seq > late.seq):
                late = cmd
        return Collected(None, late)

    def summary(self) -> dict:
        """The solver part of a run's summary, with the keys the socket solver reports where they apply."""
        return {"device": self.planner.device, "endpoint": "in-process", "samples": self.planner.samples,
                "steps": self.planner.steps, "solves": len(self.solves), "solve_us": self.solve_us.summary(),
                "ess": self.ess.summary(),
                "over_budget": self.over_budget, "budget_us": self.cfg.server.budget_us, "stale_dropped": 0,
                "rejected": 0, "rejected_by_reason": {}, "send_failed": 0,
                "warm_start_resets": self.warm_start_resets, "solver_run": self.solver_run,
                "sessions": self.sessions, "replies_sent": len(self.solves)}
