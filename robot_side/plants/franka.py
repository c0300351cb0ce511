"""A real FR3 through pylibfranka (``--plant franka --robot-ip IP``; ``pip install 'simppi[franka]'``).

The same Plant interface as the MuJoCo plant, so the loop, the control law and the safety envelope are the same
code for both. What differs is the libfranka contract (docs/fr3.md):

- ``read()`` blocks in ``readOnce()`` until the robot's next 1 kHz state: the robot paces the loop (``paced``);
  torque control starts at the first ``apply()``, not in ``reset()``: between the two the loop waits for the
  solver's first answer, and a robot in torque control that gets no command for 20 ms aborts the motion;
- every read measures, on the robot's own clock (``readOnce``'s duration), how many 1 ms robot cycles passed
  since the last one: each cycle beyond the first went without a new command (``robot_ticks_missed``,
  ``max_consecutive_lost``; 20 in a row is libfranka's abort), whatever the robot reports as its success rate;
- the torque sent excludes gravity (the robot adds it): :class:`TorqueCommand` subtracts g(q) of the same
  Pinocchio model, limits the change to 1 Nm per tick against the torque the robot reports having taken
  (``tau_J_d``) and the torque last sent, clamps to tau_max and refuses non-finite values (it sends the last
  torque again);
- collision thresholds are set before torque control starts; ``control_command_success_rate`` is watched;
- any libfranka exception stops the robot (``robot.stop()``) and is raised as :class:`FrankaError`;
- ``stop()`` ends a running torque motion as libfranka asks (a last command with ``motion_finished``), then
  stops the robot;
- ``read_only`` connects and streams the state to the solver without ever commanding a torque.

``api`` is the pylibfranka module, or anything with its interface (``robot_side.plants.franka_sim`` runs the adapter
against MuJoCo through it, with the robot's side of the contract: gravity added, 1 Nm per tick checked).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from robot_side.control_law import Dynamics
from robot_side.plants.base import PlantState
from robot_side.safety import limit_step
from shared.config import FrankaConfig
from shared.errors import SimppiError
from shared.arms.fr3 import FR3

log = logging.getLogger("simppi.franka")

ROBOT_PERIOD_S = 1e-3  # libfranka: the robot's control cycle [s]
ABORT_AFTER_LOST = 20  # libfranka: this many consecutive lost commands abort the motion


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
    reads: int = 0  # states read while torque control ran
    robot_ticks_missed: int = 0  # robot cycles that passed between two reads beyond the one expected (robot clock)
    late_reads: int = 0  # reads that found more than one robot cycle passed since the previous read
    max_consecutive_lost: int = 0  # the most robot cycles in a row without a new command (abort at 20)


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

    def shape(self, q: np.ndarray, tau_total: np.ndarray, received: np.ndarray | None = None) -> np.ndarray:
        """``received``: the tau_d the robot reports having last taken (its state's ``tau_J_d``), when known.

        The step is limited against it, as libfranka's own rate limiter does (the robot checks the torque it
        applies, and a command that came late or never leaves it behind what was sent), then against the torque
        last sent (a late command still arrives, after the state was read); where the two are more than one step
        apart (lost commands) only the robot's counts."""
        c = self.counters
        if not (np.all(np.isfinite(tau_total)) and np.all(np.isfinite(q))):
            c.non_finite += 1
            return self.last.copy()
        tau_d = np.asarray(tau_total, dtype=float) - self.dynamics.gravity(q)  # the robot adds g(q) itself
        cut_received = False
        if received is not None:
            received = np.asarray(received, dtype=float)
            tau_d, cut_received = limit_step(received, tau_d, self.rate)
        if received is None or np.max(np.abs(self.last - received)) <= self.rate:
            tau_d, cut = limit_step(self.last, tau_d, self.rate)
        else:
            cut = False
        if cut or cut_received:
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

    def __init__(self, model: FR3, cfg: FrankaConfig, rate_nm: float, read_only: bool = False,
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
            hint = ""
            if cfg.realtime == "enforce" and "realtime" in str(exc).lower():
                hint = " (without a real-time kernel: --set franka.realtime='\"ignore\"', see docs/fr3.md)"
            raise FrankaError(f"cannot set up the FR3 at {cfg.robot_ip}: {exc}{hint}") from exc
        self.control = None
        self.state = None  # the robot's last state (libfranka's RobotState): what it reports, e.g. tau_J_d
        self._t0: float | None = None  # the robot's clock at the first read [s]
        self._q = np.zeros(self.dof)
        self._last_write_ns: int | None = None
        self._failed = False
        self.finish: dict | None = None  # how the torque motion ended (stop()): None while it runs
        self.stopped = False

    def reset(self, q0: np.ndarray) -> None:
        """A real arm starts where it is: read its state (torque control starts at the first ``apply``).
        ``q0`` is only compared."""
        self.command.reset()
        state = self.read()
        far = float(np.max(np.abs(state.q - np.asarray(q0))))
        if far > 0.05:
            log.warning("the arm is %.3f rad from robot.start_q; it starts where it is", far)

    def _start(self) -> None:
        """Start torque control and read the state of its first cycle; the command follows at once."""
        try:
            self.control = self.robot.start_torque_control()
        except Exception as exc:
            self._fail("starting torque control", exc)
        self.read()

    def read(self) -> PlantState:
        c = self.command.counters
        try:
            if self.control is not None:
                state, duration = self.control.readOnce()
                self._count_cycles(duration.to_sec())
            else:
                state = self.robot.read_once()
        except Exception as exc:
            self._fail("reading the state", exc)
        self.state = state
        rate = float(getattr(state, "control_command_success_rate", 1.0))
        if self.control is not None and c.sent > 100:  # the rate counts the last 100 commands
            c.min_success_rate = min(c.min_success_rate, rate)
            if rate < self.cfg.success_rate_warning:
                c.low_success_rate += 1
                if c.low_success_rate <= 5 or c.low_success_rate % 1000 == 0:
                    log.warning("control_command_success_rate %.3f < %.2f", rate, self.cfg.success_rate_warning)
        t_s = state.time.to_sec()  # the robot's clock
        if self._t0 is None:
            self._t0 = t_s
        self._q = np.array(state.q, dtype=float)
        return PlantState(self._q.copy(), np.array(state.dq, dtype=float), t_s - self._t0)

    def _count_cycles(self, since_last_s: float) -> None:
        """Robot cycles since the previous read: one is on time; each beyond it ran on the last torque."""
        c = self.command.counters
        c.reads += 1
        lost = int(round(since_last_s / ROBOT_PERIOD_S)) - 1  # 0 s (the first read of a motion): none
        if lost <= 0:
            return
        c.late_reads += 1
        c.robot_ticks_missed += lost
        if lost > c.max_consecutive_lost:
            c.max_consecutive_lost = lost
            if lost >= ABORT_AFTER_LOST:
                log.warning("%d robot cycles without a command before read %d of the motion: a real FR3 aborts "
                            "the motion after %d (communication_constraints_violation)", lost, c.reads,
                            ABORT_AFTER_LOST)

    def apply(self, tau_nm: np.ndarray) -> None:
        """Send the total torque (gravity included, as the law computes it) as libfranka's gravity-free tau_d."""
        if self.read_only:  # nothing is ever commanded
            self.command.shape(self._q, tau_nm)
            return
        if self.control is None:  # the motion's first command (tau_d from 0, the law's torque of this tick)
            self._start()
            tau_d = self.command.shape(self._q, tau_nm)
        else:
            tau_d = self.command.shape(self._q, tau_nm, received=self.state.tau_J_d)
        try:
            self.control.writeOnce(self.api.Torques(tau_d.tolist()))
        except Exception as exc:
            self._fail("sending the torque", exc)
        self._last_write_ns = time.monotonic_ns()

    def _fail(self, what: str, exc: Exception):
        self._failed = True
        self.stop()
        raise FrankaError(f"FR3 error while {what}: {exc}; the robot was stopped") from exc

    def stop(self) -> None:
        """End the torque motion (a last command, the torque last sent, with ``motion_finished``) unless it
        failed, then stop the robot; safe to call twice."""
        if self.stopped:
            return
        self.stopped = True
        if self.control is not None and not self._failed:
            self.finish = self._finish_motion()
        try:
            self.robot.stop()
        except Exception as exc:  # stopping an already-stopped robot may raise too
            log.warning("robot.stop() raised: %s", exc)

    def _finish_motion(self) -> dict:
        """The end of the motion, counted apart from the run's ticks: how long after the last command (wall clock
        and robot cycles: at ``ABORT_AFTER_LOST`` a real FR3 has aborted the motion by now)."""
        gap_ms = (time.monotonic_ns() - self._last_write_ns) / 1e6 if self._last_write_ns is not None else 0.0
        out = {"clean": False, "ms_after_last_command": round(gap_ms, 3), "cycles_after_last_command": None,
               "error": None}
        try:
            _, duration = self.control.readOnce()
            out["cycles_after_last_command"] = max(0, int(round(duration.to_sec() / ROBOT_PERIOD_S)) - 1)
            last = self.api.Torques(self.command.last.tolist())
            last.motion_finished = True
            self.control.writeOnce(last)
        except Exception as exc:  # the robot ended the motion itself (e.g. too long without a command)
            log.warning("ending the torque motion failed, %.1f ms after the last command: %s", gap_ms, exc)
            out["error"] = str(exc)
            return out
        out["clean"] = True
        if out["cycles_after_last_command"] >= ABORT_AFTER_LOST:
            log.warning("the motion ended %d robot cycles (%.1f ms) after the last command: a real FR3 aborts it "
                        "after %d", out["cycles_after_last_command"], gap_ms, ABORT_AFTER_LOST)
        return out

    def summary(self) -> dict:
        c = self.command.counters
        return {"read_only": self.read_only, "sent": c.sent, "rate_limited": c.rate_limited, "clamped": c.clamped,
                "non_finite": c.non_finite, "low_success_rate_reads": c.low_success_rate,
                "min_success_rate": c.min_success_rate, "reads": c.reads, "robot_ticks_missed": c.robot_ticks_missed,
                "late_reads": c.late_reads, "max_consecutive_lost": c.max_consecutive_lost,
                "contract_held": c.max_consecutive_lost < ABORT_AFTER_LOST, "finish": self.finish}
