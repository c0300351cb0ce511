"""The solver's ZeroMQ server: a ROUTER socket that always solves the newest state and answers it.

A ROUTER survives a lost or late reply (no REQ/REP lockstep to break). Each turn of the loop reads a bounded batch
of queued messages (``server.read_budget``; ZeroMQ's ROUTER takes them from its peers in turn, so one peer's queue
cannot hide another's), validates each, keeps each client's newest valid state (its older ones are stale drops),
solves the live session's and replies to it. A client may have at most ``server.client_decodes`` messages decoded
per turn; the rest of its batch is dropped unread and counted (``flood_dropped``), so a flood costs a bounded
amount of work per solve and memory stays within ZeroMQ's receive high-water mark.

Sessions belong to clients. A client is its ROUTER identity (one per connection) and, with CURVE on, its public
key; the session table is a dict keyed by client, each entry its own session (run, last seq, retired runs, last
heard). This server serves one session at a time (the live one; solver_side/fleet_server.py serves
``server.robots`` of them, each its own robot slot, in one batched solve a turn). A state from another client is
dropped and counted (``foreign_client_dropped``) while the live session has been heard within
``server.session_takeover_s``; after that silence the newest client takes over (``takeovers``), so a restarted
robot recovers on its own but nobody can displace a live one.

Within a client's session, runs are robot runs (the state's ``run`` id). A state of a new run resets the warm
start and retires the previous run: later states of a retired run are dropped and counted (``old_run``), as are
states whose seq is not newer than the last one served in the current run (``duplicate``, ``out_of_order``). A seq
that jumped by more than ``mppi.warm_start_max_gap`` ticks also resets the warm start. Every reply carries this
process's own ``solver_run`` id, so the robot can tell a restarted solver.

Clients refused by CURVE (an unlisted key, or a plain client) never get a connection; a monitor socket counts each
failed handshake by kind (``curve_refused``).

By default the socket is a ZeroMQ CURVE server and a ZAP handler (shared.handshake.ZapHandler) lets only the listed
robot public keys connect: the key store's solver pair and robots/ list (shared.keystore, made on first use), or the
``server.curve_secret_key`` and ``server.curve_authorized_keys`` files. An unknown or plain client never gets a
connection, so its states are never read and it gets no commands, however early it comes (before the robot, after a
solver restart, while the robot pauses). ``server.auth = "none"`` serves plain ZeroMQ, with a warning at start.

``server.inject_*`` drop or delay replies on purpose, for the fault tests; both are counted in the summary.
"""

from __future__ import annotations

import gc
import heapq
import json
import logging
import os
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TextIO

import zmq

from shared.config import Config
from shared.endpoints import bind
from shared.geometry import rotation_from_quat_wxyz
from shared.handshake import HandshakeMonitor, ZapHandler, refusal_hints
from shared.keystore import solver_curve, warn_plain
from shared.protocol import (ST_NO_FINITE_SAMPLE, ST_OK, ST_OVER_BUDGET, ST_WARM_START_RESET, CommandMsg, Reject,
                             RejectCounter, StateMsg, decode, encode_command, new_run_id)
from shared.stats import EffectiveSampleStats, LatencyStats
from shared.unix_link import UnixServerSocket, is_unix
from shared.world import WORLD_MAX_BYTES
from solver_side.planner import Planner

log = logging.getLogger(__name__)

