"""The robot's live-goal endpoint (shared.goal_protocol): polled once per tick, before the state goes out.

Polling costs one ``zmq.EVENTS`` query per tick when nothing arrived. A request is handled in the tick that reads
it, so a new goal is in the state of that very tick (at most one tick after it arrived: within 2 ticks).
"""

from __future__ import annotations

import logging

import mujoco
import numpy as np
import zmq

from shared.goal_protocol import GoalReject, decode_request, encode_reply
from shared.goals import Goal, GoalSchedule

log = logging.getLogger("simppi.goals")


class GoalServer:
    """ROUTER socket bound to ``endpoint``; applies accepted goals to ``schedule`` (see RobotLoop)."""

    def __init__(self, endpoint: str, schedule: GoalSchedule, context: zmq.Context | None = None) -> None:
        self._ctx = context or zmq.Context.instance()
        self.sock = self._ctx.socket(zmq.ROUTER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.MAXMSGSIZE, 4096)
        try:
            self.sock.bind(endpoint)
        except zmq.ZMQError as exc:
            self.sock.close()
            from shared.errors import ConfigError

            raise ConfigError("robot.goal_endpoint", endpoint, f"an endpoint this host can bind ({exc})") from None
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.schedule = schedule
        self.on_change = lambda index: None  # called with the goal id whose pose changed (RobotLoop sets it)
        self.rejected: dict[str, int] = {}
        self.accepted = {"goal": 0, "track": 0, "query": 0}
        self.live_index: int | None = None  # the goal that "track" points move
        self._quat = np.zeros(4)
        self._rot9 = np.zeros(9)

    def poll(self, tick: int, t_s: float, current: int, pose) -> int:
        """Handle every waiting request; returns the goal id in force for this tick. ``pose()`` -> (rot, pos) of
        the controlled frame (called only when a reply needs it)."""
        while self.sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            try:
                frames = self.sock.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            current = self._handle(frames, tick, t_s, current, pose)
        return current

    def _handle(self, frames: list[bytes], tick: int, t_s: float, current: int, pose) -> int:
        ident, body = frames[0], frames[-1]
        ok, reason = True, None
        try:
            if len(frames) < 2:
                raise GoalReject("malformed", "no body")
            kind, position, quat = decode_request(body)
            self.accepted[kind] += 1
            if kind != "query":
                goal = Goal(t_s, position, quat)
                if kind == "track" and self.live_index is not None and self.live_index == current:
                    self.schedule.move(current, goal)
                else:
                    current = self.schedule.add_live(goal)
                    self.live_index = current
                self.on_change(current)
        except GoalReject as exc:
            ok, reason = False, exc.reason
            n = self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
            if n <= 5 or n % 1000 == 0:
                log.warning("goal request rejected (#%d of its kind): %s", n, exc)
        rot, pos = pose()
        self._rot9[:] = rot.reshape(9)
        mujoco.mju_mat2Quat(self._quat, self._rot9)
        reply = encode_reply(ok, reason, tick, t_s, current, self.schedule.positions[current],
                             self.schedule.quaternions[current], pos, self._quat)
        try:
            self.sock.send_multipart([ident, *(frames[1:-1] if len(frames) > 2 else []), reply], zmq.NOBLOCK)
        except zmq.ZMQError:
            self.rejected["reply_failed"] = self.rejected.get("reply_failed", 0) + 1
        return current

    def summary(self) -> dict:
        return {"endpoint": self.endpoint, "accepted": dict(self.accepted),
                "rejected": sum(self.rejected.values()), "rejected_by_reason": dict(self.rejected)}

    def close(self) -> None:
        self.sock.close(0)
