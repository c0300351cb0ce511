"""The live link: how any client changes the robot's goal, and the world's obstacles, while the arm moves (msgpack
over ZeroMQ).

The robot binds ``robot.goal_endpoint`` (a ROUTER socket; off when empty); a client connects a REQ (or DEALER)
socket and sends one request, the robot answers each with a reply:

request  {"v": 1, "type": "goal",  "position": [x, y, z], "quaternion": [w, x, y, z]}   a new goal (new goal id)
         {"v": 1, "type": "track", "position": [...], "quaternion": [...]}              a streamed reference point:
                                                                                        moves the live goal in place
         {"v": 1, "type": "query"}                                                      just the reply
         {"v": 1, "type": "obstacle_add", "obstacle": {"id": int, "kind": "sphere" | "box" | "capsule",
                   "position": [...], "quaternion": [...]?, "velocity": [...]?, size fields}}
                                                  a new obstacle (shared.world.obstacle: sphere "radius", box
                                                  "half_extents", capsule "radius" and "half_length")
         {"v": 1, "type": "obstacle_move", "id": int, "position"?: [...], "quaternion"?: [...],
                   "velocity"?: [...]}            a new pose and/or velocity from this tick on (at least one)
         {"v": 1, "type": "obstacle_remove", "id": int}
         {"v": 1, "type": "world_clear"}                                                remove every obstacle
         {"v": 1, "type": "world_query"}                                                the obstacles in the reply
reply    {"v": 1, "ok": bool, "reason": str | None, "detail": str | None, "tick": int, "t_s": float,
          "goal_id": int, "goal": {"position": [...], "quaternion": [...]},
          "pose": {"position": [...], "quaternion": [...]},
          "world": {"rev": int, "count": int, "obstacle": {...}?, "obstacles": [{...}]?}   (world requests only)}

A goal or a world change takes effect in the tick that reads it: ``tick`` is the tick whose state (sent to the
solver) first carries it. A bad request (not msgpack, oversized, unknown type, wrong shapes, non-finite values, a
quaternion whose norm is not within 1e-3 of 1, a goal farther than 2 m from the base; for the world: an unknown
kind, a size outside (0, 2] m, a position outside +-5 m, a speed above 2 m/s, an unknown or duplicate id, more than
W_MAX = 64 obstacles) is answered ok = false with the reason and a detail naming the field and what is valid,
counted, and changes nothing: the arm keeps the goal it had, the world stays as it was.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import msgpack

from shared.errors import SimppiError
from shared.world import Obstacle, WorldReject, check_id, check_position, check_quaternion, check_velocity, obstacle

GOAL_PROTOCOL_VERSION = 1
MAX_GOAL_BYTES = 1024
MAX_REACH_M = 2.0  # farther than any FR3 pose: a sign of a unit or frame mistake
QUAT_TOLERANCE = 1e-3
GOAL_TYPES = ("goal", "track", "query")
WORLD_TYPES = ("obstacle_add", "obstacle_move", "obstacle_remove", "world_clear", "world_query")
REQUEST_TYPES = GOAL_TYPES + WORLD_TYPES
_WORLD_KEYS = {"obstacle_add": {"obstacle"}, "obstacle_move": {"id", "position", "quaternion", "velocity"},
               "obstacle_remove": {"id"}, "world_clear": set(), "world_query": set()}


class GoalReject(ValueError):
    """A request that was refused; ``reason`` is the counted category."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _vector(msg: dict, key: str, n: int) -> tuple[float, ...]:
    v = msg.get(key)
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise GoalReject("bad_shape", f"{key} must be a list of {n} numbers")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise GoalReject("bad_type", f"{key} must hold numbers")
        if not math.isfinite(x):
            raise GoalReject("non_finite", f"{key} holds a non-finite value")
        out.append(float(x))
    return tuple(out)


class Request(NamedTuple):
    """One validated request: its type and what that type carries (None where it carries nothing)."""

    kind: str
    position: tuple[float, ...] | None = None  # goal / track; obstacle_move
    quaternion: tuple[float, ...] | None = None  # goal / track (unit); obstacle_move
    obstacle: Obstacle | None = None  # obstacle_add
    obstacle_id: int | None = None  # obstacle_move, obstacle_remove
    velocity: tuple[float, ...] | None = None  # obstacle_move


