"""Every Warp kernel against its NumPy twin (solver_side.reference) on fresh random inputs, on every device."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from shared.config import load_config
from shared.geometry import rotation_from_quat_wxyz
from solver_side import reference as ref
from solver_side.planner import Planner
from tests.conftest import COST_RTOL, TERM_ATOL, U_ATOL, WEIGHT_ATOL, warp_devices

DEVICES = warp_devices()


def random_problem(chain, rng, inside_limits=True):
    """A random measured state, goal and warm start (the goal a random pose, reachable or not)."""
    lo, hi = chain.lower_rad, chain.upper_rad
    q = rng.uniform(lo, hi) if inside_limits else rng.uniform(lo - 0.3, hi + 0.3)
    dq = rng.normal(0.0, 0.8, chain.dof)
    goal_pos = rng.uniform([-0.7, -0.7, 0.0], [0.7, 0.7, 1.0])
    goal_rot = rotation_from_quat_wxyz(rng.normal(size=4))
    u = rng.normal(0.0, 1.0, chain.dof)
    return q, dq, goal_pos, goal_rot, u


CONFIGS = [
    [],  # the defaults
    ["horizon.mode=\"fixed\"", "horizon.fixed_dt2_s=0.02", "mppi.exploration=2.0", "mppi.temperature=0.3"],
    ["mppi.samples=37", "mppi.steps=20", "mppi.coarse_steps=5", "cost.damping.b3=10.0", "mppi.discount=0.9"],
    ["cost.limits.enabled=false", "cost.damping.enabled=false", "mppi.control_cost=[0.5,0.1,0.2,0.3,1,2,3]"],
    ["cost.tracking.enabled=false", "cost.self_collision.rho=7.0", "cost.manipulability.w=300.0",
     "cost.manipulability.reference=1.0", "cost.centering.w=3.0", "cost.fine_stride=1"],
    ["cost.fine_stride=7", "mppi.steps=30", "mppi.coarse_steps=5", "cost.manipulability.w=50.0",
     "cost.limits.margin_rad=0.3"],
    ["cost.self_collision.enabled=false", "cost.manipulability.enabled=false", "cost.centering.enabled=false"],
    ['mppi.temperature_mode="fixed"'],  # the paper's lambda = 1
    ['mppi.temperature_mode="relative"', "mppi.temperature_relative=0.05"],
    ['mppi.temperature_mode="relative"', "mppi.temperature_relative=2.0", "mppi.exploration=2.0"],
]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("overrides", CONFIGS)
def test_solve_matches_reference(device, overrides, chain, rng):
    """Per-sample costs to 1e-10 relative, per-term totals, weights, u* and ESS, for random states and goals."""
    cfg = load_config(overrides=overrides)
    planner = Planner(cfg, chain, device)
    for _ in range(5):
        q, dq, goal_pos, goal_rot, u = random_problem(chain, rng, inside_limits=rng.random() < 0.7)
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        du = planner.last_samples()
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net)
        costs, compensated, terms, weights = planner.last_costs()
        np.testing.assert_allclose(costs, expect.costs, rtol=COST_RTOL)
        np.testing.assert_allclose(compensated, expect.compensated, rtol=COST_RTOL)
        np.testing.assert_allclose(terms, expect.term_costs, rtol=COST_RTOL, atol=TERM_ATOL)
        np.testing.assert_allclose(weights, expect.weights, atol=WEIGHT_ATOL)
        np.testing.assert_allclose(result.ddq, expect.u, atol=U_ATOL)
        np.testing.assert_allclose(planner.warm_start, expect.u, atol=U_ATOL)
        assert result.e_cur == pytest.approx(expect.e_cur, rel=1e-9)
        assert result.dt2_s == pytest.approx(expect.dt2_s, rel=1e-9)
        assert result.horizon_s == pytest.approx(expect.horizon_s, rel=1e-9)
        assert result.finite == expect.finite
        assert result.ess == pytest.approx(expect.ess, rel=1e-9)
        assert result.temperature == pytest.approx(expect.temperature, rel=1e-9)
        assert 1.0 <= result.ess <= cfg.mppi.samples


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("mode", ["dynamic", "fixed"])
def test_dynamic_horizon_matches_reference_across_e_cur(device, mode, chain, rng):
    """e_cur (eq. 26), dt2 (eq. 27), t_K and the sampled sigma match the reference from far to at the goal."""
    cfg = load_config(overrides=[f'horizon.mode="{mode}"'])
    planner = Planner(cfg, chain, device)
    seen_middle = False
    for scale in np.geomspace(1e-4, 1.0, 12):
        q, dq, _, _, u = random_problem(chain, rng)
        rot, pos = ref.forward_kinematics(chain, q)
        goal_pos = pos + rng.normal(0.0, scale, 3)
        goal_rot = rot @ rotation_from_quat_wxyz(np.concatenate([[1.0], rng.normal(0.0, scale, 3)]))
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, planner.last_samples(), planner.net)
        assert result.e_cur == pytest.approx(expect.e_cur, rel=1e-9, abs=1e-12)
        assert result.dt2_s == pytest.approx(expect.dt2_s, rel=1e-9)
        assert result.horizon_s == pytest.approx(expect.horizon_s, rel=1e-9)
        np.testing.assert_allclose(result.ddq, expect.u, atol=U_ATOL)
        seen_middle |= cfg.horizon.e_b2 < expect.e_cur <= cfg.horizon.e_b1
    assert seen_middle or mode == "fixed"


@pytest.mark.parametrize("device", DEVICES)
def test_sampler_statistics(device, chain, rng):
    """Sample 0 is zero; the others have zero mean and the horizon's sigma per joint."""
    cfg = load_config(overrides=["mppi.samples=4096"])
    planner = Planner(cfg, chain, device)
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    result = planner.solve(q, dq, goal_pos, goal_rot)
    du = planner.last_samples()
    np.testing.assert_array_equal(du[0], 0.0)
    sigma = ref.sample_sigma(result.horizon_s, cfg)
    n = du.shape[0] - 1
    assert np.all(np.abs(du[1:].mean(axis=0)) < 5 * sigma / math.sqrt(n))
    np.testing.assert_allclose(du[1:].std(axis=0), sigma, rtol=0.06)
    corr = np.corrcoef(du[1:].T)
    assert np.max(np.abs(corr - np.eye(chain.dof))) < 0.1


