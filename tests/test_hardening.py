"""Issue 13, with real processes and sockets: bad inputs and exit status, Ctrl-C / SIGTERM / SIGKILL and the
data, the envelope under unstable law settings, fair receiving under a flood, the live-goal endpoint's CURVE,
per-tick bound and size cap, CURVE refusals counted on both endpoints, and the key files."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
import zmq

from robot_side.control_law import ControlLaw
from robot_side.goal_client import GoalClient
from robot_side.goal_server import GoalServer
from robot_side.plants.mujoco_plant import MujocoPlant
from robot_side.recording import read_recording
from robot_side.safety import SafetyEnvelope
from shared.config import BrakeConfig, LawConfig, load_config
from shared.goal_protocol import REQUEST_TYPES, decode_reply, encode_request
from shared.goals import Goal, GoalSchedule
from shared.keystore import ServerCurve
from shared.protocol import encode_state, generate_key_pair, load_public_key, load_secret_key
from shared.arms.fr3 import READY_Q
from solver_side.planner import Planner
from solver_side.server import SolverServer
from tests.conftest import PLAIN, free_tcp_port
from tests.test_e2e import ROOT, env
from tests.test_faults import Proc, start_solver
from tests.test_server import connected_dealer, reply, serve_until, state

HAS_CURVE = zmq.has("curve")


def robot_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robot_side.cli", *args], env=env(), cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def one_line_error(proc: subprocess.CompletedProcess, *words: str) -> None:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


# -- bad inputs: one line, exit 2, before anything moves ------------------------------------------------------------

def test_bad_inputs_get_one_line_and_exit_2(tmp_path):
    bad_utf8 = tmp_path / "bad.toml"
    bad_utf8.write_bytes(b"[robot]\nmode = \"\xff\xfe\"\n")
    shape = tmp_path / "shape.toml"
    shape.write_text("goal = [1, 2]\n")
    table = tmp_path / "table.toml"
    table.write_text("[goal]\nt = 0.0\nposition = [0.5, 0, 0.5]\nquaternion = [0, 1, 0, 0]\n")
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    ctx = zmq.Context()
    busy = ctx.socket(zmq.REP)  # a goal endpoint that another socket holds
    busy.setsockopt(zmq.LINGER, 0)
    busy_endpoint = f"tcp://127.0.0.1:{busy.bind_to_random_port('tcp://127.0.0.1')}"
    cases = [
        (["--config", str(bad_utf8)], ("--config", "UTF-8")),
        (["--config", str(tmp_path)], ("--config", "directory")),
        (["--goals", str(tmp_path)], ("--goals", "directory")),
        (["--goals", str(shape)], ("goal[0]",)),
        (["--goals", str(table)], ("--goals",)),
        (["--duration", "inf"], ("--duration",)),
        (["--duration", "nan"], ("--duration",)),
        (["--json", str(blocker / "out.json")], ("--json",)),
        (["--trace", str(tmp_path)], ("--trace", "directory")),
        (["--record", str(blocker / "r.mcap")], ("--record",)),
        (["--set", "law.kp=1e4"], ("law.kp", "positive velocity feedback")),
        (["--set", "law.kv=0.0"], ("law.kv", "never moves")),  # as written, kv = 0 leaves tau = h(q, dq)
        (["--set", 'law.form="integrated_reference"', "--set", "law.kv=5000"], ("law.kv",)),
        (["--start-q", "3.0", "0", "0", "-2", "0", "1.5", "0.7"], ("robot.start_q", "joint 1")),
        (["--goal", "100", "0", "0.5", "0", "1", "0", "0"], ("goal[0].position",)),
        (["--set", "server.session_takeover_s=0"], ("server.session_takeover_s",)),
        (["--set", "robot.goal_requests_per_tick=0"], ("robot.goal_requests_per_tick",)),
        (["--set", 'robot.period_s="abc"'], ("robot.period_s",)),
        (["--goal-endpoint", busy_endpoint], ("robot.goal_endpoint", "in use")),  # not an AttributeError
        (["--goal-endpoint", f"tcp://127.0.0.1:{free_tcp_port()}", "--set",
          f'robot.goal_curve_secret_key="{tmp_path / "none.key_secret"}"', "--set",
          f'robot.goal_curve_authorized_keys="{tmp_path}"'], ("robot.goal_curve_secret_key",)),
    ]
    for args, words in cases:
        one_line_error(robot_cli("--endpoint", f"tcp://127.0.0.1:{free_tcp_port()}", "--duration", "1", *args),
                       *words)
    busy.close()
    ctx.term()
    solver = subprocess.run([sys.executable, "-m", "solver_side.cli", "--device", "cpu", "--dump",
                             str(blocker / "d.jsonl")], env=env(), cwd=ROOT, capture_output=True, text=True,
                            timeout=120)
    one_line_error(solver, "--dump")


def test_keygen_writes_0600_atomically_and_refuses_to_overwrite(tmp_path):
    public, secret = generate_key_pair(str(tmp_path), "robot1")
    assert stat.S_IMODE(os.stat(secret).st_mode) == 0o600
    before = Path(secret).read_text()
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "keygen.py"), str(tmp_path), "robot1"], env=env(),
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    one_line_error(proc, "--force")
    assert Path(secret).read_text() == before
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "keygen.py"), str(tmp_path), "robot1", "--force"],
                          env=env(), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and Path(secret).read_text() != before
    assert stat.S_IMODE(os.stat(secret).st_mode) == 0o600 and not list(tmp_path.glob("*.tmp"))
    keys = load_secret_key(secret, "test")
    assert load_public_key(public, "test") == keys.public


# -- Ctrl-C, SIGTERM, SIGKILL: nothing lost --------------------------------------------------------------------------

def _robot_in_own_group(endpoint: str, tmp: Path, *extra: str) -> Proc:
    """The robot in a process group of its own (as a terminal runs it), so a signal can go to the whole group."""
    return Proc("robot_side.cli", "--endpoint", endpoint, "--mode", "lockstep", "--duration", "60", "--json",
                str(tmp / "robot.json"), "--trace", str(tmp / "robot.npz"), "--record", str(tmp / "run.mcap"),
                "--log-level", "INFO", *extra, prefix=("setsid",))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_the_whole_process_group_loses_nothing(tmp_path, sig):
    """SIGINT (a Ctrl-C) or SIGTERM to the robot's whole process group, recording writer included, mid-run: the
    robot brakes to rest and exits 1 (stopped early), and --json, --trace and the recording are complete."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json")
    robot = _robot_in_own_group(endpoint, tmp_path)
    try:
        robot.wait_for("first command received")
        time.sleep(1.0)
        os.killpg(robot.p.pid, sig)  # setsid: the robot leads its group
        robot.finish(None)
    finally:
        solver.finish(signal.SIGTERM)
    summary = json.loads((tmp_path / "robot.json").read_text())
    braked = summary["robot"]["brake_events"] > 0  # a watchdog brake on a loaded machine makes it 3
    assert robot.p.returncode == (3 if braked else 1), "".join(robot.lines[-20:])
    assert summary["aborted"] == "stopped by signal" and summary["robot"]["exit_brake"]["at_rest"]
    ticks = summary["robot"]["ticks"]
    trace = np.load(tmp_path / "robot.npz")
    assert ticks > 50 and len(trace["t_s"]) == ticks
    rec = read_recording(tmp_path / "run.mcap")
    assert len(rec["ticks"]["t_s"]) == ticks and rec["summary"]["robot"]["ticks"] == ticks
    assert rec["summary"]["recording"]["rows_dropped"] == 0


