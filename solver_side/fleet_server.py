"""The solver's server for many robots (``server.robots`` = M > 1): M live sessions, one batched solve a turn.

Everything about reading is the single-robot server's (solver_side/server.py): a bounded batch of queued
messages a turn (at least two reads per robot), each validated, each client's newest valid in-order state kept, a
flooding client's work bounded per turn (``server.client_decodes``), bad messages dropped and counted. What
differs is who is served: a robot slot per live session, M of them. A client that holds a slot is served each turn
its state arrived; a new client gets a free slot, or the slot of a session silent for ``server.session_takeover_s``
(``takeovers``); with every slot held by a live session it is dropped and counted (``foreign_client_dropped``).

Each slot is its own planner in the batch (solver_side/fleet.py): its own warm start, reset on a new run of its
session, on a seq gap past ``mppi.warm_start_max_gap`` or when another session takes the slot; its own world; its
own fine step (``mppi.slow_step_factor``, from its own robot's hold). The turn solves the states that arrived, all
in one batched solve, and answers each; a robot whose state did not come is left out of the solve (its warm start
and sampler stay), and is not waited for. A late, missing, bad or flooding robot so neither delays nor changes
another's answer (tests/test_fleet_server.py).
"""

from __future__ import annotations

import logging
import time
from typing import TextIO

import zmq

from shared.config import Config
from shared.geometry import rotation_from_quat_wxyz
from shared.protocol import (ST_NO_FINITE_SAMPLE, ST_OK, ST_OVER_BUDGET, ST_WARM_START_RESET, CommandMsg, StateMsg,
                             encode_command_fields)
from shared.stats import LatencyStats
from solver_side.fleet import FleetPlanner
from solver_side.server import HOLD_WINDOW, MAX_CLIENTS, Session, SolverServer, warm_start_reset

log = logging.getLogger(__name__)


class RobotSlot:
    """One robot of the batch: the session it serves (None: free) and what it served."""

    def __init__(self) -> None:
        self.key: tuple[bytes, str] | None = None  # the client holding it
        self.session: Session | None = None  # the session its warm start belongs to
        self.solves = 0
        self.clients = 0  # sessions that held it
        self.warm_start_resets = 0
        self.holds = [1] * HOLD_WINDOW  # seq gaps between its solved states (mppi.slow_step_factor)
        self.hold_n = 0
        self.fine_step_changes = 0
        self.solve_us = LatencyStats()  # of the batched solves that served it


