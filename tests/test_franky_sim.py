"""The real-robot path against the real client library: franky-sim (a MuJoCo FR3 behind libfranka's network
protocol, TCP + UDP on 127.0.0.1) driven through the official pylibfranka, by the adapter alone and by
``simppi-robot --plant franka`` against a ``simppi-solver``, each a real subprocess.

franky-sim always reports ``control_command_success_rate`` 1.0 and checks neither the 1 Nm per tick rate nor lost
commands, so the contract is checked from the evidence the robot does give: the torque it reports having received
(``tau_J_d``) and its own clock (``readOnce``'s duration, which the adapter turns into lost cycles)."""

from __future__ import annotations

import gc
import json
import queue
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

EXTRA = "pip install -e '.[franka-sim]'"
pylibfranka = pytest.importorskip("pylibfranka", reason=f"pylibfranka is not installed ({EXTRA})")
pytest.importorskip("franky_sim", reason=f"franky-sim is not installed ({EXTRA})")

from robot_side.control_law import Dynamics  # noqa: E402
from robot_side.plants.franka import ABORT_AFTER_LOST, FrankaError, FrankaPlant  # noqa: E402
from shared.config import load_config  # noqa: E402
from tests.conftest import free_tcp_port  # noqa: E402
from tests.test_e2e import ROOT, env  # noqa: E402

HOST = "127.0.0.1"  # franky-sim binds its fixed FCI ports (1337 robot, 1338 gripper) on this address only
FRANKA = ['franka.robot_ip="127.0.0.1"', 'franka.realtime="ignore"']  # no real-time kernel here
STARTUP_S = 60.0  # the most a subprocess may take to say it is ready (a loaded CI machine)


