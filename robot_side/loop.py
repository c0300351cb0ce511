"""The robot's control loop: read the plant, send the state, take the command by the deadline, apply eq. 39-40.

Two clocks:

* ``realtime``: tick k starts at t0 + k * period on the wall clock (absolute scheduling: sleep until shortly
  before, then spin); the tick waits for its command until ``deadline_us`` after its start. Jitter (start later
  than scheduled) and overruns (tick work past its period) are counted.
* ``lockstep``: the plant advances only when that tick's command has arrived, so a run is deterministic on any
  CPU. Simulated time does not pass while a tick waits, so the wait may be long: up to ``lockstep_timeout_s`` of
  wall clock, after which the tick counts as a miss (``lockstep_timeouts``) and the run goes on (a stop, SIGTERM or
  SIGINT, ends the wait within LOCKSTEP_SLICE_NS). Once the watchdog
  brakes, each tick waits only one period of wall clock for its command (the loop is then paced like realtime),
  so a dead solver never hangs the robot: it brakes within ``watchdog_ms`` of simulated time, comes to rest and
  holds; the first valid command brings back the full wait.

A tick whose own command misses its deadline is a deadline miss: the acceleration in use stays, or is replaced by
a late command for an earlier state that arrived meanwhile (no older than ``max_command_age_ticks``).

The watchdog (docs/safety.md): when no valid new command (on time or late) came for ``watchdog_ms`` of loop time,
the arm brakes (joint damping to rest, then a hold), until ``resume_after_commands`` valid commands arrive with no
watchdog-length gap between them. The same brake holds on an arm-obstacle contact that the plant reports
(safety.contact_brake; counted ``contact_brakes``), until no contact was seen for ``contact_clear_ms``; a moving
obstacle in that contact stops where it is (plant.stop_obstacles_on_contact, shared.world.World.stop). It holds too
when the arm would come to rest closer to itself than safety.self_margin_m (the self-distance brake,
robot_side/self_guard.py; counted ``self_brakes``), until a command would bring it to rest clearer. Lockstep
paces its ticks only on a watchdog or non-finite-torque brake (commands still come during a contact or self brake).
Whatever the solver sends, every torque goes through the robot's own envelope
(robot_side/safety.py: acceleration clamp, joint position/velocity guard, finite check, torque-rate limit and
clamp). On an exception inside the loop, or a stop signal, the arm brakes to rest (at most ``safety.exit_brake_s``)
before the loop returns or re-raises.

Commands are checked against the run: one answering another run's state (``foreign_run``), one from a solver
process older than the newest seen (``old_solver``), a duplicate, one out of order or too old (``stale``) or for a
seq not yet sent (``future``) is dropped and counted. A new solver process (another ``solver_run``) is counted as a
solver restart and served without a restart of the robot.
"""

from __future__ import annotations

import gc
import logging
import sys
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from robot_side.control_law import ControlLaw
from robot_side.link import Collected, Link
from robot_side.plants.base import Plant
from robot_side.safety import SafetyEnvelope
from robot_side.self_guard import SelfClearance
from robot_side.tick_record import TickLayout
from robot_side.tracking import ConvergenceTracker, FrameKinematics
from shared.config import Config
from shared.errors import SimppiError
from shared.geometry import rotation_from_quat_wxyz
from shared.goals import GoalSchedule
from shared.protocol import CommandMsg, StateMsg, new_run_id
from shared.arms.fr3 import FR3
from shared.stats import LatencyStats, RunLength
from shared.world import COL_ID, World

log = logging.getLogger(__name__)

AGE_BINS = 64  # the command-age histogram: ages 0..63 ticks, then one bin for older
LOCKSTEP_SLICE_NS = 50_000_000  # lockstep waits in slices this long, so a stop is honoured within one (50 ms)
WAIT_NOTICE_NS = 5_000_000_000  # while waiting for the solver's first answer, a line on stderr this often (5 s)
PROGRESS_TICKS = 1000  # the progress callback, when one is set: every this many ticks (1 s of plant time)


def _age_bound(scheme: str, max_age_ticks: int) -> int:
    """The age [ticks] a tick's command may have before the tick is a deadline miss, for a scheme as configured."""
    return {"wait": 0, "pipelined": 1, "latest": max_age_ticks}[scheme]


class SolverTimeout(SimppiError):
    """The solver did not answer in time where the loop cannot go on without it (startup)."""


@dataclass
class LoopCounters:
    """Everything the loop counts, reported in its summary."""

    ticks: int = 0
    # ticks after tick 0 (which uses the startup answer) whose torque used a command within the age bound
    # (robot.scheme: its own command, arrived by the deadline, for "wait")
    on_time_commands: int = 0
    misses: RunLength = field(default_factory=RunLength)  # deadline misses: the command older than the age bound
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
    brake_ticks: int = 0  # ticks braking, for any reason (watchdog, non-finite torque, contact)
    resumes: int = 0  # brakes left because commands were back (and, after a contact, none was seen for a while)
    contact_brakes: int = 0  # brakes on an arm-obstacle contact the plant reported (safety.contact_brake)
    contact_brake_ticks: int = 0
    self_brakes: int = 0  # brakes on a predicted self-clearance below safety.self_margin_m (safety.self_brake)
    self_brake_ticks: int = 0
    exit_brake_ticks: int = 0  # ticks braking to rest after an exception or a stop signal
    joint_limit_violations: int = 0  # ticks with some joint outside its position limit
    ticks_without_command: RunLength = field(default_factory=RunLength)


