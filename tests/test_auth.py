"""Authenticated by default (issue 24 item 2): the key store made on first use, the two-host commands, and no lockout.

The lockout tests are real processes on 127.0.0.1 (simppi-solver, simppi-robot in lockstep) and, in this process,
attackers that send valid-looking states at 500 Hz: a plain ZeroMQ client and a CURVE client with a key of its own
that nobody listed (the solver's public key is no secret). With the default (CURVE, the session's key store:
tests/conftest.py) neither ever gets a connection, before the robot starts, after a solver restart or while the
robot pauses, and the robot is served as if they were not there. The same attacks with ``auth = "none"`` lock the
robot out, which is what makes these checks able to fail.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from shared.config import load_config
from shared.errors import ConfigError
from shared.handshake import ZapHandler
from shared.keystore import KEYS_ENV, KeyStore, MissingKeyError, keys_dir
from shared.protocol import decode, encode_state, load_public_key
from tests.conftest import free_tcp_port
from tests.test_curve import zap_request
from tests.test_e2e import ROOT, env
from tests.test_faults import read, solver_summary, start_robot, start_solver
from solver_side.server import SolverServer
from solver_side.stub_planner import StubPlanner
from tests.test_server import reply, serve_until, state

pytestmark = pytest.mark.skipif(not zmq.has("curve"), reason="this libzmq has no CURVE (built without libsodium)")

ATTACK_HZ = 500.0
PLAIN_SETS = ('server.auth="none"', 'robot.auth="none"')  # each process ignores the other's section


class Attacker:
    """A client in a thread of its own sending valid-looking states (a run of its own, seq counting up) at
    ``rate_hz`` and counting the commands it gets back. ``server_key``: a CURVE client with a fresh key pair of its
    own (listed nowhere) for that server; None: plain ZeroMQ."""

    def __init__(self, endpoint: str, server_key: bytes | None = None, rate_hz: float = ATTACK_HZ) -> None:
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        if server_key is not None:
            public, secret = zmq.curve_keypair()
            self.sock.curve_secretkey, self.sock.curve_publickey, self.sock.curve_serverkey = secret, public, server_key
        self.sock.connect(endpoint)
        self.period_s = 1.0 / rate_hz
        self.sent = 0
        self.answers = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        run = int.from_bytes(os.urandom(4), "little")
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.sock.send(encode_state(state(self.sent, run=run)), zmq.NOBLOCK)
                self.sent += 1
            except zmq.Again:  # not connected (CURVE refused it, or no solver): it keeps trying
                pass
            while self.sock.poll(0):
                if decode(self.sock.recv(), "command").message is not None:
                    self.answers += 1
            next_t += self.period_s
            time.sleep(max(0.0, next_t - time.monotonic()))

    def stop(self) -> int:
        """Stop sending; the count of commands it got."""
        self._stop.set()
        self._thread.join(5)
        self.sock.close()
        self.ctx.term()
        return self.answers


def attackers(endpoint: str, auth: str) -> list[Attacker]:
    """A plain client, and with CURVE on a client with an unlisted key too (the store's solver.key is public)."""
    out = [Attacker(endpoint)]
    if auth == "curve":
        out.append(Attacker(endpoint, load_public_key(str(keys_dir() / "solver.key"), "test")))
    return out


def stop_all(clients: list[Attacker]) -> list[int]:
    return [a.stop() for a in clients]


def sets(auth: str, *more: str) -> tuple[str, ...]:
    return (*more, *PLAIN_SETS) if auth == "none" else more


# -- the key store ------------------------------------------------------------------------------------------------


def test_first_use_makes_the_pairs_private_and_lists_the_robot_and_goal_client(tmp_path):
    """A fresh store is made 0700 on first use, each secret key file 0600; the robot's and the goal client's public
    keys are listed for the solver and the live-goal endpoint of the same host; a second use loads the same pair."""
    store = KeyStore(tmp_path / "keys")
    robot = store.pair("robot")
    assert (tmp_path / "keys").stat().st_mode & 0o777 == 0o700
    assert store.path("robot", secret=True).stat().st_mode & 0o777 == 0o600
    assert load_public_key(str(tmp_path / "keys" / "robots" / "robot.key"), "t") == robot.public
    client = store.pair("goal_client")
    assert load_public_key(str(tmp_path / "keys" / "goal_clients" / "goal_client.key"), "t") == client.public
    assert store.pair("robot") == robot and store.pair("solver") != robot
    assert not (tmp_path / "keys" / "robots" / "solver.key").exists()


def test_a_store_others_can_open_is_refused_and_the_directory_is_found_in_order(tmp_path, monkeypatch):
    """A store with group or other access fails naming its field; the directory is the config field's, else
    $SIMPPI_KEYS, else ~/.config/simppi/keys."""
    loose = tmp_path / "loose"
    loose.mkdir(mode=0o755)
    loose.chmod(0o755)
    with pytest.raises(ConfigError, match="chmod 700") as err:
        KeyStore(loose, "robot.keys_dir").pair("robot")
    assert err.value.field == "robot.keys_dir" and not (loose / "robot.key_secret").exists()
    monkeypatch.setenv(KEYS_ENV, str(tmp_path / "env"))
    assert keys_dir("/x/y") == Path("/x/y") and keys_dir("") == tmp_path / "env"
    monkeypatch.delenv(KEYS_ENV)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert keys_dir("") == tmp_path / "home" / ".config" / "simppi" / "keys"


def test_auth_settings_are_validated_before_anything_moves():
    """An unknown auth mode, a key store that is not a path, and "none" beside explicit key files fail with the
    field named and what would be valid."""
    from shared.config import load_config

    for override, field in (('server.auth="plain"', "server.auth"), ('robot.goal_auth="off"', "robot.goal_auth"),
                            ("robot.keys_dir=3", "robot.keys_dir")):
        with pytest.raises(ConfigError) as err:
            load_config(overrides=[override])
        assert err.value.field == field
    with pytest.raises(ConfigError, match="curve") as err:
        load_config(overrides=['robot.curve_secret_key="a"', 'robot.curve_server_key="b"', 'robot.auth="none"'])
    assert err.value.field == "robot.auth"


def test_a_missing_solver_key_stops_the_robot_with_one_line_saying_what_to_copy_where(tmp_path):
    """simppi-robot on a host whose store has no solver key exits 2 before anything moves, with one line naming
    the file and the commands that bring it there; the plain mode asked for by name starts with a WARNING."""
    store = tmp_path / "keys"
    proc = subprocess.run([sys.executable, "-m", "robot_side.cli", "--mode", "lockstep", "--duration", "0.1",
                           "--set", f'robot.keys_dir="{store}"'], env=env(), cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error")]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert f"no solver public key at {store / 'solver.key'}" in lines[0]
    assert "simppi-keys export solver solver.key" in lines[0] and "simppi-keys import solver solver.key" in lines[0]
    with pytest.raises(MissingKeyError):
        KeyStore(store).peer("solver", "how")
    plain = subprocess.run([sys.executable, "-m", "robot_side.cli", "--mode", "lockstep", "--duration", "0.1",
                            "--endpoint", f"tcp://127.0.0.1:{free_tcp_port()}", "--set", 'robot.auth="none"',
                            "--set", "robot.startup_timeout_s=0.5"], env=env(), cwd=ROOT, capture_output=True,
                           text=True, timeout=120)
    assert any("WARNING" in line and 'robot.auth = "none"' in line for line in plain.stderr.splitlines())


def test_the_zap_handler_lets_in_a_key_listed_after_it_started(tmp_path):
    """A robot that first starts after the solver lists its key then: the running ZAP handler answers 400 before
    and 200 after, without a restart."""
    from zmq.utils import z85

    store = KeyStore(tmp_path / "keys")
    ctx = zmq.Context()
    zap = ZapHandler(ctx, str(store.listed("robots")))
    req = ctx.socket(zmq.REQ)
    req.linger = 0
    try:
        req.connect("inproc://zeromq.zap.01")
        head = [b"1.0", b"r", b"", b"127.0.0.1", b""]
        public = zmq.curve_keypair()[0]
        assert zap_request(req, head + [b"CURVE", z85.decode(public)]) == b"400"
        robot = store.pair("robot")
        assert zap_request(req, head + [b"CURVE", z85.decode(robot.public)]) == b"200"
    finally:
        zap.stop()
        req.close()
        ctx.destroy(linger=0)


def keys_tool(store: Path, *args: str) -> str:
    proc = subprocess.run([sys.executable, "-m", "shared.keys_cli", "--keys", str(store), *args], env=env(),
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_two_hosts_set_up_with_simppi_keys_are_served(tmp_path):
    """Two stores stand for two hosts: the solver's public key exported from one and imported into the other, the
    robot's exported and authorised the other way; then the robot (its store) is served by the solver (its own)."""
    solver_host, robot_host = tmp_path / "solver_host", tmp_path / "robot_host"
    keys_tool(solver_host, "export", "solver", str(tmp_path / "solver.key"))
    keys_tool(robot_host, "import", "solver", str(tmp_path / "solver.key"))
    keys_tool(robot_host, "export", "robot", str(tmp_path / "robot1.key"))
    keys_tool(solver_host, "authorize", "robot", str(tmp_path / "robot1.key"))
    assert (solver_host / "robots" / "robot1.key").exists() and not (robot_host / "solver.key_secret").exists()
    assert "robots/ (accepted by the solver): robot1.key" in keys_tool(solver_host, "show")
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json", f'server.keys_dir="{solver_host}"')
    try:
        robot = start_robot(endpoint, tmp_path, "lockstep", 0.2, f'robot.keys_dir="{robot_host}"')
        robot.finish(None)
        assert robot.p.returncode == 0, "".join(robot.lines[-20:])
    finally:
        solver.finish(signal.SIGTERM)
    assert read(tmp_path, "robot")[0]["robot"]["on_time_commands"] == 199
    assert solver_summary(tmp_path / "solver.json")["curve"]


def _refused(server: SolverServer, kind: str, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while not server.curve_refused.get(kind) and time.monotonic() < end:
        server.serve_once(50)
    assert server.curve_refused.get(kind), f"no {kind} refusal counted"


def _dealer(ctx: zmq.Context, endpoint: str, pair=None, server_key: bytes | None = None) -> zmq.Socket:
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    if pair is not None:
        sock.curve_secretkey, sock.curve_publickey, sock.curve_serverkey = pair[1], pair[0], server_key
    sock.connect(endpoint)
    sock.send(encode_state(state(0, run=7)))
    return sock


def test_a_first_start_on_a_fresh_store_is_quiet_and_a_refused_robot_is_told_what_to_run(tmp_path, caplog):
    """The one-host first run: the solver starts before any robot has listed its key, which is normal, so the start
    logs no WARNING (one INFO line). A robot of another host whose key nobody listed is refused, and that refusal is
    a WARNING naming the folder and the simppi-keys command that lists it; a plain client's refusal names the auth
    settings. A robot of this host that then lists its key (its first start) is served."""
    store = tmp_path / "keys"
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', f'server.keys_dir="{store}"'])
    caplog.set_level(logging.INFO)
    ctx = zmq.Context()
    server = SolverServer(cfg, StubPlanner(ddq=np.arange(7.0)), context=ctx)
    try:
        robots = str(store / "robots")
        assert [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING] == []
        assert any("no robot key listed in " + robots in r.getMessage() for r in caplog.records
                   if r.levelno == logging.INFO)
        solver_key = load_public_key(str(store / "solver.key"), "test")
        stranger = _dealer(ctx, endpoint, zmq.curve_keypair(), solver_key)  # a key of its own, listed nowhere
        _refused(server, "auth")
        stranger.close()
        plain = _dealer(ctx, endpoint)
        _refused(server, "protocol")
        plain.close()
        warned = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
        assert any(f"its key is not listed in {robots}; for a robot on another host run simppi-keys authorize robot "
                   "FILE here" in w for w in warned), warned
        assert any("a client without CURVE" in w and 'server.auth, robot.auth = "none" only on both sides' in w
                   for w in warned), warned
        assert server.solves == 0
        robot = KeyStore(store).pair("robot")  # this host's robot lists its own key on its first start
        sock = _dealer(ctx, endpoint, (robot.public, robot.secret), solver_key)
        serve_until(server, 1)
        assert reply(sock).seq == 0
        sock.close()
    finally:
        server.close()
        ctx.term()


def test_a_robot_whose_key_the_solver_does_not_list_is_told_what_to_run(tmp_path):
    """The two-host mistake: the robot's store has the solver's public key, the solver's store does not list the
    robot's. The robot process (real, lockstep) says, once, that the solver refused its key and which simppi-keys
    command lists it, its notices say "refused" rather than "no solver reachable", and it ends not served (exit
    status 5) with the same reason; nothing moved."""
    solver_store, robot_store = tmp_path / "gpu", tmp_path / "robot"
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', f'server.keys_dir="{solver_store}"'])
    ctx = zmq.Context()
    server = SolverServer(cfg, StubPlanner(ddq=np.arange(7.0)), context=ctx)  # handshakes need no serve loop
    try:
        subprocess.run([sys.executable, "-m", "shared.keys_cli", "export", "solver", str(tmp_path / "solver.key")],
                       env={**env(), KEYS_ENV: str(solver_store)}, cwd=ROOT, check=True, capture_output=True)
        subprocess.run([sys.executable, "-m", "shared.keys_cli", "import", "solver", str(tmp_path / "solver.key")],
                       env={**env(), KEYS_ENV: str(robot_store)}, cwd=ROOT, check=True, capture_output=True)
        robot = subprocess.run([sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode", "lockstep",
                                "--duration", "1", "--set", f'robot.keys_dir="{robot_store}"', "--set",
                                "robot.startup_timeout_s=6"], env=env(), cwd=ROOT, capture_output=True, text=True,
                               timeout=120)
    finally:
        server.close()
        ctx.term()
    told = (f"simppi-robot: the solver at {endpoint} refused this robot's key (CURVE): on the solver's host run "
            "simppi-keys authorize robot FILE (FILE: this robot's public key, from simppi-keys export robot FILE here)")
    lines = robot.stderr.splitlines()
    assert robot.returncode == 5 and lines.count(told) == 1, robot.stderr
    assert f"simppi-robot: waiting for the solver at {endpoint}: refused in the CURVE handshake after 5 s" in \
        robot.stderr and "no solver reachable yet" not in robot.stderr, robot.stderr
    assert "not served" in lines[-1] and "refused this robot's key" in lines[-1], robot.stderr


# -- no lockout: real processes, attackers at 500 Hz ------------------------------------------------------------


@pytest.mark.parametrize("auth", ["curve", "none"])
def test_attackers_before_the_robot_starts(tmp_path, auth):
    """Attackers send from before the robot starts. CURVE (the default): the robot gets every command (199 on
    time of 200 ticks), one session, no takeover, and the attackers nothing. Plain: the first attacker owns the
    session and the robot is never served (it gives up at its startup timeout)."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json", *sets(auth))
    clients = attackers(endpoint, auth)
    try:
        time.sleep(1.0)  # 500 states each before the robot
        robot = start_robot(endpoint, tmp_path, "lockstep", 0.2, *sets(auth, "robot.startup_timeout_s=4"))
        robot.finish(None)
    finally:
        answers = stop_all(clients)
        solver.finish(signal.SIGTERM)
    sv = solver_summary(tmp_path / "solver.json")
    if auth == "curve":
        assert robot.p.returncode == 0, "".join(robot.lines[-20:])
        assert read(tmp_path, "robot")[0]["robot"]["on_time_commands"] == 199
        assert answers == [0, 0] and sv["sessions"] == 1 and sv["takeovers"] == 0 and sv["solves"] == 200
        assert sv["foreign_client_dropped"] == 0 and sv["curve_refused"] >= 2
    else:
        assert robot.p.returncode != 0 and answers[0] > 0 and sv["takeovers"] == 0
        assert sv["foreign_client_dropped"] > 0, "the robot's states were read and dropped as another client's"


@pytest.mark.parametrize("auth", ["curve", "none"])
def test_attackers_after_a_solver_restart(tmp_path, auth):
    """The solver is killed mid-run, attackers start sending, a new solver comes up on the same endpoint. CURVE: the
    robot resumes (its restart counted), the new solver's only session is the robot's, the attackers get nothing.
    Plain: an attacker wins the new solver's session and the robot stays braked."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver1.json", *sets(auth))
    robot = start_robot(endpoint, tmp_path, "lockstep", 60.0, *sets(auth, "robot.lockstep_timeout_s=1.0"))
    clients: list[Attacker] = []
    try:
        robot.wait_for("first command received")
        time.sleep(0.5)
        solver.p.kill()
        solver.p.wait()
        robot.wait_for("braking")
        clients = attackers(endpoint, auth)
        time.sleep(0.5)  # queued states wait for the new solver, as the robot's reconnect does
        # the robot held (SIGSTOP; lockstep: its clock stops with it) while the new solver comes up, so that the
        # attackers are heard first and the race is not left to chance (the robot's queued state won it in some
        # runs): plain ZeroMQ gives the session to the client heard first, CURVE refuses them whoever comes first
        os.kill(robot.p.pid, signal.SIGSTOP)
        try:
            solver = start_solver(endpoint, tmp_path / "solver2.json", *sets(auth))
            until = time.monotonic() + 5.0
            while clients[0].answers == 0 and time.monotonic() < until and auth == "none":
                time.sleep(0.01)
            time.sleep(0.5)
        finally:
            os.kill(robot.p.pid, signal.SIGCONT)
        if auth == "curve":
            robot.wait_for("commands are back: resuming")
        time.sleep(2.0)
    finally:
        answers = stop_all(clients)
        robot.finish(signal.SIGTERM)
        solver.finish(signal.SIGTERM)
    sv = solver_summary(tmp_path / "solver2.json")
    r = read(tmp_path, "robot")[0]["robot"]
    if auth == "curve":
        assert answers == [0, 0] and sv["sessions"] == 1 and sv["takeovers"] == 0 and sv["clients"] == 1
        assert sv["foreign_client_dropped"] == 0 and sv["curve_refused"] >= 2 and r["solver_restarts"] == 1
        assert sv["solves"] > 20, sv["solves"]
    else:
        assert answers[0] > 0 and sv["foreign_client_dropped"] > 0
        assert not any("commands are back" in line for line in robot.lines)


@pytest.mark.parametrize("auth", ["curve", "none"])
def test_attackers_while_the_robot_pauses(tmp_path, auth):
    """Attackers send from the robot's first command on; the robot is stopped (SIGSTOP) for 1 s, twice the takeover
    time, then continues.
    CURVE: no takeover, the robot is served to its end (its last tick's command on time), the attackers get
    nothing. Plain: an attacker takes over during the pause and the robot gets nothing from then on."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json", *sets(auth))
    # a tick's wait outlasts the pause (1.5 s of wall clock > 1 s): with CURVE no tick times out
    robot = start_robot(endpoint, tmp_path, "lockstep", 60.0, *sets(auth, "robot.lockstep_timeout_s=1.5"))
    clients: list[Attacker] = []
    try:
        robot.wait_for("first command received")  # (a plain attacker sending before this would own the session)
        clients = attackers(endpoint, auth)
        time.sleep(0.5)
        robot.p.send_signal(signal.SIGSTOP)
        time.sleep(1.0)
        robot.p.send_signal(signal.SIGCONT)
        time.sleep(2.0)
    finally:
        answers = stop_all(clients)
        robot.finish(signal.SIGTERM)
        solver.finish(signal.SIGTERM)
    sv = solver_summary(tmp_path / "solver.json")
    r = read(tmp_path, "robot")[0]["robot"]
    if auth == "curve":
        assert answers == [0, 0] and sv["sessions"] == 1 and sv["takeovers"] == 0 and sv["clients"] == 1
        assert sv["foreign_client_dropped"] == 0 and r["brake_events"] == 0 and r["lockstep_timeouts"] == 0
        assert r["deadline_misses"] == 0 and r["on_time_commands"] > 50
    else:
        assert sv["takeovers"] >= 1 and answers[0] > 0 and r["lockstep_timeouts"] > 0
