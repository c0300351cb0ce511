"""The self-distance cost (solver_side/kernels/self_distance.py; not in the paper): the kernel against its NumPy
twin (solver_side.reference.self_distance_cost) on random states, both precisions; its pairs are the robot's
self-distance brake's; its config refused where invalid; and in a lockstep closed loop it keeps an honest solver
off the robot's self-distance brake, which fires with the term off."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import solver_side  # noqa: F401  (quiet warp)
from robot_side.self_guard import SelfClearance
from shared.arms import build_arm
from shared.config import PAPER_SETTINGS, load_config
from shared.errors import ConfigError
from solver_side import reference as ref
from solver_side.kernels import kernel_set

ON = "cost.self_distance.enabled=true"  # off by default (shared/config/cost.py says why)


def _setup(arm: str, precision: str, overrides=()):
    cfg = load_config(overrides=[f'model.robot="{arm}"', ON, *overrides])
    model = build_arm(cfg.model)
    chain = model.kinematic_chain()
    ks = kernel_set(precision)
    sd = ref.self_distance_spheres(cfg)
    params = ks.self_distance.make_self_distance_params(cfg, ks.self_distance.SelfPairs(*sd, chain), "cpu")
    return cfg, model, chain, ks, sd, params


def _states(model, rng, n: int, spread: float = 1.0):
    lo, hi = model.limits.lower_rad, model.limits.upper_rad
    theta = rng.uniform(lo, hi, size=(n, len(lo)))
    dtheta = rng.normal(0.0, spread, size=theta.shape)
    return theta, dtheta


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("arm", ["ur5", "fr3"])
def test_kernel_matches_reference(arm, precision):
    """self_distance_kernel equals the NumPy twin on random states (many of them inside the margin), both sets."""
    cfg, model, chain, ks, sd, params = _setup(arm, precision)
    rng = np.random.default_rng(7)
    theta, dtheta = _states(model, rng, 400)
    with wp.ScopedDevice("cpu"):
        got = ks.self_distance.self_distance_costs(ks.kinematics.make_chain(chain, "cpu"), params, theta, dtheta,
                                                   "cpu")
    expect = ref.self_distance_cost(chain, sd, theta, dtheta, cfg)
    assert np.count_nonzero(expect) > 20  # the check sees the term at work, not only zeros
    assert np.count_nonzero(expect == 0.0) > 20  # and states clear of it
    tol = 1e-9 if precision == "float64" else 2e-3
    np.testing.assert_allclose(got, expect, rtol=tol, atol=tol * cfg.cost.self_distance.weight)


def test_pairs_and_rest_are_the_robots():
    """The twin's clearance is the robot guard's: at a state where the guard's predicted rest clearance d is inside
    the term's margin m, the cost of its nearest pair alone is weight ((m - d) / e)^2 (the twin over that pair)."""
    cfg, model, chain, ks, sd, params = _setup("ur5", "float64")
    s = cfg.safety
    guard = SelfClearance("ur5", model, s.self_margin_m, s.guard_decel, s.guard_lag_s, cfg.brake.kd, s.ddq_max)
    np.testing.assert_array_equal(guard.pairs, sd.pairs)
    rng = np.random.default_rng(3)
    theta, dtheta = _states(model, rng, 2000, spread=0.5)
    m = s.self_margin_m + cfg.cost.self_distance.extra_margin_m
    seen = 0
    for q, dq in zip(theta, dtheta, strict=True):
        d = guard.at_rest(q, dq)
        if not -0.02 < d < m:
            continue
        one = ref.SelfSpheres(sd.frame, sd.centre, sd.radius, sd.pairs[guard.nearest:guard.nearest + 1])
        cost = ref.self_distance_cost(chain, one, q[None], dq[None], cfg)[0]
        assert cost == pytest.approx(cfg.cost.self_distance.weight * ((m - d) / (m - s.self_margin_m)) ** 2,
                                     rel=1e-9)
        seen += 1
    assert seen >= 3