# Past the read budget, reading goes on while the live client's own backlog is being read (one of the last two
# messages was its), up to this many: after a stall the robot's newest state is reached in one turn, while a
# flood from another client still stops reading at the budget (ZeroMQ alternates between the two queues).
CATCH_UP_READS = 4096
HOLD_WINDOW = 16  # solves over which mppi.slow_step_factor's hold (the median seq gap) is taken
MAX_CLIENTS = 64  # session table size: past it the client heard least recently (never the live one) is forgotten
def answer(planner: Planner, state: StateMsg, t_recv_ns: int, status: int, budget_us: float,
           solver_run: int) -> tuple[CommandMsg, object, float]:
    """Solve one state and form its command: (command, the PlanResult, solve time [us]). The status flags gain
    OVER_BUDGET past ``budget_us`` and NO_FINITE_SAMPLE when no sample had a finite cost. The state's world goes to
    ``planner.set_world`` first (inside the timed solve). The one solve step of the server and of harness's
    in-process link."""
    t0 = time.perf_counter_ns()
    planner.set_world(state.world, state.world_rev)  # the obstacles at this state's time (shared.world)
    result = planner.solve(state.q, state.dq, state.goal_pos, rotation_from_quat_wxyz(state.goal_quat),
                           state.goal_vel)
    solve_us = (time.perf_counter_ns() - t0) / 1e3
    if solve_us > budget_us:
        status |= ST_OVER_BUDGET
    if not result.finite:
        status |= ST_NO_FINITE_SAMPLE
    cmd = CommandMsg(seq=state.seq, ddq=result.ddq, t_recv_ns=t_recv_ns, t_send_ns=time.monotonic_ns(),
                     solve_us=solve_us, horizon_s=result.horizon_s, dt2_s=result.dt2_s, status=int(status),
                     run=state.run, solver_run=solver_run, ess=result.ess)
    return cmd, result, solve_us


def warm_start_reset(max_gap: int, new_run: bool, seq: int, last_seq: int, handed_over: bool = False) -> bool:
    """The solver's warm-start rule: a state resets the warm start when it starts a new robot run, when its seq
    jumped by more than ``max_gap`` (mppi.warm_start_max_gap) past the last one served in its run, or when the
    planner last served another session (``handed_over``). The server, the fleet server (per robot slot) and
    harness's in-process link all apply it."""
    return new_run or seq - last_seq > max_gap or handed_over


class _NoHandshakes:
    """unix://'s stand-in for the handshake monitor: no handshake to watch (the kernel checks each connection)."""

    hints: dict[str, str] = {}

    def read(self) -> dict[str, int]:
        return {}

    def stop(self, read_last: bool = False) -> None:
        pass


@dataclass
class Session:
    """One client's session: its current robot run and what was served of it."""

    identity: bytes  # the ROUTER identity to reply to
    run: int | None = None
    last_seq: int = -1
    last_heard_ns: int = 0  # when a valid state of this client was last received
    retired_runs: deque = field(default_factory=lambda: deque(maxlen=16))
    served: int = 0


