"""The solver's ZeroMQ server: a ROUTER socket that always solves the newest state and answers it.

A ROUTER survives a lost or late reply (no REQ/REP lockstep to break). Each turn of the loop drains every queued
message, validates each, keeps the newest valid state and counts the older ones as stale drops, solves it and
replies to its sender.

Sessions are robot runs (the state's ``run`` id). A state of a new run resets the warm start and retires the
previous run: later states of a retired run (a robot that was restarted, or a delayed packet of it) are dropped
and counted (``old_run``), as are states whose seq is not newer than the last one served in the current run
(``duplicate``, ``out_of_order``). A seq that jumped by more than ``mppi.warm_start_max_gap`` ticks also resets the
warm start. Every reply carries this process's own ``solver_run`` id, so the robot can tell a restarted solver.

With ``server.curve_secret_key`` and ``server.curve_authorized_keys`` the socket is a ZeroMQ CURVE server and a ZAP
handler (pyzmq's ThreadAuthenticator) lets only the listed robot public keys connect: an unknown client never gets
a connection, so its states are never read and it gets no commands.

``server.inject_*`` drop or delay replies on purpose, for the fault tests; both are counted in the summary.
"""

from __future__ import annotations

import heapq
import json
import logging
import time
from collections import deque
from typing import TextIO

import zmq

from shared.config import Config
from shared.errors import ConfigError
from shared.geometry import rotation_from_quat_wxyz
from shared.protocol import (CommandMsg, Reject, RejectCounter, StateMsg, Status, decode, encode_command,
                             load_public_key, load_secret_key, new_run_id)
