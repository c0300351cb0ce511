"""End to end: the solver and the robot as real subprocesses over tcp://127.0.0.1 (and ipc://), and their command
lines."""

from __future__ import annotations

import json
import os
import signal
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    return e


def loopback(tmp_path, *args, ok=(0,)) -> dict:
    out = tmp_path / "summary.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "loopback_sim.py"), "--device", "cpu",
                           "--json", str(out), *args], env=env(), cwd=ROOT, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode in ok, proc.stdout + proc.stderr
    return json.loads(out.read_text())


@pytest.mark.lockstep
def test_lockstep_converges_to_the_fig11_target_within_5_s(tmp_path):
    """Lockstep over localhost: the flange reaches the Fig. 11 pose within 1 mm / 0.01 rad in <= 5 s of simulated
    time and stays there; every tick got its command; no joint left its limits."""
    s = loopback(tmp_path, "--mode", "lockstep", "--duration", "6")
    goal = s["goals"][0]
    assert goal["position"] == [0.65, 0.1, 0.65] and goal["quaternion"] == [0.0, 1.0, 0.0, 0.0]
    assert goal["converged"] and goal["convergence_time_s"] <= 5.0
    assert goal["final_pos_err_m"] <= 1e-3 and goal["final_ori_err_rad"] <= 0.01
    r, sv = s["robot"], s["solver"]
    assert s["mode"] == "lockstep" and s["duration_s"] == 6.0 and r["ticks"] == 6000
    assert r["deadline_misses"] == 0 and r["on_time_commands"] == 5999 and r["brake_events"] == 0
    assert r["rejected"] == 0 and sv["rejected"] == 0 and sv["stale_dropped"] == 0
    assert sv["solves"] == 6000 and sv["device"] == "cpu"
    assert s["joint_limit_violations"] == 0


def test_lockstep_is_deterministic(tmp_path):
    """Two lockstep runs give identical trajectories (same errors to the last digit), one over tcp://127.0.0.1 and
    one over ipc:// (the one-host transport: simppi-solver binds the path, simppi-robot connects to it)."""
    import tempfile

    a = loopback(tmp_path, "--mode", "lockstep", "--duration", "0.4")
    with tempfile.TemporaryDirectory(prefix="simppi-", dir="/tmp") as ipc_dir:  # a Unix socket path <= 107 bytes
        b = loopback(tmp_path, "--mode", "lockstep", "--duration", "0.4", "--endpoint", f"ipc://{ipc_dir}/solver.ipc")
    assert a["solver"]["endpoint"].startswith("tcp://") and b["solver"]["endpoint"] == f"ipc://{ipc_dir}/solver.ipc"
    assert b["robot"]["rejected"] == 0 and b["solver"]["solves"] == 400
    assert a["goals"] == b["goals"]


def test_realtime_runs_and_accounts_for_every_tick(tmp_path):
    """Realtime on this machine: every tick is either on time or a counted deadline miss, and the counts agree
    between the two sides."""
    s = loopback(tmp_path, "--mode", "realtime", "--duration", "2", ok=(0, 3))  # 3: a watchdog brake on a slow CPU
    assert (s["robot_exit_code"] == 3) == (s["robot"]["brake_events"] > 0)
    r, sv = s["robot"], s["solver"]
    assert s["mode"] == "realtime" and r["ticks"] == 2000 and s["aborted"] is None
    assert r["on_time_commands"] + r["deadline_misses"] == r["ticks"] - 1
    assert r["max_consecutive_misses"] <= r["deadline_misses"]
    probes = r["probe"]["states"] if r["probe"] else 0  # the start-up probe's states (robot.scheme "auto")
    assert r["rtt_us"]["count"] <= sv["solves"] and sv["solves"] + sv["stale_dropped"] <= 2000 + probes
    assert r["jitter_us"]["count"] == 1999 and r["rejected"] == 0 and sv["rejected"] == 0
    assert s["joint_limit_violations"] == 0