def test_sigterm_ends_a_lockstep_wait_for_a_stalled_solver(tmp_path):
    """A lockstep robot whose solver stalls (SIGSTOP) waits up to robot.lockstep_timeout_s for a command; SIGTERM
    ends that wait at once: here the timeout is 600 s and the robot must exit, braked to rest with its data, long
    before it (before, Python resumed the interrupted select with its remaining timeout)."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json")
    robot = _robot_in_own_group(endpoint, tmp_path, "--set", "robot.lockstep_timeout_s=600")
    try:
        robot.wait_for("first command received")
        time.sleep(0.5)
        solver.p.send_signal(signal.SIGSTOP)
        time.sleep(0.5)  # the robot is now inside a tick's wait
        robot.p.send_signal(signal.SIGTERM)
        robot.finish(None, timeout_s=60.0)  # a generous bound for this machine; the stall would last 600 s
    finally:
        solver.p.send_signal(signal.SIGCONT)
        solver.finish(signal.SIGTERM)
    summary = json.loads((tmp_path / "robot.json").read_text())
    assert summary["aborted"] == "stopped by signal", summary["aborted"]
    assert summary["robot"]["lockstep_timeouts"] == 0  # the interrupted wait is not counted as a timeout
    assert summary["robot"]["exit_brake"]["at_rest"]


def test_ctrl_c_while_starting_up_is_one_line_and_nothing_moves(tmp_path):
    """A Ctrl-C to the robot's process group before the solver ever answers (no solver there): no traceback, and
    either exit 130 (it came during the imports, before the robot's own signal handling: run_main's one line) or
    exit 1 with a --json that says it stopped before the first answer and counts 0 ticks."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"  # nobody listens
    robot = subprocess.Popen([sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode",
                              "lockstep", "--duration", "1", "--json", str(tmp_path / "robot.json")], env=env(),
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    time.sleep(4.0)
    os.killpg(robot.pid, signal.SIGINT)
    out, err = robot.communicate(timeout=60)
    assert "Traceback" not in err, err
    if robot.returncode == 130:
        assert "interrupted (Ctrl-C) while starting up" in err, err
    else:
        assert robot.returncode == 1, out + err
        summary = json.loads((tmp_path / "robot.json").read_text())
        assert summary["robot"]["ticks"] == 0 and "before the solver's first answer" in summary["aborted"]


def test_run_main_turns_an_early_keyboard_interrupt_into_exit_130(capsys):
    from shared.cli import INTERRUPTED_EXIT, run_main

    def main(argv):
        raise KeyboardInterrupt

    assert run_main(main, []) == INTERRUPTED_EXIT == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted (Ctrl-C)" in err


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def test_after_sigkill_of_the_robot_the_writer_closes_a_readable_file_and_exits(tmp_path):
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json")
    robot = _robot_in_own_group(endpoint, tmp_path)
    try:
        robot.wait_for("first command received")
        time.sleep(3.0)  # lockstep: ticks come at the solver's pace, about 40 per second on a loaded 2-core machine
        robot_pid = robot.p.pid
        writers = [p for p in _children(robot_pid)
                   if b"robot_side.recording" in Path(f"/proc/{p}/cmdline").read_bytes()]
        assert len(writers) == 1
        os.kill(robot_pid, signal.SIGKILL)
        robot.finish(None)
        end = time.monotonic() + 60
        while Path(f"/proc/{writers[0]}").exists() and time.monotonic() < end:
            time.sleep(0.05)
        assert not Path(f"/proc/{writers[0]}").exists(), "the writer is still running"
    finally:
        solver.finish(signal.SIGTERM)
    rec = read_recording(tmp_path / "run.mcap")
    assert len(rec["ticks"]["t_s"]) > 50 and "killed" in rec["summary"]["aborted"]


# -- exit status and flagged goals -----------------------------------------------------------------------------------

def test_clean_run_exits_0_and_a_goal_beyond_reach_is_flagged(tmp_path):
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json")
    try:
        clean = robot_cli("--endpoint", endpoint, "--mode", "lockstep", "--duration", "0.05", "--json",
                          str(tmp_path / "a.json"))
        far = robot_cli("--endpoint", endpoint, "--mode", "lockstep", "--duration", "0.05", "--json",
                        str(tmp_path / "b.json"), "--goal", "1.2", "0", "0.5", "0", "1", "0", "0")
    finally:
        solver.finish(signal.SIGTERM)
    assert clean.returncode == 0, clean.stderr
    assert json.loads((tmp_path / "a.json").read_text())["goals_beyond_reach"] == []
    assert far.returncode == 0 and "beyond the arm's reach" in far.stderr
    assert json.loads((tmp_path / "b.json").read_text())["goals_beyond_reach"] == [0]


def test_a_robot_that_is_never_served_has_its_own_exit_status(tmp_path):
    """No solver at the endpoint: the robot gives up after robot.startup_timeout_s with one line and exit 5 (not
    2, which is for bad input), nothing moved, and its JSON is written."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    proc = robot_cli("--endpoint", endpoint, "--mode", "lockstep", "--duration", "1", "--json",
                     str(tmp_path / "robot.json"), "--set", "robot.startup_timeout_s=0.5")
    assert proc.returncode == 5, proc.stderr
    assert "not served" in proc.stderr and "Traceback" not in proc.stderr
    assert json.loads((tmp_path / "robot.json").read_text())["robot"]["ticks"] == 0


def test_a_robot_waiting_for_its_solver_says_so(tmp_path):
    """No solver at the endpoint: every 5 s of the wait one line on stderr names the endpoint, the time waited and
    the limit; then the robot gives up (exit 5) as without the notice."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    proc = robot_cli("--endpoint", endpoint, "--mode", "lockstep", "--duration", "1", "--set",
                     "robot.startup_timeout_s=6.0")
    assert proc.returncode == 5, proc.stderr
    notices = [line for line in proc.stderr.splitlines() if "waiting for the solver" in line]
    assert notices == [f"simppi-robot: waiting for the solver at {endpoint}: no solver reachable yet after 5 s "
                       "(gives up after robot.startup_timeout_s = 6 s; nothing has moved)"]


