"""Fault injection with real processes and sockets: the solver killed, stopped, restarted, its replies dropped and
delayed; the robot restarted; states of old runs. Counts and behaviour are asserted, never wall-clock durations
("braking within 5 ms" is within 5 ticks of loop time after the last valid command)."""

from __future__ import annotations

import json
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
from shared.protocol import encode_state
from solver_side.planner import Planner
from solver_side.server import SolverServer
from tests.conftest import PLAIN, free_tcp_port
from tests.test_e2e import ROOT, env
from tests.test_safety import check_torques_safe
from tests.test_server import connected_dealer, reply, serve_until, state

REST = load_config().brake.rest_speed


class Proc:
    """A simppi process whose stderr lines are collected in the background (to wait for log lines)."""

    def __init__(self, module: str, *args: str, prefix: tuple[str, ...] = ()) -> None:
        self.lines: list[str] = []
        self.p = subprocess.Popen([*prefix, sys.executable, "-m", module, *args], env=env(), cwd=ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self._err = threading.Thread(target=self._read, args=(self.p.stderr,), daemon=True)
        self._err.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line)

    def wait_for(self, text: str, timeout_s: float = 120.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(text in line for line in self.lines):
                return
            if self.p.poll() is not None:
                break
            time.sleep(0.01)
        raise AssertionError(f"no {text!r} from the process (exit {self.p.poll()}):\n" + "".join(self.lines[-30:]))

    def finish(self, sig: int | None = signal.SIGTERM, timeout_s: float = 120.0) -> str:
        if sig is not None and self.p.poll() is None:
            self.p.send_signal(sig)
        out, _ = self.p.communicate(timeout=timeout_s)
        self._err.join(5)
        return out


def start_solver(endpoint: str, json_path: Path, *overrides: str, prefix: tuple[str, ...] = ()) -> Proc:
    sets = [x for o in overrides for x in ("--set", o)]
    proc = Proc("solver_side.cli", "--device", "cpu", "--endpoint", endpoint, "--json", str(json_path),
                "--log-level", "INFO", *sets, prefix=prefix)
    line = proc.p.stdout.readline()
    assert "ready on" in line, line + "".join(proc.lines)
    return proc


def start_robot(endpoint: str, tmp: Path, mode: str, duration_s: float, *overrides: str, tag: str = "robot",
                prefix: tuple[str, ...] = ()) -> Proc:
    sets = [x for o in overrides for x in ("--set", o)]
    return Proc("robot_side.cli", "--endpoint", endpoint, "--mode", mode, "--duration", str(duration_s),
                "--json", str(tmp / f"{tag}.json"), "--trace", str(tmp / f"{tag}.npz"), "--log-level", "INFO", *sets,
                prefix=prefix)


def read(tmp: Path, tag: str) -> tuple[dict, dict]:
    trace = np.load(tmp / f"{tag}.npz")
    return json.loads((tmp / f"{tag}.json").read_text()), {k: trace[k] for k in trace.files}


def solver_summary(path: Path) -> dict:
    return json.loads(path.read_text())["solver"]


def test_solver_killed_mid_motion_robot_brakes_within_5_ticks_rests_and_resumes_after_restart(tmp_path, model):
    """SIGKILL of the solver mid-motion (lockstep): the brake starts 5 ticks (watchdog_ms = 5) after the last
    command, the arm comes to rest and holds, no joint leaves its limits, torques stay in the libfranka contract;
    a new solver on the same endpoint is picked up (counted as a solver restart) and the motion resumes, without a
    restart of the robot."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver1.json")
    robot = start_robot(endpoint, tmp_path, "lockstep", 60.0, "robot.lockstep_timeout_s=1.0")
    try:
        robot.wait_for("first command received")
        time.sleep(1.5)  # ~200 ticks of motion at the CPU's solve time
        solver.p.kill()
        solver.p.wait()
        robot.wait_for("braking")
        solver = start_solver(endpoint, tmp_path / "solver2.json")
        robot.wait_for("commands are back: resuming")
        time.sleep(1.5)  # some motion after the restart
    finally:
        robot.finish(signal.SIGTERM)
        solver.finish(signal.SIGTERM)
    s, tr = read(tmp_path, "robot")
    r = s["robot"]
    braking = tr["braking"].astype(bool)
    on_time = tr["on_time"].astype(bool)
    first = int(np.argmax(braking))
    last_cmd = int(np.flatnonzero(on_time[:first])[-1])
    assert first - last_cmd == 5 == r["watchdog_ticks"]
    assert np.abs(tr["dq"][last_cmd]).max() > 0.05  # it was moving
    resumed = first + int(np.argmin(braking[first:]))
    assert resumed > first and on_time[resumed:].sum() > 20  # lockstep commands again after the restart
    speed = np.abs(tr["dq"][first:resumed]).max(axis=1)
    assert speed.min() < REST and speed[-10:].max() < REST  # at rest, and holding when the new solver came
    assert r["brake_events"] == 1 and r["resumes"] == 1 and r["solver_restarts"] == 1
    assert r["lockstep_timeouts"] == 5 and r["old_solver_commands"] == 0
    assert s["joint_limit_violations"] == 0 and r["safety"]["non_finite"] == 0
    assert s["aborted"] == "stopped by signal" and r["exit_brake"]["at_rest"]
    check_torques_safe(model, tr)
    second = solver_summary(tmp_path / "solver2.json")
    assert second["sessions"] == 1 and second["solves"] > 20 and second["rejected"] == 0


def test_solver_stopped_for_50_ms_misses_counted_no_unsafe_command_motion_resumes(tmp_path, model):
    """Realtime, SIGSTOP of the solver for 50 ms then SIGCONT: the gap is counted as misses and ticks without a
    command, the watchdog (20 ms, the CPU setting) brakes, every torque stays in the envelope, and the motion
    resumes. Counts are asserted with tolerance: on this 2-core machine the stop is at least 50 ms, not exactly."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json")
    # "wait" pins the tick's rule this test is about (auto would size the watchdog past the 50 ms stop); commands
    # are taken up to the watchdog's 20 ticks old: the CPU solver's round trip is about 9 ms and past 10 on a busy
    # host, where the default bound (10 ticks) made every answer stale and the stop was not the longest gap
    robot = start_robot(endpoint, tmp_path, "realtime", 4.0, "robot.watchdog_ms=20", 'robot.scheme="wait"',
                        "robot.max_command_age_ticks=20")
    try:
        robot.wait_for("first command received")
        time.sleep(1.0)
        solver.p.send_signal(signal.SIGSTOP)
        time.sleep(0.05)
        solver.p.send_signal(signal.SIGCONT)
        robot.finish(None)
    finally:
        solver.p.send_signal(signal.SIGCONT)
        solver.finish(signal.SIGTERM)
    assert robot.p.returncode == 3, "".join(robot.lines[-20:])  # braked: exit status 3
    s, tr = read(tmp_path, "robot")
    r = s["robot"]
    assert r["ticks"] == 4000 and s["aborted"] is None
    fresh = tr["fresh"].astype(bool)  # a valid new command this tick
    idx = np.flatnonzero(fresh)
    gaps = np.diff(idx)
    g = int(np.argmax(gaps))
    start, end = int(idx[g]), int(idx[g + 1])  # the longest stretch without a command: the stop
    assert end - start - 1 >= 30 and r["max_ticks_without_command"] == end - start - 1
    assert r["deadline_misses"] >= end - start - 1
    assert r["brake_events"] >= 1 and tr["braking"][start + r["watchdog_ticks"]] and not tr["braking"][end]
    assert r["resumes"] >= r["brake_events"] - 1
    assert s["joint_limit_violations"] == 0 and r["safety"]["non_finite"] == 0
    check_torques_safe(model, tr)
    assert tr["pos_err"][-1] < tr["pos_err"][start]  # it went on towards the goal


