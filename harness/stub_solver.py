"""A solver stand-in that answers every state at once, for timing the robot's tick without a planner.

It speaks the real wire (shared.protocol: the same decode and encode as simppi-solver) on a ZeroMQ ROUTER, and
answers each valid state with a PD acceleration back to the state's first configuration,
``ddq = kp (q_0 - q) - kd dq`` (bounded, so the arm holds still under the robot's own law and envelope). It keeps
no session, no warm start and solves nothing: what a benchmark of the robot loop against it measures is the
robot's own work and the link, not a solve (scripts/bench_tick.py).

    python -m harness.stub_solver --endpoint tcp://127.0.0.1:* [--dof 7] [--auth none]

prints ``endpoint ENDPOINT`` once bound, then serves until SIGTERM / SIGINT. Like simppi-solver it is a CURVE server
by default (the key store's solver pair, accepting its robots/ list: shared.keystore), so a robot with its
default settings connects to it; ``--auth none`` serves plain ZeroMQ.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

import numpy as np
import zmq

from shared.config import AUTH_MODES, ServerConfig
from shared.unix_link import UnixServerSocket, is_unix
from shared.handshake import ZapHandler
from shared.keystore import ServerCurve, solver_curve
from shared.protocol import CommandMsg, decode, encode_command, new_run_id
from shared.world import WORLD_MAX_BYTES

KP = 25.0  # [1/s^2]
KD = 10.0  # [1/s]


def hold_policy(q0: np.ndarray, q: np.ndarray, dq: np.ndarray, k: int) -> np.ndarray:
    """The stub's answer: a bounded PD acceleration back to the run's first configuration ``q0``."""
    return np.clip(KP * (q0 - q) - KD * dq, -5.0, 5.0)


def serve(endpoint: str, dof: int, max_bytes: int = 1024, policy=hold_policy, curve: ServerCurve | None = None) -> int:
    """Answer every valid state on ``endpoint`` at once with ``policy(q0, q, dq, k)``: q0 the robot run's first
    configuration, k the count of states answered in that run before this one. ``curve``: serve CURVE with these
    keys (shared.keystore.solver_curve), None for plain ZeroMQ."""
    ctx = zmq.Context()
    auth = None
    if is_unix(endpoint):  # one host, Unix sockets (shared.unix_link); the same calls as the ROUTER's
        sock = UnixServerSocket(endpoint, "--endpoint", max_bytes + WORLD_MAX_BYTES, open_to_all=curve is None)
        bound = sock.endpoint
    else:
        sock = ctx.socket(zmq.ROUTER)
        sock.setsockopt(zmq.LINGER, 0)
        if curve is not None:
            auth = ZapHandler(ctx, curve.authorized)
            sock.curve_secretkey, sock.curve_publickey, sock.curve_server = curve.keys.secret, curve.keys.public, True
        sock.bind(endpoint)
        bound = sock.getsockopt_string(zmq.LAST_ENDPOINT)
    print(f"endpoint {bound}", flush=True)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    solver_run = new_run_id()
    anchor: dict[int, np.ndarray] = {}  # the first q of each robot run
    served: dict[int, int] = {}  # states answered per robot run
    answered = 0
    poller = zmq.Poller()
    poller.register(sock, zmq.POLLIN)
    while not stop:
        if not poller.poll(100):
            continue
        while True:
            try:
                identity, payload = sock.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            except ValueError:  # not two frames: ignored
                continue
            t_recv = time.monotonic_ns()
            d = decode(payload, "state", max_bytes, dof)
            if d.message is None:
                continue
            s = d.message
            q0 = anchor.setdefault(s.run, np.array(s.q))
            k = served.get(s.run, 0)
            served[s.run] = k + 1
            ddq = policy(q0, np.asarray(s.q), np.asarray(s.dq), k)
            cmd = CommandMsg(seq=s.seq, ddq=ddq, t_recv_ns=t_recv, t_send_ns=time.monotonic_ns(), solve_us=0.0,
                             horizon_s=0.0, dt2_s=0.0, status=0, run=s.run, solver_run=solver_run, ess=1.0)
            try:
                sock.send_multipart([identity, encode_command(cmd)], zmq.NOBLOCK)
                answered += 1
            except zmq.Again:
                pass
    print(f"answered {answered}", flush=True)
    sock.close(linger=0)
    if auth is not None:
        auth.stop()
    ctx.term()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--endpoint", default="tcp://127.0.0.1:*")
    p.add_argument("--dof", type=int, default=7)
    p.add_argument("--auth", choices=AUTH_MODES, default="curve", help="curve (default: the key store's) or none")
    a = p.parse_args(argv)
    return serve(a.endpoint, a.dof, curve=solver_curve(ServerConfig(auth=a.auth)))


if __name__ == "__main__":
    sys.exit(main())
