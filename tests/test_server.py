"""The solver server and the robot link over real ZeroMQ sockets on 127.0.0.1."""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest
import zmq

from robot_side.link import SolverLink
from shared.config import load_config
from shared.errors import ConfigError
from shared.protocol import CommandMsg, StateMsg, Status, decode, encode_command, encode_state
from shared.arms.fr3 import READY_Q
from shared.world import WORLD_MAX_BYTES
from solver_side.planner import Planner
from solver_side.server import SolverServer
from tests.conftest import PLAIN, free_tcp_port, warp_devices


@pytest.fixture
def endpoint():
    return f"tcp://127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def server(endpoint, chain):
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN])
    srv = SolverServer(cfg, Planner(cfg, chain, "cpu"), context=zmq.Context())
    yield srv
    srv.close()
    srv.context.destroy(linger=0)


def state(seq: int, q=READY_Q, run: int = 0) -> StateMsg:
    return StateMsg(seq=seq, t_send_ns=time.monotonic_ns(), q=q, dq=np.zeros(7), goal_pos=[0.65, 0.1, 0.65],
                    goal_quat=[0.0, 1.0, 0.0, 0.0], goal_id=0, run=run)


def connected_dealer(endpoint: str, context: zmq.Context) -> zmq.Socket:
    s = context.socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(endpoint)
    return s


def serve_until(server: SolverServer, solves: int, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while server.solves < solves and time.monotonic() < end:
        server.serve_once(50)
    assert server.solves >= solves


def reply(sock: zmq.Socket, timeout_ms: int = 5000) -> CommandMsg:
    assert sock.poll(timeout_ms), "no reply"
    got = decode(sock.recv(), "command")
    assert got.message is not None, got
    return got.message


def test_state_is_answered_with_its_seq(server, endpoint):
    """A valid state gets a command with the same seq, a finite acceleration and timing fields."""
    sock = connected_dealer(endpoint, server.context)
    sock.send(encode_state(state(3)))
    serve_until(server, 1)
    cmd = reply(sock)
    assert cmd.seq == 3 and np.all(np.isfinite(cmd.ddq))
    assert cmd.t_send_ns >= cmd.t_recv_ns and cmd.solve_us > 0 and 0.064 <= cmd.horizon_s <= 2.555
    assert server.summary()["solve_us"]["count"] == 1
    sock.close()


def test_only_the_newest_queued_state_is_solved(server, endpoint):
    """States queued while the solver was busy are dropped as stale; only the newest is answered."""
    sock = connected_dealer(endpoint, server.context)
    for seq in range(5):
        sock.send(encode_state(state(seq)))
    time.sleep(0.2)  # let all five arrive before the server drains its queue
    serve_until(server, 1)
    assert reply(sock).seq == 4
    assert server.stale_dropped == 4
    assert not sock.poll(100)
    sock.close()


def test_bad_messages_are_rejected_counted_and_serving_goes_on(server, endpoint):
    """Garbage, a wrong type, a NaN state, an oversized and a multi-frame message are all counted; then a good
    state is still answered."""
    sock = connected_dealer(endpoint, server.context)
    good = msgpack.unpackb(encode_state(state(1)))
    sock.send(b"\xc1garbage")
    sock.send(msgpack.packb({**good, "type": "command"}))
    sock.send(msgpack.packb({**good, "q": np.full(7, np.nan).tobytes()}))
    sock.send(b"\x00" * (1024 + WORLD_MAX_BYTES + 1))  # above a state's cap: its fixed fields' and the world's
    sock.send_multipart([b"a", b"b"])
    time.sleep(0.2)
    server.serve_once(50)
    assert server.rejects.total == 5 and server.solves == 0
    assert server.rejects.summary()["by_reason"] == {"not_msgpack": 2, "wrong_type": 1, "non_finite": 1,
                                                     "too_large": 1}
    sock.send(encode_state(state(2)))
    serve_until(server, 1)
    assert reply(sock).seq == 2
    sock.close()


def test_lost_reply_is_counted_and_the_next_client_is_served(server, endpoint):
    """A robot that vanishes before its reply costs a counted failed send, nothing else."""
    gone = connected_dealer(endpoint, server.context)
    gone.send(encode_state(state(0)))
    time.sleep(0.2)
    gone.close()
    time.sleep(0.2)
    serve_until(server, 1)
    assert server.send_failed == 1
    time.sleep(server.cfg.server.session_takeover_s)  # the vanished robot's session is silent long enough
    sock = connected_dealer(endpoint, server.context)
    sock.send(encode_state(state(0, run=1)))  # the next robot is another run
    serve_until(server, 2)
    assert reply(sock).seq == 0
    sock.close()


def test_warm_start_resets_on_new_session_seq_going_back_and_gaps(server, endpoint):
    """A new robot run (another run id, here also on another socket), or a jump past warm_start_max_gap resets the
    warm start (status flag); small gaps (stale drops) do not. (Protocol v2: a seq going back within one run is
    dropped, see test_faults.py; a robot restart is a new run.)"""
    sock = connected_dealer(endpoint, server.context)
    statuses = []
    for run, seq in ((0, 0), (0, 1), (0, 3), (1, 2), (1, 100), (1, 151), (1, 201)):
        sock.send(encode_state(state(seq, run=run)))
        serve_until(server, server.solves + 1)
        statuses.append(reply(sock).status)
    time.sleep(server.cfg.server.session_takeover_s)
    other = connected_dealer(endpoint, server.context)
    other.send(encode_state(state(3, run=2)))
    serve_until(server, server.solves + 1)
    statuses.append(reply(other).status)
    reset = [bool(s & Status.WARM_START_RESET) for s in statuses]
    assert reset == [True, False, False, True, True, True, False, True]
    assert server.warm_start_resets == 5 and server.sessions == 3
    sock.close()
    other.close()


def test_solves_over_budget_are_flagged(endpoint, chain):
    """With a 1 us budget every solve is counted over budget and flagged in its status."""
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN, "server.budget_us=1"])
    srv = SolverServer(cfg, Planner(cfg, chain, "cpu"), context=zmq.Context())
    sock = connected_dealer(endpoint, srv.context)
    sock.send(encode_state(state(0)))
    serve_until(srv, 1)
    assert reply(sock).status & Status.OVER_BUDGET and srv.over_budget == 1
    sock.close()
    srv.close()


