"""The baselines (conventional MPPI, spline sampling), STORM's pose cost (eq. 43) and the one-graph solve, each
against the NumPy reference on fresh random inputs, on every device."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shared.config import STORM_LIKE, load_config
from solver_side import reference as ref
from solver_side.planner import Planner
from tests.conftest import PRECISIONS, warp_devices, planner_guide, run_python_ok
from tests.test_kernels import check_solve, random_problem

DEVICES = warp_devices()
ROOT = Path(__file__).resolve().parents[1]

METHOD_CONFIGS = [
    ['mppi.method="conventional"'],
    [*STORM_LIKE, "mppi.samples=50", "cost.fine_stride=4"],
    ['mppi.method="spline"'],
    ['mppi.method="spline"', 'horizon.mode="fixed"', "mppi.temperature=0.2", "mppi.exploration=3.0",
     "cost.manipulability.reference=1.0"],
    ['cost.tracking.form="eq43"', "cost.tracking.w_pos=50.0", "cost.tracking.w_ori=2.0"],
]


def check_against_reference(planner, cfg, chain, rng, solves=4):
    for _ in range(solves):
        q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng, inside_limits=rng.random() < 0.7)
        u = rng.normal(0.0, 1.0, planner.control_len)
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, planner.last_samples(), planner.net,
                           guide=planner_guide(planner))
        check_solve(planner, cfg, result, expect, u, planner.last_samples())
        np.testing.assert_array_equal(result.ddq, planner.last_u_star()[:chain.dof])  # the first control step
        expect = expect._replace(u=planner.last_u_star())  # the warm start follows the kernel's own u*
        if cfg.mppi.method == "conventional":  # Algorithm 1's shift: u_k = u*_{k+1}, u_K = 0
            np.testing.assert_allclose(planner.warm_start, np.concatenate([expect.u[chain.dof:],
                                                                           np.zeros(chain.dof)]))
        else:
            np.testing.assert_allclose(planner.warm_start, expect.u)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("overrides", METHOD_CONFIGS)
def test_methods_match_reference(device, precision, overrides, chain, rng):
    """Per-sample costs and per-term totals, weights, u* (test_kernels.check_solve) and the next warm start."""
    cfg = load_config(overrides=[*overrides, f'mppi.kernels.precision="{precision}"'])
    planner = Planner(cfg, chain, device)
    assert planner.control_len == cfg.mppi.control_steps * chain.dof
    check_against_reference(planner, cfg, chain, rng)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("method", ["single_instance", "conventional", "spline"])
def test_trajectory_kernels_match_reference(device, precision, method, chain, rng):
    """The state-update stage alone: eq. 16, the step-by-step integration, and the spline's closed form against
    the reference's quadrature, to 1e-9 (float64) or to float32's roundings at the largest value."""
    cfg = load_config(overrides=[f'mppi.method="{method}"', "mppi.samples=16", f'mppi.kernels.precision="{precision}"'])
    planner = Planner(cfg, chain, device)
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    u = rng.normal(0.0, 1.0, planner.control_len)
    planner.set_warm_start(u)
    planner.solve(q, dq, goal_pos, goal_rot)
    planner.set_warm_start(u)
    planner.state_update_only()
    planner.synchronize()
    result = planner.action()
    t = ref.step_times(result.dt2_s, cfg)
    theta, dtheta = ref.predicted_trajectory(method, q, dq, u[None, :] + planner.last_samples(), t)
    for got, expect in ((planner.buffers.theta.numpy(), theta), (planner.buffers.dtheta.numpy(), dtheta)):
        if precision == "float64":
            np.testing.assert_allclose(got, expect, rtol=1e-9, atol=1e-9)
        else:  # roundings at the largest magnitude: K of them stepping step by step, a handful in closed form
            roundings = cfg.mppi.steps if method == "conventional" else 8
            atol = roundings * np.finfo(np.float32).eps * np.abs(expect).max()
            np.testing.assert_allclose(got, expect, rtol=0, atol=atol)


def test_spline_reference_is_exact_on_a_constant_and_a_ramp():
    """The reference's quadrature itself: equal knots give eq. 16; the profile meets its knots with zero slope."""
    rng = np.random.default_rng(0)
    q0, dq0 = rng.normal(size=3), rng.normal(size=3)
    t = np.cumsum(np.full(20, 0.05))
    a = rng.normal(size=(4, 3))
    theta, dtheta = ref.rollout_spline(q0, dq0, np.stack([a, a], axis=1), t)
    expect = ref.rollout(q0, dq0, a, t)
    np.testing.assert_allclose(theta, expect[0], atol=1e-12)
    np.testing.assert_allclose(dtheta, expect[1], atol=1e-12)
    knots = rng.normal(size=(2, 2, 3))
    prof = ref.spline_acceleration(knots, np.array([0.0, 1e-6, 1.0 - 1e-6, 1.0]), 1.0)
    np.testing.assert_allclose(prof[:, 0], knots[:, 0])
    np.testing.assert_allclose(prof[:, 3], knots[:, 1])
    np.testing.assert_allclose(prof[:, 1], knots[:, 0], atol=1e-10)  # zero slope at both ends
    np.testing.assert_allclose(prof[:, 2], knots[:, 1], atol=1e-10)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("method", ["single_instance", "conventional", "spline"])
