"""``simppi-goal``: change the robot's goal while the arm moves (shared.goal_protocol).

    simppi-goal --endpoint tcp://robot:5560 pose 0.5 0.0 0.5 0 1 0 0     # a new goal now
    simppi-goal --endpoint tcp://robot:5560 play goals.toml               # the goals of a file, at their times
    simppi-goal --endpoint tcp://robot:5560 spline 0.5 0.2 0.4 0 1 0 0 --duration 3 --rate 200
                                                   # stream a cubic path there from the current pose, then hold it
    simppi-goal --endpoint tcp://robot:5560 query                         # the current goal and pose
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import pinocchio as pin
import zmq

from shared.errors import ConfigError, SimppiError
from shared.goal_protocol import MAX_REPLY_BYTES, decode_reply, encode_request
from shared.goals import load_goals
from shared.keystore import ClientCurve, goal_client_curve, warn_plain


class GoalClient:
    """A REQ socket to the robot's goal endpoint; each call sends one request and returns the reply."""

    def __init__(self, endpoint: str, timeout_s: float = 2.0, curve: ClientCurve | None = None,
                 auth: str = "curve") -> None:
        """``curve``: this client's pair and the goal endpoint's public key (shared.keystore.ClientCurve); None takes
        them from the key store (``$SIMPPI_KEYS``; the goal_client pair made and listed there on first use), as
        the robot's endpoint is CURVE by default. ``auth = "none"``: a plain socket, for a robot with
        robot.goal_auth = "none"."""
        self.endpoint = endpoint
        self._ctx = zmq.Context.instance()
        self._timeout_ms = int(timeout_s * 1e3)
        self._curve = curve if curve is not None or auth == "none" else goal_client_curve(auth)
        self._sock = self._new_socket()

    def _new_socket(self) -> zmq.Socket:
        sock = self._ctx.socket(zmq.REQ)
        if self._curve is not None:
            keys, server_public = self._curve
            sock.curve_secretkey = keys.secret
            sock.curve_publickey = keys.public
            sock.curve_serverkey = server_public
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, MAX_REPLY_BYTES)  # a larger reply drops the peer: then "no answer"
        sock.setsockopt(zmq.RCVTIMEO, self._timeout_ms)
        sock.setsockopt(zmq.SNDTIMEO, self._timeout_ms)
        sock.connect(self.endpoint)
        return sock

    def request(self, kind: str, position=None, quaternion=None, **fields) -> dict:
        """Send one request (shared.goal_protocol; world requests take their fields by name) and return the
        reply."""
        try:
            self._sock.send(encode_request(kind, position, quaternion, **fields))
            return decode_reply(self._sock.recv())
        except zmq.Again:
            self._sock.close(0)  # a REQ socket that lost its reply cannot send again
            self._sock = self._new_socket()
            raise SimppiError(f"no answer from the robot's goal endpoint {self.endpoint} within "
                              f"{self._timeout_ms / 1e3} s") from None

    def close(self) -> None:
        self._sock.close(0)


def add_auth_arguments(p: argparse.ArgumentParser) -> None:
    """The authentication flags of simppi-goal and simppi-world (docs/auth.md)."""
    p.add_argument("--auth", default="curve", help="curve (default: CURVE with the key store's goal_client pair and "
                   "the robot's public key) or none (plain, for a robot with robot.goal_auth = \"none\")")
    p.add_argument("--keys", default="", metavar="DIR", help="the key store (default: $SIMPPI_KEYS, else "
                   "~/.config/simppi/keys)")
    p.add_argument("--curve-secret-key", metavar="FILE", help="this client's CURVE secret key file (simppi-keygen), "
                   "instead of the store's, for a robot with robot.goal_curve_* set; with --curve-server-key")
    p.add_argument("--curve-server-key", metavar="FILE", help="the robot goal endpoint's public key file")


def curve_from_args(args: argparse.Namespace) -> ClientCurve | None:
    """The client's keys from :func:`add_auth_arguments`' flags; None (with a warning) for --auth none. A bad flag
    or a missing key fails here, before any request is sent."""
    if bool(args.curve_secret_key) != bool(args.curve_server_key):
        raise ConfigError("--curve-server-key" if args.curve_secret_key else "--curve-secret-key", None,
                          "both --curve-secret-key and --curve-server-key, or neither")
    if args.auth == "none" and args.curve_secret_key:
        raise ConfigError("--auth", args.auth, "curve (the default) with --curve-secret-key, or no key files")
    curve = goal_client_curve(args.auth, args.keys, args.curve_secret_key or "", args.curve_server_key or "")
    if curve is None:
        warn_plain("goal client", "--auth", args.endpoint)
    return curve


