"""unix:// for one host (shared.unix_link): the real server and the real robot link over Unix sequenced-packet
sockets, who may connect (the socket file's mode and the kernel's credentials, both ways), oversized and bad
messages, many robots at once, a solver restart, and the two processes end to end."""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from robot_side.link import SolverLink, UnixLink, open_link
from shared.config import load_config
from shared.unix_link import UnixServerSocket
from shared.errors import ConfigError
from shared.protocol import StateMsg, encode_command, encode_state
from shared.world import WORLD_MAX_BYTES
from solver_side.server import SolverServer
from solver_side.stub_planner import StubPlanner
from tests.conftest import PLAIN

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def sock_dir():
    with tempfile.TemporaryDirectory(prefix="simppi-", dir="/tmp") as d:  # short: a Unix socket path <= 107 bytes
        yield Path(d)


def _server(endpoint: str, *overrides: str) -> SolverServer:
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', *overrides])
    return SolverServer(cfg, StubPlanner(ddq=np.arange(7.0)), context=zmq.Context())


def _state(seq: int, run: int = 1) -> StateMsg:
    return StateMsg(seq=seq, t_send_ns=time.monotonic_ns(), q=np.zeros(7), dq=np.zeros(7), goal_pos=[0.5, 0.0, 0.5],
                    goal_quat=[0.0, 1.0, 0.0, 0.0], goal_id=0, run=run)


def _answered(server: SolverServer, link, seq: int, run: int = 1) -> np.ndarray:
    end = time.monotonic() + 10
    while not link.send(_state(seq, run)):
        assert time.monotonic() < end, "the link never reached the solver"
        time.sleep(0.01)
    solves = server.solves
    while server.solves <= solves and time.monotonic() < end:
        server.serve_once(50)
    got = link.collect(seq, time.monotonic_ns() + 5_000_000_000, lambda cmd, t: True)
    assert got.on_time is not None and got.on_time.seq == seq
    return got.on_time.ddq


def test_unix_endpoints_are_validated():
    """unix:// passes for the solver link on both sides; a relative or too long path, or unix:// for the live-goal
    endpoint, is a ConfigError naming the field and what is valid."""
    cfg = load_config(overrides=['server.endpoint="unix:///tmp/simppi.sock"', 'robot.endpoint="unix:///tmp/simppi.sock"'])
    assert cfg.robot.endpoint == cfg.server.endpoint == "unix:///tmp/simppi.sock"
    for field, value in (("server.endpoint", "unix://relative.sock"), ("robot.endpoint", "unix:///" + "x" * 120),
                         ("robot.goal_endpoint", "unix:///tmp/goals.sock")):
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as info:
            load_config(overrides=[f'{field}="{value}"'])
        assert "unix://" in info.value.valid or "tcp://" in info.value.valid


def test_server_answers_the_robot_link_over_unix(sock_dir):
    """The real server and the real robot link over unix://: answered with the planner's ddq, the socket file
    0600, no CURVE and nothing rejected; the link is a UnixLink, tcp:// still a SolverLink."""
    server = _server(f"unix://{sock_dir}/solver.sock")
    link = open_link(server.endpoint)
    try:
        assert isinstance(link, UnixLink)
        assert isinstance(open_link("tcp://127.0.0.1:9"), SolverLink)
        assert server.endpoint == f"unix://{sock_dir}/solver.sock"
        assert stat.S_IMODE(os.stat(sock_dir / "solver.sock").st_mode) == 0o600
        for seq in (1, 2, 3):
            np.testing.assert_array_equal(_answered(server, link, seq), np.arange(7.0))
        s = server.summary()
        assert s["rejected"] == 0 and s["curve"] is False and s["foreign_uid_refused"] == 0 and s["solves"] == 3
        assert link.rejects.total == 0 and link.received == 3
    finally:
        link.close()
        server.close()
    assert not (sock_dir / "solver.sock").exists()  # closed: its file is gone