def test_config_refused_and_paper_settings():
    """cost.self_distance's fields are checked (one line naming the field); PAPER_SETTINGS switch the term off, and
    the planner then has no self-distance spheres."""
    for bad in ("cost.self_distance.extra_margin_m=0.0", "cost.self_distance.weight=-1.0",
                'cost.self_distance.enabled="yes"'):
        with pytest.raises(ConfigError, match="cost.self_distance"):
            load_config(overrides=[bad])
    assert not load_config(overrides=PAPER_SETTINGS).cost.self_distance.enabled
    assert not load_config().cost.self_distance.enabled and load_config(overrides=[ON]).cost.self_distance.enabled
    assert ref.self_distance_spheres(load_config(overrides=PAPER_SETTINGS)) is None
    assert ref.self_distance_spheres(load_config(overrides=['model.robot="planar2"', ON])) is None


def _fold_run(enabled: bool, hold_s: float):
    """A random UR5 goal (harness.random_goals, seed 2, goal 31: 16.9 mm clear of itself by the robot's spheres)
    from its own q with the wrist (joint 5) turned 0.8 rad away, so that the straight way there folds the wrist
    toward the forearm: lockstep, MuJoCo, the CPU solver with its defaults but for cost.self_distance.enabled."""
    import json

    from harness.random_goals import drive, make_goals, score

    base = load_config(overrides=['model.robot="ur5"', ON])
    model = build_arm(base.model)
    goal = make_goals(model, 32, seed=2)[31]
    start = goal.q.copy()
    start[4] += 0.8
    cfg = load_config(overrides=['model.robot="ur5"', f"robot.start_q={json.dumps(start.tolist())}",
                                 f"cost.self_distance.enabled={str(enabled).lower()}"])
    trace = drive("robot_loop", cfg, model, [goal], hold_s, start, progress=False)
    return trace.summary["robot"], score(trace, model, [goal], hold_s, cfg.robot.period_s)[0]


def test_an_honest_solve_keeps_off_the_self_brake():
    """Folding the UR5's wrist toward its forearm on the way to a goal 16.9 mm clear of itself: with the term on
    the arm settles at the goal and the robot's self-distance brake never fires (its smallest predicted clearance
    above the robot's margin). About 1.6 s of lockstep."""
    robot, result = _fold_run(True, 1.6)
    assert robot["self_brakes"] == 0 and robot["self_brake_ticks"] == 0
    assert robot["min_self_clearance_m"] > load_config().safety.self_margin_m
    assert result.reached and result.limit_ticks == 0 and result.contact_ticks == 0


def test_without_the_term_the_same_solve_meets_the_brake():
    """The same run with cost.self_distance off: the solver drives the wrist in fast enough that the robot's
    predicted rest falls inside its margin and it brakes (forearm against ee_link). About 1 s of lockstep."""
    robot, _ = _fold_run(False, 1.0)
    assert robot["self_brakes"] >= 1 and robot["min_self_clearance_m"] < load_config().safety.self_margin_m


def test_the_term_brakes_a_fold_into_itself():
    """One UR5 solve, the elbow folding at 1 rad/s toward a goal only the folded, self-colliding pose reaches
    (tests/test_self_collision_ur5.py's), eq. 34 off: with the term on most samples pay it and u* brakes the elbow;
    with it off none does and the elbow folds on."""
    import math

    from tests.test_self_collision_ur5 import FOLDED_Q, ur5_planner

    cfg = load_config(overrides=['model.robot="ur5"', ON])
    goal_rot, goal_pos = ref.forward_kinematics(build_arm(cfg.model).kinematic_chain(), FOLDED_Q)
    q = np.array([0.0, -math.pi / 2, math.pi - 1.5, 0.0, 0.0, 0.0])
    dq = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    term = ref.TERM_NAMES.index("self_distance")
    elbow, hit = {}, {}
    for on in (True, False):
        planner = ur5_planner('mppi.goal_ik.mode="off"', "cost.self_collision.enabled=false",
                              f"cost.self_distance.enabled={str(on).lower()}")
        elbow[on] = planner.solve(q, dq, goal_pos, goal_rot).ddq[2]
        hit[on] = float(np.mean(planner.last_costs()[2][:, term] > 0.0))
    assert hit[True] > 0.5 and hit[False] == 0.0
    assert elbow[True] < 0.0 < elbow[False]