def test_injected_drops_and_delays_match_in_both_summaries(tmp_path):
    """Lockstep with the solver dropping 3 replies and delaying 3 others past the robot's wait: the robot counts
    exactly 6 lockstep timeouts (= misses), the 3 late arrivals as stale, no brake (one miss is below the watchdog);
    the solver counts 3 drops and 3 delays, and every reply it sent was received."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json", "server.inject_drop_every=50",
                          "server.inject_delay_every=70", "server.inject_delay_ms=1500", "server.inject_max_faults=3")
    robot = start_robot(endpoint, tmp_path, "lockstep", 0.6, "robot.lockstep_timeout_s=1.0")
    try:
        robot.finish(None)
    finally:
        solver.finish(signal.SIGTERM)
    assert robot.p.returncode == 0, "".join(robot.lines[-20:])
    s, _ = read(tmp_path, "robot")
    r, sv = s["robot"], solver_summary(tmp_path / "solver.json")
    assert sv["injected_drops"] == 3 and sv["injected_delays"] == 3 and sv["delayed_pending"] == 0
    assert r["lockstep_timeouts"] == r["deadline_misses"] == sv["injected_drops"] + sv["injected_delays"]
    assert r["stale_commands"] == sv["injected_delays"] and r["late_commands"] == 0
    assert r["on_time_commands"] == r["ticks"] - 1 - 6 and r["brake_events"] == 0
    assert sv["solves"] == r["ticks"] and sv["stale_dropped"] == 0
    assert sv["replies_sent"] == sv["solves"] - sv["injected_drops"] == r["received"]


def test_a_restarted_robot_is_served_by_the_running_solver(tmp_path):
    """Two robot processes one after the other against one solver: both are served in full, as two sessions."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = start_solver(endpoint, tmp_path / "solver.json")
    try:
        for tag in ("first", "second"):
            robot = start_robot(endpoint, tmp_path, "lockstep", 0.15, tag=tag)
            robot.finish(None)
            assert robot.p.returncode == 0, "".join(robot.lines[-20:])
    finally:
        solver.finish(signal.SIGTERM)
    a, _ = read(tmp_path, "first")
    b, _ = read(tmp_path, "second")
    assert a["robot"]["run_id"] != b["robot"]["run_id"]
    for s in (a, b):
        assert s["robot"]["on_time_commands"] == 149 and s["robot"]["deadline_misses"] == 0
    sv = solver_summary(tmp_path / "solver.json")
    assert sv["sessions"] == 2 and sv["solves"] == 300 and sv["warm_start_resets"] == 2