def _raw_client(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    s.connect(str(path))
    return s


def test_bad_and_oversized_messages_are_counted_and_change_nothing(sock_dir):
    """On both ends a message that is not one, or longer than server.max_message_bytes (plus a world's), is
    rejected and counted; the next good one is answered as before."""
    server = _server(f"unix://{sock_dir}/solver.sock", "server.max_message_bytes=1024")
    link = UnixLink(server.endpoint)
    rogue = _raw_client(sock_dir / "solver.sock")
    try:
        _answered(server, link, 1)
        rogue.send(b"\xc1junk")
        rogue.send(encode_state(_state(2)) + b"\0" * (WORLD_MAX_BYTES + 2000))
        for _ in range(5):
            server.serve_once(20)
        reasons = server.summary()["rejected_by_reason"]
        assert server.summary()["rejected"] == 2 and reasons == {"not_msgpack": 1, "too_large": 1}, reasons
        # the robot's end: its connection (the first the server accepted) carries junk and an oversized command
        server.socket.send_multipart([b"unix-1", b"\xc1"])
        server.socket.send_multipart([b"unix-1", encode_command(_command(5)) + b"\0" * 2000])
        got = link.collect(1, time.monotonic_ns() + 50_000_000, lambda cmd, t: True)
        assert got.on_time is None and link.rejects.total == 2
        np.testing.assert_array_equal(_answered(server, link, 3), np.arange(7.0))
    finally:
        rogue.close()
        link.close()
        server.close()


def _command(seq: int):
    from shared.protocol import CommandMsg

    return CommandMsg(seq=seq, ddq=np.zeros(7), t_recv_ns=1, t_send_ns=2, solve_us=1.0, horizon_s=0.1, dt2_s=0.001,
                      status=0)


def test_sixteen_robots_at_once_each_in_turn_and_answered_alone(sock_dir):
    """Sixteen robot connections, each sending 20 messages before the server reads any: nothing is refused for
    want of room (a datagram socket would hold 10 in all), the server reads the connections in turn (its first 16
    reads are 16 robots), each robot's messages in order, and a reply reaches its robot only."""
    from shared.unix_link import UnixClientSocket

    server = UnixServerSocket(f"unix://{sock_dir}/solver.sock", "server.endpoint", 1024)
    clients = [UnixClientSocket(server.endpoint, 1024) for _ in range(16)]
    try:
        for i, c in enumerate(clients):
            for k in range(20):
                c.send(b"%d:%d" % (i, k))  # raises zmq.Again if refused
        got = []
        deadline = time.monotonic() + 10
        while len(got) < 320 and time.monotonic() < deadline:
            try:
                got.append(server.recv_multipart())
            except zmq.Again:
                time.sleep(0.001)
        assert len(got) == 320 and server.connections_accepted == 16
        assert len({ident for ident, _ in got[:16]}) == 16  # in turn, not one robot's backlog first
        by_ident: dict[bytes, list[bytes]] = {}
        for ident, data in got:
            by_ident.setdefault(ident, []).append(data)
        for ident, msgs in by_ident.items():
            robot = msgs[0].split(b":")[0]
            assert msgs == [b"%s:%d" % (robot, k) for k in range(20)]
            server.send_multipart([ident, b"for " + robot])
        for i, c in enumerate(clients):
            assert c.wait(1.0) and c.recv() == b"for %d" % i and c.recv() is None
    finally:
        for c in clients:
            c.close()
        server.close()


def _connect_as(uid: int, path: str, data: bytes) -> str:
    """Fork, become ``uid``, connect to ``path`` and send one message; what happened ("sent" or the error's
    name)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        os.close(r)
        try:
            os.setgid(uid)
            os.setuid(uid)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            s.connect(path)
            s.send(data)
            time.sleep(0.2)  # the server refuses it meanwhile
            out = b"sent"
        except OSError as exc:
            out = type(exc).__name__.encode()
        os.write(w, out)
        os._exit(0)
    os.close(w)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and os.waitpid(pid, os.WNOHANG) == (0, 0):
        yield_server[0]()  # serve while the child waits
    out = os.read(r, 64).decode()
    os.close(r)
    return out


yield_server = [lambda: time.sleep(0.01)]


@pytest.mark.skipif(os.getuid() != 0, reason="connecting as another user needs root (setuid)")
def test_another_user_cannot_connect_and_is_refused_if_the_file_is_opened(sock_dir):
    """Another user's process: refused by the socket file's mode (0600); with the mode widened by hand it
    connects, but the kernel's credentials say whose it is, and the connection is refused and counted, its state
    unsolved. With server.auth = "none" (the feature off) the same state is served."""
    os.chmod(sock_dir, 0o755)
    path = str(sock_dir / "solver.sock")
    server = _server(f"unix://{path}")
    yield_server[0] = lambda: server.serve_once(10)
    try:
        assert _connect_as(65534, path, encode_state(_state(1))) == "PermissionError"
        os.chmod(path, 0o666)
        _connect_as(65534, path, encode_state(_state(1)))
        for _ in range(5):
            server.serve_once(20)
        assert server.solves == 0 and server.summary()["foreign_uid_refused"] == 1
    finally:
        server.close()
    server = _server(f"unix://{path}", PLAIN)
    yield_server[0] = lambda: server.serve_once(10)
    try:
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o666
        assert _connect_as(65534, path, encode_state(_state(1))) == "sent"
        for _ in range(5):
            server.serve_once(20)
        assert server.solves == 1 and server.summary()["foreign_uid_refused"] == 0
    finally:
        server.close()
        yield_server[0] = lambda: time.sleep(0.01)


@pytest.mark.skipif(os.getuid() != 0, reason="serving as another user needs root (setuid)")
def test_the_robot_refuses_a_solver_of_another_user(sock_dir):
    """A listener of another user at the robot's path (its folder open to it): the robot's link refuses the
    connection by the listener's kernel credentials and counts it as an "auth" refusal; nothing is sent. With
    robot.auth = "none" (open_to_all) it connects."""
    os.chmod(sock_dir, 0o777)
    path = str(sock_dir / "other.sock")
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            os.setgid(65534)
            os.setuid(65534)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            s.bind(path)
            os.chmod(path, 0o666)
            s.listen(4)
            os.write(w, b"up")
            time.sleep(3)
        finally:
            os._exit(0)
    os.close(w)
    try:
        assert os.read(r, 2) == b"up"
        link = UnixLink(f"unix://{path}")
        assert not link.send(_state(1)) and link.refusals() == {"auth": 2}  # at creation and at the send
        link.close()
        open_link_ = UnixLink(f"unix://{path}", open_to_all=True)
        assert open_link_.send(_state(1)) and open_link_.refusals() == {}
        open_link_.close()
    finally:
        os.close(r)
        os.kill(pid, 9)
        os.waitpid(pid, 0)


def test_a_path_in_use_is_refused_a_stale_one_replaced_and_the_robot_follows_a_restart(sock_dir):
    """A second server on a running one's path is a ConfigError and the first keeps its robot; a restarted
    server listens on the stale path again and the same robot link is answered by it (it connects again)."""
    endpoint = f"unix://{sock_dir}/solver.sock"
    first = _server(endpoint)
    link = UnixLink(endpoint)
    try:
        _answered(first, link, 1)
        with pytest.raises(ConfigError, match="server.endpoint") as info:
            _server(endpoint)
        assert "no running process listens" in info.value.valid
        _answered(first, link, 2)
        for conn in list(first.socket._conns.values()):  # the process "dies": its file stays behind, stale
            conn.close()
        first.socket._listener.close()
        first.socket.closed = True
        assert (sock_dir / "solver.sock").exists()
        time.sleep(0.05)
        link.send(_state(3))  # finds the connection closed (or fails): counted, nothing queued
        assert not link.send(_state(3)) and link.send_failed >= 1
        second = _server(endpoint)
        try:
            np.testing.assert_array_equal(_answered(second, link, 4, run=1), np.arange(7.0))
        finally:
            second.close()
    finally:
        link.close()
        first.close()
    with pytest.raises(ConfigError, match="server.endpoint"):
        UnixServerSocket(f"unix://{sock_dir}/missing/solver.sock", "server.endpoint", 1024)


@pytest.mark.e2e
def test_loopback_over_unix_reaches_the_goal(tmp_path):
    """The two processes over unix:// (scripts/loopback_sim.py, lockstep): the solver answers every tick, no
    message rejected on either side, the arm moves toward Fig. 11's goal."""
    import json

    out = tmp_path / "lb.json"
    proc = subprocess.run([sys.executable, "scripts/loopback_sim.py", "--mode", "lockstep", "--duration", "0.3",
                           "--endpoint", f"unix://{tmp_path}/s.sock", "--json", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads(out.read_text())
    robot, solver = s["robot"], s["solver"]
    assert solver["endpoint"] == f"unix://{tmp_path}/s.sock" and solver["curve"] is False
    assert robot["ticks"] == 300 and robot["brake_events"] == 0
    assert solver["solves"] >= 299 and solver["rejected"] == 0 and robot["rejected"] == 0
    assert "unauthenticated" not in proc.stderr