from shared.stats import EffectiveSampleStats, LatencyStats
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
        try:
            self.auth = self._setup_curve(cfg)
            self.socket.bind(cfg.server.endpoint)
        except BaseException:
            self.socket.close(linger=0)
            raise
        self.endpoint = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self.rejects = RejectCounter("solver")
        self.solve_us = LatencyStats()
        self.ess = EffectiveSampleStats()  # eq. 25's effective sample size per solve
        self.solves = 0
        self.stale_dropped = 0
        self.over_budget = 0
        self.send_failed = 0
        self.warm_start_resets = 0
        self.solver_run = new_run_id()
        self.sessions = 0  # robot runs served
        self.old_run_dropped = 0
        self.duplicate_dropped = 0
        self.out_of_order_dropped = 0
        self.replies_sent = 0
        self.injected_drops = 0
        self.injected_delays = 0
        self.delay_overflow = 0
        self._delayed: list[tuple[int, int, bytes, bytes]] = []  # heap of (due_ns, order, identity, payload)
        self._run: int | None = None
        self._retired_runs: deque[int] = deque(maxlen=64)
        self._dump = dump
        self._dump_every = dump_every
        self._peer: bytes | None = None
        self._last_seq = -1
        self._running = True

    def stop(self) -> None:
        self._running = False

    def close(self) -> None:
        self.socket.close(linger=0)
        if self.auth is not None:
            self.auth.stop()

    def _setup_curve(self, cfg: Config):
        """Make the socket a CURVE server that accepts only the listed robot keys; None without CURVE."""
        sc = cfg.server
        if not sc.curve_secret_key:
            return None
        import os

        from zmq.auth.thread import ThreadAuthenticator

        keys = load_secret_key(sc.curve_secret_key, "server.curve_secret_key")
        directory = sc.curve_authorized_keys
        listed = [f for f in os.listdir(directory) if f.endswith(".key")] if os.path.isdir(directory) else []
        for name in listed:  # a bad file in the directory fails here, naming it
            load_public_key(os.path.join(directory, name), "server.curve_authorized_keys")
        if not listed:
            raise ConfigError("server.curve_authorized_keys", directory,
                              "a directory holding the robots' public key files (NAME.key)")
        auth = ThreadAuthenticator(self.context, log=logging.getLogger("simppi.zap"))
        auth.start()
        auth.configure_curve(domain="*", location=directory)
        self.socket.curve_secretkey = keys.secret
        self.socket.curve_publickey = keys.public
        self.socket.curve_server = True
        log.info("CURVE on: %d authorised robot key(s) in %s", len(listed), directory)
        return auth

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
            state = decoded.message
            if not self._in_order(state, newest[1] if newest is not None else None):
                continue
            if newest is not None:
                self.stale_dropped += 1
            newest = (identity, state, t_recv)

    def _in_order(self, state: StateMsg, newest: StateMsg | None) -> bool:
        """False (and counted) for a state of a retired run, or one not newer than its run's last state."""
        if state.run in self._retired_runs:
            self.old_run_dropped += 1
            return False
        last = newest.seq if newest is not None and newest.run == state.run else (
            self._last_seq if state.run == self._run else -1)
        if state.seq == last:
            self.duplicate_dropped += 1
            return False
        if state.seq < last:
            self.out_of_order_dropped += 1
            return False
        return True

    def _warm_start(self, identity: bytes, state: StateMsg, t_recv: int) -> int:
        """Start a session on a new run, reset the warm start on it or after a gap; returns the status flag."""
        new_session = state.run != self._run
        if new_session:
            if self._run is not None:
                self._retired_runs.append(self._run)
            self.sessions += 1
            log.info("serving robot run %x (session %d)", state.run, self.sessions)
        reset = new_session or state.seq - self._last_seq > self.cfg.mppi.warm_start_max_gap
        self._peer, self._run, self._last_seq = identity, state.run, state.seq
        if reset:
            self.planner.reset()
            self.warm_start_resets += 1
            return Status.WARM_START_RESET
        return Status.OK

    def _send(self, identity: bytes, payload: bytes, seq: int) -> None:
        try:
            self.socket.send_multipart([identity, payload], zmq.NOBLOCK)
            self.replies_sent += 1
        except (zmq.Again, zmq.ZMQError) as exc:  # peer gone (ROUTER_MANDATORY) or its queue is full
            self.send_failed += 1
            if self.send_failed <= 5 or self.send_failed % 1000 == 0:
                log.warning("reply for seq %d not sent (%s), #%d", seq, exc, self.send_failed)

    def _reply(self, identity: bytes, payload: bytes, seq: int) -> None:
        """Send, unless the fault injection drops or delays this reply (``server.inject_*``)."""
        sc = self.cfg.server
        cap = sc.inject_max_faults or None
        if sc.inject_drop_every and self.solves % sc.inject_drop_every == 0 and (
                cap is None or self.injected_drops < cap):
            self.injected_drops += 1
            log.info("fault injection: reply for seq %d dropped (#%d)", seq, self.injected_drops)
            return
        if sc.inject_delay_every and self.solves % sc.inject_delay_every == 0 and (
                cap is None or self.injected_delays < cap):
            if len(self._delayed) >= 64:  # bounded: past that, the reply goes out at once
                self.delay_overflow += 1
            else:
                self.injected_delays += 1
                due = time.monotonic_ns() + int(sc.inject_delay_ms * 1e6)
                heapq.heappush(self._delayed, (due, self.injected_delays, identity, payload))
                log.info("fault injection: reply for seq %d delayed %s ms (#%d)", seq, sc.inject_delay_ms,
                         self.injected_delays)
                return
        self._send(identity, payload, seq)

    def _flush_delayed(self) -> int:
        """Send the delayed replies now due; returns ms until the next one is due (or -1 if none is held)."""
        now = time.monotonic_ns()
        while self._delayed and self._delayed[0][0] <= now:
            _, _, identity, payload = heapq.heappop(self._delayed)
            self._send(identity, payload, -1)
        return -1 if not self._delayed else max(0, (self._delayed[0][0] - now) // 1_000_000)

    def serve_once(self, timeout_ms: int = 100) -> bool:
        """Wait up to ``timeout_ms`` for states; solve and answer the newest. True if one was solved."""
        next_due = self._flush_delayed()
        if next_due >= 0:
            timeout_ms = min(timeout_ms, next_due)
        if not self.socket.poll(timeout_ms, zmq.POLLIN):
            self._flush_delayed()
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
        self.ess.record(result.ess)
        if solve_us > self.cfg.server.budget_us:
            self.over_budget += 1
            status |= Status.OVER_BUDGET
        if not result.finite:
            status |= Status.NO_FINITE_SAMPLE
        cmd = CommandMsg(seq=state.seq, ddq=result.ddq, t_recv_ns=t_recv, t_send_ns=time.monotonic_ns(),
                         solve_us=solve_us, horizon_s=result.horizon_s, dt2_s=result.dt2_s, status=int(status),
                         run=state.run, solver_run=self.solver_run, ess=result.ess)
        if self._dump is not None and self.solves % self._dump_every == 0:
            self._write_dump(cmd, result)
        self._reply(identity, encode_command(cmd), state.seq)
        return True

    def _write_dump(self, cmd: CommandMsg, result) -> None:
        """One JSON line per dumped solve: timing, horizon and the per-term cost split (diagnostics only)."""
        line = {"seq": cmd.seq, "solve_us": round(cmd.solve_us, 1), "status": cmd.status, "e_cur": result.e_cur,
                "dt2_s": result.dt2_s, "horizon_s": result.horizon_s, "min_cost": result.min_cost,
                "ess": result.ess, "temperature": result.temperature,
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
            "ess": self.ess.summary(),
            "over_budget": self.over_budget,
            "budget_us": self.cfg.server.budget_us,
            "stale_dropped": self.stale_dropped,
            "rejected": self.rejects.total,
            "rejected_by_reason": self.rejects.summary()["by_reason"],
            "send_failed": self.send_failed,
            "warm_start_resets": self.warm_start_resets,
            "solver_run": self.solver_run,
            "sessions": self.sessions,
            "replies_sent": self.replies_sent,
            "old_run_dropped": self.old_run_dropped,
            "duplicate_dropped": self.duplicate_dropped,
            "out_of_order_dropped": self.out_of_order_dropped,
            "injected_drops": self.injected_drops,
            "injected_delays": self.injected_delays,
            "delayed_pending": len(self._delayed),
            "delay_overflow": self.delay_overflow,
            "curve": self.auth is not None,
        }
