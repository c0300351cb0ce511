"""pylibfranka's interface over the MuJoCo FR3, with the robot's side of the libfranka contract.

``--plant franka_sim`` runs the real-robot adapter (robot_side.plants.franka) unchanged against this module instead
of pylibfranka, so everything the adapter does is exercised without an arm: the torque it sends must exclude
gravity (this "robot" adds MuJoCo's own g(q), as the FR3 adds its own), change by at most 1 Nm per tick and stay
within tau_max (else it raises, as the FR3 stops with a reflex), and a tick without a command lowers
``control_command_success_rate`` (the fraction of the last 100 commands that arrived).

Only what simppi uses is provided: RealtimeConfig, Robot (set_collision_behavior, automatic_error_recovery,
start_torque_control, read_once, stop), the active control's readOnce/writeOnce, Torques, Duration.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from shared.config import load_config
from shared.arms.fr3 import READY_Q, FR3

RATE_TOLERANCE_NM = 1.0 + 1e-9


class RealtimeConfig:
    kEnforce = "enforce"
    kIgnore = "ignore"


class Torques:
    def __init__(self, tau) -> None:
        self.tau_J = [float(v) for v in tau]
        self.motion_finished = False


@dataclass
class Duration:
    seconds: float

    def to_sec(self) -> float:
        return self.seconds


@dataclass
class RobotState:
    q: list
    dq: list
    tau_J_d: list
    control_command_success_rate: float
    time: Duration  # the robot's clock


class SimulatedFrankaError(RuntimeError):
    """What the real robot would stop with (a reflex, or a violated contract)."""


class Robot:
    """One simulated FR3 at ``ip`` (ignored), starting at rest in the ready pose."""

    def __init__(self, ip: str, realtime=RealtimeConfig.kEnforce, start_q=READY_Q) -> None:
        self.ip = ip
        self.model_info = FR3()
        cfg = load_config()
        self.model = self.model_info.mujoco_model(damping=cfg.plant.damping, armature=cfg.plant.armature,
                                                  frictionloss=cfg.plant.frictionloss)
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = start_q
        mujoco.mj_forward(self.model, self.data)
        self._gravity_data = mujoco.MjData(self.model)
        self.tau_max = self.model_info.limits.tau_max_nm
        self.collision_behavior = None
        self.recoveries = 0
        self.active = None
        self.stopped = False
        self.commands_received = 0

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """MuJoCo's g(q): the bias force at zero velocity (independent of the adapter's Pinocchio model)."""
        d = self._gravity_data
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(self.model, d)
        return d.qfrc_bias.copy()

    def set_collision_behavior(self, lower_torque, upper_torque, lower_force, upper_force) -> None:
        if self.active is not None:
            raise SimulatedFrankaError("set_collision_behavior while a control loop runs (libfranka forbids it)")
        if (len(lower_torque), len(upper_torque), len(lower_force), len(upper_force)) != (7, 7, 6, 6):
            raise SimulatedFrankaError("collision thresholds: 7 torques and 6 forces each")
        self.collision_behavior = (list(lower_torque), list(upper_torque), list(lower_force), list(upper_force))

    def automatic_error_recovery(self) -> None:
        self.recoveries += 1
        self.stopped = False

    def start_torque_control(self):
        if self.active is not None:
            raise SimulatedFrankaError("a control loop is already running")
        self.active = ActiveTorqueControl(self)
        return self.active

    def read_once(self) -> RobotState:
        return self._state(1.0)

    def _state(self, success_rate: float) -> RobotState:
        sent = self.active.last if self.active is not None else np.zeros(7)
        return RobotState(self.data.qpos.tolist(), self.data.qvel.tolist(), sent.tolist(), success_rate,
                          Duration(float(self.data.time)))

    def stop(self) -> None:
        self.stopped = True
        self.active = None


class ActiveTorqueControl:
    """readOnce() returns the state of the current tick; writeOnce() applies tau_d + g(q) for one period."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.last = np.zeros(7)  # libfranka expects the first command near 0
        self._arrived: deque[bool] = deque(maxlen=100)
        self._pending = False  # a state was read and its command not yet written

    def readOnce(self):  # noqa: N802 - pylibfranka's name
        r = self.robot
        if r.stopped:
            raise SimulatedFrankaError("the robot was stopped")
        if r.active is not self:
            raise SimulatedFrankaError("readOnce after the motion finished")
        if self._pending:  # the previous tick's command never came: the robot reuses the last torque
            self._arrived.append(False)
            self._step(self.last)
        self._pending = True
        rate = sum(self._arrived) / len(self._arrived) if self._arrived else 1.0
        return r._state(rate), Duration(r.model.opt.timestep)

    def writeOnce(self, torques: Torques) -> None:  # noqa: N802 - pylibfranka's name
        r = self.robot
        tau_d = np.asarray(torques.tau_J, dtype=float)
        if tau_d.shape != (7,) or not np.all(np.isfinite(tau_d)):
            r.stop()
            raise SimulatedFrankaError(f"invalid torque command {torques.tau_J}")
        if np.max(np.abs(tau_d - self.last)) > RATE_TOLERANCE_NM:
            r.stop()
            raise SimulatedFrankaError("controller_torque_discontinuity: the commanded torque changed by "
                                       f"{np.max(np.abs(tau_d - self.last)):.3f} Nm in one tick")
        if np.any(np.abs(tau_d) > r.tau_max + 1e-9):
            r.stop()
            raise SimulatedFrankaError("commanded torque above tau_max")
        self._arrived.append(True)
        self._pending = False
        r.commands_received += 1
        self.last = tau_d
        self._step(tau_d)
        if torques.motion_finished:  # the motion ends with this command
            r.active = None

    def _step(self, tau_d: np.ndarray) -> None:
        r = self.robot
        r.data.ctrl[:] = tau_d + r.gravity(r.data.qpos)  # the robot adds gravity to what it receives
        mujoco.mj_step(r.model, r.data)
