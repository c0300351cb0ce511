"""The robot's live endpoint (shared.goal_protocol): goals and world changes, polled once per tick, before the state
goes out.

Polling costs one ``zmq.EVENTS`` query per tick when nothing arrived. A request is handled in the tick that reads
it, so a new goal is in the state of that very tick (at most one tick after it arrived: within 2 ticks). At most
``robot.goal_requests_per_tick`` requests are served per tick; the others wait in ZeroMQ's queue (bounded by its
high-water mark) for the next ticks, so a flood of goals costs every tick a bounded amount of work. A goal costs
O(1) (shared.goals.GoalSchedule keeps the last few live goals in a ring). World requests (add, move, remove an
obstacle by id, clear, query) change the robot's :class:`shared.world.World` in the same tick, so that tick's state
carries them; they share the per-tick bound with goals, and the world itself is bounded (W_MAX obstacles). An
obstacle added or moved (a new position or orientation) into the arm's link spheres at the tick's configuration, or
closer to them than ``safety.obstacle_margin_m``, is refused with the reason ``inside_arm`` (shared.arm_clearance;
given ``clearance`` and the arm's configuration, ``arm_q``, which RobotLoop sets); the test runs only when such a
request arrives (0.1 to 0.15 ms on the dev machine; docs/world.md, "Contact").

By default (``robot.goal_auth = "curve"``) the endpoint is a ZeroMQ CURVE server with its own list of allowed
clients (a ZAP handler on its own context): the key store's goal_clients/ (shared.keystore), or
``robot.goal_curve_authorized_keys`` with ``robot.goal_curve_secret_key``: an unlisted or plain client never
gets a connection, and each refused handshake is counted (a monitor socket). A request above the size cap (1 KiB)
is answered with the reason ``oversized`` without being copied (up to MAX_WIRE_BYTES a frame; past that ZeroMQ closes
the connection, and ``simppi-goal`` never sends one that large); the size counts every frame of the request, so
routing frames beyond ENVELOPE_FRAMES of ENVELOPE_BYTES are refused the same way, and echoed by no reply.
"""

from __future__ import annotations

import logging
import os

import numpy as np
import zmq

from shared.endpoints import bind
from shared.goal_protocol import GOAL_TYPES, MAX_GOAL_BYTES, REQUEST_TYPES, GoalReject, encode_reply, parse_request
from shared.geometry import quat_wxyz_from_rotation
from shared.goals import Goal, GoalSchedule
from shared.handshake import HandshakeMonitor, ZapHandler, refusal_hints
from shared.keystore import ServerCurve, goal_endpoint_curve, warn_plain
from shared.arm_clearance import ArmClearance
from shared.world import World, WorldReject
from robot_side.safety import unreachable_reason

log = logging.getLogger("simppi.goals")
MAX_WIRE_BYTES = 16 << 20  # ZeroMQ's own cap, per frame: a larger frame closes the connection unanswered
# ZeroMQ's cap is per frame, so a request's size is counted over all its frames: the body (MAX_GOAL_BYTES) and at
# most ENVELOPE_FRAMES routing frames before it (a REQ's empty delimiter, a proxy's routing ids) of at most
# ENVELOPE_BYTES each (a ZeroMQ routing id's own limit). Anything else is refused as "oversized" and the reply
# echoes none of it.
ENVELOPE_FRAMES = 4
ENVELOPE_BYTES = 255
ZAP_DOMAIN = "simppi-goals"
MONITOR_EVERY = 64  # ticks between reads of the handshake monitor


