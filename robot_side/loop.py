"""The robot's control loop: read the plant, send the state, take the command by the deadline, apply eq. 39-40.

Two clocks:

* ``realtime``: tick k starts at t0 + k * period on the wall clock (absolute scheduling: sleep until shortly
  before, then spin); the tick waits for its command until ``deadline_us`` after its start. Jitter (start later
  than scheduled) and overruns (tick work past its period) are counted.
* ``lockstep``: the plant advances only when that tick's command has arrived, so a run is deterministic on any
  CPU. Simulated time does not pass while a tick waits, so the wait may be long: up to ``lockstep_timeout_s`` of
  wall clock, after which the tick counts as a miss (``lockstep_timeouts``) and the run goes on. Once the watchdog
  brakes, each tick waits only one period of wall clock for its command (the loop is then paced like realtime),
  so a dead solver never hangs the robot: it brakes within ``watchdog_ms`` of simulated time, comes to rest and
  holds; the first valid command brings back the full wait.

A tick whose own command misses its deadline is a deadline miss: the acceleration in use stays, or is replaced by
a late command for an earlier state that arrived meanwhile (no older than ``max_command_age_ticks``).

The watchdog (README "Safety"): when no valid new command (on time or late) came for ``watchdog_ms`` of loop time,
the arm brakes (joint damping to rest, then a hold), until ``resume_after_commands`` valid commands arrive with no
watchdog-length gap between them. Whatever the solver sends, every torque goes through the robot's own envelope
(robot_side/safety.py: acceleration clamp, joint position/velocity guard, finite check, torque-rate limit and
clamp). On an exception inside the loop, or a stop signal, the arm brakes to rest (at most ``safety.exit_brake_s``)
before the loop returns or re-raises.

Commands are checked against the run: one answering another run's state (``foreign_run``), one from a solver
process older than the newest seen (``old_solver``), a duplicate, one out of order or too old (``stale``) or for a
seq not yet sent (``future``) is dropped and counted. A new solver process (another ``solver_run``) is counted as a
solver restart and served without a restart of the robot.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from robot_side.control_law import ControlLaw
from robot_side.link import Link
from robot_side.plants.base import Plant
from robot_side.safety import SafetyEnvelope
from robot_side.tick_record import TickLayout
from robot_side.tracking import ConvergenceTracker, FrameKinematics, pose_errors
from shared.config import Config
from shared.errors import SimppiError
from shared.geometry import rotation_from_quat_wxyz
from shared.goals import GoalSchedule
from shared.protocol import CommandMsg, StateMsg, new_run_id
from shared.robot_model import RobotModel
from shared.stats import LatencyStats, RunLength
from shared.world import World

log = logging.getLogger(__name__)


class SolverTimeout(SimppiError):
    """The solver did not answer in time where the loop cannot go on without it (startup)."""


@dataclass
class LoopCounters:
    """Everything the loop counts, reported in its summary."""

    ticks: int = 0
    on_time_commands: int = 0  # ticks whose own command arrived by the deadline (tick 0 uses the startup answer)
    misses: RunLength = field(default_factory=RunLength)  # deadline misses (the tick's own command not in time)
    late_commands: int = 0  # commands for an earlier state, adopted when they arrived
    stale_commands: int = 0  # commands older than max_command_age_ticks, or already superseded: dropped
    future_commands: int = 0  # commands for a seq not yet sent: dropped
    duplicate_commands: int = 0  # a second command for a seq already accepted: dropped
    foreign_run_commands: int = 0  # answers to another robot run's state: dropped
    old_solver_commands: int = 0  # from a solver process older than the newest one seen: dropped
    solver_restarts: int = 0  # a command from a new solver process (solver_run changed)
    lockstep_timeouts: int = 0  # lockstep ticks that waited lockstep_timeout_s in vain
    tick_overruns: int = 0
    brake_events: int = 0  # watchdog (or non-finite torque) brakes
    brake_ticks: int = 0
    resumes: int = 0
    exit_brake_ticks: int = 0  # ticks braking to rest after an exception or a stop signal
    joint_limit_violations: int = 0  # ticks with some joint outside its position limit
    ticks_without_command: RunLength = field(default_factory=RunLength)


class RobotLoop:
    """The 1 kHz loop over one plant and one solver link (robot_side.link.Link: the ZeroMQ SolverLink, or the
    harness's in-process link to a planner)."""

    def __init__(self, cfg: Config, model: RobotModel, plant: Plant, link: Link,
                 schedule: GoalSchedule, trace: bool = False, recorder=None, view=None,
                 goal_server=None, world: World | None = None) -> None:
        self.cfg = cfg
        self.rc = cfg.robot
        self.plant = plant
        self.link = link
        self.schedule = schedule
        self.law = ControlLaw(model, cfg.law, cfg.brake, self.rc.period_s)
        self.kin = FrameKinematics(model)
        self.limits = model.limits
        self.goal_rots = {i: rotation_from_quat_wxyz(g.quaternion) for i, g in schedule.kept().items()}
        self.counters = LoopCounters()
        self.rtt = LatencyStats()
        # The round trip by hop, from the command's solver stamps (t_recv_ns, t_send_ns): state out -> read by the
        # solver, read -> answer sent, sent -> read here. The hops use both processes' monotonic clocks, which
        # agree only on one host; a command whose stamps do not fit inside its round trip (two hosts) counts in
        # hop_clock_mismatch and only its time in the solver is kept.
        self.rtt_hops = {"to_solver": LatencyStats(), "in_solver": LatencyStats(), "to_robot": LatencyStats()}
        self.hop_clock_mismatch = 0
        # The tick's own work, by phase, without the wait for the command [us] (what the robot's CPU costs)
        self.tick_phases = {name: LatencyStats() for name in ("read", "send", "control", "apply", "track", "work")}
        self.jitter = LatencyStats()
        self.tracker = ConvergenceTracker(protected=schedule.n_fixed, max_others=schedule.history)
        self.aborted: str | None = None
        self._send_ns = np.zeros(4096, dtype=np.int64)  # send time by seq % 4096, for round-trip times
        self._ddq = np.zeros(plant.dof)  # acceleration in use
        self._ddq_seq = -1  # seq of the command in use
        self._braking = False
        self._hold_q: np.ndarray | None = None
        self._stop = False
        self.duration_s = 0.0
        self.min_manipulability = float("inf")
        self.contact_ticks = 0  # ticks with a contact between two links of the arm (self-contact)
        self.max_contacts = 0
        self.obstacle_contact_ticks = 0  # ticks with a contact between the arm and an obstacle of the world
        self.max_obstacle_contacts = 0
        self._contact_counts = getattr(plant, "contact_counts", None)  # (self, obstacle) contacts of the last step
        self._contact_count = getattr(plant, "contact_count", None)
        # The world (shared.world): the robot owns its time. Every tick it is advanced to the tick's time, the
        # plant's obstacles are put there (a plant without them, e.g. a real FR3, only passes it on) and the state
        # carries it to the solver.
        self.world = world if world is not None else World()
        self._plant_world = getattr(plant, "set_world", None)
        # One record per tick (robot_side.tick_record): _fill writes the tick's row once, from the table's layout
        # for this plant's joints; each sink chosen here gets the row (the trace block, the recording's ring, the
        # viewer). The trace's block is allocated in run(), its length set by the duration.
        self.layout = TickLayout(plant.dof)
        self._row = self.layout.blank()
        self._col = self.layout.columns  # a scalar field's column in the row
        self._arrays = {name: self._row[self.layout.slices[name]].reshape(shape)  # an array field's view of the row
                        for name, shape in self.layout.shapes.items() if shape}
        self._trace_on = trace
        self._trace_len = 0
        self._trace_rows = np.zeros((0, self.layout.width))
        self.trace: dict[str, np.ndarray] = {}
        self._cmd_horizon = (float("nan"), float("nan"))  # (dt2, t_K) of the command in use
        self._cmd_solve_us = float("nan")  # the solver's solve time of the command in use
        self._cmd_ess = float("nan")  # the effective sample size of the command in use
        self._rtt_now_us = float("nan")  # round trip of a command received this tick
        self._view = view  # robot_side.viewer.LiveView (--view)
        self._paced = bool(getattr(plant, "paced", False))  # the plant's read() waits for its tick (a real FR3)
        self.goal_server = goal_server  # robot_side.goal_server.GoalServer: live goals (robot.goal_endpoint)
        self._goal_now = 0
        if goal_server is not None:
            goal_server.on_change = self._goal_changed
            if getattr(goal_server, "world", False) is None:  # a GoalServer without a world of its own
                goal_server.world = self.world
        self.safety = SafetyEnvelope(model, cfg.safety, self.rc.period_s, dynamics=self.law.dynamics)
        self.run_id = new_run_id()  # this run's id on every state: answers to another run are told apart
        self.watchdog_ticks = max(1, int(round(self.rc.watchdog_ms * 1e-3 / self.rc.period_s)))
        self._since_command = 0  # ticks since the last valid new command
        self._streak = 0  # valid new commands since the last watchdog-length gap
        self._accepted = np.full(256, -1, dtype=np.int64)  # accepted seqs by seq % 256, to spot duplicates
        self._solver_run: int | None = None
        self._old_solver_runs: deque[int] = deque(maxlen=16)
        self._applied_tau_d = np.zeros(plant.dof)  # the last tau_d the plant took
        self.exit_brake: dict | None = None
        # The sinks of the tick's record, chosen once: the per-tick path calls each in turn.
        self._recorder = recorder  # robot_side.recording.Recorder: every tick on file (--record)
        self._sinks = [sink for sink, on in ((self._to_trace, trace), (self._to_recording, recorder is not None),
                                             (self._to_view, view is not None)) if on]
        if not self._sinks:  # nothing keeps the row: it is not written
            self._record_tick = _no_record
        if recorder is not None:  # last: the writer process starts here
            recorder.open(self.layout)

    # -- commands -------------------------------------------------------------------------------------------------

    def _on_receive(self, seq_now: int):
        max_age = self.rc.max_command_age_ticks
        c = self.counters

        def accept(cmd: CommandMsg, t_recv_ns: int) -> bool:
            if cmd.run != self.run_id:
                c.foreign_run_commands += 1
                return False
            if cmd.solver_run != self._solver_run:
                if cmd.solver_run in self._old_solver_runs:
                    c.old_solver_commands += 1
                    return False
                if self._solver_run is not None:
                    c.solver_restarts += 1
                    self._old_solver_runs.append(self._solver_run)
                    log.warning("a new solver process answers (solver restart #%d)", c.solver_restarts)
                self._solver_run = cmd.solver_run
            if cmd.seq > seq_now:
                c.future_commands += 1
                return False
            slot = cmd.seq % len(self._accepted)
            if self._accepted[slot] == cmd.seq:
                c.duplicate_commands += 1
                return False
            sent_ns = self._send_ns[cmd.seq % len(self._send_ns)]
            self._rtt_now_us = (t_recv_ns - sent_ns) / 1e3
            self.rtt.record_us(self._rtt_now_us)
            self._record_hops(sent_ns, cmd, t_recv_ns)
            if cmd.seq < self._ddq_seq or cmd.seq < seq_now - max_age:
                c.stale_commands += 1
                return False
            self._accepted[slot] = cmd.seq
            return True

        return accept

    def _record_hops(self, sent_ns: int, cmd: CommandMsg, t_recv_ns: int) -> None:
        hops = self.rtt_hops
        hops["in_solver"].record_us((cmd.t_send_ns - cmd.t_recv_ns) / 1e3)
        if sent_ns <= cmd.t_recv_ns <= cmd.t_send_ns <= t_recv_ns:
            hops["to_solver"].record_us((cmd.t_recv_ns - sent_ns) / 1e3)
            hops["to_robot"].record_us((t_recv_ns - cmd.t_send_ns) / 1e3)
        else:
            self.hop_clock_mismatch += 1

    def _adopt(self, cmd: CommandMsg) -> None:
        self._ddq[:] = cmd.ddq
        self._ddq_seq = cmd.seq
        self._cmd_horizon = (cmd.dt2_s, cmd.horizon_s)
        self._cmd_solve_us = cmd.solve_us
        self._cmd_ess = cmd.ess

    def stop(self) -> None:
        """Ask the loop to end after the current tick (signal handlers call this)."""
        self._stop = True

    # -- one tick -------------------------------------------------------------------------------------------------

    def _state(self, seq: int, q: np.ndarray, dq: np.ndarray, goal: int) -> StateMsg:
        t = time.monotonic_ns()
        self._send_ns[seq % len(self._send_ns)] = t
        return StateMsg(seq=seq, t_send_ns=t, q=q, dq=dq, goal_pos=self.schedule.positions[goal],
                        goal_quat=self.schedule.quaternions[goal], goal_id=goal,
                        goal_vel=self.schedule.velocities[goal], run=self.run_id,
                        world=self.world.wire_rows(), world_rev=self.world.rev)

    def _world_at(self, t_s: float) -> None:
        """Advance the world to ``t_s`` and put the plant's obstacles there (before the plant steps)."""
        self.world.advance(t_s)
        if self._plant_world is not None:
            self._plant_world(self.world)

    def _track(self, k: int, t_s: float, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, goal: int,
               on_time: bool) -> None:
        """Per-tick bookkeeping after the torque is out: errors, limits, manipulability, contacts, trace."""
        rot, pos, mani = self.kin.pose_and_manipulability(q)
        pos_err, ori_err = pose_errors(rot, pos, self.goal_rots[goal], self.schedule.positions[goal])
        self.tracker.update(t_s, goal, pos_err, ori_err)
        if np.any(q < self.limits.lower_rad) or np.any(q > self.limits.upper_rad):
            self.counters.joint_limit_violations += 1
        self.min_manipulability = min(self.min_manipulability, mani)
        if self._contact_counts is not None:
            contacts, obstacle_contacts = self._contact_counts()
        else:
            contacts, obstacle_contacts = (self._contact_count() if self._contact_count is not None else 0), 0
        if contacts:
            self.contact_ticks += 1
            self.max_contacts = max(self.max_contacts, contacts)
        if obstacle_contacts:
            self.obstacle_contact_ticks += 1
            self.max_obstacle_contacts = max(self.max_obstacle_contacts, obstacle_contacts)
        self._record_tick(k, t_s, q, dq, tau, goal, on_time, pos, rot, pos_err, ori_err, mani, contacts,
                          obstacle_contacts)
        self._rtt_now_us = float("nan")

    # -- the tick's record (robot_side.tick_record) ---------------------------------------------------------------

    def _record_tick(self, k, t_s, *values) -> None:
        """Write the tick's row, then hand it to each sink (replaced by a no-op when there is none)."""
        self._fill(t_s, *values)
        for sink in self._sinks:
            sink(k, t_s)

    def _fill(self, t_s, q, dq, tau, goal, on_time, pos, rot, pos_err, ori_err, mani, contacts,
              obstacle_contacts) -> None:
        """The tick's row, once: a line per field of the table (a new field: its line here). A scalar goes to its
        column (``row[c[name]]``), an array into its view of the row (``v[name][:]``, shaped as in the table)."""
        row, c, v = self._row, self._col, self._arrays
        row[c["t_s"]], row[c["goal"]] = t_s, goal
        v["q"][:], v["dq"][:], v["ddq_ref"][:], v["tau"][:] = q, dq, self._ddq, tau
        v["tau_d"][:] = self.safety.last_tau_d
        v["pos"][:], v["rot"][:] = pos, rot
        v["goal_pos"][:], v["goal_quat_wxyz"][:] = self.schedule.positions[goal], self.schedule.quaternions[goal]
        row[c["pos_err"]], row[c["ori_err"]], row[c["manipulability"]] = pos_err, ori_err, mani
        row[c["dt2_s"]], row[c["horizon_s"]] = self._cmd_horizon
        row[c["rtt_us"]], row[c["solve_us"]], row[c["ess"]] = self._rtt_now_us, self._cmd_solve_us, self._cmd_ess
        row[c["on_time"]], row[c["braking"]], row[c["fresh"]] = on_time, self._braking, self._since_command == 0
        row[c["contacts"]], row[c["obstacle_contacts"]] = contacts, obstacle_contacts
        row[c["world_rev"]], row[c["world_count"]] = self.world.rev, self.world.count

    def _to_trace(self, k: int, t_s: float) -> None:
        if k < self._trace_len:
            self._trace_rows[k] = self._row

    def _to_recording(self, k: int, t_s: float) -> None:
        """The row into the recording's ring (a copy; the writer process encodes it), and the world when due."""
        self._recorder.push(self._row)
        self._recorder.world_tick(k, t_s, self.world)

    def _to_view(self, k: int, t_s: float) -> None:
        self._view.tick(k, self._arrays["goal_pos"], self._arrays["goal_quat_wxyz"])

    def _goal_at(self, k: int, q: np.ndarray) -> int:
        """The goal in force at tick k: the schedule's, or the newest live one (read before the state goes out)."""
        t_s = k * self.rc.period_s
        if self.goal_server is None:
            return self.schedule.index_at(t_s)
        scheduled = self.schedule.index_at(t_s)
        if self.goal_server.live_index is None or scheduled > self.goal_server.live_index:
            self._goal_now = scheduled
        self._goal_now = self.goal_server.poll(k, t_s, self._goal_now, lambda: self.kin.pose(q))
        return self._goal_now

    def _goal_changed(self, index: int) -> None:
        """A live goal was added or moved: refresh the cached rotation."""
        self.goal_rots[index] = rotation_from_quat_wxyz(self.schedule.quaternions[index])
        gone = index - self.schedule.history - 1  # bounded, O(1): older live goals are no longer kept
        if gone >= self.schedule.n_fixed:
            self.goal_rots.pop(gone, None)

    def _allocate_trace(self, n: int) -> None:
        self._trace_rows = np.zeros((n, self.layout.width))
        self._trace_len = n

    def _start_brake(self, why: str) -> None:
        self._braking = True
        self._hold_q = None
        self._streak = 0
        self.counters.brake_events += 1
        log.warning("%s: braking", why)

    def _brake_torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Damping to rest, then a hold; the acceleration through the joint guard (gravity included)."""
        if self._hold_q is None and np.max(np.abs(dq)) < self.cfg.brake.rest_speed:
            self._hold_q = q.copy()
        accel = self.safety.reference(q, dq, self.law.brake_accel(q, dq, self._hold_q))
        return self.law.dynamics.inverse_dynamics(q, dq, accel)

    def _control(self, q: np.ndarray, dq: np.ndarray, fresh: bool) -> np.ndarray:
        """The torque of this tick: watchdog, then the law (or the brake), then the safety envelope."""
        c, rc = self.counters, self.rc
        if fresh:
            c.ticks_without_command.clear()
            self._since_command = 0
            self._streak += 1
        else:
            c.ticks_without_command.hit()
            self._since_command += 1
        if self._since_command >= self.watchdog_ticks:  # the watchdog: no valid command for watchdog_ms
            self._streak = 0
            if not self._braking:
                self._start_brake(f"no valid command for {self._since_command} ticks (robot.watchdog_ms = "
                                  f"{rc.watchdog_ms})")
        elif self._braking and self._streak >= rc.resume_after_commands:
            self._braking = False
            self.law.reset(q, dq)
            c.resumes += 1
            log.info("commands are back: resuming")
        if self._braking:
            c.brake_ticks += 1
            tau = self._brake_torque(q, dq)
        else:
            tau = self.safety.law_torque(self.law, q, dq, self._ddq)  # reference and realised-velocity guards
        tau, finite = self.safety.torque(q, tau)
        if not finite and not self._braking:
            self._start_brake("non-finite torque")
        return tau

    def _brake_to_rest(self, k: int, realtime: bool, why: str) -> int:
        """Brake to rest without the solver, for at most safety.exit_brake_s; returns the next tick index."""
        rc, c = self.rc, self.counters
        period_ns = int(round(rc.period_s * 1e9))
        n = int(round(self.cfg.safety.exit_brake_s / rc.period_s))
        log.warning("%s: braking to rest before exit", why)
        self._braking, self._hold_q = True, None
        at_rest = False
        t_next = time.monotonic_ns()
        q, dq, _ = self.plant.read()
        for _ in range(n):
            if np.max(np.abs(dq)) < self.cfg.brake.rest_speed:
                at_rest = True
                break
            if realtime and not self._paced:
                t_next += period_ns
                _sleep_until(t_next, int(rc.spin_us * 1e3))
            tau, _ = self.safety.torque(q, self._brake_torque(q, dq))
            self._world_at(k * rc.period_s)
            self.plant.apply(tau)
            c.ticks += 1
            c.brake_ticks += 1
            c.exit_brake_ticks += 1
            self._track(k, k * rc.period_s, q, dq, tau, self.schedule.index_at(k * rc.period_s), False)
            k += 1
            q, dq, _ = self.plant.read()
        self.exit_brake = {"reason": why, "ticks": c.exit_brake_ticks, "at_rest": at_rest,
                           "final_max_speed_rad_s": float(np.max(np.abs(dq)))}
        return k

    # -- the loop -------------------------------------------------------------------------------------------------

    def _first_command(self, q: np.ndarray, dq: np.ndarray) -> CommandMsg | None:
        """Send state 0 until the solver is connected, then wait for its answer (startup timeout); None when a stop
        signal came first (nothing has moved)."""
        deadline = time.monotonic_ns() + int(self.rc.startup_timeout_s * 1e9)
        state = self._state(0, q, dq, 0)
        while not self.link.send(state):
            if self._stop:
                return None
            if time.monotonic_ns() > deadline:
                raise SolverTimeout(f"no solver reachable at {self.rc.endpoint} within "
                                    f"{self.rc.startup_timeout_s} s (robot.startup_timeout_s)")
            time.sleep(0.01)
            state = self._state(0, q, dq, 0)
        self.link.send_failed = 0  # failures while the solver was not yet up are not link faults
        while True:  # resend state 0 every 0.2 s: a solver still serving an earlier robot answers only later
            got = self.link.collect(0, min(deadline, time.monotonic_ns() + 200_000_000), self._on_receive(0))
            if got.on_time is not None or time.monotonic_ns() > deadline or self._stop:
                break
            self.link.send(self._state(0, q, dq, 0))
        if got.on_time is None and self._stop:
            return None
        if got.on_time is None:
            raise SolverTimeout(f"the solver at {self.rc.endpoint} did not answer the first state within "
                                f"{self.rc.startup_timeout_s} s (robot.startup_timeout_s)")
        return got.on_time

    def run(self, duration_s: float) -> dict:
        """Run for ``duration_s`` of plant time (realtime: also wall time); returns the summary.

        On an exception inside the loop the arm brakes to rest first, then the exception is re-raised (the summary
        stays available from :meth:`summary`)."""
        rc, c = self.rc, self.counters
        period_ns = int(round(rc.period_s * 1e9))
        n_ticks = int(round(duration_s / rc.period_s))
        if self._trace_on:
            self._allocate_trace(n_ticks + int(round(self.cfg.safety.exit_brake_s / rc.period_s)))
        self.plant.reset(np.asarray(rc.start_q))
        self._world_at(0.0)
        q, dq, t_s = self.plant.read()
        self.law.reset(q, dq)
        self.safety.reset()
        first = self._first_command(q, dq)
        if first is None:
            self.aborted = "stopped by signal before the solver's first answer (nothing moved)"
            self._finish(time.monotonic_ns())
            return self.summary()
        self._adopt(first)
        log.info("first command received: running (run id %x, watchdog %d ticks)", self.run_id, self.watchdog_ticks)
        realtime = rc.mode == "realtime"
        deadline_ns = int(rc.deadline_us * 1e3)
        spin_ns = int(rc.spin_us * 1e3)
        lockstep_ns = int(rc.lockstep_timeout_s * 1e9)
        t0 = time.monotonic_ns()
        wall0 = t0
        k = 0
        try:
            for k in range(n_ticks):
                if self._stop:
                    self.aborted = "stopped by signal"
                    break
                scheduled = t0 + k * period_ns
                if realtime and k > 0 and not self._paced:
                    _sleep_until(scheduled, spin_ns)
                    self.jitter.record_us((time.monotonic_ns() - scheduled) / 1e3)
                t_start = time.monotonic_ns()
                q, dq, t_s = self.plant.read()
                if self._paced:  # the plant's read returned at its tick: the tick starts now
                    scheduled = time.monotonic_ns()
                goal = self._goal_at(k, q)  # live goals and world changes of this tick
                self._world_at(k * rc.period_s)
                fresh = k == 0  # tick 0 uses the startup answer, computed from this very state
                on_time = fresh
                t_read = t_sent = time.monotonic_ns()
                if k > 0:
                    self.link.send(self._state(k, q, dq, goal))
                    t_sent = time.monotonic_ns()
                    if realtime:
                        got = self.link.collect(k, scheduled + deadline_ns, self._on_receive(k))
                    else:  # lockstep: the full wait, or one period once the watchdog brakes (see the docstring)
                        wait_ns = period_ns if self._braking else lockstep_ns
                        got = self.link.collect(k, time.monotonic_ns() + wait_ns, self._on_receive(k))
                        if got.on_time is None and not self._braking:
                            c.lockstep_timeouts += 1
                            if c.lockstep_timeouts <= 5 or c.lockstep_timeouts % 1000 == 0:
                                log.warning("lockstep: no command for tick %d within %s s (robot.lockstep_timeout_s)"
                                            ", #%d", k, rc.lockstep_timeout_s, c.lockstep_timeouts)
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
                t_got = time.monotonic_ns()
                tau = self._control(q, dq, fresh)
                t_control = time.monotonic_ns()
                self.plant.apply(tau)
                self._applied_tau_d[:] = self.safety.last_tau_d
                c.ticks += 1
                t_applied = time.monotonic_ns()
                self._track(k, k * rc.period_s, q, dq, tau, goal, on_time)  # after the torque is out
                t_end = time.monotonic_ns()
                self._time_phases(t_start, t_read, t_sent, t_got, t_control, t_applied, t_end)
                if realtime and t_end > scheduled + period_ns:
                    c.tick_overruns += 1
            else:
                k = n_ticks
        except BaseException as exc:  # brake first, whatever went wrong, then let it propagate
            self.aborted = f"exception: {type(exc).__name__}: {exc}"
            log.error("exception in the control loop (%s): braking to rest", self.aborted)
            self.safety.rollback(self._applied_tau_d)
            try:
                self._brake_to_rest(c.ticks, realtime, "exception")
            except Exception:
                log.exception("braking after the exception failed too")
            self._finish(wall0)
            raise
        if self._stop:
            self._brake_to_rest(k, realtime, "stop signal")
        self._finish(wall0)
        return self.summary()

    def _time_phases(self, t_start, t_read, t_sent, t_got, t_control, t_applied, t_end) -> None:
        ph = self.tick_phases
        ph["read"].record_us((t_read - t_start) / 1e3)  # plant read and the live goal
        ph["send"].record_us((t_sent - t_read) / 1e3)  # encode and send the state
        ph["control"].record_us((t_control - t_got) / 1e3)  # watchdog, eq. 39-40, safety envelope
        ph["apply"].record_us((t_applied - t_control) / 1e3)  # the plant takes the torque (MuJoCo steps)
        ph["track"].record_us((t_end - t_applied) / 1e3)  # errors, manipulability, contacts, trace, recording
        ph["work"].record_us(((t_sent - t_start) + (t_end - t_got)) / 1e3)  # all but the wait for the command

    def _finish(self, wall0: int) -> None:
        self.duration_s = self.counters.ticks * self.rc.period_s
        if self._trace_on:  # the trace: one array per field of the table, under its name
            self.trace = self.layout.unpack(self._trace_rows[:min(self.counters.ticks, self._trace_len)])
        self.wall_s = (time.monotonic_ns() - wall0) / 1e9

    def summary(self) -> dict:
        c = self.counters
        sc = self.safety.counters
        return {
            "mode": self.rc.mode,
            "duration_s": round(self.duration_s, 6),
            "goals": self.tracker.results(self.schedule.kept()),
            "live_goals": self.goal_server.summary() if self.goal_server is not None else None,
            "plant": self.plant.summary() if hasattr(self.plant, "summary") else None,
            "robot": {
                "ticks": c.ticks,
                "wall_s": round(getattr(self, "wall_s", 0.0), 3),
                "run_id": self.run_id,
                "rtt_us": self.rtt.summary(),
                "rtt_hops_us": {name: st.summary() for name, st in self.rtt_hops.items()},
                "hop_clock_mismatch": self.hop_clock_mismatch,
                "tick_phases_us": {name: st.summary() for name, st in self.tick_phases.items()},
                "received": self.link.received,
                "on_time_commands": c.on_time_commands,
                "deadline_misses": c.misses.total,
                "max_consecutive_misses": c.misses.longest,
                "late_commands": c.late_commands,
                "stale_commands": c.stale_commands,
                "future_commands": c.future_commands,
                "duplicate_commands": c.duplicate_commands,
                "foreign_run_commands": c.foreign_run_commands,
                "old_solver_commands": c.old_solver_commands,
                "solver_restarts": c.solver_restarts,
                "lockstep_timeouts": c.lockstep_timeouts,
                "max_ticks_without_command": c.ticks_without_command.longest,
                "tick_overruns": c.tick_overruns,
                "jitter_us": self.jitter.summary(),
                "watchdog_ms": self.rc.watchdog_ms,
                "watchdog_ticks": self.watchdog_ticks,
                "brake_events": c.brake_events,
                "brake_ticks": c.brake_ticks,
                "resumes": c.resumes,
                "torque_clamps": sc.torque_clamps,
                "safety": sc.as_dict(),
                "exit_brake": self.exit_brake,
                "send_failed": self.link.send_failed,
                "rejected": self.link.rejects.total,
                "rejected_by_reason": self.link.rejects.summary()["by_reason"],
            },
            "joint_limit_violations": c.joint_limit_violations,
            "min_manipulability": round(self.min_manipulability, 6) if c.ticks else None,
            "contact_ticks": self.contact_ticks,
            "max_contacts": self.max_contacts,
            "obstacle_contact_ticks": self.obstacle_contact_ticks,
            "max_obstacle_contacts": self.max_obstacle_contacts,
            "world": self.world.summary(),
            "aborted": self.aborted,
        }


def _no_record(*_) -> None:
    """The tick's record when no sink keeps it."""


def _sleep_until(target_ns: int, spin_ns: int) -> None:
    """Sleep until ``spin_ns`` before ``target_ns``, then spin (on 2 cores a long spin starves the solver)."""
    remaining = target_ns - time.monotonic_ns()
    if remaining > spin_ns:
        time.sleep((remaining - spin_ns) / 1e9)
    while time.monotonic_ns() < target_ns:
        pass
