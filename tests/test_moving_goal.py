"""A moving goal (a reference trajectory, Fig. 10): the state's goal velocity, along which each prediction step is
costed against the goal where it will be (cost.tracking.lookahead_s).

The kernels against their NumPy twin (solver_side.reference.goal_along_velocity, solve) on fresh random states,
goals and goal velocities, every method, both precisions; the wire field's validation; the reference trajectory's
velocity; and the closed loop, where the velocity removes the lag behind a moving reference."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pinocchio as pin
import pytest

from harness.closed_loop import null_space_speed, reference_velocity, run_closed_loop
from harness.reference_trajectory import CubicPoseReference
from robot_side.tracking import FrameKinematics
from shared.config import load_config
from shared.errors import ConfigError
from shared.geometry import rotation_from_quat_wxyz
from shared.goals import FIG11_POSITION, FIG11_QUATERNION, Goal, GoalSchedule
from shared.protocol import GOAL_VEL_MAX_ANGULAR, GOAL_VEL_MAX_LINEAR, Reject, StateMsg, decode, encode_state
from shared.arms.fr3 import READY_Q
from solver_side import reference as ref
from solver_side.planner import Planner
from tests.conftest import PRECISIONS, warp_devices, planner_guide
from tests.test_kernels import check_solve, random_problem

DEVICES = warp_devices()


def random_goal_velocity(rng) -> np.ndarray:
    """Linear up to ~1 m/s and angular up to ~3 rad/s, random directions."""
    return np.concatenate([rng.normal(0.0, 0.5, 3), rng.normal(0.0, 1.5, 3)])


# -- the NumPy twin itself ----------------------------------------------------------------------------------------


def test_goal_along_velocity_is_the_exponential_of_the_twist(rng):
    """p + v tau and Exp(w tau) R (pinocchio's exp3), with tau = min(t_k, lookahead_s); at rest or with
    lookahead 0 the goal itself at every step."""
    cfg = load_config(overrides=["cost.tracking.lookahead_s=0.05"])
    t = np.sort(rng.uniform(0.0, 0.3, 20))
    goal_pos, goal_rot, vel = rng.normal(size=3), rotation_from_quat_wxyz(rng.normal(size=4)), random_goal_velocity(rng)
    pos, rot = ref.goal_along_velocity(goal_pos, goal_rot, vel, t, cfg)
    for k, tk in enumerate(t):
        tau = min(tk, 0.05)
        np.testing.assert_allclose(pos[k], goal_pos + tau * vel[:3], atol=1e-15)
        np.testing.assert_allclose(rot[k], pin.exp3(tau * vel[3:]) @ goal_rot, atol=1e-14)
    for cfg_, vel_ in ((cfg, None), (load_config(overrides=["cost.tracking.lookahead_s=0.0"]), vel)):
        pos, rot = ref.goal_along_velocity(goal_pos, goal_rot, vel_, t, cfg_)
        np.testing.assert_array_equal(pos, np.broadcast_to(goal_pos, pos.shape))
        np.testing.assert_allclose(rot, np.broadcast_to(goal_rot, rot.shape), atol=1e-15)


# -- the kernels against it -----------------------------------------------------------------------------------------

MOVING_CONFIGS = [
    [],  # the defaults (lookahead 0.25 s)
    ["cost.tracking.lookahead_s=0.03", "mppi.discount=0.85"],
    ["cost.tracking.lookahead_s=10.0", 'horizon.mode="fixed"', "horizon.fixed_dt2_s=0.05"],
    ['cost.tracking.form="eq43"', "cost.tracking.lookahead_s=0.1"],
    ['mppi.method="conventional"', "mppi.samples=40", "mppi.steps=20", "mppi.coarse_steps=5"],
    ['mppi.method="spline"', "cost.tracking.lookahead_s=1.0"],
    ["mppi.goal_ik.moving_goal_guide=true"],  # the goal-time target's guide and informed rows on a moving goal too
    # eq. 29 acting on every state (b3 above any e_cur): about the goal's velocity (the default), and about 0
    ["cost.damping.b3=100.0", "cost.damping.rho_v=3.0"],
    # dtheta_goal from horizon_kernel (fused: the sampling kernel)
    ["cost.damping.b3=100.0", 'mppi.kernels.fusion="off"'],
    ["cost.damping.b3=100.0", 'mppi.kernels.fusion="full"', "cost.damping.mu=0.001"],
    ["cost.damping.b3=100.0", "cost.damping.about_goal=false", "mppi.discount=0.9"],
    ["cost.damping.b3=100.0", "cost.damping.mu=0.5", 'mppi.method="conventional"', "mppi.samples=40",
     "mppi.steps=20", "mppi.coarse_steps=5"],
]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("overrides", MOVING_CONFIGS)
def test_moving_goal_solve_matches_reference(device, precision, overrides, chain, rng):
    """Costs, per-term totals, weights and u* (test_kernels.check_solve) with a random goal velocity, each
    solve's warm start and samples fresh. Eq. 29 acting about the goal runs in float64 only: dtheta_goal's 6 x 6
    solve (J J^T + mu^2 I, condition up to 1 / mu^2 = 1e4 near a singular q) carries float32's rounding to ~1e-3
    relative, beyond the float32 bound of the rest of the cost (dev: 6.2 x it on one seed, 35615312); its float32
    accuracy is held to a conditioning bound in the Pinocchio test below."""
    if precision == "float32" and "cost.damping.b3=100.0" in overrides and \
            "cost.damping.about_goal=false" not in overrides:
        pytest.skip("float32's dtheta_goal: see the docstring")
    cfg = load_config(overrides=[*overrides, f'mppi.kernels.precision="{precision}"'])
    planner = Planner(cfg, chain, device)
    for _ in range(4):
        q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng, inside_limits=rng.random() < 0.7)
        vel = random_goal_velocity(rng)
        u = rng.normal(0.0, 1.0, planner.control_len)
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot, vel)
        du = planner.last_samples()
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net, goal_vel=vel,
                           guide=planner_guide(planner))
        check_solve(planner, cfg, result, expect, u, du)


@pytest.mark.parametrize("device", DEVICES)
def test_goal_velocity_changes_the_tracking_cost_only_with_lookahead(device, chain, rng):
    """The same state and samples: a goal velocity changes the tracking totals (and only them) with
    lookahead_s > 0, and nothing with lookahead_s = 0 (the switch) or a zero velocity."""
    q, dq, goal_pos, goal_rot, u = random_problem(chain, rng)
    vel = random_goal_velocity(rng)
    totals = {}
    for lookahead in (0.25, 0.0):
        # moving_goal_guide: the guide and the informed rows as for a goal at rest, so only the lookahead differs
        cfg = load_config(overrides=[f"cost.tracking.lookahead_s={lookahead}", 'mppi.kernels.precision="float64"',
                                     "mppi.goal_ik.moving_goal_guide=true", "cost.damping.about_goal=false"])
        planner = Planner(cfg, chain, device)
        for name, v in (("rest", None), ("zero", np.zeros(6)), ("moving", vel)):
            planner.reset()
            planner.set_warm_start(u)
            planner.solve(q, dq, goal_pos, goal_rot, v)
            totals[lookahead, name] = planner.last_costs()[2]
    tracking = ref.TERM_NAMES.index("tracking")
    others = [i for i in range(len(ref.TERM_NAMES)) if i != tracking]
    np.testing.assert_array_equal(totals[0.25, "zero"], totals[0.25, "rest"])
    np.testing.assert_array_equal(totals[0.0, "moving"], totals[0.0, "rest"])
    np.testing.assert_array_equal(totals[0.25, "moving"][:, others], totals[0.25, "rest"][:, others])
    assert np.abs(totals[0.25, "moving"][:, tracking] - totals[0.25, "rest"][:, tracking]).min() > 0.0


@pytest.mark.parametrize("device", DEVICES)
def test_a_moving_goal_gets_no_goal_time_target_guide_or_informed_rows(device, chain, rng):
    """mppi.goal_ik.moving_goal_guide = false (default): for a moving goal no q* is solved, the guide slot is 0 and rows
    1.. of du are the sampler's random rows (bit-equal to a planner without informed samples, same seed); at rest
    again q* is solved. With it true, the same moving goal gets q*, a guide and informed rows."""
    q, dq, goal_pos, goal_rot, u = random_problem(chain, rng)
    vel = random_goal_velocity(rng)
    guide = ref.TERM_NAMES.index("guide")
    plans = {name: Planner(load_config(overrides=[*extra, 'mppi.kernels.precision="float64"']), chain, device)
             for name, extra in (("default", []), ("random", ['mppi.informed.mode="off"', 'mppi.goal_ik.mode="off"']),
                                 ("guided", ["mppi.goal_ik.moving_goal_guide=true"]))}
    for p in plans.values():
        p.set_warm_start(u)
        p.solve(q, dq, goal_pos, goal_rot, vel)
    default, guided = plans["default"], plans["guided"]
    assert default.goal_ik_solves == 0 and (default.last_costs()[2][:, guide] == 0.0).all()
    np.testing.assert_array_equal(default.last_samples(), plans["random"].last_samples())
    assert guided.goal_ik_solves == 1 and (guided.last_costs()[2][:, guide] > 0.0).all()
    assert np.abs(guided.last_samples()[1:5] - default.last_samples()[1:5]).max() > 0.0
    default.solve(q, dq, goal_pos, goal_rot, np.zeros(6))  # the goal at rest again
    assert default.goal_ik_solves == 1


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_damping_reference_is_the_damped_pseudo_inverse_of_the_goal_velocity(device, precision, model, chain, rng):
    """cost.damping.about_goal: each solve writes dtheta_goal = J^T (J J^T + mu^2 I)^-1 goal_vel at the measured q,
    J the flange Jacobian from Pinocchio (an independent model of the same arm), for a moving goal; 0 for a goal at
    rest; and nothing with about_goal off or the term disabled. With the term acting (b3 above any e_cur), the
    damping totals then depend on the goal's velocity only with about_goal on (informed rows off: at rest they
    would differ from a moving goal's random rows)."""
    fk = FrameKinematics(model)
    damping = ref.TERM_NAMES.index("damping")
    for mu in (0.05, 0.3):
        planners = {name: Planner(load_config(overrides=[*extra, f"cost.damping.mu={mu}", "cost.damping.b3=100.0",
                                                         f'mppi.kernels.precision="{precision}"', "mppi.samples=32",
                                                         'mppi.informed.mode="off"', 'mppi.goal_ik.mode="off"']),
                                  chain, device)
                    for name, extra in (("about", []), ("off", ["cost.damping.about_goal=false"]),
                                        ("disabled", ["cost.damping.enabled=false"]))}
        for _ in range(3):
            q, dq, goal_pos, goal_rot, u = random_problem(chain, rng)
            vel = random_goal_velocity(rng)
            jac = fk.jacobian(q)
            jjt = jac @ jac.T + mu ** 2 * np.eye(6)
            want = jac.T @ np.linalg.solve(jjt, vel)
            # float32: its rounding through FK, J and the 6 x 6 solve, scaled by the solve's condition number
            tol = dict(rtol=1e-10, atol=1e-12) if precision == "float64" else dict(
                rtol=0.0, atol=100 * 6e-8 * np.linalg.cond(jjt) * np.abs(want).max())
            totals = {}
            for name, planner in planners.items():
                for label, v in (("moving", vel), ("rest", None)):
                    planner.reset()
                    planner.set_warm_start(u)
                    planner.solve(q, dq, goal_pos, goal_rot, v)
                    got = planner.buffers.cost_params.damping_ref.numpy()
                    totals[name, label] = planner.last_costs()[2][:, damping]
                    expect = want if (name, label) == ("about", "moving") else np.zeros(chain.dof)
                    np.testing.assert_allclose(got[:chain.dof], expect, **tol)
                    assert not got[chain.dof:].any()
            assert np.abs(jac @ want - vel).max() < np.abs(vel).max()  # a velocity of the flange toward vel
            assert np.abs(totals["about", "moving"] - totals["about", "rest"]).min() > 0.0
            np.testing.assert_array_equal(totals["off", "moving"], totals["off", "rest"])
            assert not totals["disabled", "moving"].any()


def test_damping_about_the_goal_is_validated():
    """cost.damping.about_goal is a bool and mu > 0, each named in the error."""
    for bad, field in (('"yes"', "about_goal"), ("0.0", "mu"), ("-1.0", "mu"), ("nan", "mu")):
        with pytest.raises(ConfigError, match=f"cost.damping.{field}"):
            load_config(overrides=[f"cost.damping.{field}={bad}"])


def test_lookahead_is_validated():
    """cost.tracking.lookahead_s in [0, 10] s, named in the error."""
    for bad in (-0.1, 11.0, math.nan):
        with pytest.raises(ConfigError, match="cost.tracking.lookahead_s"):
            load_config(overrides=[f"cost.tracking.lookahead_s={bad}"])


# -- the wire ---------------------------------------------------------------------------------------------------------


def _state(vel=None) -> StateMsg:
    kw = {} if vel is None else {"goal_vel": vel}
    return StateMsg(seq=1, t_send_ns=2, q=np.zeros(7), dq=np.zeros(7), goal_pos=np.zeros(3),
                    goal_quat=np.array([1.0, 0.0, 0.0, 0.0]), goal_id=0, **kw)


def test_goal_velocity_round_trips_and_defaults_to_rest(rng):
    vel = random_goal_velocity(rng) * 0.5
    got = decode(encode_state(_state(vel)), "state").message
    np.testing.assert_array_equal(got.goal_vel, vel)
    assert not got.goal_vel.flags.writeable
    np.testing.assert_array_equal(decode(encode_state(_state()), "state").message.goal_vel, np.zeros(6))


@pytest.mark.parametrize("value, reason", [
    ("delete", Reject.MISSING_FIELD),
    ([0.0] * 5, Reject.BAD_SHAPE),
    ([0.0] * 7, Reject.BAD_SHAPE),
    ([0.0] * 5 + [math.nan], Reject.NON_FINITE),
    ([0.0] * 5 + ["x"], Reject.BAD_FIELD),
    ([GOAL_VEL_MAX_LINEAR * 0.6, GOAL_VEL_MAX_LINEAR * 0.9, 0.0, 0.0, 0.0, 0.0], Reject.BAD_FIELD),
    ([0.0, 0.0, 0.0, 0.0, 0.0, -GOAL_VEL_MAX_ANGULAR * 1.01], Reject.BAD_FIELD),
])
def test_bad_goal_velocity_is_rejected_with_its_reason(value, reason):
    m = msgpack.unpackb(encode_state(_state()))
    if value == "delete":
        del m["goal_vel"]
    else:
        m["goal_vel"] = np.asarray(value, dtype="<f8").tobytes() if "x" not in value else value  # version 6: bin
    got = decode(msgpack.packb(m), "state")
    assert got.message is None and got.reason is reason and "goal_vel" in got.detail


def test_schedule_carries_a_moved_goals_velocity():
    """GoalSchedule.move keeps the velocity given (the state's goal_vel), zeros without one; bad ones (not 6
    finite numbers, or beyond the wire's limits) name the field and move nothing."""
    s = GoalSchedule([Goal(0.0, (0.5, 0.0, 0.5), (1.0, 0.0, 0.0, 0.0))])
    np.testing.assert_array_equal(s.velocities[0], np.zeros(6))
    s.move(0, Goal(0.0, (0.6, 0.0, 0.5), (1.0, 0.0, 0.0, 0.0)), [0.1, 0, 0, 0, 0, 0.2])
    np.testing.assert_array_equal(s.velocities[0], [0.1, 0, 0, 0, 0, 0.2])
    for bad in ([0.1, math.inf, 0, 0, 0, 0], [0.1, 0, 0, 0, 0], [GOAL_VEL_MAX_LINEAR * 0.8] * 2 + [0, 0, 0, 0],
                [0, 0, 0, 0, 0, GOAL_VEL_MAX_ANGULAR * 1.001], [3250.0, 0, 0, 0, 0, 0]):  # the last: a jump, /0.2 ms
        with pytest.raises(ConfigError, match="goal.velocity"):
            s.move(0, Goal(0.0, (0.7, 0.0, 0.5), (1.0, 0.0, 0.0, 0.0)), bad)
        np.testing.assert_array_equal(s.velocities[0], [0.1, 0, 0, 0, 0, 0.2])
        np.testing.assert_array_equal(s.positions[0], (0.6, 0.0, 0.5))  # nothing moved
    s.move(0, Goal(0.0, (0.6, 0.0, 0.5), (1.0, 0.0, 0.0, 0.0)), [GOAL_VEL_MAX_LINEAR, 0, 0, 0, 0, 0])  # at the cap
    s.move(0, Goal(0.0, (0.6, 0.0, 0.5), (1.0, 0.0, 0.0, 0.0)))
    np.testing.assert_array_equal(s.velocities[0], np.zeros(6))


# -- the reference trajectory and the closed loop --------------------------------------------------------------------


def _cubic(model, duration_s):
    rot0, pos0 = FrameKinematics(model).pose(np.asarray(READY_Q))
    return CubicPoseReference(pos0, rot0, np.asarray(FIG11_POSITION), rotation_from_quat_wxyz(FIG11_QUATERNION),
                              duration_s)


def test_cubic_reference_velocity_is_its_derivative(model, rng):
    """The analytic velocity against central differences of the pose (base-frame angular velocity)."""
    cubic = _cubic(model, 2.0)
    numeric = lambda t: cubic(t)  # no velocity attribute: reference_velocity differentiates  # noqa: E731
    for t in [0.0, 2.0, 3.0, *rng.uniform(0.01, 1.99, 5)]:
        np.testing.assert_allclose(cubic.velocity(t), reference_velocity(numeric, t, 1e-6), atol=2e-6)
    assert np.linalg.norm(cubic.velocity(1.0)[:3]) > 0.1 and np.linalg.norm(cubic.velocity(1.0)[3:]) > 0.3


def test_goal_velocity_removes_the_lag_behind_a_moving_reference(model):
    """A 1 s reference (its first 0.6 s) at small sizes: sent without its velocity (each tick's goal a static
    point) the arm trails it along its direction of travel; with it, the mean along-track error is at least 3
    times smaller."""
    cfg = load_config(overrides=["mppi.samples=32", "mppi.steps=24", "mppi.coarse_steps=4",
                                 "cost.damping.enabled=false"])
    cubic = _cubic(model, 1.0)
    along = {}
    for send in (False, True):
        tr = run_closed_loop(cfg, model, cubic, 0.6, send_velocity=send)
        fk = FrameKinematics(model)
        d = []
        for t, q in zip(tr.t_s, tr.q, strict=True):
            v = cubic.velocity(t)[:3]
            if np.linalg.norm(v) > 0.2:  # from about 0.2 s on
                _, p = fk.pose(q)
                d.append(np.dot(p - cubic(t)[0], v / np.linalg.norm(v)))
        along[send] = float(np.mean(d))
    assert along[False] < 0.0  # behind
    assert abs(along[True]) * 3.0 < abs(along[False]), along


def test_damping_about_the_goal_stops_the_self_motion_without_eq29s_lag(model):
    """A 2 s reference at small sizes, closed loop: without eq. 29 the 7-DoF arm's null-space joint speed drifts up
    (motion that moves no part of the pose); eq. 29 about the goal's velocity (the default) keeps it at least 3
    times lower, and trails the reference less than both eq. 29 as written (about 0), which resists the motion the
    reference needs, and no damping. Lockstep, so the numbers are the same on every run (dev: 0.0189 against 0.1289
    rad/s; mean error 0.1724 mm about the goal, 0.2869 mm off, 1.913 mm about 0)."""
    cubic = _cubic(model, 2.0)
    speed, error = {}, {}
    for name, extra in (("about", []), ("off", ["cost.damping.enabled=false"]),
                        ("zero", ["cost.damping.about_goal=false"])):
        cfg = load_config(overrides=["mppi.samples=32", "mppi.steps=24", "mppi.coarse_steps=4", *extra])
        tr = run_closed_loop(cfg, model, cubic, 2.0, send_velocity=True)
        speed[name] = null_space_speed(model, tr, tr.t_s <= 2.0)
        error[name] = float(np.mean(tr.pos_err))
    assert speed["about"] * 3.0 < speed["off"], speed
    assert error["about"] < error["off"] < error["zero"], error

