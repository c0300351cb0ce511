"""The harness: the robot loop's own tick over an in-process link, and the robot side's independence of the solver."""

from __future__ import annotations

import ast
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from harness.closed_loop import run_closed_loop, run_in_process
from harness.inprocess_link import InProcessLink
from harness.loopback import LoopbackOptions, run_loopback, short_summary
from shared.config import load_config
from shared.goals import GoalSchedule, fig11_goal
from shared.protocol import Status
from shared.arms.fr3 import FR3
from solver_side.planner import Planner
from tests.test_e2e import ROOT, env

SMALL = ["mppi.samples=16", "mppi.steps=12", "mppi.coarse_steps=4"]


def _imported_names(path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_robot_side_imports_nothing_from_solver_side():
    """No robot_side source names solver_side or harness in an import (at top level or inside a function), and
    importing every robot_side module in a fresh interpreter loads no solver_side module."""
    files = sorted((ROOT / "robot_side").rglob("*.py"))
    assert len(files) > 10
    for f in files:
        bad = {n for n in _imported_names(f) if n.split(".")[0] in ("solver_side", "harness")}
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"
    modules = [".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__") for f in files]
    code = ("import importlib, sys\n"
            f"for m in {modules!r}:\n"
            "    importlib.import_module(m)\n"
            "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('solver_side', 'harness'))\n"
            "print('LOADED', loaded, len([m for m in sys.modules if m.startswith('robot_side')]))\n")
    proc = subprocess.run([sys.executable, "-c", code], env=env(), cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("LOADED")][0]
    assert line.startswith("LOADED [] ") and int(line.split()[-1]) >= len(modules)


