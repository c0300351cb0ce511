"""The robot tick's command handling: command ages, the schemes, the start-up probe, what runs after the torque,
and the garbage collector kept out of the loop.

The loop, the control law, the envelope and the MuJoCo plant are the real ones. The solver is a scripted link in
the same process (the Link interface the in-process harness also implements): it answers the state of ``delay``
ticks ago the moment a state is sent, so which command each tick can use, and how old it is, does not depend on
how fast this machine runs (no wall-clock assertion anywhere).
"""

from __future__ import annotations

import gc
import time

import numpy as np
import pytest

from robot_side.link import Collected
from robot_side.loop import RobotLoop
from robot_side.plants.mujoco_plant import MujocoPlant
from shared.config import load_config
from shared.goals import FIG11_POSITION, FIG11_QUATERNION, Goal, GoalSchedule
from shared.protocol import CommandMsg, RejectCounter


class DelayedLink:
    """Answers, when the state of seq s is sent, the state of seq s - ``delay`` (a solver ``delay`` ticks behind),
    with ddq = a PD pull to the first state's q; state 0 (the start-up state) is answered at once. ``sleep_s``: how long
    each collect that finds nothing new takes (a slow solver, for the probe)."""

    def __init__(self, delay: int, sleep_s: float = 0.0, kp: float = 20.0, first_solve_us: float = 1.0) -> None:
        self.delay, self.sleep_s, self.kp, self.first_solve_us = delay, sleep_s, kp, first_solve_us
        self.received = self.send_failed = 0
        self.rejects = RejectCounter("robot")
        self.states: dict[int, object] = {}
        self.queue: list[CommandMsg] = []
        self.q0 = None
        self.sent = 0

    def send(self, state) -> bool:
        self.sent += 1
        self.states[state.seq] = state
        if self.q0 is None:
            self.q0 = np.array(state.q)
        answered = state.seq - self.delay if state.seq else 0  # state 0 (the start-up one) is answered at once
        s = self.states.get(answered)
        if s is not None:
            ddq = self.kp * (self.q0 - s.q) - 2.0 * np.sqrt(self.kp) * s.dq
            self.queue.append(CommandMsg(seq=s.seq, ddq=ddq, t_recv_ns=s.t_send_ns, t_send_ns=s.t_send_ns,
                                         solve_us=self.first_solve_us if s.seq == 0 else 1.0, horizon_s=0.064,
                                         dt2_s=0.001, status=0, run=s.run,
                                         solver_run=1, ess=1.0))
        return True

    def collect(self, seq: int, deadline_ns: int, on_receive) -> Collected:
        if self.sleep_s:
            time.sleep(self.sleep_s)
        on_time = late = None
        for cmd in self.queue:
            self.received += 1
            if not on_receive(cmd, time.monotonic_ns()):
                continue
            if cmd.seq >= seq:
                on_time = cmd if on_time is None or cmd.seq > on_time.seq else on_time
            elif late is None or cmd.seq > late.seq:
                late = cmd
        self.queue.clear()
        return Collected(on_time, late)

    def close(self) -> None:
        pass


def run_loop(model, link, overrides=(), duration_s=0.3, plant_cls=MujocoPlant):
    cfg = load_config(overrides=['robot.mode="realtime"', *overrides])
    plant = plant_cls(model, cfg.plant, cfg.robot.period_s)
    loop = RobotLoop(cfg, model, plant, link, GoalSchedule([Goal(0.0, FIG11_POSITION, FIG11_QUATERNION)]),
                     trace=True)
    return loop, loop.run(duration_s)


@pytest.mark.parametrize("delay", [0, 3, 12])
def test_latest_uses_the_newest_command_and_counts_its_age(model, delay):
    """Scheme "latest" with a solver ``delay`` ticks behind: every tick's torque uses the newest command, exactly
    ``delay`` + 1 ticks old (the state goes out after the torque, so this tick's answer is used from the next tick
    on; the age histogram holds that age only, after the first ticks), none is a deadline miss while the age bound
    covers it, and nothing brakes."""
    link = DelayedLink(delay)
    loop, s = run_loop(model, link, ['robot.scheme="latest"', "robot.max_command_age_ticks=20",
                                     "robot.watchdog_ms=20.0"])
    r = s["robot"]
    ages = r["command_age_ticks"]
    assert r["scheme"] == "latest" and r["age_bound_ticks"] == 20
    assert ages["count"] == r["ticks"] == 300
    # tick 0 uses the start-up answer; ticks 1..delay hold it (nothing newer yet); from then on age = delay + 1
    assert ages["by_age"] == {**{a: 1 for a in range(delay + 1)}, delay + 1: 300 - delay - 1}
    assert ages["p50"] == delay + 1 and ages["max"] == delay + 1
    assert r["deadline_misses"] == 0 and r["brake_events"] == 0 and r["on_time_commands"] == 299
    assert s["joint_limit_violations"] == 0