def parse_request(data: bytes) -> Request:
    """A request of any type, validated, or GoalReject (reason and detail). Never raises anything else."""
    if len(data) > MAX_GOAL_BYTES:
        raise GoalReject("oversized", f"{len(data)} bytes > {MAX_GOAL_BYTES}")
    try:
        msg: Any = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types on garbage
        raise GoalReject("malformed", f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(msg, dict):
        raise GoalReject("malformed", "not a map")
    if msg.get("v") != GOAL_PROTOCOL_VERSION:
        raise GoalReject("bad_version", f"v must be {GOAL_PROTOCOL_VERSION}")
    kind = msg.get("type")
    if kind not in REQUEST_TYPES:
        raise GoalReject("bad_type", f"type must be one of {REQUEST_TYPES}")
    if kind in WORLD_TYPES:
        return _world_request(kind, msg)
    if kind == "query":
        return Request(kind)
    position = _vector(msg, "position", 3)
    quat = _vector(msg, "quaternion", 4)
    if math.sqrt(sum(p * p for p in position)) > MAX_REACH_M:
        raise GoalReject("out_of_reach", f"position farther than {MAX_REACH_M} m from the base")
    norm = math.sqrt(sum(q * q for q in quat))
    if abs(norm - 1.0) > QUAT_TOLERANCE:
        raise GoalReject("not_unit", f"quaternion norm {norm:.6g} is not within {QUAT_TOLERANCE} of 1")
    return Request(kind, position, tuple(q / norm for q in quat))


def _world_request(kind: str, msg: dict) -> Request:
    unknown = [str(k)[:20] for k in msg if k not in ("v", "type") and k not in _WORLD_KEYS[kind]]
    if unknown:
        raise GoalReject("unknown_field", f"{unknown[0]}: a {kind} request takes {sorted(_WORLD_KEYS[kind])}")
    try:
        if kind == "obstacle_add":
            if "obstacle" not in msg:
                raise WorldReject("missing_field", "obstacle", "a map of the obstacle's fields")
            return Request(kind, obstacle=obstacle(msg["obstacle"], "obstacle."))
        if kind in ("world_clear", "world_query"):
            return Request(kind)
        if "id" not in msg:
            raise WorldReject("missing_field", "id", "the id of an obstacle in the world")
        oid = check_id(msg["id"])
        if kind == "obstacle_remove":
            return Request(kind, obstacle_id=oid)
        get = msg.get
        if get("position") is None and get("quaternion") is None and get("velocity") is None:
            raise WorldReject("missing_field", "position", "at least one of position, quaternion, velocity")
        return Request(kind, obstacle_id=oid,
                       position=check_position(get("position")) if get("position") is not None else None,
                       quaternion=check_quaternion(get("quaternion")) if get("quaternion") is not None else None,
                       velocity=check_velocity(get("velocity")) if get("velocity") is not None else None)
    except WorldReject as exc:
        raise GoalReject(exc.reason, str(exc)) from None


def encode_request(kind: str, position=None, quaternion=None, **fields) -> bytes:
    """A request of type ``kind``; goal types take position and quaternion, world types their fields by name
    (``obstacle={...}``, ``id=3``, ``velocity=[...]``)."""
    msg: dict[str, Any] = {"v": GOAL_PROTOCOL_VERSION, "type": kind}
    if position is not None:
        msg["position"] = [float(v) for v in position]
    if quaternion is not None:
        msg["quaternion"] = [float(v) for v in quaternion]
    msg.update(fields)
    return msgpack.packb(msg, use_bin_type=True)


def encode_reply(ok: bool, reason: str | None, tick: int, t_s: float, goal_id: int, goal_pos, goal_quat, pos,
                 quat, detail: str | None = None, world: dict | None = None) -> bytes:
    msg = {"v": GOAL_PROTOCOL_VERSION, "ok": ok, "reason": reason, "detail": detail, "tick": int(tick),
           "t_s": float(t_s), "goal_id": int(goal_id),
           "goal": {"position": [float(v) for v in goal_pos], "quaternion": [float(v) for v in goal_quat]},
           "pose": {"position": [float(v) for v in pos], "quaternion": [float(v) for v in quat]}}
    if world is not None:
        msg["world"] = world
    return msgpack.packb(msg, use_bin_type=True)


MAX_REPLY_BYTES = 1 << 20  # a goal client takes no larger reply (its socket's ZMQ_MAXMSGSIZE: the peer is dropped)


def decode_reply(data: bytes) -> dict:
    """A reply as the robot sent it; SimppiError for anything that is not one (a map)."""
    try:
        reply = msgpack.unpackb(data, raw=False)
    except (ValueError, msgpack.UnpackException) as exc:
        raise SimppiError(f"malformed reply from the goal endpoint ({len(data)} bytes: {exc})") from None
    if not isinstance(reply, dict):
        raise SimppiError(f"malformed reply from the goal endpoint (a {type(reply).__name__}, expected a map)")
    return reply