# -- the robot's link -------------------------------------------------------------------------------------------


@pytest.fixture
def fake_solver(endpoint):
    """A real ROUTER socket the test drives by hand, standing in the solver's place."""
    ctx = zmq.Context()
    router = ctx.socket(zmq.ROUTER)
    router.setsockopt(zmq.LINGER, 0)
    router.bind(endpoint)
    yield router
    router.close()
    ctx.destroy(linger=0)


def command(seq: int, ddq=None) -> bytes:
    return encode_command(CommandMsg(seq=seq, ddq=np.zeros(7) if ddq is None else ddq, t_recv_ns=1, t_send_ns=2,
                                     solve_us=10.0, horizon_s=0.1, dt2_s=0.001, status=0))


def test_link_collects_on_time_late_and_rejects(fake_solver, endpoint):
    """The link returns the awaited command, keeps the newest late one, and counts garbage."""
    link = SolverLink(endpoint)
    deadline = time.monotonic_ns() + 5_000_000_000
    while not link.send(state(5)):
        time.sleep(0.01)
    identity, payload = fake_solver.recv_multipart()
    assert decode(payload, "state").message.seq == 5
    fake_solver.send_multipart([identity, command(3)])
    fake_solver.send_multipart([identity, b"not msgpack"])
    fake_solver.send_multipart([identity, command(4, np.ones(7))])
    fake_solver.send_multipart([identity, command(6), command(6), command(6)])  # three frames: one message, refused
    fake_solver.send_multipart([identity, command(5, np.full(7, 2.0))])
    seen = []
    got = link.collect(5, deadline, lambda cmd, t: seen.append(cmd.seq) or True)
    assert got.on_time.seq == 5 and got.late.seq == 4 and seen == [3, 4, 5]
    assert link.rejects.total == 2
    assert link.rejects.summary()["by_reason"] == {"not_msgpack": 2}
    got = link.collect(5, time.monotonic_ns() + 20_000_000, lambda cmd, t: True)  # nothing left queued
    assert got.on_time is None and got.late is None and link.received == 3
    link.close()