class SolverServer:
    """Serves one planner on one endpoint until :meth:`stop` is called."""

    def __init__(self, cfg: Config, planner: Planner, context: zmq.Context | None = None,
                 dump: TextIO | None = None, dump_every: int = 1) -> None:
        self.cfg = cfg
        self.planner = planner
        self.context = context or zmq.Context.instance()
        self.curve_refused: dict[str, int] = {}  # failed handshakes by kind (CURVE refusals)
        if is_unix(cfg.server.endpoint):  # one host, Unix sockets (shared.unix_link): the kernel checks the peer
            self._handshakes, self.auth = _NoHandshakes(), None
            self.socket = UnixServerSocket(cfg.server.endpoint, "server.endpoint",
                                           cfg.server.max_message_bytes + WORLD_MAX_BYTES,  # a state's cap
                                           open_to_all=cfg.server.auth == "none")
            self.endpoint = self.socket.endpoint
            if cfg.server.auth == "none":
                warn_plain("solver link", "server.auth", self.endpoint)
            else:
                log.info("unix:// on %s: only this user's processes may connect (the socket file is 0600; each "
                         "connection's peer checked by its kernel credentials)", self.endpoint)
        else:
            self._bind_zmq(cfg)
        self.rejects = RejectCounter("solver")
        self.solve_us = LatencyStats()
        self._spin_ns = int(cfg.server.poll_spin_us * 1e3)
        self.read_us = LatencyStats()  # a turn's reading: from the poll's wake to the state picked (decode included)
        self.reply_us = LatencyStats()  # encode and send of the answer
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
        self.takeovers = 0  # the live session changed hands after its silence
        self.foreign_client_dropped = 0  # valid states of other clients while a live session was served
        self.flood_dropped = 0  # messages past a client's per-turn decode share, dropped unread
        self.flood_warnings = 0  # of them, those from a client sending faster than a robot's tick
        self._period_ns = cfg.robot.period_s * 1e9
        self._last_turn_ns = time.monotonic_ns()
        self._backlog_allowed = 0.0
        self.budget_exhausted = 0  # turns that stopped reading at server.read_budget
        self.catch_up_turns = 0  # turns that read past the budget to reach the live client's newest state
        self.clients_forgotten = 0
        self._sessions: dict[tuple[bytes, str], Session] = {}  # the session table, keyed by client
        self._live: tuple[bytes, str] | None = None  # the served session's key (one robot; fleet_server.py: many)
        self._served: Session | None = None  # the session the warm start belongs to
        self._takeover_ns = int(cfg.server.session_takeover_s * 1e9)
        self._max_bytes = cfg.server.max_message_bytes
        self._dof = cfg.model.dof
        self._read_budget = cfg.server.read_budget  # (the fleet server reads at least two per robot)
        self._poller = zmq.Poller()  # one for the socket's life (socket.poll builds one per call)
        self._poller.register(self.socket, zmq.POLLIN)
        self._dump = dump
        self._dump_every = dump_every
        self.dump_lines = 0  # --dump lines written
        self.dump_error: str | None = None  # why the dump stopped (a full disk, ...); serving goes on without it
        # mppi.slow_step_factor: the seq gaps between consecutive solved states of the live run (how many ticks the
        # robot holds each answer), the last HOLD_WINDOW of them
        self._holds = [1] * HOLD_WINDOW
        self._hold_n = 0
        self.fine_step_changes = 0
        self._running = True

    def _bind_zmq(self, cfg: Config) -> None:
        """The ROUTER socket on a ZeroMQ endpoint (tcp://, ipc://), CURVE unless server.auth = "none"."""
        self.socket = self.context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.ROUTER_MANDATORY, 1)  # an unroutable reply raises: counted, not silent
        self.socket.setsockopt(zmq.SNDHWM, 64)
        self.socket.setsockopt(zmq.RCVHWM, 1024)
        self.socket.setsockopt(zmq.MAXMSGSIZE, 64 * 1024)  # beyond this ZeroMQ drops the peer; below, we count
        # by kind, what to do about a refusal: the hints are set once CURVE is on (_setup_curve)
        self._handshakes = HandshakeMonitor(self.socket, self.curve_refused)
        try:
            self.auth = self._setup_curve(cfg)
            bind(self.socket, cfg.server.endpoint, "server.endpoint")
        except BaseException:
            self._close_monitor()
            self.socket.close(linger=0)
            raise
        self.endpoint = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self._report_curve()

    def stop(self) -> None:
        self._running = False

    def close(self) -> None:
        self._close_monitor()
        self.socket.close(linger=0)
        if self.auth is not None:
            self.auth.stop()

    def _close_monitor(self) -> None:
        self._handshakes.stop(read_last=True)

    def _setup_curve(self, cfg: Config):
        """Make the socket a CURVE server that accepts only the listed robot keys (shared.keystore: the key store by
        default, or the server.curve_* files); None, with a warning, for server.auth = "none"."""
        curve = solver_curve(cfg.server)
        if curve is None:
            warn_plain("solver link", "server.auth", cfg.server.endpoint)
            return None
        auth = ZapHandler(self.context, curve.authorized, domain="*", log=logging.getLogger("simppi.zap"))
        self.socket.curve_secretkey = curve.keys.secret
        self.socket.curve_publickey = curve.keys.public
        self.socket.curve_server = True
        return auth

    def _report_curve(self) -> None:
        """Log what CURVE accepts (after the bind: a start that fails says one thing only)."""
        if self.auth is None:
            return
        listed = sorted(f for f in os.listdir(self.auth.location) if f.endswith(".key"))
        self._handshakes.hints = refusal_hints(self.auth.location, "robot", "server.auth, robot.auth")
        if listed:
            log.info("CURVE on: %d authorised robot key(s) in %s", len(listed), self.auth.location)
        else:  # only from the store, and normal on a first run: a robot of this host lists its key when it starts;
            # a robot of another host whose key nobody listed is refused, and that refusal warns with the command
            log.info("CURVE on: no robot key listed in %s yet (a robot on this host lists its own when it first "
                     "starts; a robot refused for want of one is warned of, with the command that lists it)",
                     self.auth.location)

    def _client_key(self, identity: bytes, payload: zmq.Frame | bytes) -> tuple[bytes, str]:
        """The client a message came from: its ROUTER identity, plus its CURVE public key when CURVE is on (read
        from the payload's frame: with CURVE, messages are received as frames)."""
        if self.auth is None:
            return identity, ""
        try:
            user = payload.get("User-Id") or ""
        except zmq.ZMQError:  # no ZAP user id on this message
            user = ""
        return identity, user

    def _ready(self) -> bool:
        """A message is queued now (the socket's one Poller at timeout 0: cheaper than ZMQ_EVENTS, a recv raising
        zmq.Again or socket.poll, which builds a Poller per call)."""
        return bool(self._poller.poll(0))

    def _read_batch(self) -> dict[tuple[bytes, str], tuple[StateMsg, int]]:
        """Read at most ``server.read_budget`` messages; return each client's newest valid, in-order state.

        The first ``server.client_decodes`` messages of a client in this turn are decoded (each counted if bad);
        past that share only its newest message is kept, decoded at the end of the turn, and the ones it replaced
        are dropped unread (``flood_dropped``): a client's work per turn is bounded whatever it sends."""
        sc = self.cfg.server
        since_ns = time.monotonic_ns() - self._last_turn_ns  # a robot's backlog: about one state a tick of this
        self._last_turn_ns += since_ns
        self._backlog_allowed = 2 * (since_ns / self._period_ns + 2)
        batch: dict[tuple[bytes, str], tuple[StateMsg, int]] = {}
        decodes: dict[bytes, int] = {}
        beyond: dict[bytes, tuple[list, int]] = {}  # per client: its newest message past its share
        live = self._live_identities()
        reads, since_live = 0, 2
        frames_wanted = self.auth is not None  # CURVE: the payload's frame carries the client's key
        while reads < self._read_budget or (since_live < 2 and reads < CATCH_UP_READS):
            if reads and not self._ready():  # (the poll that woke this turn said the first one is there)
                break
            try:
                frames = self.socket.recv_multipart(zmq.NOBLOCK, copy=not frames_wanted)
            except zmq.Again:
                break
            reads += 1
            t_recv = time.monotonic_ns()
            ident = frames[0] = frames[0].bytes if frames_wanted else frames[0]
            since_live = 0 if ident in live else since_live + 1
            n = decodes[ident] = decodes.get(ident, 0) + 1
            if n > sc.client_decodes:
                if ident in beyond:
                    self._flooded(n, t_recv)
                beyond[ident] = (frames, t_recv)
                continue
            self._take(frames, t_recv, batch)
        else:
            self.budget_exhausted += 1
        if reads > self._read_budget:
            self.catch_up_turns += 1
        for frames, t_recv in beyond.values():
            self._take(frames, t_recv, batch)
        return batch

    def _live_identities(self) -> tuple:
        """The ROUTER identities of the served sessions, whose backlog a turn reads past the budget."""
        return (self._live[0],) if self._live is not None else ()

    def _flooded(self, read: int, now_ns: int) -> None:
        """A message dropped unread past its client's share. Warned of only when the client sent more this turn than
        twice what a robot's one state a tick (robot.period_s) gives since the last turn, plus two: a robot's
        normal backlog behind a solver slower than its tick is no flood (counted in ``flood_dropped`` all the same,
        warned of in ``flood_warnings``)."""
        self.flood_dropped += 1
        if read <= self._backlog_allowed:
            return
        self.flood_warnings += 1
        if self.flood_warnings <= 5 or self.flood_warnings % 10000 == 0:
            log.warning("a client sends faster than a robot's tick and than it is served: %d messages dropped unread "
                        "(server.client_decodes = %d per turn)", self.flood_dropped, self.cfg.server.client_decodes)

    def _take(self, frames: list, t_recv: int, batch: dict) -> None:
        """Validate one received message; a valid in-order state becomes its client's newest in ``batch``."""
        if len(frames) != 2:
            self.rejects.add(Reject.NOT_MSGPACK, f"{len(frames) - 1} payload frames, expected 1")
            return
        payload = frames[1]
        decoded = decode(payload if type(payload) is bytes else payload.bytes, "state", self._max_bytes, self._dof)
        if decoded.message is None:
            self.rejects.add(decoded.reason, decoded.detail)
            return
        key = self._client_key(frames[0], payload)
        state = decoded.message
        newest = batch.get(key)
        if not self._in_order(key, state, newest[0] if newest is not None else None):
            return
        if newest is not None:
            self.stale_dropped += 1
        batch[key] = (state, t_recv)

    def _in_order(self, key, state: StateMsg, newest: StateMsg | None) -> bool:
        """False (and counted) for a state of a retired run of this client, or one not newer than its run's last."""
        sess = self._sessions.get(key)
        if sess is not None and state.run in sess.retired_runs:
            self.old_run_dropped += 1
            return False
        last = newest.seq if newest is not None and newest.run == state.run else (
            sess.last_seq if sess is not None and state.run == sess.run else -1)
        if state.seq == last:
            self.duplicate_dropped += 1
            return False
        if state.seq < last:
            self.out_of_order_dropped += 1
            return False
        return True

    def _session(self, key: tuple[bytes, str], now: int) -> Session:
        """The client's session, created on its first valid state (the table is bounded: MAX_CLIENTS)."""
        sess = self._sessions.get(key)
        if sess is None:
            if len(self._sessions) >= MAX_CLIENTS:
                oldest = min((k for k in self._sessions if k != self._live),
                             key=lambda k: self._sessions[k].last_heard_ns)
                del self._sessions[oldest]
                self.clients_forgotten += 1
            sess = self._sessions[key] = Session(identity=key[0])
        sess.last_heard_ns = now
        return sess

    def _pick(self, batch: dict) -> tuple[Session, StateMsg, int] | None:
        """The state to solve this turn: the live session's, or a new client's once the live one fell silent."""
        now = time.monotonic_ns()
        for key, (_, t_recv) in batch.items():  # every client heard this turn counts as heard, before deciding
            self._session(key, t_recv)
        live = self._sessions.get(self._live) if self._live is not None else None
        chosen = None
        if self._live in batch:
            chosen = self._live
        elif live is None or now - live.last_heard_ns > self._takeover_ns:
            if batch:  # the newest heard client takes over
                chosen = max(batch, key=lambda k: batch[k][1])
                if live is not None:
                    self.takeovers += 1
                    log.warning("session takeover: the live client was silent for %.3f s "
                                "(server.session_takeover_s = %s)", (now - live.last_heard_ns) / 1e9,
                                self.cfg.server.session_takeover_s)
                self._live = chosen
        for key in batch:
            if key != chosen:
                self.foreign_client_dropped += 1
                if self.foreign_client_dropped <= 5 or self.foreign_client_dropped % 1000 == 0:
                    log.warning("a state from another client than the live robot's dropped (#%d)",
                                self.foreign_client_dropped)
        if chosen is None:
            return None
        state, t_recv = batch[chosen]
        return self._sessions[chosen], state, t_recv

    def _warm_start(self, sess: Session, state: StateMsg) -> int:
        """Start a run in the client's session on a new run id, reset the warm start on it or after a gap."""
        new_run = state.run != sess.run
        if new_run:
            if sess.run is not None:
                sess.retired_runs.append(sess.run)
            self.sessions += 1
            log.info("serving robot run %x (session %d)", state.run, self.sessions)
        reset = warm_start_reset(self.cfg.mppi.warm_start_max_gap, new_run, state.seq, sess.last_seq,
                                 self._served is not sess)
        sess.run, sess.last_seq = state.run, state.seq
        sess.served += 1
        self._served = sess
        if reset:
            self.planner.reset()
            self.warm_start_resets += 1
            return ST_WARM_START_RESET
        return ST_OK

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

    def _wait(self, timeout_ms: int) -> bool:
        """A turn's wait, up to ``timeout_ms`` (less when a delayed reply falls due first): the delayed replies
        now due sent, the handshake refusals read, a busy-poll of server.poll_spin_us, then the poll. True when a
        message is there to read. The single server's turn and the fleet server's begin with it."""
        next_due = self._flush_delayed()
        if next_due >= 0:
            timeout_ms = min(timeout_ms, next_due)
        self._handshakes.read()
        if self._spin_ns and not self._ready():  # server.poll_spin_us: busy-poll first
            end = time.perf_counter_ns() + self._spin_ns
            while time.perf_counter_ns() < end and not self._ready():
                pass
        if not self._poller.poll(timeout_ms):
            self._flush_delayed()
            return False
        return True

    def serve_once(self, timeout_ms: int = 100) -> bool:
        """Wait up to ``timeout_ms`` for states; solve and answer the newest. True if one was solved."""
        if not self._wait(timeout_ms):
            return False
        t_wake = time.perf_counter_ns()
        got = self._pick(self._read_batch())
        if got is None:
            return False
        sess, state, t_recv = got
        read_ns = time.perf_counter_ns() - t_wake
        prev_seq = sess.last_seq if state.run == sess.run else -1
        status = self._warm_start(sess, state)
        cmd, result, solve_us = answer(self.planner, state, t_recv, status, self.cfg.server.budget_us,
                                       self.solver_run)
        self.solves += 1
        t_reply = time.perf_counter_ns()
        self._reply(sess.identity, encode_command(cmd), state.seq)
        reply_ns = time.perf_counter_ns() - t_reply
        # what the reply does not need comes after it: statistics, the dump
        self.read_us.record_us(read_ns / 1e3)
        self.reply_us.record_us(reply_ns / 1e3)
        self.solve_us.record_us(solve_us)
        self.ess.record(result.ess)
        self.over_budget += bool(cmd.status & ST_OVER_BUDGET)
        if self._dump is not None and self.solves % self._dump_every == 0:
            self._write_dump(cmd, result)
        if prev_seq >= 0 and not status & ST_WARM_START_RESET:
            self._holds[self._hold_n % HOLD_WINDOW] = state.seq - prev_seq
            self._hold_n += 1
            if not self._hold_n % HOLD_WINDOW:
                self._adapt_fine_step()
        return True

    def _adapt_fine_step(self) -> None:
        """mppi.slow_step_factor: plan with fine steps that much longer while the robot holds each answer for
        slow_hold_ticks or more (the median seq gap of the last HOLD_WINDOW solves), with mppi.dt1_s again at half
        of it."""
        m = self.cfg.mppi
        if m.slow_step_factor == 1.0:
            return
        hold = sorted(self._holds)[HOLD_WINDOW // 2]
        slow = self.planner.fine_step_s != m.dt1_s
        if not slow and hold >= m.slow_hold_ticks:
            step = m.dt1_s * m.slow_step_factor
        elif slow and hold <= m.slow_hold_ticks // 2:
            step = m.dt1_s
        else:
            return
        self.planner.set_fine_step(step)
        self.fine_step_changes += 1
        log.info("each answer is held ~%d ticks by the robot: planning with fine steps of %g ms (mppi.%s)", hold,
                 step * 1e3, "slow_step_factor" if step != m.dt1_s else "dt1_s")

    def _write_dump(self, cmd: CommandMsg, result, robot: int | None = None) -> None:
        """One JSON line per dumped solve: timing, horizon and the per-term cost split (diagnostics only); with
        ``robot``, the fleet server's robot slot first."""
        line = {} if robot is None else {"robot": robot}
        line |= {"seq": cmd.seq, "solve_us": round(cmd.solve_us, 1), "status": cmd.status, "e_cur": result.e_cur,
                 "dt2_s": result.dt2_s, "horizon_s": result.horizon_s, "min_cost": result.min_cost,
                 "ess": result.ess, "temperature": result.temperature,
                 "ddq": [round(v, 6) for v in result.ddq.tolist()], **self.planner.term_breakdown()}
        try:
            self._dump.write(json.dumps(line) + "\n")
        except (OSError, ValueError) as exc:  # a full disk, a closed file: the dump stops, the robot is still served
            self.dump_error = f"{type(exc).__name__}: {exc}"
            self._dump = None
            log.error("the --dump stopped after %d lines (%s); serving goes on without it", self.dump_lines,
                      self.dump_error)
            return
        self.dump_lines += 1

    def serve(self) -> None:
        """Serve until :meth:`stop`. Python's garbage collector is frozen and off meanwhile (what exists is never
        scanned again; young objects are collected every 1024 turns), so no full collection of the solver's heap
        stalls a turn (one turn's read took 31-36 ms once per 30 s run on the H200 host with it on); it is restored
        when serving ends."""
        gc_was_on = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        turns = 0
        try:
            while self._running:
                self.serve_once()
                turns += 1
                if not turns & 1023:
                    gc.collect(0)
        finally:
            if gc_was_on:
                gc.enable()
            gc.unfreeze()

    def summary(self) -> dict:
        return {
            "device": self.planner.device,
            "precision": self.planner.precision,
            "endpoint": self.endpoint,
            "samples": self.planner.samples,
            "steps": self.planner.steps,
            "solves": self.solves,
            "solve_us": self.solve_us.summary(),
            "read_us": self.read_us.summary(),
            "reply_us": self.reply_us.summary(),
            "ess": self.ess.summary(),
            "over_budget": self.over_budget,
            "budget_us": self.cfg.server.budget_us,
            "stale_dropped": self.stale_dropped,
            "rejected": self.rejects.total,
            "rejected_by_reason": self.rejects.summary()["by_reason"],
            "send_failed": self.send_failed,
            "dump_lines": self.dump_lines,
            "dump_error": self.dump_error,
            "warm_start_resets": self.warm_start_resets,
            "fine_step_s": float(self.planner.fine_step_s),
            "fine_step_changes": self.fine_step_changes,
            "answer_held_ticks": sorted(self._holds)[HOLD_WINDOW // 2] if self._hold_n >= HOLD_WINDOW else None,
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
            "curve_refused": sum(self.curve_refused.values()),
            "curve_refused_by_kind": dict(self.curve_refused),
            "foreign_uid_refused": getattr(self.socket, "foreign_uid_refused", 0),  # unix:// only
            "clients": len(self._sessions),
            "takeovers": self.takeovers,
            "foreign_client_dropped": self.foreign_client_dropped,
            "flood_dropped": self.flood_dropped,
            "flood_warnings": self.flood_warnings,
            "budget_exhausted": self.budget_exhausted,
            "catch_up_turns": self.catch_up_turns,
            "clients_forgotten": self.clients_forgotten,
            "session_takeover_s": self.cfg.server.session_takeover_s,
            "world": {"updates": self.planner.world_updates, "count": self.planner.world.count,
                      "rev": self.planner.world.rev},
        }