class GoalServer:
    """ROUTER socket bound to ``endpoint``; applies accepted goals to ``schedule`` (see RobotLoop)."""

    def __init__(self, endpoint: str, schedule: GoalSchedule, context: zmq.Context | None = None,
                 curve: ServerCurve | None = None, requests_per_tick: int = 2,
                 reach: tuple[np.ndarray, float] | None = None, world: World | None = None,
                 core: np.ndarray | None = None, clearance: ArmClearance | None = None) -> None:
        """``curve``: this endpoint's pair and the folder of the allowed clients' public keys
        (shared.keystore.ServerCurve), or None for plain ZeroMQ.
        ``reach``: (shoulder position [m], reach bound [m]) of robot_side.safety.reach_bound: a goal farther from the
        shoulder is accepted (the arm stretches towards it) but flagged in its reply and counted.
        ``world``: the robot's world that world requests change (RobotLoop gives it its own when None). ``core``:
        robot_side.safety.base_core of the arm: a goal below the plane it stands on or inside its first link is
        flagged too (None: the reach bound alone). ``clearance``: shared.arm_clearance.ArmClearance of the arm: an
        obstacle placed inside the arm is refused (None: not tested)."""
        self.world = world
        self.clearance = clearance
        # () -> the arm's joint angles of the tick being polled; RobotLoop sets it (None: placing is not tested)
        self.arm_q = None
        self.reach = reach
        self.core = core
        self.beyond_reach = 0  # live goals accepted beyond the arm's reach bound
        self.curve_refused: dict[str, int] = {}  # (first: close() reads the monitor into it on a failed start)
        self._own_ctx = context is None and curve is not None  # a ZAP handler of its own: its own context
        self._ctx = zmq.Context() if self._own_ctx else (context or zmq.Context.instance())
        self.auth = None
        self.sock = self._ctx.socket(zmq.ROUTER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.MAXMSGSIZE, MAX_WIRE_BYTES)
        self.sock.setsockopt(zmq.RCVHWM, 64)
        self.sock.setsockopt(zmq.SNDHWM, 64)
        # by kind, what to do about a refusal: the hints are set once CURVE is on
        self._handshakes = HandshakeMonitor(self.sock, self.curve_refused)
        try:
            if curve is not None:
                self._setup_curve(curve)
            bind(self.sock, endpoint, "robot.goal_endpoint")  # ConfigError for a port or ipc path in use
        except BaseException:
            self.close()
            raise
        self.curve = curve is not None
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        # (after the bind: a start that fails says one thing) an empty list only comes from the store: a goal client
        # of this host lists its key on its first use
        if curve is not None:
            self._handshakes.hints = refusal_hints(curve.authorized, "goal_client",
                                                   "robot.goal_auth, simppi-goal --auth")
            if not any(f.endswith(".key") for f in os.listdir(curve.authorized)):  # normal on a first run
                log.info("live goals: no goal client key listed in %s yet (simppi-goal or simppi-world on this host "
                         "lists its own on first use; a client refused for want of one is warned of, with the "
                         "command that lists it)", curve.authorized)
        self.schedule = schedule
        self.requests_per_tick = int(requests_per_tick)
        self.on_change = lambda index: None  # called with the goal id whose pose changed (RobotLoop sets it)
        self.rejected: dict[str, int] = {}
        self.accepted = {kind: 0 for kind in REQUEST_TYPES}
        self.deferred_ticks = 0  # ticks that left requests waiting (the per-tick bound acted)
        self.live_index: int | None = None  # the goal that "track" points move
        self._quat = np.zeros(4)
        self._rot9 = np.zeros(9)
        self._polls = 0

    @classmethod
    def from_config(cls, rc, schedule: GoalSchedule, context: zmq.Context | None = None,
                    reach: tuple[np.ndarray, float] | None = None, world: World | None = None,
                    core: np.ndarray | None = None, clearance: ArmClearance | None = None) -> "GoalServer":
        """From the ``[robot]`` settings: goal_endpoint, goal_auth (CURVE by default: the key store's robot pair and
        goal_clients/ list, or the goal_curve_* files; shared.keystore), goal_requests_per_tick."""
        curve = goal_endpoint_curve(rc)
        server = cls(rc.goal_endpoint, schedule, context=context, curve=curve,
                     requests_per_tick=rc.goal_requests_per_tick, reach=reach, world=world, core=core,
                     clearance=clearance)
        if curve is None:
            warn_plain("live-goal endpoint", "robot.goal_auth", server.endpoint)
        return server

    def _setup_curve(self, curve: ServerCurve) -> None:
        self.auth = ZapHandler(self._ctx, curve.authorized, domain=ZAP_DOMAIN,
                               log=logging.getLogger("simppi.goals.zap"))
        self.sock.zap_domain = ZAP_DOMAIN.encode()
        self.sock.curve_secretkey = curve.keys.secret
        self.sock.curve_publickey = curve.keys.public
        self.sock.curve_server = True

    def poll(self, tick: int, t_s: float, current: int, pose) -> int:
        """Handle up to ``requests_per_tick`` waiting requests; returns the goal id in force for this tick.
        ``pose()`` -> (rot, pos) of the controlled frame (called at most once, when a reply needs it)."""
        self._polls += 1
        if self._polls % MONITOR_EVERY == 0:
            self._handshakes.read()
        cached = []

        def pose_once():
            if not cached:
                rot, pos = pose()
                self._rot9[:] = rot.reshape(9)
                quat_wxyz_from_rotation(self._rot9, self._quat)
                cached.append(pos)
            return cached[0]

        for _ in range(self.requests_per_tick):
            if not self.sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
                return current
            try:
                frames = self.sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return current
            current = self._handle(frames, tick, t_s, current, pose_once)
        if self.sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            self.deferred_ticks += 1
        return current

    def _handle(self, frames: list, tick: int, t_s: float, current: int, pose_once) -> int:
        ident, body = frames[0], frames[-1]
        routing = frames[1:-1]
        echo = len(routing) <= ENVELOPE_FRAMES and all(len(f) <= ENVELOPE_BYTES for f in routing)
        ok, reason, detail, world = True, None, None, None
        try:
            if len(frames) < 2:
                raise GoalReject("malformed", "no body")
            if not echo:  # every frame counts, not only the body (answered without copying any of them)
                raise GoalReject("oversized", f"{len(frames) - 1} frames of {sum(len(f) for f in frames[1:])} bytes: "
                                 f"at most {ENVELOPE_FRAMES} routing frames of <= {ENVELOPE_BYTES} bytes, then a body "
                                 f"of <= {MAX_GOAL_BYTES}")
            if len(body) > MAX_GOAL_BYTES:  # answered without copying it
                raise GoalReject("oversized", f"{len(body)} bytes > {MAX_GOAL_BYTES}")
            req = parse_request(body.bytes)
            if req.kind in GOAL_TYPES:
                current, reason = self._goal(req, t_s, current)
            else:
                world = self._world_change(req, t_s)
            self.accepted[req.kind] += 1
        except GoalReject as exc:
            ok, reason, detail = False, exc.reason, exc.detail
            n = self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
            if n <= 5 or n % 1000 == 0:
                log.warning("live request rejected (#%d of its kind): %s", n, exc)
        pos = pose_once()
        reply = encode_reply(ok, reason, tick, t_s, current, self.schedule.positions[current],
                             self.schedule.quaternions[current], pos, self._quat, detail=detail, world=world)
        envelope = [f.bytes for f in routing] if routing and echo else []
        try:
            self.sock.send_multipart([ident.bytes, *envelope, reply], zmq.NOBLOCK)
        except zmq.ZMQError:
            self.rejected["reply_failed"] = self.rejected.get("reply_failed", 0) + 1
        return current

    def _goal(self, req, t_s: float, current: int) -> tuple[int, str | None]:
        """A goal, track or query request: (the goal id in force, the reply's note or None)."""
        if req.kind == "query":
            return current, None
        reason = None
        goal = Goal(t_s, req.position, req.quaternion)
        why = unreachable_reason(goal.position, self.reach, self.core) if self.reach is not None else None
        if why is not None:
            reason = f"beyond_reach: accepted, but {why}"
            self.beyond_reach += 1
            if self.beyond_reach <= 5 or self.beyond_reach % 1000 == 0:
                log.warning("live goal at %s is beyond the arm's reach (#%d)", list(goal.position),
                            self.beyond_reach)
        if req.kind == "track" and self.live_index is not None and self.live_index == current:
            self.schedule.move(current, goal)
        else:
            current = self.schedule.add_live(goal)
            self.live_index = current
        self.on_change(current)
        return current, reason

    def _world_change(self, req, t_s: float) -> dict:
        """A world request applied to the world at this tick's time ``t_s`` (whole, or GoalReject and nothing
        changed); returns the reply's ``world`` part."""
        w = self.world
        if w is None:
            raise GoalReject("no_world", "this robot keeps no world")
        check = self._clear_of_arm if self.clearance is not None and self.arm_q is not None else None
        try:
            changed = None
            if req.kind == "obstacle_add":
                w.add(req.obstacle, t_s, check=check)
                changed = w.obstacle_at(w.index(req.obstacle.id))
            elif req.kind == "obstacle_move":
                changed = w.move(req.obstacle_id, t_s, req.position, req.quaternion, req.velocity, check=check)
            elif req.kind == "obstacle_remove":
                w.remove(req.obstacle_id)
            elif req.kind == "world_clear":
                w.clear()
        except WorldReject as exc:
            raise GoalReject(exc.reason, str(exc)) from None
        out: dict = {"rev": w.rev, "count": w.count}
        if changed is not None:
            out["obstacle"] = changed.as_dict()
        if req.kind == "world_query":
            w.advance(t_s)  # the poses of this tick (the loop advances it again, to the same time)
            out["obstacles"] = [ob.as_dict() for ob in w.obstacles()]
        return out

    def _clear_of_arm(self, ob) -> None:
        """WorldReject ``inside_arm`` for an obstacle placed into the arm at this tick's configuration."""
        self.clearance.check(ob, self.arm_q(), at="the arm's configuration of this tick")

    def summary(self) -> dict:
        self._handshakes.read()
        s = self.schedule
        last = [{"id": i, "t_s": g.t_s, "position": list(g.position), "quaternion": list(g.quaternion)}
                for i, g in s.kept().items() if i >= s.n_fixed]
        return {"endpoint": self.endpoint, "curve": self.curve, "accepted": dict(self.accepted),
                "rejected": sum(self.rejected.values()), "rejected_by_reason": dict(self.rejected),
                "requests_per_tick": self.requests_per_tick, "deferred_ticks": self.deferred_ticks,
                "live_goals_total": s.live_count, "last_goals": last, "beyond_reach": self.beyond_reach,
                "curve_refused": sum(self.curve_refused.values()), "curve_refused_by_kind": dict(self.curve_refused),
                "world": self.world.summary() if self.world is not None else None}

    def close(self) -> None:
        self._handshakes.stop(read_last=True)
        self.sock.close(0)
        if self.auth is not None:
            self.auth.stop()
            self.auth = None
        if self._own_ctx:
            self._ctx.term()
            self._own_ctx = False