def test_the_solver_says_what_its_first_seconds_are_spent_on(tmp_path):
    """Before its socket opens the solver says, on stderr, that it prepares the kernels (and that a first run compiles
    them), then how long that took; stdout's first line is still its "ready on" line, and its last names the file
    it wrote."""
    port = free_tcp_port()
    solver = subprocess.Popen([sys.executable, "-m", "solver_side.cli", "--device", "cpu", "--endpoint",
                               f"tcp://127.0.0.1:{port}", "--json", str(tmp_path / "s.json")], env=env(), cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "ready on" in solver.stdout.readline()
    finally:
        solver.send_signal(signal.SIGTERM)
        out, err = solver.communicate(timeout=60)
    assert out.splitlines()[-1] == f"simppi-solver: wrote the summary to {tmp_path / 's.json'}", out
    # its summary in words (no state came: no solve, nothing wrong); every figure with --verbose only
    assert out.splitlines()[-4].startswith("simppi-solver: 0 solves on cpu, solve time p50 "), out
    assert out.splitlines()[-3:-1] == ["  nothing went wrong: no rejected message, every reply sent",
                                       "  (every figure: --verbose; the terms: docs/glossary.md)"], out
    assert "ESS p5" not in out
    ours = [line for line in err.splitlines() if line.startswith("simppi-solver:")]
    assert ours[0] == ("simppi-solver: preparing the kernels on cpu (the first run on a machine compiles them, a "
                       "minute or more; later runs load them from Warp's kernel cache)")
    assert re.fullmatch(r"simppi-solver: kernels ready in [0-9]+\.[0-9] s", ours[1]), ours


def _robot_stderr(port: int, *extra: str, tty: bool) -> tuple[int, str, str]:
    """A 2 s lockstep robot run against the solver on ``port``: (exit status, what it wrote to stderr, to stdout),
    its stderr a pseudo-terminal (stdout then discarded) or a pipe."""
    import pty

    args = [sys.executable, "-m", "robot_side.cli", "--endpoint", f"tcp://127.0.0.1:{port}", "--mode", "lockstep",
            "--duration", "2", *extra]
    if not tty:
        proc = subprocess.run(args, env=env(), cwd=ROOT, capture_output=True, text=True, timeout=120)
        return proc.returncode, proc.stderr, proc.stdout
    master, slave = pty.openpty()
    proc = subprocess.Popen(args, env=env(), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    try:
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: the child closed its end
                break
            if not data:
                break
            chunks.append(data)
        proc.wait(timeout=120)
    finally:
        os.close(master)
    return proc.returncode, b"".join(chunks).decode(errors="replace"), ""


def test_a_terminal_gets_a_progress_line_a_pipe_and_quiet_do_not(tmp_path):
    """With stderr a terminal the robot rewrites one line in place each second of simulated time ("\\r...: 1 of
    2 s (wall ...), goal 0: error ..."); with --quiet, or stderr a pipe (CI, scripts), it writes none. Every file
    it writes, it names on stdout; a lockstep summary prints no timing figures."""
    port = free_tcp_port()
    solver = subprocess.Popen([sys.executable, "-m", "solver_side.cli", "--device", "cpu", "--endpoint",
                               f"tcp://127.0.0.1:{port}", "--samples", "16", "--steps", "16"], env=env(), cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert "ready on" in solver.stdout.readline()
        rc, err, _ = _robot_stderr(port, tty=True)
        assert rc == 0, err
        for t in (1, 2):
            assert re.search(rf"\rsimppi-robot: {t} of 2 s \(wall [0-9]+ s\), goal 0: error [0-9.]+ mm / [0-9.]+ rad",
                             err), err
        files = ("--json", str(tmp_path / "r.json"), "--trace", str(tmp_path / "r.npz"))
        for extra, tty in ((("--quiet",), True), (files, False)):
            rc, err, out = _robot_stderr(port, *extra, tty=tty)
            # no line rewritten in place (a terminal's own "\r\n" line ends aside)
            assert rc == 0 and "of 2 s (wall" not in err and re.search("\r(?!\n)", err) is None, err
        assert f"simppi-robot: wrote the summary to {tmp_path / 'r.json'}" in out.splitlines(), out
        assert f"simppi-robot: wrote the per-tick trace to {tmp_path / 'r.npz'}" in out.splitlines(), out
        # the default summary: a few lines in words, no counters
        short = out.splitlines()[-4:]
        assert short[0].startswith("simppi-robot: lockstep run of 2.000 s (2000 ticks) in "), out
        assert re.fullmatch(r"  goal 0 at \(0\.650, 0\.100, 0\.650\): (not )?reached.*final error [0-9.]+ mm / "
                            r"[0-9.]+ rad", short[1]), out
        assert short[2:] == ["  nothing went wrong: no brake, no joint past a limit, no contact, no rejected message",
                             "  (every figure: --verbose; the terms: docs/glossary.md)"], out
        assert "safety: accel clamps" not in out and "rtt p50" not in out
        rc, _, out = _robot_stderr(port, "--verbose", tty=False)  # every figure, and still none of a round trip
        assert rc == 0 and "  safety: accel clamps 0, " in out, out
        assert "each waiting for its own command (lockstep: no timing figures)" in out and "rtt p50" not in out
    finally:
        solver.send_signal(signal.SIGTERM)
        solver.communicate(timeout=60)


def test_robot_brakes_when_the_solver_stops_and_resumes_when_it_returns(tmp_path):
    """SIGSTOP of the solver mid-motion makes the robot brake (counted); after SIGCONT it resumes and finishes."""
    port = free_tcp_port()
    solver = subprocess.Popen([sys.executable, "-m", "solver_side.cli", "--device", "cpu", "--endpoint",
                               f"tcp://127.0.0.1:{port}", "--json", str(tmp_path / "solver.json")],
                              env=env(), cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert "ready on" in solver.stdout.readline()
        robot = subprocess.Popen([sys.executable, "-m", "robot_side.cli", "--endpoint", f"tcp://127.0.0.1:{port}",
                                  "--mode", "realtime", "--duration", "3", "--json", str(tmp_path / "robot.json")],
                                 env=env(), cwd=ROOT, stdout=subprocess.PIPE, text=True)
        time.sleep(3.0)  # robot start-up (imports, first answer) and about a second of motion
        solver.send_signal(signal.SIGSTOP)
        time.sleep(0.3)
        solver.send_signal(signal.SIGCONT)
        out, _ = robot.communicate(timeout=120)
        assert robot.returncode == 3, out  # it braked: exit status 3
    finally:
        solver.send_signal(signal.SIGCONT)
        solver.send_signal(signal.SIGTERM)
        solver.communicate(timeout=60)
    r = json.loads((tmp_path / "robot.json").read_text())
    assert r["robot"]["brake_events"] >= 1 and r["robot"]["brake_ticks"] >= 1
    assert r["robot"]["max_ticks_without_command"] >= 20
    assert r["robot"]["brake_ticks"] < r["robot"]["ticks"]  # it came back
    assert r["joint_limit_violations"] == 0
    solver_summary = json.loads((tmp_path / "solver.json").read_text())["solver"]
    assert solver_summary["warm_start_resets"] >= 2  # the session start and the jump after the stop


@pytest.mark.parametrize("cmd, field", [
    (["robot_side.cli", "--set", "mppi.samples=0"], "mppi.samples"),
    (["robot_side.cli", "--deadline-us", "5000"], "robot.deadline_us"),
    (["robot_side.cli", "--goal", "0.5", "0", "0.5", "2", "0", "0", "0"], "goal.quaternion"),
    (["robot_side.cli", "--goals", "/no/such/goals.toml"], "--goals"),
    (["robot_side.cli", "--duration", "-1"], "--duration"),
    (["robot_side.cli", "--set", "model.frame=\"no_frame\""], "no_frame"),
    (["solver_side.cli", "--device", "gpu"], "server.device"),
    (["solver_side.cli", "--set", "horizon.e_b2=2.0"], "horizon.e_b1"),
    (["solver_side.cli", "--endpoint", "tcp://nowhere"], "server.endpoint"),
])
def test_bad_flags_fail_before_anything_moves(cmd, field):
    """A bad flag or configuration exits with code 2 and a message naming the field."""
    proc = subprocess.run([sys.executable, "-m", *cmd], env=env(), cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert field in proc.stderr and "error:" in proc.stderr


def test_goal_file_sequence(tmp_path):
    """A TOML goal sequence is followed: both goals are reported with their own convergence."""
    goals = tmp_path / "goals.toml"
    goals.write_text("[[goal]]\nt = 0.0\nposition = [0.65, 0.1, 0.65]\nquaternion = [0.0, 1.0, 0.0, 0.0]\n"
                     "[[goal]]\nt = 0.3\nposition = [0.5, 0.0, 0.6]\nquaternion = [0.0, 1.0, 0.0, 0.0]\n")
    s = loopback(tmp_path, "--mode", "lockstep", "--duration", "0.5", "--goals", str(goals))
    assert [g["position"] for g in s["goals"]] == [[0.65, 0.1, 0.65], [0.5, 0.0, 0.6]]
    assert all(g["final_pos_err_m"] > 0 for g in s["goals"])


def test_free_port_picker():
    """The helper finds a bindable localhost port."""
    assert 0 < free_tcp_port() < 65536
