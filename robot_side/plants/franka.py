"""A real FR3 through pylibfranka (``--plant franka --robot-ip IP``; ``pip install 'simppi[franka]'``).

The same Plant interface as the MuJoCo plant, so the loop, the control law and the safety envelope are the same
code for both. What differs is the libfranka contract (docs/fr3.md):

- ``read()`` blocks in ``readOnce()`` until the robot's next 1 kHz state: the robot paces the loop (``paced``);
- the torque sent excludes gravity (the robot adds it): :class:`TorqueCommand` subtracts g(q) of the same
  Pinocchio model, limits the change to 1 Nm per tick against the torque last *sent*, clamps to tau_max and refuses
  non-finite values (it sends the last torque again);
- collision thresholds are set before torque control starts; ``control_command_success_rate`` is watched;
- any libfranka exception stops the robot (``robot.stop()``) and is raised as :class:`FrankaError`;
- ``read_only`` connects and streams the state to the solver without ever commanding a torque.

``api`` is the pylibfranka module, or anything with its interface (``robot_side.plants.franka_sim`` runs the adapter
against MuJoCo through it, with the robot's side of the contract: gravity added, 1 Nm per tick checked).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from robot_side.control_law import Dynamics
from robot_side.plants.base import PlantState
from robot_side.safety import limit_step
from shared.config import FrankaConfig
from shared.errors import SimppiError
from shared.robot_model import RobotModel

log = logging.getLogger("simppi.franka")


class FrankaError(SimppiError):
    """The real robot (or libfranka) refused or failed; the robot has been stopped."""


def import_pylibfranka():
    try:
        import pylibfranka
    except ImportError as exc:
        raise SimppiError("--plant franka needs pylibfranka, the optional extra: pip install 'simppi[franka]' "
                          f"(import failed: {exc})") from None
    return pylibfranka


@dataclass
class CommandCounters:
    sent: int = 0
    rate_limited: int = 0  # ticks on which the 1 Nm step limit cut the command
    clamped: int = 0
    non_finite: int = 0  # ticks whose torque was not finite: the last torque was sent again
    low_success_rate: int = 0  # reads with control_command_success_rate below the warning level
    min_success_rate: float = 1.0


class TorqueCommand:
    """Total joint torque (what the law computes, gravity included) -> the torque libfranka takes each tick."""

    def __init__(self, dynamics: Dynamics, tau_max: np.ndarray, rate_nm: float) -> None:
        self.dynamics = dynamics
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.rate = float(rate_nm)
        self.last = np.zeros(len(self.tau_max))  # libfranka: start from tau_d = 0
        self.counters = CommandCounters()

    def reset(self) -> None:
        self.last[:] = 0.0

    def shape(self, q: np.ndarray, tau_total: np.ndarray) -> np.ndarray:
        c = self.counters
        if not (np.all(np.isfinite(tau_total)) and np.all(np.isfinite(q))):
            c.non_finite += 1
            return self.last.copy()
        tau_d = np.asarray(tau_total, dtype=float) - self.dynamics.gravity(q)  # the robot adds g(q) itself
        tau_d, cut = limit_step(self.last, tau_d, self.rate)
        if cut:
            c.rate_limited += 1
        clamped = np.clip(tau_d, -self.tau_max, self.tau_max)
        if np.any(clamped != tau_d):
            c.clamped += 1
        self.last[:] = clamped
        c.sent += 1
        return clamped.copy()


class FrankaPlant:
    """The FR3 through libfranka's torque interface (or its state stream only, ``read_only``)."""

    paced = True  # read() waits for the robot's tick: the loop does not schedule ticks itself

    def __init__(self, model: RobotModel, cfg: FrankaConfig, rate_nm: float, read_only: bool = False,
                 api=None) -> None:
        if not cfg.robot_ip:
            from shared.errors import ConfigError

            raise ConfigError("franka.robot_ip", cfg.robot_ip, "the robot's FCI address (--robot-ip)")
        self.api = api if api is not None else import_pylibfranka()
        self.cfg = cfg
        self.read_only = read_only
        self.dof = model.dof
        self.command = TorqueCommand(Dynamics(model), model.limits.tau_max_nm, rate_nm)
        realtime = self.api.RealtimeConfig.kEnforce if cfg.realtime == "enforce" else self.api.RealtimeConfig.kIgnore
        try:
            self.robot = self.api.Robot(cfg.robot_ip, realtime)
            if cfg.recover:
                self.robot.automatic_error_recovery()
            self.robot.set_collision_behavior(list(cfg.lower_torque_thresholds), list(cfg.upper_torque_thresholds),
                                              list(cfg.lower_force_thresholds), list(cfg.upper_force_thresholds))
        except Exception as exc:  # libfranka raises its own exception types
            raise FrankaError(f"cannot set up the FR3 at {cfg.robot_ip}: {exc}") from exc
        self.control = None
        self._t = 0.0
        self._q = np.zeros(self.dof)
        self.stopped = False

    def reset(self, q0: np.ndarray) -> None:
        """A real arm starts where it is: start torque control (unless read-only). ``q0`` is only compared."""
        self.command.reset()
        try:
            if not self.read_only:
                self.control = self.robot.start_torque_control()
        except Exception as exc:
            self._fail("starting torque control", exc)
        state = self.read()
        far = float(np.max(np.abs(state.q - np.asarray(q0))))
        if far > 0.05:
            log.warning("the arm is %.3f rad from robot.start_q; it starts where it is", far)
        self._t = 0.0

    def read(self) -> PlantState:
        try:
            if self.control is not None:
                state, duration = self.control.readOnce()
                self._t += duration.to_sec()
            else:
                state = self.robot.read_once()
                self._t += 1e-3
        except Exception as exc:
            self._fail("reading the state", exc)
        rate = float(getattr(state, "control_command_success_rate", 1.0))
        c = self.command.counters
        if self.control is not None and c.sent > 100:  # the rate counts the last 100 commands
            c.min_success_rate = min(c.min_success_rate, rate)
            if rate < self.cfg.success_rate_warning:
                c.low_success_rate += 1
                if c.low_success_rate <= 5 or c.low_success_rate % 1000 == 0:
                    log.warning("control_command_success_rate %.3f < %.2f", rate, self.cfg.success_rate_warning)
        self._q = np.array(state.q, dtype=float)
        return PlantState(self._q.copy(), np.array(state.dq, dtype=float), self._t)

    def apply(self, tau_nm: np.ndarray) -> None:
        """Send the total torque (gravity included, as the law computes it) as libfranka's gravity-free tau_d."""
        tau_d = self.command.shape(self._q, tau_nm)
        if self.control is None:  # read-only: nothing is ever commanded
            return
        try:
            self.control.writeOnce(self.api.Torques(tau_d.tolist()))
        except Exception as exc:
            self._fail("sending the torque", exc)

    def _fail(self, what: str, exc: Exception):
        self.stop()
        raise FrankaError(f"FR3 error while {what}: {exc}; the robot was stopped") from exc

    def stop(self) -> None:
        if self.stopped:
            return
        self.stopped = True
        try:
            self.robot.stop()
        except Exception as exc:  # stopping an already-stopped robot may raise too
            log.warning("robot.stop() raised: %s", exc)

    def summary(self) -> dict:
        c = self.command.counters
        return {"read_only": self.read_only, "sent": c.sent, "rate_limited": c.rate_limited, "clamped": c.clamped,
                "non_finite": c.non_finite, "low_success_rate_reads": c.low_success_rate,
                "min_success_rate": c.min_success_rate}
