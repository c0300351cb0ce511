"""The solver's ZeroMQ server: a ROUTER socket that always solves the newest state and answers it.

A ROUTER survives a lost or late reply (no REQ/REP lockstep to break). Each turn of the loop drains every queued
message, validates each, keeps the newest valid state and counts the older ones as stale drops, solves it and
replies to its sender. A state from a new robot session (another socket identity, or a seq that goes back), or
one whose seq jumped by more than ``mppi.warm_start_max_gap`` ticks, resets the warm start.
"""

from __future__ import annotations

import json
import logging
import time
from typing import TextIO

import zmq

from shared.config import Config
from shared.geometry import rotation_from_quat_wxyz
from shared.protocol import CommandMsg, Reject, RejectCounter, StateMsg, Status, decode, encode_command
from shared.stats import LatencyStats
from solver_side.planner import Planner

log = logging.getLogger(__name__)


class SolverServer:
    """Serves one planner on one endpoint until :meth:`stop` is called."""

    def __init__(self, cfg: Config, planner: Planner, context: zmq.Context | None = None,
                 dump: TextIO | None = None, dump_every: int = 1) -> None:
        self.cfg = cfg
        self.planner = planner
        self.context = context or zmq.Context.instance()
        self.socket = self.context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.ROUTER_MANDATORY, 1)  # an unroutable reply raises: counted, not silent
        self.socket.setsockopt(zmq.SNDHWM, 64)
        self.socket.setsockopt(zmq.RCVHWM, 1024)
        self.socket.setsockopt(zmq.MAXMSGSIZE, 64 * 1024)  # beyond this ZeroMQ drops the peer; below, we count
        self.socket.bind(cfg.server.endpoint)
        self.endpoint = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self.rejects = RejectCounter("solver")
        self.solve_us = LatencyStats()
        self.solves = 0
        self.stale_dropped = 0
        self.over_budget = 0
        self.send_failed = 0
        self.warm_start_resets = 0
        self._dump = dump
        self._dump_every = dump_every
        self._peer: bytes | None = None
        self._last_seq = -1
        self._running = True

    def stop(self) -> None:
        self._running = False

    def close(self) -> None:
        self.socket.close(linger=0)

    def _drain(self) -> tuple[bytes, StateMsg, int] | None:
        """Receive everything queued; return the newest valid state (identity, state, receive time)."""
        newest = None
        while True:
            try:
                frames = self.socket.recv_multipart(zmq.NOBLOCK, copy=True)
            except zmq.Again:
                return newest
            t_recv = time.monotonic_ns()
            if len(frames) != 2:
                self.rejects.add(Reject.NOT_MSGPACK, f"{len(frames) - 1} payload frames, expected 1")
                continue
            identity, payload = frames
            decoded = decode(payload, "state", self.cfg.server.max_message_bytes)
            if decoded.message is None:
                self.rejects.add(decoded.reason, decoded.detail)
                continue
            if newest is not None:
                self.stale_dropped += 1
            newest = (identity, decoded.message, t_recv)

    def _warm_start(self, identity: bytes, state: StateMsg, t_recv: int) -> int:
        """Reset the warm start on a new session or after a gap; returns the status flag it set."""
        new_session = identity != self._peer or state.seq <= self._last_seq
        reset = new_session or state.seq - self._last_seq > self.cfg.mppi.warm_start_max_gap
        self._peer, self._last_seq = identity, state.seq
        if reset:
            self.planner.reset()
            self.warm_start_resets += 1
            return Status.WARM_START_RESET
        return Status.OK

    def serve_once(self, timeout_ms: int = 100) -> bool:
        """Wait up to ``timeout_ms`` for states; solve and answer the newest. True if one was solved."""
        if not self.socket.poll(timeout_ms, zmq.POLLIN):
            return False
        got = self._drain()
        if got is None:
            return False
        identity, state, t_recv = got
        status = self._warm_start(identity, state, t_recv)
        t0 = time.perf_counter_ns()
        result = self.planner.solve(state.q, state.dq, state.goal_pos, rotation_from_quat_wxyz(state.goal_quat))
        solve_us = (time.perf_counter_ns() - t0) / 1e3
        self.solves += 1
        self.solve_us.record_us(solve_us)
        if solve_us > self.cfg.server.budget_us:
            self.over_budget += 1
            status |= Status.OVER_BUDGET
        if not result.finite:
            status |= Status.NO_FINITE_SAMPLE
        cmd = CommandMsg(seq=state.seq, ddq=result.ddq, t_recv_ns=t_recv, t_send_ns=time.monotonic_ns(),
                         solve_us=solve_us, horizon_s=result.horizon_s, dt2_s=result.dt2_s, status=int(status))
        if self._dump is not None and self.solves % self._dump_every == 0:
            self._write_dump(cmd, result)
        try:
            self.socket.send_multipart([identity, encode_command(cmd)], zmq.NOBLOCK)
        except (zmq.Again, zmq.ZMQError) as exc:  # peer gone (ROUTER_MANDATORY) or its queue is full
            self.send_failed += 1
            if self.send_failed <= 5 or self.send_failed % 1000 == 0:
                log.warning("reply for seq %d not sent (%s), #%d", state.seq, exc, self.send_failed)
        return True

    def _write_dump(self, cmd: CommandMsg, result) -> None:
        """One JSON line per dumped solve: timing, horizon and the per-term cost split (diagnostics only)."""
        line = {"seq": cmd.seq, "solve_us": round(cmd.solve_us, 1), "status": cmd.status, "e_cur": result.e_cur,
                "dt2_s": result.dt2_s, "horizon_s": result.horizon_s, "min_cost": result.min_cost,
                "ddq": [round(v, 6) for v in result.ddq.tolist()], **self.planner.term_breakdown()}
        self._dump.write(json.dumps(line) + "\n")

    def serve(self) -> None:
        """Serve until :meth:`stop`."""
        while self._running:
            self.serve_once()

    def summary(self) -> dict:
        return {
            "device": self.planner.device,
            "endpoint": self.endpoint,
            "samples": self.planner.samples,
            "steps": self.planner.steps,
            "solves": self.solves,
            "solve_us": self.solve_us.summary(),
            "over_budget": self.over_budget,
            "budget_us": self.cfg.server.budget_us,
            "stale_dropped": self.stale_dropped,
            "rejected": self.rejects.total,
            "rejected_by_reason": self.rejects.summary()["by_reason"],
            "send_failed": self.send_failed,
            "warm_start_resets": self.warm_start_resets,
        }