# -- the envelope whatever the law's settings -------------------------------------------------------------------------

@pytest.mark.parametrize("guarded", [True, False])
def test_realised_velocity_guard_bounds_an_unstable_law(model, guarded):
    """kp = 1e4 in the as-written form (positive velocity feedback; Config refuses it, the envelope must hold
    anyway) under a hostile +1000 rad/s^2 command for 2 s in MuJoCo: with the realised-velocity guard every joint
    stays inside its limits and below dq_max; without it (the law's output unbounded) they do not."""
    cfg = load_config()
    plant = MujocoPlant(model, cfg.plant)
    plant.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    law = ControlLaw(model, LawConfig(kp=1e4, kv=1000.0), BrakeConfig(), 0.001)
    env_ = SafetyEnvelope(model, cfg.safety, 0.001, dynamics=law.dynamics)
    plant.reset(np.array(READY_Q))
    lim = model.limits
    qs, dqs = [], []
    for _ in range(2000):
        q, dq, _ = plant.read()
        ddq = np.full(7, 1000.0)
        tau = env_.law_torque(law, q, dq, ddq) if guarded else law.torque(q, dq, env_.reference(q, dq, ddq))
        tau, _ = env_.torque(q, tau)
        plant.apply(tau)
        qs.append(q)
        dqs.append(dq)
    qs, dqs = np.array(qs), np.array(dqs)
    inside = np.all(qs >= lim.lower_rad) and np.all(qs <= lim.upper_rad) and np.all(np.abs(dqs) <= lim.dq_max_rad_s)
    if guarded:
        assert inside and env_.counters.velocity_guard_ticks > 0
    else:
        assert not inside


