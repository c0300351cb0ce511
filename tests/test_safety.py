"""The robot's safety envelope and watchdog: real MuJoCo, real Pinocchio, real ZeroMQ sockets.

A scripted solver (a real ROUTER socket in a thread) stands in for the planner where the test needs to choose the
commands: hostile accelerations, silence, duplicates, answers from other runs.
"""

from __future__ import annotations

import threading

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import zmq

from robot_side.control_law import ControlLaw
from robot_side.link import SolverLink
from robot_side.loop import RobotLoop
from robot_side.plants.mujoco_plant import MujocoPlant
from robot_side.safety import SafetyEnvelope
from shared.arms import process_arms
from shared.config import load_config
from shared.goals import FIG11_POSITION, FIG11_QUATERNION, Goal, GoalSchedule
from shared.protocol import CommandMsg, decode, encode_command
from shared.arms.fr3 import READY_Q
from tests.conftest import free_tcp_port


class ScriptedSolver:
    """A ROUTER in a thread answering each state with ``policy(state) -> list of CommandMsg`` (maybe none)."""

    def __init__(self, endpoint: str, policy, solver_run: int = 7) -> None:
        self.endpoint, self.policy, self.solver_run = endpoint, policy, solver_run
        self.states = 0
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()
        assert self._ready.wait(5)

    def command(self, state, ddq, **changes) -> CommandMsg:
        fields = dict(seq=state.seq, ddq=ddq, t_recv_ns=1, t_send_ns=2, solve_us=1.0, horizon_s=0.064, dt2_s=0.001,
                      status=0, run=state.run, solver_run=self.solver_run)
        return CommandMsg(**{**fields, **changes})

    def _serve(self) -> None:
        ctx = zmq.Context()
        router = ctx.socket(zmq.ROUTER)
        router.setsockopt(zmq.LINGER, 0)
        router.bind(self.endpoint)
        self._ready.set()
        while not self._stop.is_set():
            if not router.poll(20):
                continue
            identity, payload = router.recv_multipart()
            state = decode(payload, "state").message
            self.states += 1
            for cmd in self.policy(self, state):
                router.send_multipart([identity, cmd if isinstance(cmd, bytes) else encode_command(cmd)])
        router.close()
        ctx.destroy(linger=0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


def make_loop(model, endpoint, overrides=(), plant_cls=MujocoPlant, trace=True):
    cfg = load_config(overrides=[f'robot.endpoint="{endpoint}"', 'robot.mode="lockstep"', *overrides])
    plant = plant_cls(model, cfg.plant, cfg.robot.period_s)
    link = SolverLink(endpoint, context=zmq.Context())
    schedule = GoalSchedule([Goal(0.0, FIG11_POSITION, FIG11_QUATERNION)])
    return RobotLoop(cfg, model, plant, link, schedule, trace=trace), link


@pytest.fixture
def endpoint():
    return f"tcp://127.0.0.1:{free_tcp_port()}"


def tau_d_steps(trace) -> np.ndarray:
    """|tau_d(k) - tau_d(k-1)| per tick and joint, from tau_d(-1) = 0."""
    tau_d = trace["tau_d"]
    return np.abs(np.diff(np.vstack([np.zeros(tau_d.shape[1]), tau_d]), axis=0))


def check_torques_safe(model, trace) -> None:
    """Every torque finite, within tau_max, with tau_d changing by <= 1 Nm per tick; tau_d = tau - g(q)."""
    assert np.all(np.isfinite(trace["tau"]))
    assert np.all(np.abs(trace["tau"]) <= model.limits.tau_max_nm + 1e-9)
    assert tau_d_steps(trace).max() <= 1.0 + 1e-9
    pm = model.pinocchio_model()
    data = pm.createData()
    for k in range(0, len(trace["q"]), 97):
        np.testing.assert_allclose(trace["tau"][k] - pin.computeGeneralizedGravity(pm, data, trace["q"][k]),
                                   trace["tau_d"][k], atol=1e-9)


# -- the envelope on its own ------------------------------------------------------------------------------------


def test_torque_rate_limit_and_clamp_hold_for_any_input(model, rng):
    """Whatever torques come in (huge, jumping), tau_d changes <= 1 Nm per tick from 0 and |tau| <= tau_max;
    each intervention is counted."""
    env = SafetyEnvelope(model, load_config().safety, 0.001)
    q = np.array(READY_Q)
    prev = np.zeros(7)
    for k in range(300):
        tau, finite = env.torque(q, np.full(7, 500.0) if k < 100 else rng.normal(0.0, 200.0, 7))
        assert finite and np.all(np.abs(tau) <= model.limits.tau_max_nm)
        assert np.all(np.abs(env.last_tau_d - prev) <= 1.0 + 1e-12)
        prev = env.last_tau_d.copy()
    assert env.counters.rate_limited == 300 and env.counters.torque_clamps > 0


def test_non_finite_torque_is_replaced_by_the_last_safe_one(model):
    """A NaN or inf torque never leaves: the last tau_d is kept (plus gravity) and the event is counted."""
    env = SafetyEnvelope(model, load_config().safety, 0.001)
    q = np.array(READY_Q)
    g = env.dynamics.gravity(q)
    env.torque(q, g + 0.5)
    tau, finite = env.torque(q, np.full(7, np.nan))
    assert not finite and env.counters.non_finite == 1
    np.testing.assert_allclose(tau, g + 0.5)
    tau, finite = env.torque(q, np.array([np.inf] + [0.0] * 6))
    assert not finite and np.all(np.isfinite(tau)) and env.counters.non_finite == 2


def test_guard_leaves_moderate_commands_alone(model, rng):
    """Far from the limits and slow, the guard changes nothing (it only acts near a limit or at speed)."""
    env = SafetyEnvelope(model, load_config().safety, 0.001)
    for _ in range(100):
        q = np.array(READY_Q) + rng.uniform(-0.2, 0.2, 7)
        dq, ddq = rng.uniform(-0.2, 0.2, 7), rng.uniform(-5.0, 5.0, 7)
        np.testing.assert_array_equal(env.reference(q, dq, ddq), ddq)
    assert env.counters.guard_ticks == 0 and env.counters.accel_clamps == 0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_guard_stops_every_joint_before_its_limit_under_full_acceleration(model, sign):
    """A command of +-1000 rad/s^2 on all joints at once for 3 s (MuJoCo, the law, the envelope): every joint stops
    inside its position limit (by the guard's margin) and below the FR3 dq_max, and the torques stay in the libfranka
    contract. Self-contact is off in the plant: folded this hard the arm hits itself, and contact forces, not the
    guard, would move the joints (self-collision is the solver's cost, eq. 34)."""
    cfg = load_config(overrides=["plant.damping=0.003"])
    plant = MujocoPlant(model, cfg.plant)
    plant.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    law = ControlLaw(model, cfg.law, cfg.brake, 0.001)
    env = SafetyEnvelope(model, cfg.safety, 0.001, dynamics=law.dynamics)
    plant.reset(np.array(READY_Q))
    lim = model.limits
    taus, tau_ds, qs, dqs = [], [], [], []
    for _ in range(3000):
        q, dq, _ = plant.read()
        tau, _ = env.torque(q, law.torque(q, dq, env.reference(q, dq, np.full(7, sign * 1000.0))))
        plant.apply(tau)
        qs.append(q), dqs.append(dq), taus.append(tau), tau_ds.append(env.last_tau_d.copy())
    qs, dqs = np.array(qs), np.array(dqs)
    margin = cfg.safety.guard_margin_rad
    assert np.all(qs >= lim.lower_rad + 0.9 * margin) and np.all(qs <= lim.upper_rad - 0.9 * margin)
    assert np.all(np.abs(dqs) <= lim.dq_max_rad_s)
    assert env.counters.guard_ticks > 0 and env.counters.accel_clamps == 3000
    check_torques_safe(model, {"tau": np.array(taus), "tau_d": np.array(tau_ds), "q": qs})
    assert np.all(np.abs(qs[-500:] - qs[-1]) < 1e-3)  # stopped there, holding against the command


# -- the loop: watchdog, exception brake, dropped commands -------------------------------------------------------


def test_watchdog_brakes_5_ticks_after_the_last_command_holds_and_resumes(model, endpoint):
    """Lockstep with a solver silent for ticks 300-899: the brake starts exactly watchdog_ms = 5 ticks after the
    last valid command, the arm comes to rest and holds within the torque limits, and motion resumes at the first
    command after the gap (counted: one brake event, one resume, 5 lockstep timeouts, then paced ticks)."""
    def policy(solver, state):
        if 300 <= state.seq < 900:
            return []
        return [solver.command(state, np.array([0.0, 4.0, 0.0, -4.0, 0.0, 4.0, 0.0]))]

    solver = ScriptedSolver(endpoint, policy)
    loop, link = make_loop(model, endpoint, ["robot.lockstep_timeout_s=0.5"])  # a 0.05 s wait flaked under load
    try:
        s = loop.run(1.2)
    finally:
        link.close()
        solver.close()
    r, tr = s["robot"], loop.trace
    braking = tr["braking"].astype(bool)
    first_brake = int(np.argmax(braking))
    assert first_brake == 299 + 5 and not braking[:first_brake].any()
    assert braking[first_brake:900].all() and not braking[900:].any()
    assert r["brake_events"] == 1 and r["resumes"] == 1 and r["brake_ticks"] == 900 - first_brake
    assert r["lockstep_timeouts"] == 5 and r["deadline_misses"] == 600
    assert np.abs(tr["dq"][300]).max() > 0.5  # it was moving when the solver went silent
    speed = np.abs(tr["dq"][first_brake:900]).max(axis=1)
    assert speed[-100:].max() < load_config().brake.rest_speed  # at rest, holding, before the solver returned
    assert np.ptp(tr["q"][800:900], axis=0).max() < 1e-3
    check_torques_safe(model, tr)
    assert s["joint_limit_violations"] == 0 and s["aborted"] is None


class FailingPlant(MujocoPlant):
    """The MuJoCo plant, whose ``apply`` raises once at tick ``fail_at`` (fault injection)."""

    fail_at = 200

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.calls = 0

    def apply(self, tau_nm: np.ndarray) -> None:
        self.calls += 1
        if self.calls == self.fail_at:
            raise RuntimeError("injected plant fault")
        super().apply(tau_nm)


def test_an_exception_in_the_loop_brakes_the_arm_to_rest_then_propagates(model, endpoint):
    """An exception mid-motion: the loop brakes to rest (within the torque limits) and then re-raises it; the
    summary records why and how it ended."""
    solver = ScriptedSolver(endpoint, lambda sv, st: [sv.command(st, np.array([0, 5.0, 0, -5.0, 0, 5.0, 0]))])
    loop, link = make_loop(model, endpoint, plant_cls=FailingPlant)
    try:
        with pytest.raises(RuntimeError, match="injected plant fault"):
            loop.run(1.0)
    finally:
        link.close()
        solver.close()
    s = loop.summary()
    assert s["aborted"].startswith("exception: RuntimeError")
    eb = s["robot"]["exit_brake"]
    assert eb["reason"] == "exception" and eb["at_rest"] and eb["ticks"] > 10
    assert eb["final_max_speed_rad_s"] < load_config().brake.rest_speed
    assert np.abs(loop.trace["dq"][198]).max() > 0.5  # moving before the fault
    check_torques_safe(model, loop.trace)


def test_duplicate_foreign_future_old_solver_and_garbage_commands_are_dropped_and_counted(model, endpoint):
    """Besides each right answer the solver sends: a duplicate, one for another run, one for a future seq, and
    garbage; at tick 100 a new solver process takes over, after which the old one's answers are dropped. Each
    kind is counted exactly, and the arm is never driven by them."""
    old_run, new_run = 7, 8

    def policy(solver, state):
        sr = old_run if state.seq < 100 else new_run
        good = solver.command(state, np.zeros(7), solver_run=sr)
        out = [good, good]  # the duplicate
        out.append(solver.command(state, np.full(7, 9.0), run=state.run ^ 1, solver_run=sr))  # another run
        out.append(solver.command(state, np.full(7, 9.0), seq=state.seq + 5, solver_run=sr))  # future
        out.append(b"\x93garbage")
        if state.seq >= 100:
            out.append(solver.command(state, np.full(7, 9.0), solver_run=old_run))  # the old solver, late
        return out

    solver = ScriptedSolver(endpoint, policy)
    loop, link = make_loop(model, endpoint)
    try:
        s = loop.run(0.3)
    finally:
        link.close()
        solver.close()
    r = s["robot"]
    n = 300  # states 0..299, each answered once properly
    assert r["on_time_commands"] == n - 1 and r["deadline_misses"] == 0 and r["brake_events"] == 0
    # the extras of the last state may still be queued when the run ends
    assert n - 1 <= r["duplicate_commands"] <= n and n - 1 <= r["foreign_run_commands"] <= n
    assert n - 1 <= r["future_commands"] <= n and n - 1 <= r["rejected"] <= n
    assert 199 <= r["old_solver_commands"] <= 200 and r["solver_restarts"] == 1
    assert np.all(loop.trace["ddq_ref"] == 0.0)  # none of the 9 rad/s^2 commands was ever used


@pytest.mark.parametrize("override, field", [
    ("robot.watchdog_ms=0.5", "robot.watchdog_ms"),  # below one tick
    ("safety.torque_rate_nm=0", "safety.torque_rate_nm"),
    ("safety.guard_decel=20.0", "safety.guard_decel"),  # above safety.ddq_max
    ("safety.dq_fraction=1.5", "safety.dq_fraction"),
    ("safety.guard_margin_rad=0", "safety.guard_margin_rad"),  # no room left inside the limits
    ("server.inject_delay_every=3", "server.inject_delay_ms"),
    ("server.inject_drop_every=-1", "server.inject_drop_every"),
    ('server.curve_authorized_keys="keys"', "server.curve_secret_key"),
    ("robot.brake_after_misses=20", "robot.brake_after_misses"),  # replaced by robot.watchdog_ms
])
def test_bad_safety_settings_name_their_field(override, field):
    """Each invalid safety, watchdog, CURVE or fault-injection setting fails with its field named."""
    from shared.errors import ConfigError

    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert err.value.field == field and "expected" in str(err.value)


def test_defaults_follow_the_issue_and_the_fr3_facts():
    """Watchdog 5 ms; 1 Nm per tick (1000 Nm/s) torque rate; ddq_max 10 rad/s^2 (FR3.md)."""
    cfg = load_config()
    assert cfg.robot.watchdog_ms == 5.0 and cfg.safety.torque_rate_nm == 1.0 and cfg.safety.ddq_max == 10.0


def test_fast_lockstep_never_has_a_send_refused(model, endpoint):
    """1000 lockstep ticks against an instant solver (sends far closer than 1 ms apart): no send is refused and no
    tick times out (ZeroMQ's throttled credit update once made the DEALER refuse sends below its high-water mark)."""
    solver = ScriptedSolver(endpoint, lambda sv, st: [sv.command(st, np.zeros(7))])
    loop, link = make_loop(model, endpoint, ["robot.lockstep_timeout_s=5.0"], trace=False)
    try:
        r = loop.run(1.0)["robot"]
    finally:
        link.close()
        solver.close()
    assert r["send_failed"] == 0 and r["lockstep_timeouts"] == 0 and r["on_time_commands"] == 999
    assert solver.states == 1000


@pytest.mark.parametrize("overrides", [[], ["safety.guard_margin_rad=0.2", "safety.guard_lag_s=0.01",
                                            "law.form=\"integrated_reference\""]])
def test_buffered_envelope_equals_the_plain_formulas_bit_for_bit(model, rng, overrides):
    """The envelope computed into preallocated buffers, bounds once per tick (robot_side.safety) gives exactly the
    torques, tau_d and intervention counts of the formulas written one expression each (tests/safety_reference.py),
    tick after tick, on random states (inside, at and past the limits), commands up to +-1e308, NaN and inf."""
    from tests.safety_reference import ReferenceEnvelope

    cfg = load_config(overrides=overrides)
    law_a = ControlLaw(model, cfg.law, cfg.brake, 0.001)
    law_b = ControlLaw(model, cfg.law, cfg.brake, 0.001)
    env = SafetyEnvelope(model, cfg.safety, 0.001, dynamics=law_a.dynamics)
    ref = ReferenceEnvelope(model, cfg.safety, 0.001, law_b.dynamics)
    lim = model.limits
    q0 = np.array(READY_Q)
    law_a.reset(q0, np.zeros(7)), law_b.reset(q0, np.zeros(7))
    for k in range(3000):
        span = lim.upper_rad - lim.lower_rad
        q = lim.lower_rad + rng.uniform(-0.05, 1.05, 7) * span
        if k % 7 == 0:  # exactly at a limit, or at a guard edge
            q[k % 7] = (lim.upper_rad if k % 2 else lim.lower_rad)[k % 7]
        dq = rng.normal(0.0, 1.0, 7) * lim.dq_max_rad_s
        ddq = rng.normal(0.0, 10.0 ** rng.integers(-2, 4), 7)
        kind = k % 11
        if kind == 1:
            ddq[rng.integers(7)] = np.nan
        elif kind == 2:
            ddq[rng.integers(7)] = np.inf * rng.choice([-1, 1])
        elif kind == 3:
            ddq[:] = 1e308 * rng.choice([-1, 1], 7)
        elif kind == 4:
            ddq[:] = 0.0
        a = env.law_torque(law_a, q, dq, ddq)
        b = ref.law_torque(law_b, q, dq, ddq)
        np.testing.assert_array_equal(a, b)
        tau_in = a if kind != 5 else np.full(7, np.nan)
        if 1000 <= k < 1100:  # a push held for 100 ticks: tau_d ramps at the rate limit into tau_max's clamp
            tau_in = np.full(7, 1e4)
        q_in = q if kind != 6 else np.full(7, np.nan)
        (ta, fa), (tb, fb) = env.torque(q_in, tau_in), ref.torque(q_in, tau_in)
        np.testing.assert_array_equal(ta, tb)
        assert fa == fb
        np.testing.assert_array_equal(env.last_tau_d, ref.tau_d)
        np.testing.assert_array_equal(env.reference(q, dq, ddq), ref.reference(q, dq, ddq))
    assert env.counters.as_dict() == ref.counts
    acted = {name for name, n in ref.counts.items() if n}
    # every stage acted somewhere (with eq. 40 as written and kv = 1/dt the law realises the guarded reference, so
    # the realised-velocity guard acts only where the held torque's overshoot makes the bounds cross, hi < lo, and
    # hi wins in both guards; the integrated reference gives it work of its own)
    assert acted == set(ref.counts)


@pytest.mark.parametrize("arm", process_arms())
def test_a_goal_below_the_base_plane_or_inside_the_first_link_is_flagged_a_reachable_one_never(arm):
    """unreachable_reason flags a goal farther than the reach bound, below z = 0, or inside the first link at
    every angle of joint 1; the flange positions of 300 random collision-free configurations above z = 0 are never
    flagged (no false alarm for a goal the arm can reach)."""
    from robot_side.safety import base_core, reach_bound, unreachable_reason
    from robot_side.tracking import FrameKinematics
    from shared.arms import arms
    from shared.self_collision import CollisionChecker

    m = arms[arm].model()
    reach, core = reach_bound(m), base_core(arm, m)
    assert core is not None and len(core)
    on_axis = [0.0, 0.0, float(core[np.argmax(core[:, 2]), 1])]  # at the height of its largest sphere
    assert "first link" in unreachable_reason(on_axis, reach, core)
    assert unreachable_reason(on_axis, reach, None) is None  # without the spheres (planar2) nothing is flagged
    assert "below the plane" in unreachable_reason([0.4, 0.0, -0.05], reach, core)
    assert "beyond the arm's reach" in unreachable_reason([3.0, 0.0, 0.5], reach, core)
    rng = np.random.default_rng(11)
    kin, checker = FrameKinematics(m), CollisionChecker(m)
    lo, hi = m.limits.lower_rad, m.limits.upper_rad
    tried = 0
    while tried < 300:
        q = rng.uniform(lo, hi)
        if checker.distance(q) <= 0.0:
            continue
        _, pos, _ = kin.pose_and_manipulability(q)
        if pos[2] < 0.0:
            continue
        tried += 1
        assert unreachable_reason(pos, reach, core) is None, (q, pos)
