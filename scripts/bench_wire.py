#!/usr/bin/env python3
"""Per-message cost of the wire and of the solver's server: a table of p50 / p99 / max in microseconds.

    python scripts/bench_wire.py [--repeat 20000] [--states 5000] [--json PATH]

Rows (each message timed alone, perf_counter_ns around one call, after a warm-up):

* ``encode state`` / ``encode command``: msgpack's own encoder of the same map (``slow``) against the fixed layout
  that production uses (``fast``, shared.protocol.encode_state_fields / encode_command_fields); an FR3 state without
  obstacles, and with 16 (``encode state, 16 obstacles``).
* ``decode state`` / ``decode command``: the precise field-by-field decoder (``slow``, decode_slow) against
  decode's fast path (``fast``: msgspec and one vectorised check).
* ``server overhead, tcp`` / ``ipc``: a SolverServer serving a StubPlanner (an answer at once) in a child process,
  this process a DEALER sending one state and waiting for its command, over 127.0.0.1 or an ipc:// socket; per
  command t_send_ns - t_recv_ns - solve_us, the server's own work on a state (reading, decoding, sessions) with the
  solve taken out. ``round trip - solve`` is the DEALER's send to receive minus the solve: both hops, the server's
  work and the reply's encoding. Plain ZeroMQ (server.auth = "none"), and ``..., curve``: the same with CURVE, the
  default (a key store of the run's own in a temporary folder: encryption and the per-message authentication of
  both messages, and the server's read of each state's client key).

No GPU needed. ``--serve ENDPOINT`` is the child's side (with ``--profile PATH``: cProfile stats of its turns).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from shared.protocol import (decode, decode_slow, encode_command_fields, encode_state_fields,
                             _pack_command, _pack_state)

READY_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def _state_args(seq: int, n_obstacles: int = 0) -> tuple:
    rows = np.zeros((n_obstacles, 15))
    rows[:, 0] = np.arange(n_obstacles)
    rows[:, 2:5] = (0.5, 0.3, 0.2)
    rows[:, 5] = 1.0
    rows[:, 9] = 0.05
    return (seq, time.monotonic_ns(), READY_Q, np.zeros(7), np.array([0.5, 0.0, 0.5]), np.array([0.0, 1.0, 0.0, 0.0]),
            0, np.zeros(6), 12345, rows, 1)


def _command_args() -> tuple:
    return (7, np.linspace(-1.0, 1.0, 7), 10, 20, 123.5, 2.55, 0.25, 0, 12345, 678, 3.75)


def timed(fn, args: tuple, repeat: int) -> np.ndarray:
    """[us] of each of ``repeat`` calls of fn(*args), after a tenth of them as a warm-up."""
    clock = time.perf_counter_ns
    for _ in range(max(1, repeat // 10)):
        fn(*args)
    out = np.empty(repeat)
    for i in range(repeat):
        t0 = clock()
        fn(*args)
        out[i] = clock() - t0
    return out / 1e3


def codec_rows(repeat: int) -> dict[str, dict[str, np.ndarray]]:
    state, state16, command = _state_args(1), _state_args(1, 16), _command_args()
    data, data16, cdata = encode_state_fields(*state), encode_state_fields(*state16), encode_command_fields(*command)
    for d, kind in ((data, "state"), (data16, "state"), (cdata, "command")):
        assert decode(d, kind).message is not None and decode_slow(d, kind).message is not None
    return {
        "encode state": {"slow": timed(_pack_state, state, repeat), "fast": timed(encode_state_fields, state, repeat)},
        "encode state, 16 obstacles": {"slow": timed(_pack_state, state16, repeat),
                                       "fast": timed(encode_state_fields, state16, repeat)},
        "decode state": {"slow": timed(decode_slow, (data, "state"), repeat),
                         "fast": timed(decode, (data, "state"), repeat)},
        "decode state, 16 obstacles": {"slow": timed(decode_slow, (data16, "state"), repeat),
                                       "fast": timed(decode, (data16, "state"), repeat)},
        "encode command": {"slow": timed(_pack_command, command, repeat),
                           "fast": timed(encode_command_fields, command, repeat)},
        "decode command": {"slow": timed(decode_slow, (cdata, "command"), repeat),
                           "fast": timed(decode, (cdata, "command"), repeat)},
    }


def serve(endpoint: str, spin_us: float, profile: str | None, auth: str, keys: str) -> int:
    """The child: a SolverServer of a StubPlanner on ``endpoint`` (``auth``: server.auth, ``keys``: its key store);
    prints the bound endpoint, serves until SIGTERM."""
    import zmq

    from shared.config import load_config
    from solver_side.server import SolverServer
    from solver_side.stub_planner import StubPlanner

    cfg = load_config(overrides=[f"server.endpoint={json.dumps(endpoint)}", f"server.poll_spin_us={spin_us}",
                                 f"server.auth={json.dumps(auth)}", f"server.keys_dir={json.dumps(keys)}"])
    ctx = zmq.Context()
    server = SolverServer(cfg, StubPlanner(cfg.model.dof), context=ctx)
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    print(server.endpoint, flush=True)
    if profile:
        import cProfile

        cProfile.runctx("server.serve()", globals(), {"server": server}, profile)
    else:
        server.serve()
    server.close()
    ctx.destroy(linger=0)
    return 0


def server_rows(transport: str, states: int, spin_us: float = 0.0, profile: str | None = None,
                auth: str = "none") -> dict[str, np.ndarray]:
    """Serve a StubPlanner in a child process over ``transport`` ("tcp", "ipc" or "unix") with ``auth``
    (server.auth) and send it ``states`` states, one at a time; each command's in-server overhead and round trip
    minus the solve [us]."""
    import zmq

    from shared.keystore import KeyStore

    with tempfile.TemporaryDirectory(prefix="simppi-bench-", dir="/tmp") as tmp:
        endpoint = {"tcp": "tcp://127.0.0.1:*", "ipc": f"ipc://{tmp}/solver.ipc",
                    "unix": f"unix://{tmp}/solver.sock"}[transport]
        keys = f"{tmp}/keys"
        cmd = [sys.executable, __file__, "--serve", endpoint, "--spin-us", str(spin_us), "--auth", auth, "--keys",
               keys]
        cmd += ["--profile", profile] if profile else []
        child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        ctx = zmq.Context()
        sock = ctx.socket(zmq.DEALER)
        try:
            # the robot's pair of the run's store, listed there; the solver's made by the child (unix: no keys)
            if auth == "curve" and transport != "unix":
                store = KeyStore(keys)
                robot = store.pair("robot")
                sock.curve_secretkey, sock.curve_publickey = robot.secret, robot.public
            bound = child.stdout.readline().strip()
            if not bound:
                raise RuntimeError(f"the server child did not start (exit status {child.wait(10)})")
            if auth == "curve" and transport != "unix":
                sock.curve_serverkey = store.peer("solver", "made by the server child")
            sock.setsockopt(zmq.LINGER, 0)
            if transport == "unix":  # the robot's connection (shared.unix_link), with the calls used below
                sock.close(0)
                sock = _UnixClient(bound)
            else:
                sock.connect(bound)
            warm = max(20, states // 10)
            over, rtt = np.empty(states), np.empty(states)
            for i in range(warm + states):
                t0 = time.monotonic_ns()
                sock.send(encode_state_fields(*_state_args(i + 1)))
                if not sock.poll(5000):
                    raise RuntimeError(f"no command for state {i + 1} within 5 s")
                got = decode(sock.recv(), "command")
                t1 = time.monotonic_ns()
                if got.message is None:
                    raise RuntimeError(f"the server's reply was rejected: {got.reason} ({got.detail})")
                cmd_msg = got.message
                if i >= warm:
                    over[i - warm] = (cmd_msg.t_send_ns - cmd_msg.t_recv_ns) / 1e3 - cmd_msg.solve_us
                    rtt[i - warm] = (t1 - t0) / 1e3 - cmd_msg.solve_us
        finally:
            sock.close(0)
            ctx.destroy(linger=0)
            child.send_signal(signal.SIGTERM)
            try:
                child.wait(10)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
        tag = transport + (", curve" if auth == "curve" and transport != "unix" else "")
        return {f"server overhead, {tag}": over, f"round trip - solve, {tag}": rtt}


class _UnixClient:
    """The few DEALER calls server_rows makes, over a unix:// connection (shared.unix_link)."""

    def __init__(self, endpoint: str) -> None:
        from shared.unix_link import UnixClientSocket

        self._s = UnixClientSocket(endpoint, 1 << 16)
        self._got: bytes | None = None

    def send(self, data: bytes) -> None:
        self._s.send(data)

    def poll(self, timeout_ms: int) -> bool:
        if self._got is None and self._s.wait(timeout_ms / 1e3):
            self._got = self._s.recv()
        return self._got is not None

    def recv(self) -> bytes:
        got, self._got = self._got, None
        return got

    def close(self, linger: int = 0) -> None:
        self._s.close()