def test_a_command_older_than_the_age_bound_is_a_deadline_miss_and_is_not_used(model):
    """The same solver 12 ticks behind, with max_command_age_ticks = 10: its commands are too old to use (dropped
    as stale), every tick after the start is a deadline miss and the watchdog brakes: the bound is enforced."""
    link = DelayedLink(12)
    loop, s = run_loop(model, link, ['robot.scheme="latest"', "robot.max_command_age_ticks=10"])
    r = s["robot"]
    assert r["deadline_misses"] == 300 - 11 and r["stale_commands"] >= 300 - 14  # from tick 11 on (age > 10)
    assert r["brake_events"] == 1 and r["command_age_ticks"]["max"] > 10


@pytest.mark.parametrize("scheme, delay, misses", [("wait", 0, 0), ("wait", 2, 299), ("pipelined", 0, 0),
                                                   ("pipelined", 1, 298)])
def test_wait_and_pipelined_schemes_miss_exactly_when_the_command_is_older_than_their_bound(model, scheme, delay,
                                                                                              misses):
    """"wait" bounds the age at 0 ticks (its own command, its state sent before the wait) and "pipelined" at 1 (the
    previous tick's: its state goes out after the torque, so its own answer can only serve the next tick): a solver
    ``delay`` ticks behind makes every tick a deadline miss exactly when its command is older than the
    bound; the late commands are still applied (no brake)."""
    link = DelayedLink(delay)
    loop, s = run_loop(model, link, [f'robot.scheme="{scheme}"'])
    r = s["robot"]
    assert r["age_bound_ticks"] == {"wait": 0, "pipelined": 1}[scheme]
    assert r["deadline_misses"] == misses and r["brake_events"] == 0
    assert r["command_age_ticks"]["max"] == delay + (scheme == "pipelined")


def test_auto_probe_picks_wait_for_a_fast_solver_and_sizes_latest_for_a_slow_one(model, capsys):
    """robot.scheme = "auto" (the default) probes 16 round trips before the arm moves: a solver that answers at
    once gets "wait" (age bound 0, the configured 5 ms watchdog); one whose answers take about 3 ms gets "latest"
    with a watchdog of 4 x its slowest probe or 10 x its median, the longer (within [watchdog_ms, watchdog_max_ms],
    0.1 ms steps), an age bound
    of twice its
    p90 round trip plus a tick, and max_command_age_ticks at least the watchdog. The choice is printed."""
    fast = DelayedLink(0)
    loop, s = run_loop(model, fast, ["robot.deadline_us=1000.0"], duration_s=0.1)
    p = s["robot"]["probe"]
    assert p["states"] == 16 and p["scheme"] == "wait" and s["robot"]["watchdog_ms"] == 5.0
    assert s["robot"]["age_bound_ticks"] == 0
    slow = DelayedLink(0, sleep_s=0.003)
    loop, s = run_loop(model, slow, duration_s=0.1)
    r, p = s["robot"], s["robot"]["probe"]
    assert p["scheme"] == r["scheme"] == "latest" and p["rtt_ms"]["max"] >= 3.0
    sized = max(4 * p["rtt_ms"]["max"], 10 * p["rtt_ms"]["p50"], 2 * (0.001 + p["rtt_ms"]["p50"]))
    assert r["watchdog_ms"] == pytest.approx(min(100.0, max(5.0, sized)), abs=0.11)
    assert r["age_bound_ticks"] == min(r["max_command_age_ticks"], int(np.ceil(2 * p["rtt_ms"]["p90"])) + 1)
    assert r["max_command_age_ticks"] >= r["watchdog_ticks"] >= 12
    assert "scheme latest" in capsys.readouterr().out
    # the probe's states came before tick 0: the loop's first state is seq 17
    assert min(k for k in slow.states if k > 16) == 17
    # a first answer whose solve took 20 ms (its goal's target, mppi.goal_ik.mode, as every new goal's first solve)
    # sizes the watchdog past a goal change's gap: 2 x (20 ms + the median round trip)
    ik = DelayedLink(0, sleep_s=0.003, first_solve_us=20000.0)
    loop, s = run_loop(model, ik, duration_s=0.1)
    r, p = s["robot"], s["robot"]["probe"]
    assert p["first_solve_ms"] == 20.0 and r["scheme"] == "latest"
    assert r["watchdog_ms"] == pytest.approx(max(4 * p["rtt_ms"]["max"], 2 * (20.0 + p["rtt_ms"]["p50"])), abs=0.11)
    assert r["watchdog_ms"] >= 46.0 and r["max_command_age_ticks"] >= r["watchdog_ticks"]