def test_link_gives_up_at_the_deadline(fake_solver, endpoint):
    """Without an answer the link returns (None, None) once the deadline passes."""
    link = SolverLink(endpoint)
    got = link.collect(1, time.monotonic_ns() + 20_000_000, lambda cmd, t: True)
    assert got.on_time is None and got.late is None
    link.close()


def test_link_send_fails_without_a_solver():
    """With no solver listening a send fails immediately and is counted (nothing queues up)."""
    link = SolverLink(f"tcp://127.0.0.1:{free_tcp_port()}")
    assert not link.send(state(0)) and link.send_failed == 1
    link.close()


def test_dump_has_per_term_totals(endpoint, chain, tmp_path):
    """With a dump file every solve writes its per-term split, consistent with the planner's costs."""
    import io
    import json as _json

    from solver_side.reference import TERM_NAMES

    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN])
    buf = io.StringIO()
    srv = SolverServer(cfg, Planner(cfg, chain, "cpu"), context=zmq.Context(), dump=buf)
    sock = connected_dealer(endpoint, srv.context)
    for seq in range(3):
        sock.send(encode_state(state(seq)))
        serve_until(srv, seq + 1)
        reply(sock)
    lines = [_json.loads(x) for x in buf.getvalue().splitlines()]
    assert [x["seq"] for x in lines] == [0, 1, 2]
    costs, compensated, terms, weights = srv.planner.last_costs()
    last = lines[-1]
    assert set(last["best"]) == set(TERM_NAMES) == set(last["weighted"])
    assert sum(last["best"].values()) == pytest.approx(costs[last["best_sample"]])
    assert 1.0 <= last["effective_samples"] <= cfg.mppi.samples
    sock.close()
    srv.close()


def test_poll_spin_serves_a_state_that_arrives_while_spinning(endpoint, chain):
    """server.poll_spin_us: a state sent 20 ms into serve_once(timeout_ms=0) is served by that same call while
    it spins (200 ms); without the spin the same call returns at once with nothing served."""
    import threading

    for spin_us, served in ((200_000.0, True), (0.0, False)):
        cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN, f"server.poll_spin_us={spin_us}"])
        srv = SolverServer(cfg, Planner(cfg, chain, "cpu"), context=zmq.Context())
        link = SolverLink(endpoint, wait_spin_us=300.0)
        try:
            time.sleep(0.2)  # connected
            sender = threading.Timer(0.02, link.send, args=(state(1),))
            sender.start()
            assert srv.serve_once(timeout_ms=0) is served
            sender.join()
            if not served:
                serve_until(srv, 1)
            got = link.collect(1, time.monotonic_ns() + 5_000_000_000, lambda cmd, t: True)  # spins, then selects
            assert got.on_time is not None and got.on_time.seq == 1
            none = link.collect(2, time.monotonic_ns() + 20_000_000, lambda cmd, t: True)  # nothing comes: deadline
            assert none.on_time is None
        finally:
            link.close()
            srv.close()
            srv.context.destroy(linger=0)


def test_spin_settings_are_checked():
    with pytest.raises(ConfigError, match="server.poll_spin_us"):
        load_config(overrides=["server.poll_spin_us=-1.0"])
    with pytest.raises(ConfigError, match="robot.wait_spin_us"):
        load_config(overrides=["robot.wait_spin_us=5000.0"])  # beyond the 1 ms period


def test_server_and_link_reject_messages_of_another_arm(endpoint):
    """Over real sockets, a solver configured for the planar arm rejects an FR3 state (counted, unanswered), and a
    link of the planar arm rejects a 7-joint command: each as wrong_dof."""
    from shared.arms import build_arm
    from shared.config import planar_config

    cfg = planar_config([f'server.endpoint="{endpoint}"', PLAIN])
    srv = SolverServer(cfg, Planner(cfg, build_arm(cfg.model).kinematic_chain(), "cpu"), context=zmq.Context())
    try:
        sock = connected_dealer(endpoint, srv.context)
        sock.send(encode_state(state(1)))
        end = time.monotonic() + 10.0
        while srv.rejects.total == 0 and time.monotonic() < end:
            srv.serve_once(50)
        assert srv.rejects.summary()["by_reason"] == {"wrong_dof": 1} and srv.solves == 0
        assert not sock.poll(100)
        sock.close()
    finally:
        srv.close()
        srv.context.destroy(linger=0)


