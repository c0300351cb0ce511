"""The solver server for many robots (solver_side/fleet_server.py) over real ZeroMQ sockets on 127.0.0.1: each
robot its own session and answer, the states of a turn solved as one batch, and isolation: one robot's bad,
late, flooding or missing states neither delay nor change another's answer (each answer is checked bit for bit
against a single-robot planner fed that robot's states alone)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq

from shared.config import load_config
from shared.errors import ConfigError
from shared.geometry import rotation_from_quat_wxyz
from shared.protocol import StateMsg, Status, encode_state
from shared.arms.fr3 import READY_Q
from solver_side.fleet import FleetPlanner
from solver_side.fleet_server import FleetServer
from solver_side.planner import Planner
from tests.conftest import PLAIN, free_tcp_port
from tests.test_server import connected_dealer, reply

ROBOTS = 2


@pytest.fixture
def endpoint():
    return f"tcp://127.0.0.1:{free_tcp_port()}"


def make_cfg(endpoint, *more):
    return load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN, 'mppi.kernels.precision="float64"',
                                  "mppi.slow_step_factor=1.0", *more])


@pytest.fixture
def fleet_server(endpoint, chain):
    cfg = make_cfg(endpoint)
    srv = FleetServer(cfg, FleetPlanner(cfg, chain, ROBOTS, "cpu"), context=zmq.Context())
    yield srv
    srv.close()
    srv.context.destroy(linger=0)


GOALS = ([0.65, 0.1, 0.65], [0.4, -0.3, 0.5], [0.5, 0.3, 0.3])


def robot_state(robot: int, seq: int, rng, run: int | None = None) -> StateMsg:
    """Robot ``robot``'s state number ``seq``: its own goal and run id, a configuration near the ready pose."""
    q = np.asarray(READY_Q) + rng.normal(0.0, 0.05, 7)
    return StateMsg(seq=seq, t_send_ns=time.monotonic_ns(), q=q, dq=rng.normal(0.0, 0.1, 7),
                    goal_pos=GOALS[robot], goal_quat=[0.0, 1.0, 0.0, 0.0], goal_id=0,
                    run=1000 + robot if run is None else run)


class Alone:
    """A single-robot planner fed one robot's states as the server solves them (a new run resets it)."""

    def __init__(self, cfg, chain) -> None:
        self.planner = Planner(cfg, chain, "cpu")
        self.run = None

    def solve(self, s: StateMsg) -> np.ndarray:
        if s.run != self.run:
            self.planner.reset()
            self.run = s.run
        self.planner.set_world(s.world, s.world_rev)
        return self.planner.solve(s.q, s.dq, s.goal_pos, rotation_from_quat_wxyz(s.goal_quat), s.goal_vel).ddq


