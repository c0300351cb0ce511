"""The informed samples (mppi.informed.mode, solver_side/kernels/informed.py) against their NumPy twin
(reference.informed_accelerations), in both precisions, and what they mean: a landing on a nearby goal moves the
flange onto it; with the option off the rows are random."""

from __future__ import annotations

import numpy as np
import pytest

from shared.config import load_config
from shared.errors import ConfigError
from shared.geometry import rotation_from_quat_wxyz
from solver_side import reference as ref
from solver_side.planner import Planner
from tests.conftest import PRECISIONS, planner_guide
from tests.test_kernels import check_solve, random_problem

# informed samples landing on the per-solve IK target: the goal-time target q* (on by default) off; the stop bound
# off, which projects the rows after this kernel wrote them (tests/test_stop_bound.py checks that projection)
ON = ['mppi.informed.mode="on"', "mppi.informed.fractions=[0.5,1.0,2.0]", 'mppi.goal_ik.mode="off"',
      "mppi.stop_bound=false"]
F32_IK_ATOL = 1e-2  # float32: the IK target after 8 iterated damped solves (goals may be unreachable) [rad]


def informed_rows(planner: Planner, cfg, u: np.ndarray) -> np.ndarray:
    """The accelerations the informed rollouts held in the last solve (du + u, u that solve's warm start)."""
    n = 1 + len(cfg.mppi.informed.fractions)
    return planner.last_samples()[1:1 + n] + u[None, :]


@pytest.mark.parametrize("guide", [0.0, 3.0])
@pytest.mark.parametrize("precision", PRECISIONS)
def test_informed_rows_match_reference(precision, guide, chain, rng):
    cfg = load_config(overrides=[*ON, f'mppi.kernels.precision="{precision}"', "mppi.ddq_max=1000.0",
                                 "safety.ddq_max=1000.0", f"mppi.informed.guide_w={guide}"])
    planner = Planner(cfg, chain, "cpu")
    for _ in range(6):
        q, dq, goal_pos, goal_rot, u = random_problem(chain, rng)
        if precision == "float32":  # a reachable goal 0.3 rad of joint travel away: the damped IK iterated in
            # float32 toward an unreachable pose drifts from float64 by a few 1e-2 rad
            goal_rot, goal_pos = ref.forward_kinematics(chain, q + rng.normal(0.0, 0.3, chain.dof))
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        du = planner.last_samples()
        a = du[1:5] + u[None, :]
        expect = ref.informed_accelerations(chain, cfg, q, dq, goal_pos, goal_rot, result.horizon_s)
        if precision == "float64":
            # the IK's 8 iterated damped solves toward a possibly unreachable pose amplify rounding to ~1e-9
            np.testing.assert_allclose(a, expect, rtol=1e-7, atol=1e-8)
            check_solve(planner, cfg, result, ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net,
                                                                guide=planner_guide(planner)),
                        u, du)  # the informed rows are costed and averaged like any sample
        else:  # compared as the displacement each acceleration makes by its time (braking: t_K; landing: f t_K)
            t = result.horizon_s * np.array([1.0, *cfg.mppi.informed.fractions])[:, None]
            np.testing.assert_allclose(0.5 * t * t * a, 0.5 * t * t * expect, atol=F32_IK_ATOL)
        np.testing.assert_allclose(planner.buffers.guide.numpy(),
                                   ref.informed_target(chain, cfg, q, goal_pos, goal_rot),
                                   atol=1e-8 if precision == "float64" else F32_IK_ATOL)


def test_clamped_to_ddq_max(chain, rng):
    cfg = load_config(overrides=[*ON, "mppi.ddq_max=3.0"])
    planner = Planner(cfg, chain, "cpu")
    q, dq, goal_pos, goal_rot, u = random_problem(chain, rng)
    planner.set_warm_start(u)
    r = planner.solve(q, dq * 5.0, goal_pos, goal_rot)
    a = informed_rows(planner, cfg, u)
    assert np.abs(a).max() <= 3.0 + 1e-12
    np.testing.assert_allclose(a, ref.informed_accelerations(chain, cfg, q, dq * 5.0, goal_pos, goal_rot,
                                                             r.horizon_s), atol=1e-8)


