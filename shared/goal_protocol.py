"""The live-goal link: how any client changes the robot's goal while the arm moves (msgpack over ZeroMQ).

The robot binds ``robot.goal_endpoint`` (a ROUTER socket; off when empty); a client connects a REQ (or DEALER)
socket and sends one request, the robot answers each with a reply:

request  {"v": 1, "type": "goal",  "position": [x, y, z], "quaternion": [w, x, y, z]}   a new goal (new goal id)
         {"v": 1, "type": "track", "position": [...], "quaternion": [...]}              a streamed reference point:
                                                                                        moves the live goal in place
         {"v": 1, "type": "query"}                                                      just the reply
reply    {"v": 1, "ok": bool, "reason": str | None, "tick": int, "t_s": float, "goal_id": int,
          "goal": {"position": [...], "quaternion": [...]}, "pose": {"position": [...], "quaternion": [...]}}

A goal takes effect in the tick that reads it: ``tick`` is the tick whose state (sent to the solver) first carries
it. A bad request (not msgpack, oversized, unknown type, wrong shapes, non-finite values, a quaternion whose norm is
not within 1e-3 of 1, a position farther than 2 m from the base) is answered ok = false with the reason, counted,
and changes nothing: the arm keeps the goal it had.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack

GOAL_PROTOCOL_VERSION = 1
MAX_GOAL_BYTES = 1024
MAX_REACH_M = 2.0  # farther than any FR3 pose: a sign of a unit or frame mistake
QUAT_TOLERANCE = 1e-3
REQUEST_TYPES = ("goal", "track", "query")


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


def decode_request(data: bytes) -> tuple[str, tuple[float, ...] | None, tuple[float, ...] | None]:
    """(type, position, unit quaternion) of a request, or GoalReject. Never raises anything else."""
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
    if kind == "query":
        return kind, None, None
    position = _vector(msg, "position", 3)
    quat = _vector(msg, "quaternion", 4)
    if math.sqrt(sum(p * p for p in position)) > MAX_REACH_M:
        raise GoalReject("out_of_reach", f"position farther than {MAX_REACH_M} m from the base")
    norm = math.sqrt(sum(q * q for q in quat))
    if abs(norm - 1.0) > QUAT_TOLERANCE:
        raise GoalReject("not_unit", f"quaternion norm {norm:.6g} is not within {QUAT_TOLERANCE} of 1")
    return kind, position, tuple(q / norm for q in quat)


def encode_request(kind: str, position=None, quaternion=None) -> bytes:
    msg: dict[str, Any] = {"v": GOAL_PROTOCOL_VERSION, "type": kind}
    if position is not None:
        msg["position"] = [float(v) for v in position]
        msg["quaternion"] = [float(v) for v in quaternion]
    return msgpack.packb(msg, use_bin_type=True)


def encode_reply(ok: bool, reason: str | None, tick: int, t_s: float, goal_id: int, goal_pos, goal_quat, pos,
                 quat) -> bytes:
    return msgpack.packb({"v": GOAL_PROTOCOL_VERSION, "ok": ok, "reason": reason, "tick": int(tick),
                          "t_s": float(t_s), "goal_id": int(goal_id),
                          "goal": {"position": [float(v) for v in goal_pos],
                                   "quaternion": [float(v) for v in goal_quat]},
                          "pose": {"position": [float(v) for v in pos], "quaternion": [float(v) for v in quat]}},
                         use_bin_type=True)


def decode_reply(data: bytes) -> dict:
    return msgpack.unpackb(data, raw=False)