class PacedPlant(MujocoPlant):
    """The MuJoCo plant marked as setting the pace (as a real FR3 does)."""

    paced = True


def test_auto_gives_a_paced_plant_the_pipelined_scheme_and_its_one_tick_bound(model):
    """A plant that sets the pace (a real FR3: ~300 us from its state to our torque) with a fast solver gets
    "pipelined", whose age bound is one tick, not the bound sized for "latest"."""
    loop, s = run_loop(model, DelayedLink(0), ["robot.deadline_us=1000.0"], duration_s=0.1, plant_cls=PacedPlant)
    r = s["robot"]
    assert r["probe"]["scheme"] == r["scheme"] == "pipelined" and r["age_bound_ticks"] == 1
    assert r["watchdog_ms"] == 5.0 and r["deadline_misses"] == 0


def test_lockstep_never_probes_and_always_waits_for_its_own_command(model):
    """Lockstep keeps its deterministic rule: no probe, scheme "wait", each tick its own command."""
    link = DelayedLink(0)
    loop, s = run_loop(model, link, ['robot.mode="lockstep"'])
    r = s["robot"]
    assert r["probe"] is None and r["scheme"] == "wait" and r["deadline_misses"] == 0
    assert r["command_age_ticks"]["by_age"] == {0: 300}


class OrderPlant(MujocoPlant):
    """The MuJoCo plant, logging its reads and applies into ``events``."""

    events: list

    def read(self):
        self.events.append("read")
        return super().read()

    def apply(self, tau_nm):
        self.events.append("apply")
        super().apply(tau_nm)

    def stop(self):  # a plant with a motion of its own to end (a real FR3)
        self.events.append("stop")


@pytest.mark.parametrize("scheme, order", [("wait", "rsat"), ("pipelined", "rast"), ("latest", "rast")])
def test_tracking_runs_after_the_torque_is_out_and_gc_stays_out_of_the_loop(model, scheme, order):
    """In every tick the pose, manipulability and error bookkeeping run only after the plant took the torque; the
    state goes out before the torque only where the tick waits for its answer ("wait"), after it otherwise; the
    plant's motion is ended right after the last tick, before the summary is formed. Python's
    garbage collector is disabled while the loop runs (and on again after), with what existed before frozen out of
    its scans."""
    OrderPlant.events = events = []
    link = DelayedLink(0)
    send = link.send
    link.send = lambda state: events.append("send") or send(state)
    cfg = load_config(overrides=['robot.mode="realtime"', f'robot.scheme="{scheme}"'])
    plant = OrderPlant(model, cfg.plant, cfg.robot.period_s)
    loop = RobotLoop(cfg, model, plant, link, GoalSchedule([Goal(0.0, FIG11_POSITION, FIG11_QUATERNION)]))
    kin = loop.kin.track
    gc_states = []

    def tracked(q, *args):
        events.append("track")
        gc_states.append((gc.isenabled(), gc.get_freeze_count()))
        return kin(q, *args)

    loop.kin.track = tracked
    summary = loop.summary
    loop.summary = lambda: events.append("summary") or summary()
    assert gc.isenabled()
    loop.run(0.2)
    assert gc.isenabled() and gc.get_freeze_count() == 0
    # a plant's own motion (a real FR3 aborts 20 ms after its last command) ends right after the last tick
    assert events[-3:] == ["track", "stop", "summary"]
    del events[-2:]
    ticks = "".join({"read": "r", "apply": "a", "track": "t", "send": "s"}[e] for e in events)
    start = ticks.index("rat")  # tick 0 sends nothing (it uses the start-up answer)
    assert ticks[start + 3:] == order * 199
    # the tracking's compiled call is made once with the first state read, before anything moves (compiled for
    # the plant's arrays there, not in the first tick), while the collector is still on; in every tick it is off
    assert ticks.index("t") < ticks.index("a") and ticks.count("t") == 201
    assert gc_states[0][0] and all(not on and frozen > 0 for on, frozen in gc_states[1:])