# -- fair, bounded receiving ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("budget", [32, 1 << 20])
def test_a_queued_flood_is_read_within_the_budget_and_the_robot_answered_first(chain, budget):
    """3000 messages (garbage and valid-looking states with new run ids) queued by one client before the robot's
    state: one turn answers the robot and reads at most server.read_budget messages (with the budget off, the same
    turn reads the whole flood first)."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN, f"server.read_budget={budget}",
                                 f"server.client_decodes={min(budget, 4)}"])
    server = SolverServer(cfg, Planner(cfg, chain, "cpu"), context=zmq.Context())
    robot = connected_dealer(endpoint, server.context)
    flooder = connected_dealer(endpoint, server.context)
    flooder.setsockopt(zmq.SNDHWM, 0)
    try:
        robot.send(encode_state(state(0, run=1)))
        serve_until(server, 1)
        reply(robot)
        rng = np.random.default_rng(0)
        for k in range(3000):
            flooder.send(bytes(rng.integers(0, 256, 50, dtype=np.uint8)) if k % 2 else
                         encode_state(state(k, run=10_000 + k)))
        time.sleep(0.5)  # all queued at the solver (its receive high-water mark holds 1024 per peer)
        robot.send(encode_state(state(1, run=1)))
        time.sleep(0.1)
        assert server.serve_once(100)
        assert reply(robot).seq == 1
        read = server.rejects.total + server.flood_dropped + server.foreign_client_dropped + server.stale_dropped
        if budget == 32:
            assert read + 1 <= 32 and server.takeovers == 0
        else:
            assert read > 1000
    finally:
        robot.close()
        flooder.close()
        server.close()
        server.context.destroy(linger=0)


# -- the live-goal endpoint -----------------------------------------------------------------------------------------

def _goal_server(tmp_path, **kw) -> GoalServer:
    sched = GoalSchedule([Goal(0.0, (0.5, 0.0, 0.5), (0, 1, 0, 0))])
    return GoalServer(f"tcp://127.0.0.1:{free_tcp_port()}", sched, context=kw.pop("context", None), **kw)


def _pose():
    return np.eye(3), np.array([0.3, 0.0, 0.5])


def test_goal_requests_per_tick_are_bounded_and_the_size_cap_is_answered(tmp_path):
    srv = _goal_server(tmp_path, context=zmq.Context(), requests_per_tick=4)
    dealer = srv._ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(srv.endpoint)
    try:
        for k in range(20):
            dealer.send_multipart([b"", encode_request("goal", [0.4, 0.0, 0.3 + k * 1e-3], [0, 1, 0, 0])])
        time.sleep(0.3)
        current = srv.poll(0, 0.0, 0, _pose)
        assert sum(srv.accepted.values()) == 4 and srv.deferred_ticks == 1 and current == 4
        for tick in range(1, 10):
            current = srv.poll(tick, tick * 1e-3, current, _pose)
        assert srv.accepted["goal"] == 20 and current == 20 and srv.schedule.live_count == 20
        summary = srv.summary()
        assert summary["live_goals_total"] == 20 and [g["id"] for g in summary["last_goals"]] == list(range(13, 21))
        dealer.send_multipart([b"", b"x" * (10 << 20)])  # 10 MB
        end = time.monotonic() + 10
        while not srv.rejected.get("oversized") and time.monotonic() < end:
            srv.poll(99, 0.1, current, _pose)
            time.sleep(0.01)
        replies = []
        while dealer.poll(200):
            replies.append(decode_reply(dealer.recv_multipart()[-1]))
        assert replies[-1]["ok"] is False and replies[-1]["reason"] == "oversized" and replies[-1]["goal_id"] == 20
    finally:
        dealer.close()
        ctx = srv._ctx
        srv.close()
        ctx.destroy(linger=0)


def test_the_goal_client_takes_no_oversized_or_malformed_reply():
    """A goal endpoint that answers with 2 MiB, with bytes that are not msgpack, or with a msgpack list: the client
    raises one clear SimppiError for each (the oversized reply never reaches it: its socket drops the peer) and
    goes on working with the next request."""
    import msgpack

    from shared.errors import SimppiError

    ctx = zmq.Context()
    rep = ctx.socket(zmq.REP)
    rep.setsockopt(zmq.LINGER, 0)
    endpoint = f"tcp://127.0.0.1:{rep.bind_to_random_port('tcp://127.0.0.1')}"
    client = GoalClient(endpoint, timeout_s=1.0, auth="none")
    answers = [b"x" * (2 << 20), b"\xc1 not msgpack", msgpack.packb([1, 2]), msgpack.packb({"ok": True})]
    expect = ["no answer", "malformed reply", "expected a map", None]

    def serve():
        for answer in answers:
            if rep.poll(5000):
                rep.recv()
                rep.send(answer)

    import threading

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        for words in expect:
            if words is None:
                assert client.request("query") == {"ok": True}
            else:
                with pytest.raises(SimppiError, match=words):
                    client.request("query")
    finally:
        th.join(10)
        client.close()
        rep.close()
        ctx.term()


def test_live_goal_beyond_reach_is_accepted_flagged_and_counted(tmp_path, model):
    """A live goal past the arm's reach bound (robot_side.safety.reach_bound) is taken, and its reply and the
    summary say it cannot be reached; one within reach is not flagged."""
    from robot_side.safety import reach_bound

    srv = _goal_server(tmp_path, context=zmq.Context(), reach=reach_bound(model))
    dealer = srv._ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(srv.endpoint)
    try:
        replies, current = [], 0
        for k, position in enumerate(([0.4, 0.0, 0.4], [1.5, 0.0, 0.5])):  # 1.5 m out: within the 2 m cap
            dealer.send_multipart([b"", encode_request("goal", position, [0, 1, 0, 0])])
            end = time.monotonic() + 5
            while not dealer.poll(10) and time.monotonic() < end:
                current = srv.poll(k, k * 1e-3, current, _pose)
            replies.append(decode_reply(dealer.recv_multipart()[-1]))
        assert replies[0]["ok"] and replies[0]["reason"] is None
        assert replies[1]["ok"] and replies[1]["reason"].startswith("beyond_reach")
        assert replies[1]["goal_id"] == current == 2 and srv.summary()["beyond_reach"] == 1
    finally:
        dealer.close()
        ctx = srv._ctx
        srv.close()
        ctx.destroy(linger=0)


@pytest.mark.skipif(not HAS_CURVE, reason="this libzmq has no CURVE")
def test_goal_endpoint_curve_serves_only_its_listed_clients_and_counts_refusals(tmp_path):
    for name in ("goals", "operator", "stranger"):
        generate_key_pair(str(tmp_path), name)
    (tmp_path / "allowed").mkdir()
    (tmp_path / "allowed" / "operator.key").write_text((tmp_path / "operator.key").read_text())
    srv = _goal_server(tmp_path, curve=ServerCurve(load_secret_key(str(tmp_path / "goals.key_secret"), "test"),
                                                   str(tmp_path / "allowed"), False))
    server_key = load_public_key(str(tmp_path / "goals.key"), "test")
    # the listed client may wait longer than the refused ones (a CURVE handshake on a loaded machine)
    clients = {name: GoalClient(srv.endpoint, 5.0 if name == "operator" else 1.0,
                                curve=(load_secret_key(str(tmp_path / f"{name}.key_secret"), "test"), server_key))
               for name in ("operator", "stranger")}
    clients["plain"] = GoalClient(srv.endpoint, 1.0, auth="none")
    import threading

    stop = threading.Event()

    def ticks():
        k = 0
        while not stop.is_set():
            srv.poll(k, k * 1e-3, 0, _pose)
            k += 1
            time.sleep(0.001)

    t = threading.Thread(target=ticks, daemon=True)
    t.start()
    try:
        assert clients["operator"].request("query")["ok"]
        for name in ("stranger", "plain"):
            with pytest.raises(Exception, match="no answer"):
                clients[name].request("goal", [0.4, 0, 0.4], [0, 1, 0, 0])
    finally:
        stop.set()
        t.join(5)
        for c in clients.values():
            c.close()
    summary = srv.summary()
    srv.close()
    assert summary["curve"] and summary["accepted"] == {**dict.fromkeys(REQUEST_TYPES, 0), "query": 1}
    assert summary["curve_refused_by_kind"].get("auth", 0) >= 1 and summary["curve_refused"] >= 2


@pytest.mark.skipif(not HAS_CURVE, reason="this libzmq has no CURVE")
def test_solver_counts_curve_refusals(chain, tmp_path):
    from tests.test_curve import client, curve_server

    for name in ("solver", "robot1", "stranger"):
        generate_key_pair(str(tmp_path), name)
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "robot1.key").write_text((tmp_path / "robot1.key").read_text())
    srv = curve_server(chain, tmp_path)
    try:
        stranger = client(srv.endpoint, srv.context, tmp_path, "stranger")
        plain = client(srv.endpoint, srv.context, tmp_path, None)
        stranger.send(encode_state(state(0, run=5)))
        plain.send(encode_state(state(0, run=6)))
        end = time.monotonic() + 5
        while srv.summary()["curve_refused"] < 2 and time.monotonic() < end:
            srv.serve_once(20)
        s = srv.summary()
        assert s["curve_refused"] >= 2 and s["curve_refused_by_kind"].get("auth", 0) >= 1 and srv.solves == 0
        stranger.close()
        plain.close()
    finally:
        srv.close()
        srv.context.destroy(linger=0)


def test_an_intruder_cannot_take_a_live_robot_over(tmp_path):
    """Real processes: a lockstep robot runs while another client sends 50 valid-looking states with a new run id
    each at about 50 Hz: every tick of the robot gets its command, the solver drops the intruder's states as another
    client's, and no takeover happens. Plain ZeroMQ (asked for by name), so that the intruder's states reach the
    session table: with CURVE, the default, it never gets a connection at all (tests/test_auth.py)."""
    from tests.test_faults import solver_summary, start_robot

    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json", PLAIN)
    robot = start_robot(endpoint, tmp_path, "lockstep", 1.0, 'robot.auth="none"')
    ctx = zmq.Context()
    intruder = connected_dealer(endpoint, ctx)
    sent = 0
    try:
        robot.wait_for("first command received")
        while robot.p.poll() is None and sent < 50:  # 1 s of it, while the robot's 1000 lockstep ticks run (CPU
            intruder.send(encode_state(state(sent, run=777_000 + sent)))  # solves: several seconds of wall clock)
            sent += 1
            time.sleep(0.02)
        assert robot.p.poll() is None, "the robot ended before the intrusion did: the check proves nothing"
        robot.finish(None)
    finally:
        intruder.close()
        ctx.destroy(linger=0)
        solver.finish(signal.SIGTERM)
    assert robot.p.returncode == 0, "".join(robot.lines[-20:])
    s = json.loads((tmp_path / "robot.json").read_text())["robot"]
    sv = solver_summary(tmp_path / "solver.json")
    assert s["on_time_commands"] == s["ticks"] - 1 and s["deadline_misses"] == 0 and s["brake_events"] == 0
    assert sent == 50 and sv["foreign_client_dropped"] + sv["stale_dropped"] >= sent
    assert sv["takeovers"] == 0 and sv["sessions"] == 1


def test_the_goal_endpoint_counts_every_frame_of_a_request(tmp_path):
    """ZeroMQ caps each frame, not a message: a small valid body behind 24 MiB of routing frames, or behind five
    empty ones, is refused as oversized, the reply echoes none of it (a few hundred bytes), nothing is accepted; the
    ordinary envelope (one empty delimiter) is still served."""
    srv = _goal_server(tmp_path, context=zmq.Context())
    dealer = srv._ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(srv.endpoint)
    body = encode_request("goal", [0.4, 0.0, 0.4], [0, 1, 0, 0])
    try:
        replies, current = [], 0
        for frames in ([b"", *[b"x" * (8 << 20)] * 3, body], [b""] * 5 + [body], [b"", body]):
            dealer.send_multipart(frames)
            end = time.monotonic() + 10
            while not dealer.poll(10) and time.monotonic() < end:
                current = srv.poll(0, 0.0, current, _pose)
            got = dealer.recv_multipart()
            assert sum(len(f) for f in got) < 2048  # nothing of the request echoed
            replies.append(decode_reply(got[-1]))
        assert [r["ok"] for r in replies] == [False, False, True]
        assert replies[0]["reason"] == replies[1]["reason"] == "oversized"
        assert srv.rejected["oversized"] == 2 and srv.accepted["goal"] == 1 and current == 1
    finally:
        dealer.close()
        ctx = srv._ctx
        srv.close()
        ctx.destroy(linger=0)