# -- the solver side of old, duplicated and out-of-order states (real sockets, in process) -----------------------


@pytest.fixture
def server(chain):
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN])
    srv = SolverServer(cfg, Planner(cfg, chain, "cpu"), context=zmq.Context())
    yield srv
    srv.close()
    srv.context.destroy(linger=0)


def test_states_of_old_runs_duplicates_and_out_of_order_are_dropped_and_counted(server):
    """One client's run 11 is served, then the same client's run 22 (its robot restarted on the same socket);
    afterwards run 11's states are dropped as an old run, and 22's repeated or older seqs as duplicates / out of
    order; none is answered."""
    a = connected_dealer(server.endpoint, server.context)
    a.send(encode_state(state(0, run=11)))
    serve_until(server, 1)
    assert reply(a).run == 11
    a.send(encode_state(state(0, run=22)))
    serve_until(server, 2)
    got = reply(a)
    assert got.run == 22 and got.solver_run == server.solver_run
    for seq, run in ((1, 11), (0, 22), (5, 22), (3, 22), (5, 22)):
        a.send(encode_state(state(seq, run=run)))
        time.sleep(0.05)
        server.serve_once(50)
    assert server.solves == 3 and reply(a).seq == 5
    assert (server.old_run_dropped, server.duplicate_dropped, server.out_of_order_dropped) == (1, 2, 1)
    assert not a.poll(100) and server.sessions == 2 and server.takeovers == 0
    a.close()


def test_another_client_cannot_displace_the_live_robot_until_it_falls_silent(chain):
    """A live robot (client A) keeps its session against client B's states with new run ids, however many; B is
    served only after A has been silent for server.session_takeover_s, and then A (a client like any other) is
    refused in turn while B is live."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN, "server.session_takeover_s=0.3"])
    server = SolverServer(cfg, Planner(cfg, chain, "cpu"), context=zmq.Context())
    a = connected_dealer(server.endpoint, server.context)
    b = connected_dealer(server.endpoint, server.context)
    try:
        a.send(encode_state(state(0, run=11)))
        serve_until(server, 1)
        reply(a)
        for k in range(1, 21):  # B tries a new run on each state, A goes on
            b.send(encode_state(state(k, run=1000 + k)))
            a.send(encode_state(state(k, run=11)))
            time.sleep(0.01)
            serve_until(server, server.solves + 1)
            assert reply(a).seq == k
        while server.serve_once(20) or server.socket.poll(0):
            pass
        assert not b.poll(100), "B was answered while A was live"
        assert server.foreign_client_dropped == 20 and server.takeovers == 0 and server.sessions == 1
        for _ in range(3):  # A is silent; B keeps sending
            b.send(encode_state(state(100, run=2000)))
            server.serve_once(50)
        assert server.takeovers == 0 and not b.poll(10)
        time.sleep(0.35)
        b.send(encode_state(state(101, run=2000)))
        serve_until(server, server.solves + 1)
        assert reply(b).run == 2000 and server.takeovers == 1 and server.sessions == 2
        a.send(encode_state(state(21, run=11)))  # now A is the other client
        time.sleep(0.05)
        server.serve_once(50)
        assert not a.poll(100) and server.foreign_client_dropped >= 24
        assert server.summary()["clients"] == 2
    finally:
        a.close()
        b.close()
        server.close()
        server.context.destroy(linger=0)


def test_with_takeover_off_the_check_fails(chain):
    """The same scene with a takeover time shorter than B's gap: B takes over at once (so the test above can
    fail)."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN, "server.session_takeover_s=1e-6"])
    server = SolverServer(cfg, Planner(cfg, chain, "cpu"), context=zmq.Context())
    a = connected_dealer(server.endpoint, server.context)
    b = connected_dealer(server.endpoint, server.context)
    try:
        a.send(encode_state(state(0, run=11)))
        serve_until(server, 1)
        reply(a)
        time.sleep(0.01)
        b.send(encode_state(state(1, run=99)))
        serve_until(server, 2)
        assert reply(b).run == 99 and server.takeovers == 1
    finally:
        a.close()
        b.close()
        server.close()
        server.context.destroy(linger=0)