class FleetServer(SolverServer):
    """Serves a :class:`FleetPlanner`'s M robots on one endpoint until :meth:`stop` is called."""

    def __init__(self, cfg: Config, fleet: FleetPlanner, context: zmq.Context | None = None,
                 dump: TextIO | None = None, dump_every: int = 1) -> None:
        super().__init__(cfg, fleet.planners[0], context, dump, dump_every)
        self.fleet = fleet
        self.slots = [RobotSlot() for _ in range(fleet.robots)]
        self._slot_of: dict[tuple[bytes, str], int] = {}
        self._read_budget = max(cfg.server.read_budget, 2 * fleet.robots)
        self.batch_sizes = [0] * (fleet.robots + 1)  # batched solves by how many robots they served

    def _live_identities(self) -> tuple:
        return tuple(key[0] for key in self._slot_of)

    def _session(self, key: tuple[bytes, str], now: int) -> Session:
        """The client's session; past MAX_CLIENTS the client heard least recently that holds no slot is
        forgotten."""
        sess = self._sessions.get(key)
        if sess is None:
            if len(self._sessions) >= MAX_CLIENTS:
                free = [k for k in self._sessions if k not in self._slot_of]
                if free:
                    del self._sessions[min(free, key=lambda k: self._sessions[k].last_heard_ns)]
                    self.clients_forgotten += 1
            sess = self._sessions[key] = Session(identity=key[0])
        sess.last_heard_ns = now
        return sess

    def _assign(self, batch: dict) -> list[tuple[int, Session, StateMsg, int]]:
        """The (slot, session, state, t_recv) to solve this turn: every client heard that holds a slot, then new
        clients into free slots or the slots of sessions silent past server.session_takeover_s."""
        now = time.monotonic_ns()
        for key, (_, t_recv) in batch.items():
            self._session(key, t_recv)
        served = []
        newcomers = []
        for key in batch:
            if key in self._slot_of:
                served.append(self._slot_of[key])
            else:
                newcomers.append(key)
        newcomers.sort(key=lambda k: batch[k][1])  # first come, first served
        for key in newcomers:
            slot = self._free_slot(now)
            if slot is None:
                self.foreign_client_dropped += 1
                if self.foreign_client_dropped <= 5 or self.foreign_client_dropped % 1000 == 0:
                    log.warning("a state from a client beyond the %d robots served dropped (#%d)", len(self.slots),
                                self.foreign_client_dropped)
                continue
            old = self.slots[slot].key
            if old is not None:
                self.takeovers += 1
                del self._slot_of[old]
                log.warning("robot slot %d taken over: its client was silent for %.3f s "
                            "(server.session_takeover_s = %s)", slot,
                            (now - self._sessions[old].last_heard_ns) / 1e9 if old in self._sessions else -1.0,
                            self.cfg.server.session_takeover_s)
            self.slots[slot].key = key
            self.slots[slot].clients += 1
            self._slot_of[key] = slot
            served.append(slot)
        return [(s, self._sessions[self.slots[s].key], *batch[self.slots[s].key]) for s in sorted(served)]

    def _free_slot(self, now: int) -> int | None:
        """A free slot, else the one whose session was silent longest past the takeover time, else None."""
        silent, best = None, -1
        for i, slot in enumerate(self.slots):
            if slot.key is None:
                return i
            sess = self._sessions.get(slot.key)
            quiet = now - sess.last_heard_ns if sess is not None else self._takeover_ns + 1
            if quiet > self._takeover_ns and quiet > best:
                silent, best = i, quiet
        return silent

    def _slot_warm_start(self, slot: int, sess: Session, state: StateMsg) -> int:
        """Start a run in the session on a new run id; reset the slot's warm start on it, after a gap, or when the
        slot changed hands (the single server's _warm_start, per slot)."""
        s = self.slots[slot]
        new_run = state.run != sess.run
        if new_run:
            if sess.run is not None:
                sess.retired_runs.append(sess.run)
            self.sessions += 1
            log.info("robot slot %d: serving robot run %x (session %d)", slot, state.run, self.sessions)
        reset = warm_start_reset(self.cfg.mppi.warm_start_max_gap, new_run, state.seq, sess.last_seq,
                                 s.session is not sess)
        sess.run, sess.last_seq = state.run, state.seq
        sess.served += 1
        s.session = sess
        if reset:
            self.fleet.reset(slot)
            self.warm_start_resets += 1
            s.warm_start_resets += 1
            return ST_WARM_START_RESET
        return ST_OK

    def serve_once(self, timeout_ms: int = 100) -> bool:
        """Wait up to ``timeout_ms`` for states; solve the newest of every robot heard as one batch and answer each.
        True if any was solved."""
        if not self._wait(timeout_ms):
            return False
        t_wake = time.perf_counter_ns()
        todo = self._assign(self._read_batch())
        if not todo:
            return False
        read_ns = time.perf_counter_ns() - t_wake
        fleet = self.fleet
        t0 = time.perf_counter_ns()
        status, prev = {}, {}
        for slot, sess, state, _ in todo:
            prev[slot] = sess.last_seq if state.run == sess.run else -1
            status[slot] = self._slot_warm_start(slot, sess, state)
            fleet.set_world(slot, state.world, state.world_rev)
            fleet.set_state(slot, state.q, state.dq, state.goal_pos, rotation_from_quat_wxyz(state.goal_quat),
                            state.goal_vel)
        fleet.optimize([t[0] for t in todo])
        solve_us = (time.perf_counter_ns() - t0) / 1e3  # the batch's, staging included (as answer() times it)
        t_reply = time.perf_counter_ns()
        results = []
        over = solve_us > self.cfg.server.budget_us
        for slot, sess, state, t_recv in todo:  # each reply encoded from its fields (no CommandMsg: ~8 us a robot)
            result = fleet.action(slot)
            st = status[slot] | (ST_OVER_BUDGET if over else 0) | (0 if result.finite else ST_NO_FINITE_SAMPLE)
            t_send = time.monotonic_ns()
            self.solves += 1
            self._reply(sess.identity, encode_command_fields(state.seq, result.ddq, t_recv, t_send, solve_us,
                                                             result.horizon_s, result.dt2_s, int(st), state.run,
                                                             self.solver_run, result.ess), state.seq)
            results.append((slot, state, t_recv, t_send, int(st), result))
        reply_ns = time.perf_counter_ns() - t_reply
        self.read_us.record_us(read_ns / 1e3)
        self.reply_us.record_us(reply_ns / 1e3)
        self.solve_us.record_us(solve_us)
        self.batch_sizes[len(todo)] += 1
        for slot, state, t_recv, t_send, st, result in results:
            s = self.slots[slot]
            s.solves += 1
            s.solve_us.record_us(solve_us)
            self.ess.record(result.ess)
            self.over_budget += over
            if self._dump is not None and self.solves % self._dump_every == 0:
                cmd = CommandMsg(seq=state.seq, ddq=result.ddq, t_recv_ns=t_recv, t_send_ns=t_send, solve_us=solve_us,
                                 horizon_s=result.horizon_s, dt2_s=result.dt2_s, status=st, run=state.run,
                                 solver_run=self.solver_run, ess=result.ess)
                self._write_fleet_dump(slot, cmd, result)
            if prev[slot] >= 0 and not status[slot] & ST_WARM_START_RESET:
                s.holds[s.hold_n % HOLD_WINDOW] = state.seq - prev[slot]
                s.hold_n += 1
                if not s.hold_n % HOLD_WINDOW:
                    self._adapt_slot_fine_step(slot)
        return True

    def _adapt_slot_fine_step(self, slot: int) -> None:
        """mppi.slow_step_factor per robot: the single server's _adapt_fine_step on this slot's own holds."""
        m, s = self.cfg.mppi, self.slots[slot]
        if m.slow_step_factor == 1.0:
            return
        hold = sorted(s.holds)[HOLD_WINDOW // 2]
        slow = self.fleet.fine_step_s(slot) != m.dt1_s
        if not slow and hold >= m.slow_hold_ticks:
            step = m.dt1_s * m.slow_step_factor
        elif slow and hold <= m.slow_hold_ticks // 2:
            step = m.dt1_s
        else:
            return
        self.fleet.set_fine_step(slot, step)
        s.fine_step_changes += 1
        self.fine_step_changes += 1
        log.info("robot slot %d holds each answer ~%d ticks: planning with fine steps of %g ms", slot, hold,
                 step * 1e3)

    def _write_fleet_dump(self, slot: int, cmd: CommandMsg, result) -> None:
        """The single server's dump line, with the robot slot."""
        planner, self.planner = self.planner, self.fleet.planners[slot]
        try:
            self._write_dump(cmd, result, robot=slot)
        finally:
            self.planner = planner

    def summary(self) -> dict:
        out = super().summary()
        out["robots"] = len(self.slots)
        out["batched_solves"] = sum(self.batch_sizes)
        out["batch_sizes"] = {str(n): c for n, c in enumerate(self.batch_sizes) if c}  # robots -> batched solves
        out["fine_step_s"] = [self.fleet.fine_step_s(i) for i in range(len(self.slots))]
        out["per_robot"] = [{
            "slot": i, "solves": s.solves, "clients": s.clients, "warm_start_resets": s.warm_start_resets,
            "fine_step_changes": s.fine_step_changes, "solve_us": s.solve_us.summary(),
            "answer_held_ticks": sorted(s.holds)[HOLD_WINDOW // 2] if s.hold_n >= HOLD_WINDOW else None,
            "world_count": self.fleet.planners[i].world.count,
        } for i, s in enumerate(self.slots)]
        return out