class Lines:
    """A subprocess's output, read by a thread (so its pipe never fills), waited on line by line."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.seen: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._q.put(line)
        self._q.put(None)

    def wait_for(self, text: str, timeout_s: float) -> bool:
        """True once a line containing ``text`` came; False if the process ended or the time ran out."""
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                return False
            self.seen.append(line)
            if text in line:
                return True
        return False


def end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def franky_sim():
    """One franky-sim (MuJoCo backend, headless) serving 127.0.0.1 for this module's tests."""
    e = env()
    e["PYTHONUNBUFFERED"] = "1"  # its ready line must come through the pipe at once
    proc = subprocess.Popen([sys.executable, "-m", "franky_sim.run_server", "--simulator", "mujoco", "--hostname",
                             HOST], env=e, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = Lines(proc)
    try:
        if not out.wait_for("as the robot IP address", STARTUP_S):
            end(proc)
            text = "".join(out.seen)
            if "Could not find available hostname" in text:
                pytest.skip(f"{HOST}:1337 is taken (another franky-sim or FCI server runs here)")
            pytest.fail(f"franky-sim did not start:\n{text}")
        yield proc
    finally:
        end(proc)


def test_adapter_holds_the_contract_through_pylibfranka(franky_sim, model):
    """readOnce / writeOnce through robot_side.plants.franka: the torque the robot reports receiving excludes
    gravity and changed by at most 1 Nm a tick, gravity-only holds the arm, no run of lost cycles reached
    libfranka's abort, and the motion ends cleanly (the robot is idle afterwards)."""
    cfg = load_config(overrides=FRANKA)
    p = FrankaPlant(model, cfg.franka, cfg.safety.torque_rate_nm)  # the real pylibfranka
    try:
        p.reset(p.read().q)
        assert p.control is None  # torque control waits for the first command
        dyn = Dynamics(model)
        s = p.read()
        q0 = s.q
        received, q = [], []
        for k in range(400):
            extra = np.zeros(7)
            if 200 <= k < 300:  # a 3 Nm step on joint 4: the adapter ramps it in and out
                extra[3] = 3.0
            p.apply(dyn.gravity(s.q) + extra)
            s = p.read()
            received.append(np.array(p.state.tau_J_d))
            q.append(s.q)
        received, q = np.array(received), np.array(q)
        # the robot's side: from tau_d = 0, never more than 1 Nm a tick, gravity excluded (the robot adds its own)
        assert np.abs(received[0]).max() <= 1.0 + 1e-9
        assert np.abs(np.diff(received, axis=0)).max() <= 1.0 + 1e-9
        np.testing.assert_allclose(received[150], 0.0, atol=1e-9)
        np.testing.assert_allclose(received[290], [0, 0, 0, 3.0, 0, 0, 0], atol=1e-9)
        # our g(q) holds franky-sim's arm (its own Pinocchio model of the FR3) still for 200 ms
        assert np.abs(q[:200] - q0).max() < 2e-3
        summary = p.summary()
        assert summary["sent"] == 400 and summary["reads"] == 401  # the first cycle of the motion, then each tick
        assert summary["rate_limited"] >= 4 and summary["non_finite"] == 0 and summary["clamped"] == 0
        assert summary["min_success_rate"] == 1.0 and summary["low_success_rate_reads"] == 0
        assert summary["max_consecutive_lost"] < ABORT_AFTER_LOST and summary["contract_held"]
        p.stop()
        assert p.finish["clean"] and p.finish["error"] is None
        assert p.robot.read_once().robot_mode == pylibfranka.RobotMode.Idle
    finally:
        p.stop()
        del p
        gc.collect()  # the connection closes: franky-sim takes the next client


def test_a_libfranka_error_stops_the_robot_and_is_raised(franky_sim, model):
    """A motion ended behind the adapter's back (libfranka's "Move command preempted") comes out of a read (the
    next, or one after states already on their way) as a FrankaError, with the robot stopped and no attempt to
    finish the motion."""
    cfg = load_config(overrides=FRANKA)
    p = FrankaPlant(model, cfg.franka, cfg.safety.torque_rate_nm)
    try:
        p.reset(p.read().q)
        dyn = Dynamics(model)
        s = p.read()
        for _ in range(20):
            p.apply(dyn.gravity(s.q))
            s = p.read()
        p.robot.stop()  # as a second thread or the robot's user would
        with pytest.raises(FrankaError, match="preempted"):
            for _ in range(200):  # a state already on its way may still be read first (seen on a loaded machine)
                p.read()
        assert p.stopped and p.finish is None
    finally:
        p.stop()
        del p
        gc.collect()


def test_simppi_robot_runs_through_pylibfranka_with_the_mujoco_plants_accounting(franky_sim, tmp_path):
    """simppi-robot --plant franka --robot-ip 127.0.0.1 against a real CPU solver: every tick read from the robot
    and commanded through libfranka, no libfranka error, the motion ended cleanly, and the summary has the same
    accounting (robot, safety envelope, tick phases) as a run of the MuJoCo plant against the same solver."""
    port = free_tcp_port()
    endpoint = f"tcp://127.0.0.1:{port}"
    solver = subprocess.Popen([sys.executable, "-m", "solver_side.cli", "--device", "cpu", "--endpoint", endpoint,
                               "--set", "mppi.samples=16"], env=env(), cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True)
    out = Lines(solver)
    try:
        assert out.wait_for("ready on", STARTUP_S), "".join(out.seen)

        def robot(name: str, *args: str) -> tuple[subprocess.CompletedProcess, dict]:
            path = tmp_path / f"{name}.json"
            proc = subprocess.run([sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode",
                                   "realtime", "--json", str(path), *args], env=env(), cwd=ROOT,
                                  capture_output=True, text=True, timeout=300)
            assert proc.returncode in (0, 3), proc.stdout + proc.stderr  # 3: a watchdog brake on a slow CPU
            return proc, json.loads(path.read_text())

        _, sim = robot("mujoco", "--duration", "0.3")
        proc, s = robot("franka", "--plant", "franka", "--robot-ip", HOST, "--duration", "2",
                        "--set", 'franka.realtime="ignore"')
    finally:
        end(solver)
    r, plant = s["robot"], s["plant"]
    assert s["aborted"] is None and "FR3 error" not in proc.stderr and "Traceback" not in proc.stderr
    assert (proc.returncode == 3) == (r["brake_events"] > 0 or s["joint_limit_violations"] > 0)
    assert r["ticks"] == 2000 and plant["sent"] == 2000 and not plant["read_only"]
    assert plant["reads"] == 2000  # each tick's state (the one the motion ended on is counted in "finish")
    assert plant["non_finite"] == 0 and plant["min_success_rate"] == 1.0
    assert 0 <= plant["late_reads"] <= plant["robot_ticks_missed"]
    assert plant["max_consecutive_lost"] <= plant["robot_ticks_missed"]
    assert plant["contract_held"] == (plant["max_consecutive_lost"] < ABORT_AFTER_LOST)
    assert plant["finish"]["clean"] and plant["finish"]["error"] is None
    # the loop ends the motion right after its last torque, before its summary: within libfranka's 20 cycles
    assert 0 <= plant["finish"]["cycles_after_last_command"] < ABORT_AFTER_LOST, plant["finish"]
    # the same accounting as the MuJoCo plant: every field of the summary, of the envelope and of the tick phases
    assert set(s) == set(sim) and set(r) == set(sim["robot"])
    assert set(r["safety"]) == set(sim["robot"]["safety"]) and r["safety"]["non_finite"] == 0
    assert set(r["tick_phases_us"]) == set(sim["robot"]["tick_phases_us"])
    assert r["tick_phases_us"]["read"]["count"] == 2000
    assert r["on_time_commands"] + r["deadline_misses"] == r["ticks"] - 1
