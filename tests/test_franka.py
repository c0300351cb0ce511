"""The real-FR3 adapter without an arm: its command shaping, read-only mode and error handling against the MuJoCo
FR3 behind pylibfranka's interface (robot_side.plants.franka_sim, which checks the libfranka contract), a full
loopback through it, and the clear error when pylibfranka is missing."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from robot_side.control_law import Dynamics
from robot_side.plants import franka_sim
from robot_side.plants.franka import FrankaError, FrankaPlant, TorqueCommand, import_pylibfranka
from shared.config import load_config
from shared.errors import ConfigError, SimppiError
from shared.arms.fr3 import READY_Q
from tests.test_e2e import ROOT, env


def plant(model, read_only=False, **changes):
    cfg = load_config(overrides=['franka.robot_ip="sim"', *[f"franka.{k}={v}" for k, v in changes.items()]])
    return FrankaPlant(model, cfg.franka, 1.0, read_only=read_only, api=franka_sim)


def test_missing_pylibfranka_names_the_extra(monkeypatch):
    """Without pylibfranka (hidden here if it is installed), --plant franka fails with one line naming the extra."""
    monkeypatch.setitem(sys.modules, "pylibfranka", None)  # import pylibfranka raises ImportError
    with pytest.raises(SimppiError, match=r"simppi\[franka\]"):
        import_pylibfranka()
    hide = ("import runpy, sys; sys.modules['pylibfranka'] = None; sys.argv[0] = 'simppi-robot'; "
            "runpy.run_module('robot_side.cli', run_name='__main__')")
    proc = subprocess.run([sys.executable, "-c", hide, "--plant", "franka", "--robot-ip", "172.16.0.2",
                           "--endpoint", "tcp://127.0.0.1:9"], cwd=ROOT, env=env(), capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2 and "simppi[franka]" in proc.stderr, proc.stderr


def test_torque_command_removes_gravity_limits_the_step_and_clamps(model, rng):
    dyn = Dynamics(model)
    cmd = TorqueCommand(dyn, model.limits.tau_max_nm, 1.0)
    q = np.asarray(READY_Q) + rng.normal(0, 0.2, 7)
    g = dyn.gravity(q)
    small = rng.normal(0, 0.3, 7)
    np.testing.assert_allclose(cmd.shape(q, g + small), small, atol=1e-12)  # within 1 Nm of 0: sent as it is
    tau_max = model.limits.tau_max_nm
    target = rng.uniform(-0.8, 0.8, 7) * tau_max
    sent = [cmd.shape(q, g + target) for _ in range(200)]
    steps = np.abs(np.diff(np.vstack([small, *sent]), axis=0)).max(axis=1)
    assert steps.max() <= 1.0 + 1e-12 and cmd.counters.rate_limited > 0
    np.testing.assert_allclose(sent[-1], target, atol=1e-9)  # reached along a straight line
    first = (sent[0] - small) / np.linalg.norm(sent[0] - small)
    np.testing.assert_allclose(first, (target - small) / np.linalg.norm(target - small), atol=1e-9)
    beyond = target.copy()
    beyond[0] = 3 * tau_max[0]
    for _ in range(400):
        out = cmd.shape(q, g + beyond)
    assert out[0] == tau_max[0] and np.all(np.abs(out) <= tau_max) and cmd.counters.clamped > 0
    last = cmd.last.copy()
    np.testing.assert_array_equal(cmd.shape(q, np.full(7, np.nan)), last)
    assert cmd.counters.non_finite == 1


def test_the_step_is_limited_against_what_the_robot_took_and_what_was_sent(model):
    """With the robot's reported tau_J_d one command behind, the next command is within 1 Nm of both (a late
    command still lands); with it far behind (lost commands), within 1 Nm of what the robot holds."""
    dyn = Dynamics(model)
    q = np.asarray(READY_Q)
    g = dyn.gravity(q)
    cmd = TorqueCommand(dyn, model.limits.tau_max_nm, 1.0)
    for _ in range(3):  # ramp joint 1 to 3 Nm: sent 1, 2, 3
        cmd.shape(q, g + np.array([3.0, 0, 0, 0, 0, 0, 0]))
    out = cmd.shape(q, g + np.array([-5.0, 0, 0, 0, 0, 0, 0]), received=np.array([2.0, 0, 0, 0, 0, 0, 0]))
    assert out[0] == 2.0  # 1 Nm down from what was sent (3) is also within 1 Nm of what the robot took (2)
    cmd.last[:] = [6.0, 0, 0, 0, 0, 0, 0]  # five commands lost on the way up: the robot holds 1 Nm
    out = cmd.shape(q, g + np.array([6.0, 0, 0, 0, 0, 0, 0]), received=np.array([1.0, 0, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(out, [2.0, 0, 0, 0, 0, 0, 0], atol=1e-12)
    assert cmd.counters.rate_limited == 4


def test_adapter_runs_the_contract_on_the_simulated_robot(model):
    p = plant(model)
    robot = p.robot
    assert robot.collision_behavior[0] == list(load_config().franka.lower_torque_thresholds)
    p.reset(np.asarray(READY_Q))
    state = p.read()
    dyn = Dynamics(model)
    for k in range(300):  # hold against gravity with a ramped-in extra torque on joint 4
        extra = np.zeros(7)
        extra[3] = min(5.0, 0.05 * k)
        p.apply(dyn.gravity(state.q) + extra)
        state = p.read()
    # the torque that reached the "robot" excludes gravity (it adds its own), so joint 4 felt about the extra
    np.testing.assert_allclose(robot.active.last[3], 5.0, atol=1e-6)
    assert robot.commands_received == 300 and p.summary()["sent"] == 300
    p.stop()
    assert robot.stopped


def test_a_missed_command_lowers_the_success_rate_and_a_jump_stops_the_robot(model):
    p = plant(model)
    p.reset(np.asarray(READY_Q))
    dyn = Dynamics(model)
    state = p.read()
    for k in range(250):
        if k % 10 != 5:  # every 10th command is lost
            p.apply(dyn.gravity(state.q))
        state = p.read()
    assert p.summary()["min_success_rate"] <= 0.91 and p.summary()["low_success_rate_reads"] > 0
    p.command.rate = 100.0  # a shaper that lets a 40 Nm jump through: the robot refuses and stops
    with pytest.raises(FrankaError, match="discontinuity"):
        p.apply(dyn.gravity(state.q) + 40.0)
    assert p.robot.stopped


def test_read_only_streams_the_state_and_never_commands(model):
    p = plant(model, read_only=True)
    p.reset(np.asarray(READY_Q))
    for _ in range(50):
        s = p.read()
        p.apply(np.full(7, 10.0))
    assert p.robot.active is None and p.robot.commands_received == 0
    np.testing.assert_allclose(s.q, READY_Q)
    assert p.summary()["read_only"]


def test_bad_franka_settings_fail_before_anything_moves(model):
    with pytest.raises(ConfigError, match="franka.robot_ip"):
        FrankaPlant(model, load_config().franka, 1.0, api=franka_sim)
    with pytest.raises(ConfigError, match="franka.lower_torque_thresholds"):
        load_config(overrides=["franka.lower_torque_thresholds=[50,50,50,50,50,50,50]"])
    proc = subprocess.run([sys.executable, "-m", "robot_side.cli", "--plant", "franka", "--robot-ip", "10.0.0.2",
                           "--mode", "lockstep", "--endpoint", "tcp://127.0.0.1:9"], cwd=ROOT, env=env(),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and ("robot.mode" in proc.stderr or "simppi[franka]" in proc.stderr)


def test_loopback_through_the_adapter_converges(tmp_path):
    out = tmp_path / "s.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "loopback_sim.py"), "--device", "cpu", "--mode",
                           "lockstep", "--duration", "5", "--plant", "franka_sim", "--json", str(out)],
                          cwd=ROOT, env=env(), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads(out.read_text())
    assert s["goals"][0]["converged"] and s["goals"][0]["convergence_time_s"] < 5.0
    assert s["plant"]["sent"] == 5000 and s["plant"]["non_finite"] == 0
    assert s["joint_limit_violations"] == 0