def test_link_of_another_arm_rejects_the_commands(fake_solver, endpoint):
    """A link built for 2 joints counts a 7-joint command as wrong_dof and takes a 2-joint one."""
    link = SolverLink(endpoint, dof=2)
    while not link.send(StateMsg(seq=5, t_send_ns=1, q=[0.0, 1.0], dq=[0.0, 0.0], goal_pos=[0.5, 0.4, 0.0],
                                 goal_quat=[1.0, 0.0, 0.0, 0.0], goal_id=0)):
        time.sleep(0.01)
    identity, payload = fake_solver.recv_multipart()
    assert decode(payload, "state", dof=2).message.seq == 5
    fake_solver.send_multipart([identity, command(5)])
    fake_solver.send_multipart([identity, command(5, np.ones(2))])
    got = link.collect(5, time.monotonic_ns() + 5_000_000_000, lambda cmd, t: True)
    assert got.on_time is not None and got.on_time.ddq.tolist() == [1.0, 1.0]
    assert link.rejects.summary()["by_reason"] == {"wrong_dof": 1}
    link.close()


def test_the_garbage_collector_is_off_while_serving_and_restored_after():
    """serve() freezes what exists and disables Python's collector for as long as it serves (a full collection of
    the solver's heap would stall a turn), and restores both when it stops."""
    import gc
    import threading

    from solver_side.stub_planner import StubPlanner

    cfg = load_config(overrides=[f'server.endpoint="tcp://127.0.0.1:{free_tcp_port()}"', PLAIN])
    ctx = zmq.Context()
    server = SolverServer(cfg, StubPlanner(), context=ctx)
    seen = []
    serve_once = server.serve_once

    def watched(*args, **kwargs):
        seen.append((gc.isenabled(), gc.get_freeze_count()))
        if len(seen) >= 3:
            server.stop()
        return serve_once(timeout_ms=1)

    server.serve_once = watched
    try:
        assert gc.isenabled()
        thread = threading.Thread(target=server.serve)
        thread.start()
        thread.join(30)
        assert not thread.is_alive()
        assert len(seen) >= 3 and all(not on and frozen > 0 for on, frozen in seen)
        assert gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        server.close()
        ctx.destroy(linger=0)


@pytest.mark.parametrize("factor", [2.0, 1.0])
def test_a_robot_holding_answers_for_ticks_gets_longer_fine_steps_and_back(factor):
    """mppi.slow_step_factor: a robot whose every 10th state is solved (a solver slower than its tick, in
    realtime) gets plans with fine steps factor x dt1_s after HOLD_WINDOW solves; one whose every state is solved
    (lockstep, or a solver as fast as the tick) gets mppi.dt1_s back; with the factor 1 the step never changes."""
    from solver_side.server import HOLD_WINDOW
    from solver_side.stub_planner import StubPlanner

    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN, f"mppi.slow_step_factor={factor}"])
    ctx = zmq.Context()
    stub = StubPlanner()
    server = SolverServer(cfg, stub, context=ctx)
    dealer = connected_dealer(endpoint, ctx)
    seq = 0

    def solve_with_gap(gap: int, count: int) -> list[float]:
        nonlocal seq
        steps = []
        for _ in range(count):
            seq += gap
            dealer.send(encode_state(state(seq)))
            serve_until(server, server.solves + 1)
            assert reply(dealer).seq == seq
            steps.append(stub.fine_step_s)
        return steps

    try:
        assert solve_with_gap(1, HOLD_WINDOW + 1) == [0.001] * (HOLD_WINDOW + 1)  # every state solved: dt1_s
        held = solve_with_gap(10, 2 * HOLD_WINDOW)
        if factor > 1:  # the median of the last HOLD_WINDOW gaps reaches slow_hold_ticks within the next window
            assert held[-1] == 0.002 and held.index(0.002) < 2 * HOLD_WINDOW
            assert server.summary()["answer_held_ticks"] == 10 and server.summary()["fine_step_changes"] == 1
            back = solve_with_gap(1, 2 * HOLD_WINDOW)
            assert back[0] == 0.002 and back[-1] == 0.001 and server.summary()["fine_step_changes"] == 2
        else:
            assert set(held) == {0.001} and server.summary()["fine_step_changes"] == 0
        # a gap of 3 (< slow_hold_ticks = 4) changes nothing either way
        assert set(solve_with_gap(3, 2 * HOLD_WINDOW)) == {0.001}
    finally:
        dealer.close()
        server.close()
        ctx.destroy(linger=0)