def _stats(us: np.ndarray) -> dict[str, float]:
    return {"p50": round(float(np.percentile(us, 50)), 2), "p99": round(float(np.percentile(us, 99)), 2),
            "max": round(float(us.max()), 2), "n": int(len(us))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=20000, help="calls timed per codec row (default 20000)")
    p.add_argument("--states", type=int, default=5000, help="states sent per server row (default 5000)")
    p.add_argument("--json", metavar="PATH", help="also write the table as JSON")
    p.add_argument("--serve", metavar="ENDPOINT", help=argparse.SUPPRESS)
    p.add_argument("--auth", default="none", help=argparse.SUPPRESS)  # the child's server.auth
    p.add_argument("--keys", default="", help=argparse.SUPPRESS)  # the child's server.keys_dir
    p.add_argument("--spin-us", type=float, default=0.0, help="the server's server.poll_spin_us (default 0: it "
                   "sleeps in poll between states, as configured by default; 500 keeps its CPU busy and warm)")
    p.add_argument("--profile", metavar="PATH", help="cProfile stats of the server child's turns (plain tcp row "
                   "only)")
    a = p.parse_args(argv)
    if a.serve:
        return serve(a.serve, a.spin_us, a.profile, a.auth, a.keys)
    for name in ("repeat", "states"):
        if getattr(a, name) < 1:
            print(f"error: invalid --{name} = {getattr(a, name)}: expected an integer >= 1", file=sys.stderr)
            return 2
    table: dict[str, dict] = {}
    for row, ways in codec_rows(a.repeat).items():
        table[row] = {way: _stats(us) for way, us in ways.items()}
    for transport in ("tcp", "ipc", "unix"):
        for auth in ("none", "curve") if transport != "unix" else ("curve",):  # unix: the kernel's check
            profile = a.profile if transport == "tcp" and auth == "none" else None
            for row, us in server_rows(transport, a.states, a.spin_us, profile, auth).items():
                table[row] = {"fast": _stats(us)}
    print(f"{'row':<30} | {'slow p50':>8} {'p99':>8} {'max':>8} | {'fast p50':>8} {'p99':>8} {'max':>8}   [us]")
    for row, ways in table.items():
        cells = []
        for way in ("slow", "fast"):
            s = ways.get(way)
            cells.append(f"{s['p50']:8.1f} {s['p99']:8.1f} {s['max']:8.1f}" if s else f"{'-':>8} {'-':>8} {'-':>8}")
        print(f"{row:<30} | {cells[0]} | {cells[1]}")
    print(f"host: {os.cpu_count()} CPUs; codec rows {a.repeat} calls each, server rows {a.states} states each, "
          f"server.poll_spin_us = {a.spin_us:g}")
    if a.json:
        Path(a.json).write_text(json.dumps(table, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
