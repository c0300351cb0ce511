"""The robot's control loop: read the plant, send the state, take the command by the deadline, apply eq. 39-40.

Two clocks:

* ``realtime``: tick k starts at t0 + k * period on the wall clock (absolute scheduling: sleep until shortly
  before, then spin); the tick waits for its command until ``deadline_us`` after its start. Jitter (start later
  than scheduled) and overruns (tick work past its period) are counted.
* ``lockstep``: the plant advances only when that tick's command has arrived, so a run is deterministic on any
  CPU; a command later than ``lockstep_timeout_s`` aborts the run.

A tick whose own command misses its deadline is a deadline miss: the acceleration in use stays, or is replaced by
a late command for an earlier state that arrived meanwhile (no older than ``max_command_age_ticks``). After
``brake_after_misses`` consecutive ticks without any new command the arm brakes (joint damping to rest, then a hold)
until ``resume_after_commands`` ticks in a row bring new commands.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from robot_side.control_law import ControlLaw
from robot_side.link import SolverLink
from robot_side.plants.base import Plant
from robot_side.recording import TAIL_SCALARS as REC_SCALARS
from robot_side.tracking import ConvergenceTracker, FrameKinematics, pose_errors
from shared.config import Config
from shared.errors import SimppiError
from shared.geometry import rotation_from_quat_wxyz
from shared.goals import GoalSchedule
from shared.protocol import CommandMsg, StateMsg
from shared.robot_model import RobotModel
from shared.stats import LatencyStats, RunLength

log = logging.getLogger(__name__)


class SolverTimeout(SimppiError):
    """The solver did not answer in time where the loop cannot go on without it (startup, lockstep)."""


@dataclass
class LoopCounters:
    """Everything the loop counts, reported in its summary."""

    ticks: int = 0
    on_time_commands: int = 0  # ticks whose own command arrived by the deadline (tick 0 uses the startup answer)
    misses: RunLength = field(default_factory=RunLength)  # deadline misses (the tick's own command not in time)
    late_commands: int = 0  # commands for an earlier state, adopted when they arrived
    stale_commands: int = 0  # commands older than max_command_age_ticks, or already superseded: dropped
    future_commands: int = 0  # commands for a seq not yet sent: dropped
    tick_overruns: int = 0
    brake_events: int = 0
    brake_ticks: int = 0
    torque_clamps: int = 0  # ticks on which some joint torque hit its limit
    joint_limit_violations: int = 0  # ticks with some joint outside its position limit
    ticks_without_command: RunLength = field(default_factory=RunLength)


class RobotLoop:
    """The 1 kHz loop over one plant and one solver link."""

    def __init__(self, cfg: Config, model: RobotModel, plant: Plant, link: SolverLink,
                 schedule: GoalSchedule, trace: bool = False, recorder=None, view=None) -> None:
        self.cfg = cfg
        self.rc = cfg.robot
        self.plant = plant
        self.link = link
        self.schedule = schedule
        self.law = ControlLaw(model, cfg.law, cfg.brake, self.rc.period_s)
        self.kin = FrameKinematics(model)
        self.limits = model.limits
        self.tau_max = model.limits.tau_max_nm
        self.goal_rots = [rotation_from_quat_wxyz(q) for q in schedule.quaternions]
        self.counters = LoopCounters()
        self.rtt = LatencyStats()
        self.jitter = LatencyStats()
        self.tracker = ConvergenceTracker()
        self.aborted: str | None = None
        self._send_ns = np.zeros(4096, dtype=np.int64)  # send time by seq % 4096, for round-trip times
        self._ddq = np.zeros(plant.dof)  # acceleration in use
        self._ddq_seq = -1  # seq of the command in use
        self._braking = False
        self._hold_q: np.ndarray | None = None
        self._fresh_in_row = 0
        self._stop = False
        self.duration_s = 0.0
        self.min_manipulability = float("inf")
        self.contact_ticks = 0
        self.max_contacts = 0
        self._contact_count = getattr(plant, "contact_count", None)
        self._trace_on = trace
        self.trace: dict[str, np.ndarray] = {}
        self._cmd_horizon = (float("nan"), float("nan"))  # (dt2, t_K) of the command in use
        self._cmd_solve_us = float("nan")  # the solver's solve time of the command in use
        self._rtt_now_us = float("nan")  # round trip of a command received this tick
        self._view = view  # robot_side.viewer.LiveView (--view)
        self._recorder = recorder  # robot_side.recording.Recorder: every tick on file (--record)
        if recorder is not None:
            self._rec = {name: recorder.view(name) for name in ("t_s", "goal_id", "q", "dq", "ddq_ref", "tau",
                                                                 "pos", "quat_wxyz", "goal_pos", "goal_quat_wxyz")}
            self._rot9 = np.zeros(9)

    # -- commands -------------------------------------------------------------------------------------------------

    def _on_receive(self, seq_now: int):
        max_age = self.rc.max_command_age_ticks

        def accept(cmd: CommandMsg, t_recv_ns: int) -> bool:
            if cmd.seq > seq_now:
                self.counters.future_commands += 1
                return False
            self._rtt_now_us = (t_recv_ns - self._send_ns[cmd.seq % len(self._send_ns)]) / 1e3
            self.rtt.record_us(self._rtt_now_us)
            if cmd.seq <= self._ddq_seq or cmd.seq < seq_now - max_age:
                self.counters.stale_commands += 1
                return False
            return True

        return accept

    def _adopt(self, cmd: CommandMsg) -> None:
        self._ddq[:] = cmd.ddq
        self._ddq_seq = cmd.seq
        self._cmd_horizon = (cmd.dt2_s, cmd.horizon_s)
        self._cmd_solve_us = cmd.solve_us

    def stop(self) -> None:
        """Ask the loop to end after the current tick (signal handlers call this)."""
        self._stop = True

    # -- one tick -------------------------------------------------------------------------------------------------

    def _state(self, seq: int, q: np.ndarray, dq: np.ndarray, goal: int) -> StateMsg:
        t = time.monotonic_ns()
        self._send_ns[seq % len(self._send_ns)] = t
        return StateMsg(seq=seq, t_send_ns=t, q=q, dq=dq, goal_pos=self.schedule.positions[goal],
                        goal_quat=self.schedule.quaternions[goal], goal_id=goal)

    def _track(self, k: int, t_s: float, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, goal: int,
               on_time: bool) -> None:
        """Per-tick bookkeeping after the torque is out: errors, limits, manipulability, contacts, trace."""
        rot, pos, mani = self.kin.pose_and_manipulability(q)
        pos_err, ori_err = pose_errors(rot, pos, self.goal_rots[goal], self.schedule.positions[goal])
        self.tracker.update(t_s, goal, pos_err, ori_err)
        if np.any(q < self.limits.lower_rad) or np.any(q > self.limits.upper_rad):
            self.counters.joint_limit_violations += 1
        self.min_manipulability = min(self.min_manipulability, mani)
        contacts = self._contact_count() if self._contact_count is not None else 0
        if contacts:
            self.contact_ticks += 1
            self.max_contacts = max(self.max_contacts, contacts)
        if self._trace_on:
            tr = self.trace
            tr["t_s"][k] = t_s
            tr["q"][k], tr["dq"][k], tr["ddq_ref"][k], tr["tau"][k] = q, dq, self._ddq, tau
            tr["pos"][k], tr["rot"][k] = pos, rot
            tr["goal"][k], tr["pos_err"][k], tr["ori_err"][k] = goal, pos_err, ori_err
            tr["manipulability"][k], tr["contacts"][k] = mani, contacts
            tr["braking"][k], tr["on_time"][k] = self._braking, on_time
            tr["dt2_s"][k], tr["horizon_s"][k] = self._cmd_horizon
        if self._recorder is not None:
            self._record(t_s, q, dq, tau, goal, rot, pos, pos_err, ori_err, mani, contacts, on_time)
        if self._view is not None:
            self._view.tick(k, self.schedule.positions[goal], self.schedule.quaternions[goal])

    def _record(self, t_s, q, dq, tau, goal, rot, pos, pos_err, ori_err, mani, contacts, on_time) -> None:
        """One row into the recording's ring (a copy; the writer process encodes it)."""
        rec, row = self._rec, self._recorder.row
        rec["t_s"][0], rec["goal_id"][0] = t_s, goal
        rec["q"][:], rec["dq"][:], rec["ddq_ref"][:], rec["tau"][:] = q, dq, self._ddq, tau
        rec["pos"][:] = pos
        self._rot9[:] = rot.reshape(9)
        mujoco.mju_mat2Quat(rec["quat_wxyz"], self._rot9)
        rec["goal_pos"][:] = self.schedule.positions[goal]
        rec["goal_quat_wxyz"][:] = self.schedule.quaternions[goal]
        row[REC_SCALARS] = (pos_err, ori_err, mani, self._cmd_horizon[0], self._cmd_horizon[1], self._rtt_now_us,
                            self._cmd_solve_us, float(on_time), float(self._braking), float(contacts))
        self._recorder.push()
        self._rtt_now_us = float("nan")

    def _allocate_trace(self, n: int) -> None:
        dof = self.plant.dof
        shapes = {"t_s": (), "q": (dof,), "dq": (dof,), "ddq_ref": (dof,), "tau": (dof,), "pos": (3,),
                  "rot": (3, 3), "goal": (), "pos_err": (), "ori_err": (), "manipulability": (), "contacts": (),
                  "braking": (), "on_time": (), "dt2_s": (), "horizon_s": ()}
        ints = {"goal", "contacts", "braking", "on_time"}
        self.trace = {k: np.zeros((n, *v), dtype=np.int32 if k in ints else np.float64) for k, v in shapes.items()}

    def _control(self, q: np.ndarray, dq: np.ndarray, fresh: bool) -> np.ndarray:
        c, rc = self.counters, self.rc
        if fresh:
            c.ticks_without_command.clear()
            self._fresh_in_row += 1
        else:
            c.ticks_without_command.hit()
            self._fresh_in_row = 0
        if not self._braking and c.ticks_without_command.current >= rc.brake_after_misses:
            self._braking = True
            self._hold_q = None
            c.brake_events += 1
            log.warning("no command for %d ticks: braking", c.ticks_without_command.current)
        elif self._braking and self._fresh_in_row >= rc.resume_after_commands:
            self._braking = False
            self.law.reset(q, dq)
            log.info("commands are back: resuming")
        if self._braking:
            c.brake_ticks += 1
            if self._hold_q is None and np.max(np.abs(dq)) < self.cfg.brake.rest_speed:
                self._hold_q = q.copy()
            tau = self.law.brake_torque(q, dq, self._hold_q)
        else:
            tau = self.law.torque(q, dq, self._ddq)
        if np.any(np.abs(tau) > self.tau_max):
            c.torque_clamps += 1
            tau = np.clip(tau, -self.tau_max, self.tau_max)
        return tau

    # -- the loop -------------------------------------------------------------------------------------------------

    def _first_command(self, q: np.ndarray, dq: np.ndarray) -> CommandMsg:
        """Send state 0 until the solver is connected, then wait for its answer (startup timeout)."""
        deadline = time.monotonic_ns() + int(self.rc.startup_timeout_s * 1e9)
        state = self._state(0, q, dq, 0)
        while not self.link.send(state):
            if time.monotonic_ns() > deadline or self._stop:
                raise SolverTimeout(f"no solver reachable at {self.rc.endpoint} within "
                                    f"{self.rc.startup_timeout_s} s (robot.startup_timeout_s)")
            time.sleep(0.01)
            state = self._state(0, q, dq, 0)
        self.link.send_failed = 0  # failures while the solver was not yet up are not link faults
        got = self.link.collect(0, deadline, self._on_receive(0))
        if got.on_time is None:
            raise SolverTimeout(f"the solver at {self.rc.endpoint} did not answer the first state within "
                                f"{self.rc.startup_timeout_s} s (robot.startup_timeout_s)")
        return got.on_time

    def run(self, duration_s: float) -> dict:
        """Run for ``duration_s`` of plant time (realtime: also wall time); returns the summary."""
        rc, c = self.rc, self.counters
        period_ns = int(round(rc.period_s * 1e9))
        n_ticks = int(round(duration_s / rc.period_s))
        if self._trace_on:
            self._allocate_trace(n_ticks)
        self.plant.reset(np.asarray(rc.start_q))
        q, dq, t_s = self.plant.read()
        self.law.reset(q, dq)
        self._adopt(self._first_command(q, dq))
        realtime = rc.mode == "realtime"
        deadline_ns = int(rc.deadline_us * 1e3)
        spin_ns = int(rc.spin_us * 1e3)
        t0 = time.monotonic_ns()
        wall0 = t0
        try:
            for k in range(n_ticks):
                if self._stop:
                    self.aborted = "stopped by signal"
                    break
                scheduled = t0 + k * period_ns
                if realtime and k > 0:
                    _sleep_until(scheduled, spin_ns)
                    self.jitter.record_us((time.monotonic_ns() - scheduled) / 1e3)
                q, dq, t_s = self.plant.read()
                goal = self.schedule.index_at(k * rc.period_s)
                fresh = k == 0  # tick 0 uses the startup answer, computed from this very state
                on_time = fresh
                if k > 0:
                    self.link.send(self._state(k, q, dq, goal))
                    if realtime:
                        got = self.link.collect(k, scheduled + deadline_ns, self._on_receive(k))
                    else:
                        got = self.link.collect(k, time.monotonic_ns() + int(rc.lockstep_timeout_s * 1e9),
                                                self._on_receive(k))
                        if got.on_time is None:
                            raise SolverTimeout(f"lockstep: no command for tick {k} within "
                                                f"{rc.lockstep_timeout_s} s (robot.lockstep_timeout_s)")
                    if got.on_time is not None:
                        self._adopt(got.on_time)
                        c.on_time_commands += 1
                        on_time = True
                        c.misses.clear()
                        fresh = True
                        if got.late is not None:  # superseded by the on-time one
                            c.stale_commands += 1
                    else:
                        c.misses.hit()
                        if got.late is not None:
                            self._adopt(got.late)
                            c.late_commands += 1
                            fresh = True
                tau = self._control(q, dq, fresh)
                self.plant.apply(tau)
                c.ticks += 1
                self._track(k, k * rc.period_s, q, dq, tau, goal, on_time)  # after the torque is out
                if realtime and time.monotonic_ns() > scheduled + period_ns:
                    c.tick_overruns += 1
        except SolverTimeout as exc:
            self.aborted = str(exc)
            log.error("%s", exc)
        self.duration_s = c.ticks * rc.period_s
        self.trace = {k: v[:c.ticks] for k, v in self.trace.items()}
        self.wall_s = (time.monotonic_ns() - wall0) / 1e9
        return self.summary()

    def summary(self) -> dict:
        c = self.counters
        return {
            "mode": self.rc.mode,
            "duration_s": round(self.duration_s, 6),
            "goals": self.tracker.results(self.schedule.goals),
            "robot": {
                "ticks": c.ticks,
                "wall_s": round(getattr(self, "wall_s", 0.0), 3),
                "rtt_us": self.rtt.summary(),
                "on_time_commands": c.on_time_commands,
                "deadline_misses": c.misses.total,
                "max_consecutive_misses": c.misses.longest,
                "late_commands": c.late_commands,
                "stale_commands": c.stale_commands,
                "future_commands": c.future_commands,
                "max_ticks_without_command": c.ticks_without_command.longest,
                "tick_overruns": c.tick_overruns,
                "jitter_us": self.jitter.summary(),
                "brake_events": c.brake_events,
                "brake_ticks": c.brake_ticks,
                "torque_clamps": c.torque_clamps,
                "send_failed": self.link.send_failed,
                "rejected": self.link.rejects.total,
                "rejected_by_reason": self.link.rejects.summary()["by_reason"],
            },
            "joint_limit_violations": c.joint_limit_violations,
            "min_manipulability": round(self.min_manipulability, 6) if c.ticks else None,
            "contact_ticks": self.contact_ticks,
            "max_contacts": self.max_contacts,
            "aborted": self.aborted,
        }


def _sleep_until(target_ns: int, spin_ns: int) -> None:
    """Sleep until ``spin_ns`` before ``target_ns``, then spin (on 2 cores a long spin starves the solver)."""
    remaining = target_ns - time.monotonic_ns()
    if remaining > spin_ns:
        time.sleep((remaining - spin_ns) / 1e9)
    while time.monotonic_ns() < target_ns:
        pass