@pytest.mark.parametrize("device", DEVICES)
def test_each_solve_draws_new_samples_and_a_seed_replays(device, chain, rng):
    """Consecutive solves use different offsets; the same seed reproduces the same sequence."""
    cfg = load_config(overrides=["mppi.seed=7"])
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    a, b = Planner(cfg, chain, device), Planner(cfg, chain, device)
    a.solve(q, dq, goal_pos, goal_rot)
    first = a.last_samples()
    a.solve(q, dq, goal_pos, goal_rot)
    assert not np.allclose(first, a.last_samples())
    b.solve(q, dq, goal_pos, goal_rot)
    np.testing.assert_array_equal(first, b.last_samples())


@pytest.mark.parametrize("device", DEVICES)
def test_no_finite_sample_keeps_the_warm_start(device, chain):
    """With a non-finite cost everywhere (a NaN state), u* is the warm start and the result says so."""
    cfg = load_config()
    planner = Planner(cfg, chain, device)
    u = np.full(chain.dof, 0.5)
    planner.set_warm_start(u)
    q = np.full(chain.dof, np.nan)
    result = planner.solve(q, np.zeros(chain.dof), np.zeros(3), np.eye(3))
    assert not result.finite
    np.testing.assert_array_equal(result.ddq, u)


@pytest.mark.parametrize("device", DEVICES)
def test_update_clamps_to_ddq_max(device, chain, rng):
    """u* never leaves [-ddq_max, ddq_max]."""
    cfg = load_config(overrides=["mppi.ddq_max=0.2"])
    planner = Planner(cfg, chain, device)
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    planner.set_warm_start(np.full(chain.dof, 5.0))
    result = planner.solve(q, dq, goal_pos, goal_rot)
    assert np.all(np.abs(result.ddq) <= 0.2)


@pytest.mark.parametrize("device", DEVICES)
def test_reset_zeroes_the_warm_start_and_rewinds_the_samples(device, chain, rng):
    """reset() forgets u*_prev and makes the next solve draw the same samples as a fresh planner's first."""
    planner = Planner(load_config(), chain, device)
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    planner.solve(q, dq, goal_pos, goal_rot)
    first = planner.last_samples()
    planner.solve(q, dq, goal_pos, goal_rot)
    planner.set_warm_start(np.ones(chain.dof))
    planner.reset()
    np.testing.assert_array_equal(planner.warm_start, 0.0)
    planner.solve(q, dq, goal_pos, goal_rot)
    np.testing.assert_array_equal(planner.last_samples(), first)


def test_warp_rollout_positions_match_numerical_integration(chain, rng):
    """Eq. 16's closed form equals stepping eq. 11 with the same steps (independent of both implementations)."""
    cfg = load_config()
    q0, dq0 = rng.normal(size=7), rng.normal(size=7)
    a = rng.normal(size=(3, 7))
    t = ref.step_times(0.1, cfg)
    theta, dtheta = ref.rollout(q0, dq0, a, t)
    dts = np.diff(np.concatenate([[0.0], t]))
    q, dq = np.tile(q0, (3, 1)), np.tile(dq0, (3, 1))
    for k, dt in enumerate(dts):
        q = q + dt * dq + 0.5 * dt * dt * a  # eq. 11, exact for constant acceleration
        dq = dq + dt * a
        np.testing.assert_allclose(theta[:, k], q, atol=1e-12)
        np.testing.assert_allclose(dtheta[:, k], dq, atol=1e-12)
    wp.synchronize()


def test_strided_weights_cover_every_step():
    """The expensive terms' weights sum to K whatever the stride, and stride 1 weights every step once."""
    for stride, steps, coarse in ((1, 64, 10), (6, 64, 10), (7, 30, 5), (100, 64, 10), (4, 10, 10)):
        cfg = load_config(overrides=[f"cost.fine_stride={stride}", f"mppi.steps={steps}",
                                     f"mppi.coarse_steps={coarse}"])
        w = ref.strided_weights(cfg)
        assert w.sum() == steps and w.shape == (steps,)
        assert np.all(w[steps - coarse:] == 1)
    np.testing.assert_array_equal(ref.strided_weights(load_config(overrides=["cost.fine_stride=1"])), 1.0)
