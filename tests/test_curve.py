"""The authenticated, encrypted link (ZeroMQ CURVE): real sockets in process, real processes end to end."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zmq

from robot_side.link import SolverLink
from shared.config import load_config
from shared.errors import ConfigError
from shared.handshake import ZapHandler
from shared.protocol import encode_state, generate_key_pair, load_public_key, load_secret_key
from solver_side.planner import Planner
from solver_side.server import SolverServer
from tests.conftest import free_tcp_port
from tests.test_e2e import ROOT, env
from tests.test_server import reply, serve_until, state

pytestmark = pytest.mark.skipif(not zmq.has("curve"), reason="this libzmq has no CURVE (built without libsodium)")


@pytest.fixture
def keys(tmp_path):
    """Key pairs for the solver, a listed robot, an unlisted one and an impostor solver; robot1 listed only."""
    for name in ("solver", "robot1", "stranger", "impostor"):
        generate_key_pair(str(tmp_path), name)
    listed = tmp_path / "robots"
    listed.mkdir()
    (listed / "robot1.key").write_text((tmp_path / "robot1.key").read_text())
    return tmp_path


def curve_server(chain, keys, secret="solver", listed="robots"):
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"',
                                 f'server.curve_secret_key="{keys / (secret + ".key_secret")}"',
                                 f'server.curve_authorized_keys="{keys / listed}"'])
    return SolverServer(cfg, Planner(cfg, chain, "cpu"), context=zmq.Context())


def client(endpoint, context, keys, name, server_key="solver"):
    """A DEALER with CURVE client keys (``name=None``: plain TCP)."""
    sock = context.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    if name is not None:
        pair = load_secret_key(str(keys / f"{name}.key_secret"), "test")
        sock.curve_secretkey, sock.curve_publickey = pair.secret, pair.public
        sock.curve_serverkey = load_public_key(str(keys / f"{server_key}.key"), "test")
    sock.connect(endpoint)
    return sock


def serve_for(server, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        server.serve_once(20)


def test_listed_robot_is_served_unknown_and_plain_clients_get_nothing(chain, keys):
    """With CURVE on, the listed robot gets its commands; a client with an unlisted key, or without CURVE, never
    gets a connection: its states are never read (no solve, no reject) and it receives no command."""
    srv = curve_server(chain, keys)
    try:
        stranger = client(srv.endpoint, srv.context, keys, "stranger")
        plain = client(srv.endpoint, srv.context, keys, None)
        for i in range(20):
            stranger.send(encode_state(state(i, run=5)))
            plain.send(encode_state(state(i, run=6)))
        serve_for(srv, 1.0)
        assert srv.solves == 0 and srv.rejects.total == 0 and srv.sessions == 0
        assert not stranger.poll(200) and not plain.poll(200)
        good = client(srv.endpoint, srv.context, keys, "robot1")
        good.send(encode_state(state(0, run=7)))
        serve_until(srv, 1)
        cmd = reply(good)
        assert cmd.run == 7 and cmd.seq == 0 and srv.sessions == 1
        serve_for(srv, 0.3)
        assert srv.solves == 1 and not stranger.poll(100) and not plain.poll(100)
        for s in (stranger, plain, good):
            s.close()
    finally:
        srv.close()
        srv.context.destroy(linger=0)


def test_robot_talks_only_to_its_own_solver(chain, keys):
    """The robot's link, given the solver's public key, gets nowhere with an impostor solver (another key pair
    that lists this robot): nothing can be sent, nothing arrives; with the real solver it is served."""
    for name in ("impostor", "solver"):
        srv = curve_server(chain, keys, secret=name)
        link = SolverLink(srv.endpoint, context=srv.context,
                          curve=(load_secret_key(str(keys / "robot1.key_secret"), "robot.curve_secret_key"),
                                 load_public_key(str(keys / "solver.key"), "robot.curve_server_key")))
        try:
            end, sent = time.monotonic() + 1.0, False
            while time.monotonic() < end and not sent:
                sent = link.send(state(0, run=9))
                srv.serve_once(20)
            if name == "impostor":
                serve_for(srv, 0.3)
                assert not sent and srv.solves == 0
                got = link.collect(0, time.monotonic_ns() + 100_000_000, lambda c, t: True)
                assert got.on_time is None and link.received == 0
            else:
                assert sent
                serve_until(srv, 1)
                got = link.collect(0, time.monotonic_ns() + 5_000_000_000, lambda c, t: True)
                assert got.on_time is not None and got.on_time.run == 9
        finally:
            link.close()
            srv.close()
            srv.context.destroy(linger=0)


def zap_request(sock: zmq.Socket, frames: list[bytes]) -> bytes:
    sock.send_multipart(frames)
    assert sock.poll(5000), "the ZAP handler did not answer"
    return sock.recv_multipart()[2]


def test_zap_handler_answers_every_request_and_stops_within_its_limit(keys):
    """The ZAP handler (RFC 27) answers 200 for a listed key and 400 for an unlisted one, keeps answering after a
    malformed request, refuses to be a second handler in its context, and stops (twice, harmlessly) within its limit.
    """
    from zmq.utils import z85

    ctx = zmq.Context()
    zap = ZapHandler(ctx, str(keys / "robots"))
    req = ctx.socket(zmq.REQ)
    req.linger = 0
    try:
        req.connect("inproc://zeromq.zap.01")
        listed = z85.decode(load_public_key(str(keys / "robot1.key"), "test"))
        stranger = z85.decode(load_public_key(str(keys / "stranger.key"), "test"))
        head = [b"1.0", b"r", b"", b"127.0.0.1", b""]
        assert zap_request(req, [b"1.0", b"r"]) == b"400"  # too few frames
        assert zap_request(req, head + [b"CURVE", stranger]) == b"400"
        assert zap_request(req, head + [b"CURVE", listed]) == b"200"
        assert zap_request(req, [b"9.9"] + head[1:] + [b"CURVE", listed]) == b"400"  # wrong ZAP version
        assert zap_request(req, head + [b"CURVE", listed]) == b"200"
        with pytest.raises(RuntimeError, match="did not start"):
            ZapHandler(ctx, str(keys / "robots"))
        zap.stop(timeout_s=2.0)
        zap.stop()
        assert not zap._thread.is_alive()
        assert zap.answered == 5
    finally:
        zap.stop()
        req.close()
        ctx.destroy(linger=0)


def test_curve_settings_are_validated_before_anything_moves(tmp_path, keys):
    """Half a CURVE configuration, a missing key file, a public key given as the secret, or an empty key directory
    fail with the field named."""
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[f'robot.curve_secret_key="{keys / "robot1.key_secret"}"'])
    assert err.value.field == "robot.curve_server_key"
    with pytest.raises(ConfigError, match="server.curve_secret_key"):
        load_secret_key(str(keys / "solver.key"), "server.curve_secret_key")
    empty = tmp_path / "none"
    empty.mkdir()
    cfg = load_config(overrides=[f'server.endpoint="tcp://127.0.0.1:{free_tcp_port()}"',
                                 f'server.curve_secret_key="{keys / "solver.key_secret"}"',
                                 f'server.curve_authorized_keys="{empty}"'])
    with pytest.raises(ConfigError) as err:
        SolverServer(cfg, planner=None, context=zmq.Context())
    assert err.value.field == "server.curve_authorized_keys"
    proc = subprocess.run([sys.executable, "-m", "robot_side.cli", "--set", 'robot.curve_secret_key="/no/key"',
                           "--set", f'robot.curve_server_key="{keys / "solver.key"}"'], env=env(), cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "robot.curve_secret_key" in proc.stderr


def test_keygen_command_writes_usable_key_pairs(tmp_path):
    """scripts/keygen.py writes NAME.key and NAME.key_secret (mode 0600) that load as a CURVE pair."""
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "keygen.py"), str(tmp_path), "a", "b"],
                          env=env(), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for name in ("a", "b"):
        pair = load_secret_key(str(tmp_path / f"{name}.key_secret"), "x")
        assert pair.public == load_public_key(str(tmp_path / f"{name}.key"), "x") and len(pair.secret) == 40
        assert (tmp_path / f"{name}.key_secret").stat().st_mode & 0o077 == 0


def test_lockstep_loopback_over_curve(tmp_path, keys):
    """Both sides as processes with CURVE on: every tick gets its command, over the encrypted link."""
    from tests.test_faults import read, solver_summary, start_robot, start_solver

    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json", f'server.curve_secret_key="{keys}/solver.key_secret"',
                          f'server.curve_authorized_keys="{keys}/robots"')
    try:
        robot = start_robot(endpoint, tmp_path, "lockstep", 0.2, f'robot.curve_secret_key="{keys}/robot1.key_secret"',
                            f'robot.curve_server_key="{keys}/solver.key"')
        robot.finish(None)
        assert robot.p.returncode == 0, "".join(robot.lines[-20:])
    finally:
        solver.finish(signal.SIGTERM)
    s, tr = read(tmp_path, "robot")
    assert s["robot"]["on_time_commands"] == 199 and s["robot"]["deadline_misses"] == 0
    sv = solver_summary(tmp_path / "solver.json")
    assert sv["curve"] and sv["solves"] == 200 and np.all(np.isfinite(tr["tau"]))