@pytest.mark.parametrize("device", warp_devices())
def test_set_fine_step_plans_as_a_planner_built_with_that_step(chain, rng, device):
    """Planner.set_fine_step(d): the next solves equal (CPU: to the last bit) those of a planner built with
    mppi.dt1_s = d (eq. 16's and eq. 27's dt1 and the sampling's horizons all follow; on CUDA the captured graph is
    captured again), on fresh random states; and back."""
    sets = ['mppi.kernels.precision="float64"', "mppi.samples=16", "mppi.steps=16", "mppi.coarse_steps=4"]
    cfg = load_config(overrides=sets)
    built = Planner(load_config(overrides=[*sets, "mppi.dt1_s=0.002", "robot.period_s=0.002"]), chain, device)
    switched = Planner(cfg, chain, device)
    plain = Planner(cfg, chain, device)
    if device == "cpu":
        same = np.testing.assert_array_equal
    else:  # the GPU's reductions may round differently run to run
        def same(a, b):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    goal_rot = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    switched.set_fine_step(0.002)
    assert switched.fine_step_s == 0.002
    for _ in range(3):
        q = np.asarray(READY_Q) + rng.uniform(-0.2, 0.2, 7)
        dq = rng.uniform(-0.5, 0.5, 7)
        goal = rng.uniform([0.3, -0.3, 0.3], [0.6, 0.3, 0.7])
        a, b = built.solve(q, dq, goal, goal_rot), switched.solve(q, dq, goal, goal_rot)
        same(a.ddq, b.ddq)
        same([a.horizon_s, a.dt2_s, a.min_cost], [b.horizon_s, b.dt2_s, b.min_cost])
        assert a.horizon_s != plain.solve(q, dq, goal, goal_rot).horizon_s  # the step does change the plan
    switched.set_fine_step(0.001)
    plain.reset()
    switched.reset()
    q = np.asarray(READY_Q)
    same(switched.solve(q, np.zeros(7), goal, goal_rot).ddq, plain.solve(q, np.zeros(7), goal, goal_rot).ddq)


def test_slow_fine_step_config_is_checked():
    for sets, field in ((["mppi.slow_step_factor=0.5"], "mppi.slow_step_factor"),
                        (["mppi.dt1_s=0.1", "mppi.slow_step_factor=20.0"], "mppi.slow_step_factor"),
                        (["mppi.slow_hold_ticks=1"], "mppi.slow_hold_ticks")):
        with pytest.raises(ConfigError) as err:
            load_config(overrides=sets)
        assert err.value.field == field
    assert load_config(overrides=["mppi.slow_step_factor=1.0"]).mppi.slow_step_factor == 1.0


def test_a_robots_backlog_is_no_flood_but_a_faster_client_is_warned_of(caplog):
    """Behind a solver slower than its tick a robot's states queue up, about one a tick: past the per-turn decode
    share they are dropped unread (flood_dropped) without a warning; a client sending far more than one message a
    tick since the last turn is warned of (flood_warnings)."""
    from solver_side.stub_planner import StubPlanner

    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN, "server.client_decodes=4"])
    ctx = zmq.Context()
    server = SolverServer(cfg, StubPlanner(), context=ctx)
    robot = connected_dealer(endpoint, ctx)
    robot.setsockopt(zmq.SNDHWM, 0)
    try:
        robot.send(encode_state(state(0, run=1)))
        serve_until(server, 1)
        reply(robot)
        time.sleep(0.012)  # 12 ticks
        for seq in range(1, 11):  # ten ticks' states: a slow solver's ordinary backlog
            robot.send(encode_state(state(seq, run=1)))
        time.sleep(0.05)
        assert server.serve_once(100) and reply(robot).seq == 10
        assert server.flood_dropped > 0 and server.flood_warnings == 0
        assert "sends faster" not in caplog.text
        for seq in range(11, 411):  # 400 states within a few ticks
            robot.send(encode_state(state(seq, run=1)))
        time.sleep(0.05)
        server.serve_once(100)
        assert server.flood_warnings > 0 and server.summary()["flood_warnings"] == server.flood_warnings
    finally:
        robot.close()
        server.close()
        ctx.destroy(linger=0)