def serve_turn(server, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while not server.serve_once(50):
        assert time.monotonic() < end, "nothing served"


def test_two_robots_each_get_their_own_answer_from_one_batch(fleet_server, endpoint, chain, rng):
    """Two robots' states queued together are solved in one batched solve; each reply carries its own seq and
    run and is what a single-robot planner answers to that robot's states alone, over several turns."""
    socks = [connected_dealer(endpoint, fleet_server.context) for _ in range(ROBOTS)]
    alone = [Alone(fleet_server.cfg, chain) for _ in range(ROBOTS)]
    for seq in range(4):
        states = [robot_state(r, seq, rng) for r in range(ROBOTS)]
        for sock, s in zip(socks, states, strict=True):
            sock.send(encode_state(s))
        time.sleep(0.1)  # both arrive before the turn
        serve_turn(fleet_server)
        for r, (sock, s) in enumerate(zip(socks, states, strict=True)):
            cmd = reply(sock)
            assert (cmd.seq, cmd.run) == (seq, s.run)
            assert bool(cmd.status & Status.WARM_START_RESET) == (seq == 0)
            np.testing.assert_array_equal(cmd.ddq, alone[r].solve(s))
    summary = fleet_server.summary()
    assert summary["batch_sizes"] == {"2": 4} and summary["solves"] == 8 and summary["robots"] == 2
    assert [p["solves"] for p in summary["per_robot"]] == [4, 4] and summary["sessions"] == 2
    for sock in socks:
        sock.close()


def test_a_missing_or_late_robot_neither_delays_nor_changes_the_other(fleet_server, endpoint, chain, rng):
    """Robot 1 sends once, then nothing (missing), then a state that comes after robot 0's turn (late): every
    turn with robot 0's state answers it at once, without waiting for robot 1, and the answers are those of
    robot 0 alone; robot 1's one solve is its own alone."""
    socks = [connected_dealer(endpoint, fleet_server.context) for _ in range(ROBOTS)]
    alone = [Alone(fleet_server.cfg, chain) for _ in range(ROBOTS)]
    for seq in range(6):
        s0 = robot_state(0, seq, rng)
        socks[0].send(encode_state(s0))
        if seq == 0:
            s1 = robot_state(1, 0, rng)
            socks[1].send(encode_state(s1))
        time.sleep(0.05)
        serve_turn(fleet_server)  # one turn: robot 0's state is served by it, whatever robot 1 does
        if seq == 0:
            np.testing.assert_array_equal(reply(socks[1]).ddq, alone[1].solve(s1))
        cmd = reply(socks[0])
        assert cmd.seq == seq
        np.testing.assert_array_equal(cmd.ddq, alone[0].solve(s0))
        if seq == 3:  # late: robot 1's next state comes after robot 0's turn; it is served on its own next turn
            late = robot_state(1, 1, rng)
            socks[1].send(encode_state(late))
            time.sleep(0.05)
            serve_turn(fleet_server)
            np.testing.assert_array_equal(reply(socks[1]).ddq, alone[1].solve(late))
    per_robot = fleet_server.summary()["per_robot"]
    assert [p["solves"] for p in per_robot] == [6, 2]
    assert fleet_server.summary()["batch_sizes"] == {"1": 6, "2": 1}
    for sock in socks:
        sock.close()


def test_bad_messages_of_one_robot_change_no_other_answer(fleet_server, endpoint, chain, rng):
    """Robot 1 sends garbage, a NaN state, a state of a wrong arm and a multi-frame message between its good
    ones: all counted and dropped; robot 0's answers are its own alone, every turn; robot 1's good states are
    served."""
    socks = [connected_dealer(endpoint, fleet_server.context) for _ in range(ROBOTS)]
    alone = [Alone(fleet_server.cfg, chain) for _ in range(ROBOTS)]
    bad = []
    good1 = msgpack.unpackb(encode_state(robot_state(1, 0, rng)))
    for seq in range(3):
        s0, s1 = robot_state(0, seq, rng), robot_state(1, seq, rng)
        socks[0].send(encode_state(s0))
        socks[1].send(encode_state(s1))
        for junk in (b"\xc1garbage", msgpack.packb({**good1, "q": np.full(7, np.nan).tobytes()}),
                     msgpack.packb({**good1, "q": np.zeros(6).tobytes()})):
            socks[1].send(junk)
            bad.append(junk)
        socks[1].send_multipart([b"a", b"b"])
        time.sleep(0.1)
        serve_turn(fleet_server)
        np.testing.assert_array_equal(reply(socks[0]).ddq, alone[0].solve(s0))
        np.testing.assert_array_equal(reply(socks[1]).ddq, alone[1].solve(s1))
    assert fleet_server.rejects.total == 4 * 3
    for sock in socks:
        sock.close()


def test_a_flooding_robot_costs_the_other_nothing(fleet_server, endpoint, chain, rng):
    """Robot 1 floods 300 states a turn: its work per turn stays bounded (the rest dropped unread, counted), one
    solve of its newest per turn; robot 0 is answered every turn with its own alone answer."""
    socks = [connected_dealer(endpoint, fleet_server.context) for _ in range(ROBOTS)]
    alone = Alone(fleet_server.cfg, chain)
    seq1 = 0
    for seq in range(3):
        s0 = robot_state(0, seq, rng)
        for _ in range(300):
            socks[1].send(encode_state(robot_state(1, seq1, rng)))
            seq1 += 1
        socks[0].send(encode_state(s0))
        time.sleep(0.2)
        serve_turn(fleet_server)
        cmd = reply(socks[0])
        assert cmd.seq == seq
        np.testing.assert_array_equal(cmd.ddq, alone.solve(s0))
    s = fleet_server.summary()
    assert s["flood_dropped"] > 0 and s["per_robot"][1]["solves"] <= 3 and s["per_robot"][0]["solves"] == 3
    for sock in socks:
        sock.close()


def test_slots_are_held_by_live_robots_and_taken_over_after_silence(endpoint, chain, rng):
    """With both slots live a third client is dropped and counted; once a robot falls silent past
    server.session_takeover_s, the newcomer takes its slot with a fresh warm start, and the other robot's slot and
    warm start are untouched."""
    cfg = make_cfg(endpoint, "server.session_takeover_s=0.3")
    srv = FleetServer(cfg, FleetPlanner(cfg, chain, ROBOTS, "cpu"), context=zmq.Context())
    try:
        socks = [connected_dealer(endpoint, srv.context) for _ in range(3)]
        for seq in range(2):
            for r in range(3):
                socks[r].send(encode_state(robot_state(r, seq, rng)))
            time.sleep(0.1)
            serve_turn(srv)
            for r in range(2):
                assert reply(socks[r]).seq == seq
        assert srv.foreign_client_dropped >= 1 and not socks[2].poll(100)
        time.sleep(0.4)  # robots 1 and 2 silent past the takeover time; robot 0 keeps sending
        socks[0].send(encode_state(robot_state(0, 2, rng)))
        socks[2].send(encode_state(robot_state(2, 2, rng)))
        time.sleep(0.1)
        serve_turn(srv)
        assert not reply(socks[0]).status & Status.WARM_START_RESET  # robot 0 keeps its warm start
        cmd = reply(socks[2])
        assert cmd.seq == 2 and cmd.status & Status.WARM_START_RESET
        assert srv.takeovers == 1 and srv.summary()["per_robot"][1]["clients"] == 2
        for sock in socks:
            sock.close()
    finally:
        srv.close()
        srv.context.destroy(linger=0)


def test_robots_setting_is_checked():
    with pytest.raises(ConfigError, match="server.robots"):
        load_config(overrides=["server.robots=0"])
    with pytest.raises(ConfigError, match="server.robots"):
        load_config(overrides=["server.robots=65"])
    out = subprocess.run([sys.executable, "-m", "solver_side.cli", "--robots", "2", "--method", "spline",
                          "--device", "cpu", "--set", PLAIN], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "mppi.method" in out.stderr and "single_instance" in out.stderr


def test_fleet_figures_pool_every_robot():
    """The fleet's command ages are pooled from the robots' by-age counts and its round trips from their ticks."""
    from harness.fleet_loopback import fleet_figures, fleet_goals

    robots = [{"command_age_ticks": {"by_age": {"0": 90, "1": 10}}, "deadline_misses": 1, "brake_events": 0,
               "converged": True, "convergence_time_s": 1.5},
              {"command_age_ticks": {"by_age": {"1": 50, "3": 50}}, "deadline_misses": 2, "brake_events": 1,
               "converged": False, "convergence_time_s": None}]
    f = fleet_figures(robots, [np.full(100, 200.0), np.full(100, 400.0)])
    assert f["command_age_ticks"] == {"count": 200, "p50": 1, "p99": 3, "max": 3}
    assert f["rtt_us"]["count"] == 200 and f["rtt_us"]["p50"] == pytest.approx(300.0) and f["rtt_us"]["max"] == 400
    assert (f["deadline_misses"], f["brake_events"], f["converged"], f["worst_convergence_time_s"]) == (3, 1, 1, 1.5)
    goals = fleet_goals(4)
    assert len({g[:3] for g in goals}) == 4 and all(len(g) == 7 for g in goals)


def test_fleet_loopback_two_robots_lockstep(tmp_path):
    """scripts/loopback_sim.py --robots 2 in lockstep: one solver process (two robot slots) and two robot
    processes, each its own goal; both served for every tick, each by its own slot, in batches (about 30 s on the
    2-core development machine, most of it three processes starting)."""
    out = tmp_path / "fleet.json"
    run = subprocess.run([sys.executable, "scripts/loopback_sim.py", "--robots", "2", "--mode", "lockstep",
                          "--duration", "0.1", "--device", "cpu", "--json", str(out)], capture_output=True, text=True,
                         timeout=600, cwd=Path(__file__).resolve().parents[1])
    assert run.returncode == 0, run.stderr[-3000:]
    s = json.loads(out.read_text())
    ticks = [r["ticks"] for r in s["robots"]]
    assert ticks == [100, 100] and s["fleet"]["brake_events"] == 0
    sv = s["solver"]
    assert sv["robots"] == 2 and sv["solves"] >= 200 and [p["solves"] for p in sv["per_robot"]] == [100, 100]
    assert sv["rejected"] == 0 and sv["foreign_client_dropped"] == 0
    assert s["robots"][0]["goal"] != s["robots"][1]["goal"]
    assert "fleet : lockstep" in run.stdout and "batched solves" in run.stdout


@pytest.mark.skipif(not zmq.has("curve"), reason="this libzmq has no CURVE (built without libsodium)")
def test_curve_robots_each_get_a_slot_of_their_own_key(chain, tmp_path, rng):
    """With CURVE on, two listed robots (each its own key pair) hold a slot each, keyed by their public keys; an
    unlisted client never gets a connection, so it takes no slot and gets no command."""
    from shared.protocol import generate_key_pair
    from tests.test_curve import client

    for name in ("solver", "robot1", "robot2", "stranger"):
        generate_key_pair(str(tmp_path), name)
    (tmp_path / "robots").mkdir()
    for name in ("robot1", "robot2"):
        (tmp_path / "robots" / f"{name}.key").write_text((tmp_path / f"{name}.key").read_text())
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', 'mppi.kernels.precision="float64"',
                                 f'server.curve_secret_key="{tmp_path / "solver.key_secret"}"',
                                 f'server.curve_authorized_keys="{tmp_path / "robots"}"'])
    srv = FleetServer(cfg, FleetPlanner(cfg, chain, ROBOTS, "cpu"), context=zmq.Context())
    try:
        socks = [client(srv.endpoint, srv.context, tmp_path, name) for name in ("robot1", "robot2", "stranger")]
        for seq in range(2):
            for r, sock in enumerate(socks):
                try:  # (the refused stranger has no connection: its send would wait for one)
                    sock.send(encode_state(robot_state(r, seq, rng)), zmq.NOBLOCK)
                except zmq.Again:
                    assert r == 2
            time.sleep(0.2)
            serve_turn(srv)
            for sock in socks[:2]:
                assert reply(sock).seq == seq
        assert not socks[2].poll(200) and srv.foreign_client_dropped == 0
        users = {key[1] for key in srv._slot_of}
        assert len(users) == 2 and "" not in users  # each slot's client carries its own CURVE public key
        assert [p["solves"] for p in srv.summary()["per_robot"]] == [2, 2]
        for sock in socks:
            sock.close()
    finally:
        srv.close()
        srv.context.destroy(linger=0)