def test_import_scan_sees_a_solver_import(tmp_path):
    """The scan above finds an import of solver_side inside a function (so it can fail)."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from solver_side.planner import Planner\n    import solver_side.server\n")
    assert {"solver_side.planner", "solver_side.server"} <= _imported_names(f)


def test_in_process_run_equals_the_socket_lockstep_loopback(tmp_path):
    """The same RobotLoop tick over the in-process link and over ZeroMQ to a solver process (lockstep, CPU, the
    same seed): the same trajectory, tick for tick, and the same loop counters."""
    duration = 0.3
    trace_path = tmp_path / "socket.npz"
    sock = run_loopback(LoopbackOptions(mode="lockstep", duration_s=duration, device="cpu", overrides=list(SMALL),
                                        trace=str(trace_path), quiet=True, goal=(*fig11_goal().position,
                                                                                   *fig11_goal().quaternion)))
    assert sock["robot_exit_code"] == 0
    with np.load(trace_path) as f:
        socket_trace = {k: f[k] for k in f.files}
    cfg = load_config(overrides=SMALL)
    run = run_in_process(cfg, FR3(), GoalSchedule([fig11_goal()]), duration)
    ours = run.loop.trace
    assert len(ours["q"]) == len(socket_trace["q"]) == 300
    for key in ("q", "dq", "ddq_ref", "tau", "pos_err", "ori_err", "dt2_s", "horizon_s"):
        np.testing.assert_array_equal(ours[key], socket_trace[key], err_msg=key)
    assert np.ptp(ours["q"], axis=0).max() > 1e-4  # the arm moved
    r, s = run.summary["robot"], sock["robot"]
    for key in ("ticks", "on_time_commands", "deadline_misses", "late_commands", "brake_events", "lockstep_timeouts"):
        assert r[key] == s[key], key
    assert r["safety"] == s["safety"]
    assert run.summary["solver"]["solves"] == 300  # the startup state (tick 0's command) and ticks 1..299
    assert sock["solver"]["solves"] >= 300
    # loopback_sim.py's default output: the run in a few lines of words
    lines = short_summary(sock, ["x.json (summary)"]).splitlines()
    assert lines[0].startswith("loopback lockstep: 0.300 s of simulated time in ") and "solver on cpu" in lines[0]
    assert lines[1].startswith("goal 0 at (0.650, 0.100, 0.650): not reached (1 mm / 0.01 rad for 0.5 s); final error ")
    assert lines[2:] == ["nothing went wrong: no brake, no joint past a limit, no contact, no rejected message",
                         "wrote x.json (summary)", "(every figure: --verbose; the terms: docs/glossary.md)"]
    bad = {**sock, "robot": {**sock["robot"], "brake_events": 2, "rejected": 5}, "aborted": "stopped by signal"}
    assert short_summary(bad).splitlines()[2] == ("went wrong: 2 watchdog brakes; 5 rejected messages; aborted: "
                                                  "stopped by signal")


def _tau_d(model, trace):
    """The commanded torque without gravity, per tick (what the rate limit bounds)."""
    pm = model.pinocchio_model()
    data = pm.createData()
    return np.array([tau - pin.computeGeneralizedGravity(pm, data, q)
                     for q, tau in zip(trace.q, trace.tau, strict=True)])


def test_closed_loop_runs_the_robots_torque_rate_limit():
    """run_closed_loop goes through the robot's envelope: the torque (gravity excluded) changes by at most
    safety.torque_rate_nm (here 0.05 Nm) per tick and the limit was hit; with the limit lifted it is exceeded."""
    model = FR3()
    goal = (np.asarray(fig11_goal().position), pin.Quaternion(*fig11_goal().quaternion).toRotationMatrix())
    limited = run_closed_loop(load_config(overrides=[*SMALL, "safety.torque_rate_nm=0.05"]), model,
                              lambda t: goal, 0.1)
    steps = np.abs(np.diff(_tau_d(model, limited), axis=0)).max(axis=1)
    assert steps.max() <= 0.05 + 1e-9 and limited.summary["robot"]["safety"]["rate_limited"] > 0
    free = run_closed_loop(load_config(overrides=[*SMALL, "safety.torque_rate_nm=87.0"]), model,
                           lambda t: goal, 0.1)
    assert np.abs(np.diff(_tau_d(model, free), axis=0)).max() > 0.1
    assert free.summary["robot"]["safety"]["rate_limited"] == 0


def test_streamed_reference_moves_the_goal_every_tick():
    """A goal function is streamed into the loop: each tick's state carries that tick's goal (the trace's goal
    position and the errors follow it)."""
    model = FR3()
    rot = pin.Quaternion(*fig11_goal().quaternion).toRotationMatrix()
    p0 = np.array([0.5, 0.0, 0.5])
    tr = run_closed_loop(load_config(overrides=SMALL), model, lambda t: (p0 + [0.0, t, 0.0], rot), 0.05)
    np.testing.assert_allclose(tr.goal_pos[:, 1], tr.t_s, atol=1e-15)
    np.testing.assert_allclose(tr.pos_err, np.linalg.norm(tr.pos - tr.goal_pos, axis=1), atol=1e-12)
    assert np.isfinite(tr.e_cur).all() and tr.finite.all() and not tr.braking.any()


def test_in_process_link_keeps_the_solver_session_rules():
    """The link resets the warm start on a new run and after a seq gap, as the solver process does, and echoes the
    run id; collect returns the command for the awaited seq, or none (it never waits)."""
    from shared.protocol import StateMsg

    cfg = load_config(overrides=SMALL)
    link = InProcessLink(cfg, Planner(cfg, FR3().kinematic_chain(), "cpu"))
    g = fig11_goal()
    q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])

    def state(seq, run):
        return StateMsg(seq=seq, t_send_ns=0, q=q, dq=np.zeros(7), goal_pos=g.position, goal_quat=g.quaternion,
                        goal_id=0, run=run)

    accept = lambda cmd, t: True  # noqa: E731
    assert link.send(state(0, 11))
    got = link.collect(0, 0, accept).on_time
    assert got.run == 11 and got.status & Status.WARM_START_RESET and got.solver_run == link.solver_run
    assert link.send(state(1, 11)) and not link.collect(1, 0, accept).on_time.status & Status.WARM_START_RESET
    gap = 1 + cfg.mppi.warm_start_max_gap + 1
    assert link.send(state(gap, 11)) and link.collect(gap, 0, accept).on_time.status & Status.WARM_START_RESET
    assert link.send(state(gap + 1, 12)) and link.collect(gap + 1, 0, accept).on_time.status & Status.WARM_START_RESET
    assert link.collect(gap + 2, 0, accept) == (None, None)
    assert link.sessions == 2 and link.warm_start_resets == 3 and len(link.solves) == 4
    link.close()
    assert not link.send(state(99, 12)) and link.send_failed == 1


@pytest.mark.parametrize("arm", ["planar2"])
def test_planar_arm_runs_through_the_loop(arm):
    """The 2-joint arm's states and commands go through RobotLoop in memory (the wire stays 7 joints)."""
    from shared.arms.planar import TABLE2_GOAL, PlanarArm
    from shared.config import planar_config
    from shared.protocol import StateMsg, decode, encode_state

    cfg = planar_config(["mppi.samples=32", "mppi.steps=10"])
    tr = run_closed_loop(cfg, PlanarArm(), lambda t: (np.asarray(TABLE2_GOAL), np.eye(3)), 0.2)
    assert tr.q.shape == (20, 2) and tr.finite.all()
    msg = StateMsg(seq=0, t_send_ns=0, q=[0.0, 1.0], dq=[0.0, 0.0], goal_pos=TABLE2_GOAL,
                   goal_quat=(1.0, 0.0, 0.0, 0.0), goal_id=0)
    assert decode(encode_state(msg), "state").reason is not None  # 2 joints do not go on the wire