def test_graph_replay_equals_plain_launches(device, precision, method, chain, rng):
    """A sequence of solves (with a reset in the middle) gives bit-equal results as one replayed graph per solve
    and as plain launches: every per-tick input really is read from device memory at replay."""
    plans = {g: Planner(load_config(overrides=[f'mppi.method="{method}"', f'mppi.kernels.graph="{g}"',
                                               f'mppi.kernels.precision="{precision}"']), chain, device)
             for g in ("off", "on")}
    assert all(p.precision == precision for p in plans.values())
    assert plans["on"].uses_graph and not plans["off"].uses_graph
    problems = [random_problem(chain, rng) for _ in range(5)]
    for i, (q, dq, goal_pos, goal_rot, _) in enumerate(problems):
        if i == 3:
            for p in plans.values():
                p.reset()
        out = {g: p.solve(q, dq, goal_pos, goal_rot) for g, p in plans.items()}
        np.testing.assert_array_equal(out["on"].ddq, out["off"].ddq)
        assert out["on"].dt2_s == out["off"].dt2_s
        np.testing.assert_array_equal(plans["on"].last_samples(), plans["off"].last_samples())
    assert plans["on"].graphs.get(False) is not None


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_graph_solve_matches_reference(device, precision, chain, rng):
    """The replayed graph (not only its first, plain solve) against the reference."""
    cfg = load_config(overrides=['mppi.kernels.graph="on"', f'mppi.kernels.precision="{precision}"'])
    planner = Planner(cfg, chain, device)
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    planner.solve(q, dq, goal_pos, goal_rot)  # the plain first solve, then the capture
    check_against_reference(planner, cfg, chain, rng)


def test_reductions_with_several_lanes_per_block():
    """The block reductions split over many lanes (Warp's CPU blocks on, as CUDA runs them) still match the
    reference, every method in float64 and ours in float32. In a subprocess: the option changes how every kernel
    is compiled."""
    code = (
        "import warp as wp; wp.config.enable_cpu_blocks = True\n"
        "import numpy as np\n"
        "from shared.config import load_config\n"
        "from shared.arms.fr3 import FR3\n"
        "from tests.test_methods_and_graph import check_against_reference\n"
        "from solver_side.planner import Planner\n"
        "chain = FR3().kinematic_chain()\n"
        "for method, block, precision in (('single_instance', 32, 'float64'), ('conventional', 64, 'float64'),\n"
        "                                 ('spline', 8, 'float64'), ('single_instance', 32, 'float32')):\n"
        "    cfg = load_config(overrides=[f'mppi.method=\"{method}\"', f'mppi.kernels.block_dim={block}',\n"
        "                                 f'mppi.kernels.precision=\"{precision}\"',\n"
        "                                 'mppi.samples=100', 'mppi.steps=40', 'mppi.coarse_steps=8'])\n"
        "    check_against_reference(Planner(cfg, chain, 'cpu'), cfg, chain, np.random.default_rng(7), 2)\n"
        "print('ok')\n")
    run_python_ok(code)


def test_bad_method_names_the_field():
    from shared.errors import ConfigError

    with pytest.raises(ConfigError, match="mppi.method"):
        load_config(overrides=['mppi.method="halton"'])
    with pytest.raises(ConfigError, match="mppi.kernels.block_dim"):
        load_config(overrides=["mppi.kernels.block_dim=100"])
    with pytest.raises(ConfigError, match="cost.tracking.form"):
        load_config(overrides=['cost.tracking.form="l2"'])