def test_landing_reaches_a_nearby_goal_and_braking_stops(chain, rng):
    """From rest, the landing at t = t_K moves the flange onto a goal 2 cm / 0.05 rad away (linearised: the error
    shrinks by more than 20x); braking brings dq to zero at t_K. Off, the rows are random and do neither."""
    q = 0.5 * (chain.lower_rad + chain.upper_rad) + rng.normal(0.0, 0.2, chain.dof)
    dq = rng.normal(0.0, 0.5, chain.dof)
    rot0, pos0 = ref.forward_kinematics(chain, q)
    goal_pos = pos0 + np.array([0.02, -0.01, 0.01])
    goal_rot = rotation_from_quat_wxyz(np.array([1.0, 0.02, -0.015, 0.01])) @ rot0
    for mode, expect_good in (("on", True), ("off", False)):
        cfg = load_config(overrides=[f'mppi.informed.mode="{mode}"', "mppi.informed.fractions=[1.0]",
                                     "mppi.informed.damping=0.001", 'mppi.goal_ik.mode="off"',  # the per-solve IK
                                     # unclamped on the short horizon near the goal (no stop bound either: its
                                     # speed cap falls by ddq_max x stop_bound_lag_s / 2)
                                     "mppi.ddq_max=1000.0", "safety.ddq_max=1000.0", "mppi.stop_bound=false"])
        planner = Planner(cfg, chain, "cpu")
        r = planner.solve(q, np.zeros(chain.dof), goal_pos, goal_rot)
        land = planner.last_samples()[2]  # a fresh planner: u = 0
        t = r.horizon_s
        rot, pos = ref.forward_kinematics(chain, q + 0.5 * t * t * land)
        before = np.linalg.norm(pos0 - goal_pos) + np.linalg.norm(ref.rotation_vector(goal_rot @ rot0.T))
        after = np.linalg.norm(pos - goal_pos) + np.linalg.norm(ref.rotation_vector(goal_rot @ rot.T))
        assert (after < before / 20.0) == expect_good, (mode, before, after)
        planner.reset()
        r = planner.solve(q, dq, goal_pos, goal_rot)
        brake = planner.last_samples()[1]  # reset: u = 0
        assert (np.abs(dq + r.horizon_s * brake).max() < 1e-9) == expect_good


def test_rotation_vector_matches_angle_axis(rng):
    for _ in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0.0, 3.0)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        r = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
        np.testing.assert_allclose(ref.rotation_vector(r), angle * axis, atol=1e-12)


def test_bad_settings_are_rejected():
    with pytest.raises(ConfigError, match="mppi.informed.mode"):
        load_config(overrides=['mppi.informed.mode="yes"'])
    with pytest.raises(ConfigError, match="mppi.informed.mode"):
        load_config(overrides=['mppi.informed.mode="on"', 'mppi.method="conventional"'])
    with pytest.raises(ConfigError, match="mppi.samples"):
        load_config(overrides=['mppi.informed.mode="on"', "mppi.samples=5"])
    with pytest.raises(ConfigError, match="mppi.informed.fractions"):
        load_config(overrides=["mppi.informed.fractions=[0.0]"])


def test_guide_term_adds_the_joint_space_pull(chain, rng):
    """With mppi.informed.guide_w the guide term's totals are w * sum_k gamma^k |theta_k - q_IK|^2, in their own slot
    ("guide" in term_breakdown); the other terms do not change; at 0 the slot stays 0."""
    q, dq, goal_pos, goal_rot, u = random_problem(chain, rng)
    totals = {}
    guide = ref.TERM_NAMES.index("guide")
    for w in (0.0, 2.0):
        cfg = load_config(overrides=[*ON, f"mppi.informed.guide_w={w}", "mppi.informed.guide_fade=0.0"])
        planner = Planner(cfg, chain, "cpu")
        planner.set_warm_start(u)
        r = planner.solve(q, dq, goal_pos, goal_rot)
        totals[w] = planner.last_costs()[2]
        du = planner.last_samples()
        breakdown = planner.term_breakdown()
        assert breakdown["best"]["guide"] == pytest.approx(totals[w][breakdown["best_sample"], guide])
    t = ref.step_times(r.dt2_s, cfg)
    theta, _ = ref.rollout(q, dq, u[None, :] + du, t)
    pull = ((theta - ref.informed_target(chain, cfg, q, goal_pos, goal_rot)) ** 2).sum(axis=-1)
    discount = cfg.mppi.discount ** np.arange(1, cfg.mppi.steps + 1)
    np.testing.assert_allclose(totals[2.0][:, guide], 2.0 * pull @ discount, rtol=1e-9)
    np.testing.assert_array_equal(totals[0.0][:, guide], 0.0)
    others = [i for i in range(len(ref.TERM_NAMES)) if i != guide]
    np.testing.assert_allclose(totals[2.0][:, others], totals[0.0][:, others], rtol=1e-12)
    assert (pull @ discount > 0).all()