def smoothstep(s: float) -> float:
    """Cubic with zero slope at both ends: the path's timing (0 -> 1)."""
    s = min(1.0, max(0.0, s))
    return s * s * (3.0 - 2.0 * s)


def spline_points(start_pos, start_quat, end_pos, end_quat, duration_s: float, rate_hz: float):
    """(t, position, quaternion) along the straight line and the slerp, timed by the cubic smoothstep."""
    q0 = pin.Quaternion(*[float(v) for v in start_quat])  # pinocchio's Quaternion takes (w, x, y, z)
    q1 = pin.Quaternion(*[float(v) for v in end_quat])
    if q0.dot(q1) < 0:  # the short way round
        q1 = pin.Quaternion(-q1.w, -q1.x, -q1.y, -q1.z)
    p0, p1 = np.asarray(start_pos, dtype=float), np.asarray(end_pos, dtype=float)
    n = max(1, int(round(duration_s * rate_hz)))
    for i in range(1, n + 1):
        t = i / rate_hz
        s = smoothstep(t / duration_s)
        q = q0.slerp(s, q1)
        yield t, p0 + s * (p1 - p0), (q.w, q.x, q.y, q.z)


def _print(reply: dict) -> None:
    print(json.dumps(reply))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="simppi-goal", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--endpoint", required=True, help="the robot's goal endpoint (robot.goal_endpoint)")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for each reply (default 2)")
    add_auth_arguments(p)
    sub = p.add_subparsers(dest="command", required=True)
    pose = sub.add_parser("pose", help="a new goal now")
    pose.add_argument("pose", type=float, nargs=7, metavar=("X", "Y", "Z", "QW", "QX", "QY", "QZ"))
    play = sub.add_parser("play", help="the goals of a TOML goal file, each sent at its t")
    play.add_argument("file")
    spline = sub.add_parser("spline", help="stream a cubic path from the current pose to a pose")
    spline.add_argument("pose", type=float, nargs=7, metavar=("X", "Y", "Z", "QW", "QX", "QY", "QZ"))
    spline.add_argument("--duration", type=float, default=3.0, help="seconds (default 3)")
    spline.add_argument("--rate", type=float, default=100.0, help="points per second (default 100)")
    sub.add_parser("query", help="print the current goal and pose")
    args = p.parse_args(argv)
    if args.command == "spline" and not (args.duration > 0 and args.rate > 0):
        raise ConfigError("--duration/--rate", (args.duration, args.rate), "both > 0")
    if not (args.timeout > 0 and args.timeout < 1e6):
        raise ConfigError("--timeout", args.timeout, "a finite number of seconds > 0")
    client = GoalClient(args.endpoint, args.timeout, curve=curve_from_args(args), auth=args.auth)
    failed = 0
    try:
        if args.command == "query":
            _print(client.request("query"))
        elif args.command == "pose":
            reply = client.request("goal", args.pose[:3], args.pose[3:])
            _print(reply)
            failed += not reply["ok"]
        elif args.command == "play":
            goals = load_goals(args.file)
            t0 = time.monotonic()
            for g in goals:
                time.sleep(max(0.0, t0 + g.t_s - time.monotonic()))
                reply = client.request("goal", g.position, g.quaternion)
                _print(reply)
                failed += not reply["ok"]
        else:
            now = client.request("query")
            t0 = time.monotonic()
            last = None
            for t, pos, quat in spline_points(now["pose"]["position"], now["pose"]["quaternion"], args.pose[:3],
                                              args.pose[3:], args.duration, args.rate):
                time.sleep(max(0.0, t0 + t - time.monotonic()))
                last = client.request("track", pos, quat)
                failed += not last["ok"]
            _print(last)
    finally:
        client.close()
    return 1 if failed else 0


def entry() -> None:
    from shared.cli import run_main

    sys.exit(run_main(main))


if __name__ == "__main__":
    entry()
