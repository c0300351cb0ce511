"""Counting the clients that a ZeroMQ endpoint refused in the handshake (CURVE refusals), for every endpoint that
serves clients: the solver's and the robot's live-goal endpoint."""

from __future__ import annotations

import logging

import zmq
from zmq.utils.monitor import parse_monitor_message

log = logging.getLogger(__name__)

HANDSHAKE_FAILURES = {zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL: "no_detail", zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL:
                      "protocol", zmq.EVENT_HANDSHAKE_FAILED_AUTH: "auth"}


def handshake_monitor(socket: zmq.Socket) -> zmq.Socket:
    """A monitor socket on ``socket`` reporting failed handshakes (CURVE refusals) only."""
    mask = 0
    for event in HANDSHAKE_FAILURES:
        mask |= event
    return socket.get_monitor_socket(mask)


def count_handshake_failures(monitor: zmq.Socket, counts: dict[str, int]) -> int:
    """Read the monitor's pending events into ``counts`` (by kind); returns how many were read. Never blocks."""
    n = 0
    while monitor.getsockopt(zmq.EVENTS) & zmq.POLLIN:  # (cheaper than a recv raising zmq.Again every turn)
        try:
            frames = monitor.recv_multipart(zmq.NOBLOCK)
        except zmq.Again:
            return n
        event = parse_monitor_message(frames)["event"]
        kind = HANDSHAKE_FAILURES.get(event, str(event))
        counts[kind] = counts.get(kind, 0) + 1
        n += 1
        if n <= 5 or sum(counts.values()) % 1000 == 0:
            log.warning("a client was refused in the handshake (%s; %d in all)", kind, sum(counts.values()))
    return n