def test_the_fleet_server_waits_as_the_single_server_does(tmp_path, chain, caplog):
    """The fleet server's turn begins with the single server's wait (SolverServer._wait): a client it refuses in
    the CURVE handshake is counted, and the first refusal of a kind is a WARNING with what to run (the single
    server's hint), not a bare count."""
    import logging

    from shared.protocol import load_public_key

    store = tmp_path / "keys"
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', f'server.keys_dir="{store}"',
                                 'mppi.kernels.precision="float64"', "mppi.samples=16"])
    caplog.set_level(logging.WARNING)
    ctx = zmq.Context()
    srv = FleetServer(cfg, FleetPlanner(cfg, chain, ROBOTS, "cpu"), context=ctx)
    stranger = ctx.socket(zmq.DEALER)  # a key of its own, listed nowhere
    try:
        public, secret = zmq.curve_keypair()
        stranger.setsockopt(zmq.LINGER, 0)
        stranger.curve_secretkey, stranger.curve_publickey = secret, public
        stranger.curve_serverkey = load_public_key(str(store / "solver.key"), "test")
        stranger.connect(endpoint)
        stranger.send(encode_state(robot_state(0, 0, np.random.default_rng(0))))
        end = time.monotonic() + 10.0
        while not srv.curve_refused.get("auth") and time.monotonic() < end:
            srv.serve_once(50)
        assert srv.curve_refused.get("auth") and srv.solves == 0
        warned = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
        assert any(f"its key is not listed in {store / 'robots'}" in w for w in warned), warned
    finally:
        stranger.close()
        srv.close()
        ctx.destroy(linger=0)