class RobotLoop:
    """The 1 kHz loop over one plant and one solver link (robot_side.link.Link: the ZeroMQ SolverLink, or the
    harness's in-process link to a planner)."""

    def __init__(self, cfg: Config, model: FR3, plant: Plant, link: Link,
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
        self.tick_phases = {name: LatencyStats() for name in ("read", "send", "control", "apply", "track", "torque",
                                                               "work")}
        self.jitter = LatencyStats()
        self.tracker = ConvergenceTracker(protected=schedule.n_fixed, max_others=schedule.history)
        self.aborted: str | None = None
        self._send_ns = np.zeros(4096, dtype=np.int64)  # send time by seq % 4096, for round-trip times
        self._ddq = np.zeros(plant.dof)  # acceleration in use
        self._ddq_seq = -1  # seq of the command in use
        self._braking = False
        self._paced_brake = False  # a watchdog or non-finite-torque brake: lockstep ticks wait one period each
        self._hold_q: np.ndarray | None = None
        self._stop = False
        # progress(t_s, duration_s, wall_s, goal, pos_err_m, ori_err_rad), once a second of plant time in the ticks'
        # spare time, when set (robot_side.cli sets it for a terminal): where the run is
        self.progress = None
        self._duration_s, self._wall0_ns = 0.0, 0
        self.duration_s = 0.0
        self.min_manipulability = float("inf")
        self.contact_ticks = 0  # ticks with a contact between two links of the arm (self-contact)
        self.max_contacts = 0
        self.obstacle_contact_ticks = 0  # ticks with a contact between the arm and an obstacle of the world
        self.max_obstacle_contacts = 0
        self._contact_counts = getattr(plant, "contact_counts", None)  # (self, obstacle) contacts of the last step
        self._contact_count = getattr(plant, "contact_count", None)
        # The contact brake (safety.contact_brake): an arm-obstacle contact the plant reports brakes the arm on the
        # next tick, and the brake holds until none was seen for contact_clear_ticks. A plant that reports no
        # contacts (a real FR3) never brakes this way.
        self.contact_brake = bool(cfg.safety.contact_brake) and self._contact_counts is not None
        self.contact_clear_ticks = max(1, int(round(cfg.safety.contact_clear_ms * 1e-3 / self.rc.period_s)))
        self._contact_braking = False
        self._since_contact = self.contact_clear_ticks  # ticks since the last arm-obstacle contact (capped)
        # The self-distance brake (safety.self_brake; robot_side/self_guard.py): after each tick's torque, the
        # clearance between the arm's own link spheres where it would come to rest if it braked on the next tick.
        # Below safety.self_margin_m, and falling, the next tick brakes; the brake follows the solver again as
        # soon as its command leads the rest configuration clearer than braking does (_self_release). None: off,
        # or an arm without link spheres.
        self.self_guard = SelfClearance.from_config(cfg, model)
        self.self_margin_m = cfg.safety.self_margin_m
        self._self_braking = False
        self._self_c = float("inf")  # the last check's clearance at the predicted rest [m]
        self.min_self_clearance_m = float("inf")
        # plant.stop_obstacles_on_contact: a moving obstacle that touched the arm stops there (World.stop), for a
        # plant that says which ones touched (the MuJoCo plant)
        touching = getattr(plant, "obstacles_in_contact", None)
        self._touching = touching if cfg.plant.stop_obstacles_on_contact else None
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
            if getattr(goal_server, "arm_q", False) is None:  # obstacles placed are tested at the tick's q
                goal_server.arm_q = self._tick_q
        self._q_now = np.asarray(self.rc.start_q, dtype=np.float64)  # the q of the tick being polled
        self.safety = SafetyEnvelope(model, cfg.safety, self.rc.period_s, dynamics=self.law.dynamics)
        self.run_id = new_run_id()  # this run's id on every state: answers to another run are told apart
        # How the tick takes its command (robot.scheme; "auto" is resolved by the start-up probe in realtime) and
        # the age bound that goes with it: a tick whose command is older than age_bound ticks is a deadline miss.
        self.scheme = "wait" if self.rc.mode == "lockstep" or self.rc.scheme == "auto" else self.rc.scheme
        self.max_age_ticks = self.rc.max_command_age_ticks
        self.age_bound = _age_bound(self.scheme, self.max_age_ticks)
        self.watchdog_ms = self.rc.watchdog_ms
        self.watchdog_ticks = max(1, int(round(self.watchdog_ms * 1e-3 / self.rc.period_s)))
        self.probe: dict | None = None  # the start-up probe's round trips and what it chose (scheme "auto")
        self._first_solve_ms = 0.0  # the solve time of the first answer (its goal's target included) [ms]
        self._seq0 = 0  # seq of tick 0 (after the probe's states)
        self._seq_now = 0
        self.ages = np.zeros(AGE_BINS + 1, dtype=np.int64)  # ticks by the age of their command [ticks]; last: older
        self._send = self._send_fields if hasattr(link, "send_state") else self._send_message
        self.lead_s = 0.0  # robot.state_lead: the states sent are predicted this far ahead [s] (0: as measured)
        self._q_lead = np.zeros(plant.dof)
        self._dq_lead = np.zeros(plant.dof)
        self._all_stats = [self.rtt, self.jitter, *self.rtt_hops.values(), *self.tick_phases.values()]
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
        """The acceptance check of commands received while tick ``seq_now``'s state is the newest sent."""
        self._seq_now = seq_now
        return self._accept

    def _accept(self, cmd: CommandMsg, t_recv_ns: int) -> bool:
        """Whether a received command may be used (it is counted in any case); round trips recorded."""
        c, seq_now = self.counters, self._seq_now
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
        if cmd.seq < self._ddq_seq or cmd.seq < seq_now - self.max_age_ticks:
            c.stale_commands += 1
            return False
        self._accepted[slot] = cmd.seq
        return True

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

    def _lockstep_collect(self, seq: int, wait_ns: int) -> Collected:
        """Lockstep's wait for the command of ``seq``: up to ``wait_ns`` of wall clock, in slices of at most
        LOCKSTEP_SLICE_NS, so that a stop (SIGTERM, SIGINT) ends the wait within a slice, not after
        lockstep_timeout_s (Python resumes an interrupted select with its remaining timeout, PEP 475)."""
        end = time.monotonic_ns() + wait_ns
        on_receive = self._on_receive(seq)
        late = None
        while True:
            got = self.link.collect(seq, min(end, time.monotonic_ns() + LOCKSTEP_SLICE_NS), on_receive)
            late = got.late if got.late is not None else late  # a later slice's late command is the newer
            if got.on_time is not None or self._stop or time.monotonic_ns() >= end:
                return Collected(got.on_time, late)

    # -- one tick -------------------------------------------------------------------------------------------------

    def _state(self, seq: int, q: np.ndarray, dq: np.ndarray, goal: int) -> StateMsg:
        t = time.monotonic_ns()
        self._send_ns[seq % len(self._send_ns)] = t
        return StateMsg(seq=seq, t_send_ns=t, q=q, dq=dq, goal_pos=self.schedule.positions[goal],
                        goal_quat=self.schedule.quaternions[goal], goal_id=goal,
                        goal_vel=self.schedule.velocities[goal], run=self.run_id,
                        world=self.world.wire_rows(), world_rev=self.world.rev)

    def _send_message(self, seq: int, q: np.ndarray, dq: np.ndarray, goal: int) -> bool:
        """Send the state of tick ``seq`` as a StateMsg (a link without ``send_state``, e.g. in-process)."""
        return self.link.send(self._state(seq, q, dq, goal))

    def _send_fields(self, seq: int, q: np.ndarray, dq: np.ndarray, goal: int) -> bool:
        """Send the state of tick ``seq`` straight from its arrays (the socket link: nothing built but the bytes)."""
        t = time.monotonic_ns()
        self._send_ns[seq % len(self._send_ns)] = t
        if self.lead_s:
            q, dq = self._lead(q, dq)
        s = self.schedule
        return self.link.send_state(seq, t, q, dq, s.positions[goal], s.quaternions[goal], goal, s.velocities[goal],
                                    self.run_id, self.world.wire_rows(), self.world.rev)

    def _lead(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The state ``lead_s`` ahead under the acceleration in use (eq. 16's constant-acceleration prediction):
        q + dq L + ddq L^2 / 2, dq + ddq L. With a solver slower than the tick ("latest"), its answer lands about a
        round trip after the state left, and is planned from where the arm will be then (robot.state_lead)."""
        lead, ql, dql, ddq = self.lead_s, self._q_lead, self._dq_lead, self._ddq
        np.multiply(ddq, 0.5 * lead * lead, out=ql)
        np.multiply(dq, lead, out=dql)
        np.add(ql, dql, out=ql)
        np.add(ql, q, out=ql)
        np.multiply(ddq, lead, out=dql)
        np.add(dql, dq, out=dql)
        return ql, dql

    def _world_at(self, t_s: float) -> None:
        """Advance the world to ``t_s`` and put the plant's obstacles there (before the plant steps)."""
        self.world.advance(t_s)
        if self._plant_world is not None:
            self._plant_world(self.world)

    def _track(self, k: int, t_s: float, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, goal: int,
               on_time: bool) -> None:
        """Per-tick bookkeeping after the torque is out: errors, limits, manipulability, contacts, trace."""
        rot, pos, pos_err, ori_err, mani, outside = self.kin.track(q, self.goal_rots[goal],
                                                                   self.schedule.positions[goal],
                                                                   self.limits.lower_rad, self.limits.upper_rad)
        self.tracker.update(t_s, goal, pos_err, ori_err)
        if outside:
            self.counters.joint_limit_violations += 1
        if mani < self.min_manipulability:
            self.min_manipulability = mani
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
        if obstacle_contacts:  # after the record: this tick's row is the tick as it was (braking, world_rev)
            if self._touching is not None and self.world.moving:
                self._stop_touching(t_s)
            if self.contact_brake:
                self._contact(obstacle_contacts)
        elif self._since_contact < self.contact_clear_ticks:
            self._since_contact += 1
        if self.self_guard is not None:
            self._self_check(q, dq)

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
        self._q_now = q  # for a world request of this tick (_tick_q)
        self._goal_now = self.goal_server.poll(k, t_s, self._goal_now, lambda: self.kin.pose(q))
        return self._goal_now

    def _tick_q(self) -> np.ndarray:
        """The joint angles read in the tick being polled: where the goal server tests an obstacle placed."""
        return self._q_now

    def _goal_changed(self, index: int) -> None:
        """A live goal was added or moved: refresh the cached rotation."""
        self.goal_rots[index] = rotation_from_quat_wxyz(self.schedule.quaternions[index])
        gone = index - self.schedule.history - 1  # bounded, O(1): older live goals are no longer kept
        if gone >= self.schedule.n_fixed:
            self.goal_rots.pop(gone, None)

    def _allocate_trace(self, n: int) -> None:
        self._trace_rows = np.zeros((n, self.layout.width))
        self._trace_len = n

    def _begin_brake(self, paced: bool) -> None:
        """Brake from the next tick (the brake to rest, then a hold): a brake already on keeps its hold point.
        ``paced``: a watchdog or non-finite-torque brake (lockstep ticks then wait one period each)."""
        self._streak = 0
        if not self._braking:
            self._braking, self._hold_q = True, None
        self._paced_brake = self._paced_brake or paced

    def _start_brake(self, why: str) -> None:
        """The watchdog's or the non-finite torque's brake: counted (brake_events) and logged."""
        self._begin_brake(paced=True)
        self.counters.brake_events += 1
        log.warning("%s: braking", why)

    def _stop_touching(self, t_s: float) -> None:
        """Stop every moving obstacle that touched the arm in this tick's step where it was (the world's time is
        still this tick's, t_s): the next tick's plant and state have it at rest (plant.stop_obstacles_on_contact)."""
        for i in self._touching():
            if i < self.world.count and self.world.stop(int(i), t_s):
                log.warning("obstacle %d touched the arm: stopped there (plant.stop_obstacles_on_contact; %d so far)",
                            int(self.world.rows[i, COL_ID]), self.world.stopped_at_contact)

    def _contact(self, contacts: int) -> None:
        """The plant reported ``contacts`` arm-obstacle contacts after this tick's step: the next tick brakes (the
        watchdog's brake to rest, then a hold), and the brake is left only once none was seen for
        contact_clear_ticks. One event, one count and one log line, however long the contact lasts."""
        self._since_contact = 0
        if self._contact_braking:
            return
        c = self.counters
        self._contact_braking = True
        c.contact_brakes += 1
        self._begin_brake(paced=False)
        log.warning("arm-obstacle contact (%d contacts): braking until none for %d ticks (safety.contact_clear_ms "
                    "= %g), contact brake #%d", contacts, self.contact_clear_ticks, self.cfg.safety.contact_clear_ms,
                    c.contact_brakes)

    def _self_check(self, q: np.ndarray, dq: np.ndarray) -> None:
        """After the torque is out: the self-clearance [m] where the arm comes to rest if it brakes from the next
        tick on (this tick's state, one tick under the acceleration in use, then the brake: robot_side/self_guard.py).
        The one tick of delay is inside the prediction, so checking here, off the torque's path, sees what a check
        before the next torque would. Below the margin and falling (a solver leading the arm away raises it every
        tick; the first check falls from +inf), the next tick brakes; one event, one count, however long the brake
        holds."""
        last = self._self_c
        # the tick just out: the solver's acceleration, or the brake's (coasting bounds its damping)
        d = self.self_guard.at_rest(q, dq, None if self._braking else self._ddq, self.rc.period_s)
        self._self_c = d
        if d < self.min_self_clearance_m:
            self.min_self_clearance_m = d
        if d < self.self_margin_m and d < last and not self._self_braking:
            c = self.counters
            self._self_braking = True
            c.self_brakes += 1
            self._begin_brake(paced=False)
            if c.self_brakes <= 5 or c.self_brakes % 100 == 0:
                a, b = self.self_guard.pair_names(self.self_guard.nearest)
                log.warning("%s and %s would come to rest %.1f mm apart (safety.self_margin_m = %g m): braking, "
                            "self brake #%d", a, b, d * 1e3, self.self_margin_m, c.self_brakes)

    def _self_release(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Before the torque, while the self brake holds: follow the solver again when its command (the one in use,
        clamped to ddq_max) for one tick, then the brake, brings the arm to rest farther from itself than braking
        now, or at least the margin clear (an honest solver leads the arm away; one that drives it into itself
        stays braked). The loop's other brakes (watchdog, contact) keep holding if they do."""
        guard = self.self_guard
        braking_now = guard.at_rest(q, dq)
        following = guard.at_rest(q, dq, self._ddq, self.rc.period_s)
        if following < self.self_margin_m and not following > braking_now:
            return
        self._self_braking = False
        self._self_c = following
        if not (self._paced_brake or self._contact_braking):
            self._braking = False
            self.law.reset(q, dq)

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
            if not self._paced_brake:  # (a contact brake may hold already: the watchdog's is counted too)
                sized = ", sized by the start-up probe" if self.probe and self.scheme == "latest" else ""
                self._start_brake(f"no valid command for {self._since_command} ticks (robot.watchdog_ms = "
                                  f"{self.watchdog_ms}{sized})")
        elif (self._braking and self._streak >= rc.resume_after_commands
              and self._since_contact >= self.contact_clear_ticks and not self._self_braking):
            self._braking = self._paced_brake = self._contact_braking = False
            self.law.reset(q, dq)
            c.resumes += 1
            log.info("commands are back%s: resuming", ", no contact" if c.contact_brakes else "")
        if self._self_braking:
            self._self_release(q, dq)
        if self._braking:
            c.brake_ticks += 1
            if self._contact_braking:
                c.contact_brake_ticks += 1
            if self._self_braking:
                c.self_brake_ticks += 1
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
        t0 = time.monotonic_ns()
        deadline = t0 + int(self.rc.startup_timeout_s * 1e9)
        notice = [t0 + WAIT_NOTICE_NS]
        told = False
        while not self._send(0, q, dq, 0):
            if self._stop:
                return None
            refused = self._refused_words()
            if refused and not told:  # once, with what to do; the notices every 5 s then say "refused"
                print(f"simppi-robot: {refused}", file=sys.stderr, flush=True)
                told = True
            if time.monotonic_ns() > deadline:
                raise SolverTimeout(f"no solver reachable at {self.rc.endpoint} within "
                                    f"{self.rc.startup_timeout_s} s (robot.startup_timeout_s)"
                                    + (f": {refused}" if refused else ""))
            self._waiting_notice(t0, notice, "refused in the CURVE handshake" if refused else
                                 "no solver reachable yet")
            time.sleep(0.01)
        if hasattr(self.link, "stop_monitor"):  # connected: the handshake went through
            self.link.stop_monitor()
        self.link.send_failed = 0  # failures while the solver was not yet up are not link faults
        while True:  # resend state 0 every 0.2 s: a solver still serving an earlier robot answers only later
            got = self.link.collect(0, min(deadline, time.monotonic_ns() + 200_000_000), self._on_receive(0))
            if got.on_time is not None or time.monotonic_ns() > deadline or self._stop:
                break
            self._waiting_notice(t0, notice, "connected, no answer yet")
            self._send(0, q, dq, 0)
        if got.on_time is None and self._stop:
            return None
        if got.on_time is None:
            raise SolverTimeout(f"the solver at {self.rc.endpoint} did not answer the first state within "
                                f"{self.rc.startup_timeout_s} s (robot.startup_timeout_s)")
        return got.on_time

    def _refused_words(self) -> str:
        """While waiting for the solver: why its CURVE handshake refused this robot, in words with what to do, or ""
        (no refusal seen; a link without a handshake monitor)."""
        refusals = self.link.refusals() if hasattr(self.link, "refusals") else {}
        if refusals.get("auth"):
            return (f"the solver at {self.rc.endpoint} refused this robot's key (CURVE): on the solver's host run "
                    "simppi-keys authorize robot FILE (FILE: this robot's public key, from simppi-keys export robot "
                    "FILE here)")
        if refusals:
            kinds = ", ".join(sorted(refusals))
            return (f"the CURVE handshake with the solver at {self.rc.endpoint} failed ({kinds}): check that this "
                    "host's solver.key is that solver's public key (simppi-keys export solver there, simppi-keys "
                    "import solver here) and that both sides use the same auth setting (docs/auth.md)")
        return ""

    def _waiting_notice(self, t0_ns: int, due: list[int], state: str) -> None:
        """Every WAIT_NOTICE_NS of the wait for the solver's first answer, one line on stderr: where it waits, how long
        so far and how long at most (nothing has moved yet)."""
        now = time.monotonic_ns()
        if now < due[0]:
            return
        due[0] = now + WAIT_NOTICE_NS
        print(f"simppi-robot: waiting for the solver at {self.rc.endpoint}: {state} after {(now - t0_ns) / 1e9:.0f} s "
              f"(gives up after robot.startup_timeout_s = {self.rc.startup_timeout_s:g} s; nothing has moved)",
              file=sys.stderr, flush=True)

    def _probe(self, q: np.ndarray, dq: np.ndarray) -> None:
        """robot.scheme = "auto": time ``probe_states`` round trips of the state at rest (seqs 1..n, each waited
        for), then choose the scheme: "wait" if nine in ten came back within deadline_us, else "latest" with the
        watchdog at 4 x the slowest round trip or 10 x the median, whichever is longer, rounded up to 0.1 ms (within
        [watchdog_ms, watchdog_max_ms]), the age bound at twice the
        p90 round trip plus one tick (a command lands about one round trip old and is held until the next lands),
        and max_command_age_ticks at least the watchdog. Printed, and kept in the summary (``probe``)."""
        rc = self.rc
        n = rc.probe_states
        deadline = time.monotonic_ns() + int(rc.startup_timeout_s * 1e9)
        rtt_ms = []
        for seq in range(1, n + 1):
            t0 = time.monotonic_ns()
            self._send(seq, q, dq, 0)
            got = self.link.collect(seq, deadline, self._on_receive(seq))
            if got.on_time is None:
                if self._stop:
                    return
                raise SolverTimeout(f"the solver at {rc.endpoint} stopped answering the start-up probe "
                                    f"(state {seq} of {n}) within {rc.startup_timeout_s} s (robot.startup_timeout_s)")
            rtt_ms.append((time.monotonic_ns() - t0) / 1e6)
            self._adopt(got.on_time)
        self._seq0 = n
        rtt = np.array(rtt_ms)
        p50, p90, worst = float(np.median(rtt)), float(np.percentile(rtt, 90)), float(rtt.max())
        period_ms = rc.period_s * 1e3
        if p90 <= rc.deadline_us * 1e-3:
            # a plant that sets the pace (a real FR3: about 300 us from its state to our torque) cannot wait a
            # round trip inside the tick: its answer is taken one tick later
            self.scheme = "pipelined" if self._paced else "wait"
        else:
            self.scheme = "latest"
            # slowest probe x 4, or ten typical answers (a loaded host stalls), or twice the first answer's solve and
            # a round trip: a new goal's first solve finds its goal-time target too (mppi.goal_ik.mode), as the first
            # answer's did, and that gap must not brake
            sized = max(4.0 * worst, 10.0 * p50, 2.0 * (self._first_solve_ms + p50))
            self.watchdog_ms = float(min(rc.watchdog_max_ms, max(rc.watchdog_ms, np.ceil(10.0 * sized) / 10.0)))
            self.watchdog_ticks = max(1, int(round(self.watchdog_ms / period_ms)))
            self.max_age_ticks = max(rc.max_command_age_ticks, self.watchdog_ticks)
        self.age_bound = (min(self.max_age_ticks, int(np.ceil(2.0 * p90 / period_ms)) + 1) if self.scheme == "latest"
                          else _age_bound(self.scheme, self.max_age_ticks))
        if self.scheme == "latest" and rc.state_lead == "auto" and hasattr(self.link, "send_state"):
            self.lead_s = round(p50 / period_ms) * rc.period_s  # whole ticks
        self.probe = {"states": n, "rtt_ms": {"p50": round(p50, 3), "p90": round(p90, 3), "max": round(worst, 3)},
                      "first_solve_ms": round(self._first_solve_ms, 3),
                      "scheme": self.scheme, "age_bound_ticks": self.age_bound, "watchdog_ms": self.watchdog_ms,
                      "max_command_age_ticks": self.max_age_ticks, "state_lead_ms": round(self.lead_s * 1e3, 3)}
        line = (f"solver answers at ~{1e3 / p50:.0f} Hz (round trip p50 {p50:.3f} ms, max {worst:.3f} ms over {n} "
                f"probes): scheme {self.scheme}, commands up to {self.age_bound * period_ms:g} ms old, watchdog "
                f"{self.watchdog_ms:g} ms" + (f", states sent {self.lead_s * 1e3:g} ms ahead" if self.lead_s else ""))
        if self.scheme == "latest" and 4.0 * worst > rc.watchdog_max_ms:
            log.warning("%s; the slowest probe (%.1f ms) is more than a quarter of robot.watchdog_max_ms (%g ms): "
                        "expect watchdog brakes", line, worst, rc.watchdog_max_ms)
        else:
            print(f"simppi-robot: {line}", flush=True)

    def run(self, duration_s: float) -> dict:
        """Run for ``duration_s`` of plant time (realtime: also wall time); returns the summary.

        On an exception inside the loop the arm brakes to rest first, then the exception is re-raised (the summary
        stays available from :meth:`summary`). Python's garbage collector is frozen and disabled while the loop
        runs (objects from before are never scanned; young objects are collected in the ticks' spare time) and
        restored after."""
        rc = self.rc
        realtime = rc.mode == "realtime"
        n_ticks = int(round(duration_s / rc.period_s))
        if self._trace_on:
            self._allocate_trace(n_ticks + int(round(self.cfg.safety.exit_brake_s / rc.period_s)))
        # A plant that paces the loop (a real FR3) starts its torque loop only once the solver has answered (and
        # the probe is done): libfranka wants a torque every millisecond from start_torque_control on. Its read
        # before that is the robot's state stream.
        if not self._paced:
            self.plant.reset(np.asarray(rc.start_q))
        self._world_at(0.0)
        q, dq, t_s = self.plant.read()
        self.law.reset(q, dq)
        self.safety.reset()
        # the tracking's compiled call, compiled (or loaded from numba's cache) for this plant's arrays now: the
        # first tick would otherwise wait for it (about a second)
        self.kin.track(q, np.eye(3), np.zeros(3), self.limits.lower_rad, self.limits.upper_rad)
        first = self._first_command(q, dq)
        if first is None:
            self.aborted = "stopped by signal before the solver's first answer (nothing moved)"
            self._finish(time.monotonic_ns())
            return self.summary()
        self._adopt(first)
        # the first goal's: its goal-time target included (mppi.goal_ik.mode)
        self._first_solve_ms = first.solve_us / 1e3
        if realtime and rc.scheme == "auto":
            self._probe(q, dq)
            if self._stop:
                self.aborted = "stopped by signal during the start-up probe (nothing moved)"
                self._finish(time.monotonic_ns())
                return self.summary()
        if self._paced:
            self.plant.reset(np.asarray(rc.start_q))
            q, dq, t_s = self.plant.read()
            self.law.reset(q, dq)
        log.info("first command received: running (run id %x, scheme %s, age bound %d ticks, watchdog %d ticks)",
                 self.run_id, self.scheme, self.age_bound, self.watchdog_ticks)
        gc_was_on = gc.isenabled()
        gc.collect()
        gc.freeze()  # everything built so far is never scanned again
        gc.disable()
        try:
            return self._run_ticks(n_ticks, realtime)
        finally:
            if gc_was_on:
                gc.enable()
            gc.unfreeze()

    def _run_ticks(self, n_ticks: int, realtime: bool) -> dict:
        rc, c = self.rc, self.counters
        period_ns = int(round(rc.period_s * 1e9))
        deadline_ns = int(rc.deadline_us * 1e3)
        spin_ns = int(rc.spin_us * 1e3)
        lockstep_ns = int(rc.lockstep_timeout_s * 1e9)
        waits = self.scheme != "latest"  # "latest" never waits for a command
        # "wait": until deadline_us after the tick's start; "pipelined": the previous tick's answer is normally
        # there already, so at most pipelined_wait_us
        wait_ns = deadline_ns if self.scheme == "wait" else int(min(rc.deadline_us, rc.pipelined_wait_us) * 1e3)
        # "wait" (and lockstep) send the state before waiting for its answer; "pipelined" and "latest" use an
        # answer that is there already, so their state goes out after the torque (off the tick's critical path)
        send_first = self.scheme == "wait" or not realtime
        bound = self.age_bound
        ages, top = self.ages, len(self.ages) - 1
        seq0 = self._seq0
        t0 = time.monotonic_ns()
        wall0 = t0
        self._duration_s, self._wall0_ns = n_ticks * rc.period_s, t0
        k = 0
        try:
            for k in range(n_ticks):
                if self._stop:
                    self.aborted = "stopped by signal"
                    break
                seq = seq0 + k
                scheduled = t0 + k * period_ns
                if realtime and k > 0 and not self._paced:
                    _sleep_until(scheduled, spin_ns)
                    self.jitter.record_us((time.monotonic_ns() - scheduled) / 1e3)
                t_start = time.monotonic_ns()
                q, dq, t_s = self.plant.read()
                if self._paced:  # the plant's read returned at its tick (its state arrived): the tick starts now
                    scheduled = t_start = time.monotonic_ns()
                goal = self._goal_at(k, q)  # live goals and world changes of this tick
                self._world_at(k * rc.period_s)
                fresh = k == 0  # tick 0 uses the startup answer, computed from this very state
                t_read = t_sent = time.monotonic_ns()
                if k > 0:
                    if send_first:  # "wait" and lockstep: this tick's own answer is waited for
                        self._send(seq, q, dq, goal)
                        t_sent = time.monotonic_ns()
                    if realtime:  # the newest command no older than the bound, waited for until the deadline
                        got = self.link.collect(seq - bound, scheduled + wait_ns if waits else 0,
                                                self._on_receive(seq))
                    else:  # lockstep: the full wait, or one period once the watchdog brakes (see the docstring)
                        got = self._lockstep_collect(seq, period_ns if self._paced_brake else lockstep_ns)
                        if got.on_time is None and not self._paced_brake and not self._stop:
                            c.lockstep_timeouts += 1
                            if c.lockstep_timeouts <= 5 or c.lockstep_timeouts % 1000 == 0:
                                log.warning("lockstep: no command for tick %d within %s s (robot.lockstep_timeout_s)"
                                            ", #%d", k, rc.lockstep_timeout_s, c.lockstep_timeouts)
                    if got.on_time is not None:
                        self._adopt(got.on_time)
                        fresh = True
                        if got.late is not None:  # superseded by the newer one
                            c.stale_commands += 1
                    elif got.late is not None:
                        self._adopt(got.late)
                        c.late_commands += 1
                        fresh = True
                age = seq - self._ddq_seq  # the age of the command this tick's torque uses [ticks]
                ages[age if age < top else top] += 1
                on_time = age <= bound
                if k > 0:  # tick 0 uses the startup answer (not counted)
                    if on_time:
                        c.on_time_commands += 1
                        c.misses.clear()
                    else:
                        c.misses.hit()
                t_got = time.monotonic_ns()
                tau = self._control(q, dq, fresh)
                t_control = time.monotonic_ns()
                self.plant.apply(tau)
                self._applied_tau_d[:] = self.safety.last_tau_d
                c.ticks += 1
                t_applied = time.monotonic_ns()
                if k > 0 and not send_first:  # "pipelined" / "latest": the state goes out after the torque
                    self._send(seq, q, dq, goal)
                t_posted = time.monotonic_ns()
                self._track(k, k * rc.period_s, q, dq, tau, goal, on_time)  # after the torque is out
                t_end = time.monotonic_ns()
                self._time_phases(t_start, t_read, t_sent, t_got, t_control, t_applied, t_posted, t_end)
                if realtime and t_end > scheduled + period_ns:
                    c.tick_overruns += 1
                self._spare_time(k)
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
            try:
                self._end_motion()
            except Exception:
                log.exception("ending the plant's motion after the exception failed too")
            self._finish(wall0)
            raise
        if self._stop:
            self._brake_to_rest(k, realtime, "stop signal")
        self._end_motion()
        self._finish(wall0)
        return self.summary()

    def _end_motion(self) -> None:
        """Right after the last torque: a plant with a motion of its own to end (a real FR3, which aborts 20 ms
        after its last command) ends it now, before the summary is formed."""
        stop = getattr(self.plant, "stop", None)
        if stop is not None:
            stop()

    def _spare_time(self, k: int) -> None:
        """Work no torque needs, after the tick's own (before the wait for the next): one latency record a tick
        folded into its histogram once half its buffer is full, and Python's young objects collected every 1024
        ticks, the middle generation every 16384 (the collector is off while the loop runs)."""
        stats = self._all_stats
        st = stats[k % len(stats)]
        if st.pending >= 2048:
            st.fold()
        if not k & 1023:  # the young generation every 1024 ticks, the middle one every 16384 (collector off)
            gc.collect(1 if not k & 16383 else 0)
        if self.progress is not None and not (k + 1) % PROGRESS_TICKS:
            self._report_progress(k + 1)

    def _report_progress(self, ticks: int) -> None:
        """The progress callback after ``ticks`` ticks: plant time, the run's length, wall time since the first
        tick, the goal in force and its last errors."""
        t_s = ticks * self.rc.period_s
        goal = self._goal_now if self.goal_server is not None else self.schedule.index_at(t_s)
        rec = self.tracker.records.get(goal)
        self.progress(t_s, self._duration_s, (time.monotonic_ns() - self._wall0_ns) / 1e9, goal,
                      rec.last_pos_err if rec is not None else float("nan"),
                      rec.last_ori_err if rec is not None else float("nan"))

    def _time_phases(self, t_start, t_read, t_sent, t_got, t_control, t_applied, t_posted, t_end) -> None:
        """The tick's phases [us]. "torque" is read -> torque out without the wait for a command sent this tick
        (scheme "wait"); "work" is all the tick did but wait."""
        ph = self.tick_phases
        # plant read, the live goal, the world; a plant that paces the loop (a real FR3) starts the tick when its
        # read returns (the state arrived), so its wait for the robot's next cycle is in no phase
        ph["read"].record_us((t_read - t_start) / 1e3)
        ph["send"].record_us((t_sent - t_read + t_posted - t_applied) / 1e3)  # encode and send the state
        ph["control"].record_us((t_control - t_got) / 1e3)  # watchdog, eq. 39-40, safety envelope
        ph["apply"].record_us((t_applied - t_control) / 1e3)  # the plant takes the torque (MuJoCo steps)
        ph["track"].record_us((t_end - t_posted) / 1e3)  # errors, manipulability, contacts, trace, recording
        waited = t_got - t_sent if t_sent > t_read else 0  # waiting for this tick's own answer
        ph["torque"].record_us((t_applied - t_start - waited) / 1e3)
        ph["work"].record_us((t_end - t_start - waited) / 1e3)

    def _finish(self, wall0: int) -> None:
        self.duration_s = self.counters.ticks * self.rc.period_s
        if self._trace_on:  # the trace: one array per field of the table, under its name
            self.trace = self.layout.unpack(self._trace_rows[:min(self.counters.ticks, self._trace_len)])
        self.wall_s = (time.monotonic_ns() - wall0) / 1e9

    def age_summary(self) -> dict:
        """The ages of the commands the ticks' torques used [ticks]: p50, p99, max (AGE_BINS for any older) and
        the count of each age seen."""
        ages = self.ages
        n = int(ages.sum())
        if not n:
            return {"count": 0, "p50": 0, "p99": 0, "max": 0, "by_age": {}}
        cum = np.cumsum(ages)
        at = lambda p: int(np.searchsorted(cum, max(int(p / 100 * n + 0.5), 1)))  # noqa: E731
        used = np.flatnonzero(ages)
        return {"count": n, "p50": at(50), "p99": at(99), "max": int(used[-1]),
                "by_age": {int(a): int(ages[a]) for a in used}}

    def summary(self) -> dict:
        c = self.counters
        sc = self.safety.counters
        return {
            "mode": self.rc.mode,
            "duration_s": round(self.duration_s, 6),
            "goals": self.tracker.results(self.schedule.kept()),
            # what "converged" (reached, settled) means in "goals": in the band for at least dwell_s up to the end
            "reached_band": {"pos_m": self.tracker.pos_band_m, "ori_rad": self.tracker.ori_band_rad,
                             "dwell_s": self.tracker.dwell_s},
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
                "scheme": self.scheme,
                "age_bound_ticks": self.age_bound,
                "command_age_ticks": self.age_summary(),
                "probe": self.probe,
                "watchdog_ms": self.watchdog_ms,
                "watchdog_ticks": self.watchdog_ticks,
                "max_command_age_ticks": self.max_age_ticks,
                "brake_events": c.brake_events,
                "brake_ticks": c.brake_ticks,
                "resumes": c.resumes,
                "contact_brake": self.contact_brake,
                "contact_brakes": c.contact_brakes,
                "contact_brake_ticks": c.contact_brake_ticks,
                "contact_clear_ticks": self.contact_clear_ticks,
                "self_brake": self.self_guard is not None,
                "self_margin_m": self.self_margin_m,
                "self_brakes": c.self_brakes,
                "self_brake_ticks": c.self_brake_ticks,
                # the smallest self-clearance at a predicted rest configuration (None: no guard, or no tick)
                "min_self_clearance_m": (round(self.min_self_clearance_m, 6)
                                         if np.isfinite(self.min_self_clearance_m) else None),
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
