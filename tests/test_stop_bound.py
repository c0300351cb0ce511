"""The solver plans within the robot's stop bound (mppi.stop_bound; shared/stop_bound.py, kernels/stop_bound.py):
the kernel against its NumPy twin on random inputs, u* inside the box, the box inside the robot's own, and an honest
lockstep run that meets the robot's joint guard with the bound off and never with it on."""

from __future__ import annotations

import numpy as np
import pytest

from robot_side.safety import SafetyEnvelope
from shared.config import load_config
from shared.stop_bound import guard_parameters, solver_bound
from solver_side import reference as ref
from solver_side.planner import Planner
from solver_side.stages import bound_samples
from tests.conftest import PRECISIONS, warp_devices

DEVICES = warp_devices()


def near_limit_state(chain, rng):
    """A state near or past the limits, moving fast toward them or away: where the box binds."""
    lo, hi = chain.lower_rad, chain.upper_rad
    q = np.where(rng.random(chain.dof) < 0.5, lo, hi) + rng.uniform(-0.6, 0.6, chain.dof)
    dq = rng.uniform(-1.2, 1.2, chain.dof) * chain.dq_max_rad_s
    return q, dq


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("method", ["single_instance", "conventional", "spline"])
def test_projection_matches_reference(device, precision, method, chain, rng):
    """stop_bound_kernel against reference.project_first_step on random states, warm starts and offsets: only the
    first control step changes, and a sample already inside the box keeps its offset bit for bit."""
    cfg = load_config(overrides=[f'mppi.kernels.precision="{precision}"', f'mppi.method="{method}"',
                                 "mppi.samples=64", "mppi.steps=16", "mppi.coarse_steps=4"])
    planner = Planner(cfg, chain, device)
    bound = planner.stop_bound
    m = planner.control_len
    changed = 0
    for _ in range(4):
        q, dq = near_limit_state(chain, rng)
        u = rng.normal(0.0, 6.0, m)
        du = rng.normal(0.0, 8.0, (cfg.mppi.samples, m))
        planner.set_state(q, dq, np.array([0.4, 0.0, 0.5]), np.eye(3))
        planner.buffers.staging.copy_in()
        planner.set_warm_start(u)
        planner.buffers.du.assign(du.astype(planner.kernels.dtypes.np_scalar))
        bound_samples(planner.buffers)
        got = planner.last_samples()
        # the twin on the values the kernel saw (float32: the inputs rounded as the kernel holds them)
        cast = lambda x: np.asarray(x, dtype=planner.kernels.dtypes.np_scalar).astype(np.float64)  # noqa: E731
        expect = ref.project_first_step(bound, cast(q), cast(dq), cast(u), cast(du))
        np.testing.assert_array_equal(got[:, chain.dof:], cast(du)[:, chain.dof:])
        # float32: (v - dq) / dt carries v's and dq's rounding (~2e-7 of a few rad/s) over dt = 1 ms
        atol = 1e-9 if precision == "float64" else 2e-3
        np.testing.assert_allclose(got, expect, rtol=0, atol=atol)
        inside = expect[:, :chain.dof] == cast(du)[:, :chain.dof]
        np.testing.assert_array_equal(got[:, :chain.dof][inside], cast(du)[:, :chain.dof][inside])
        changed += int((~inside).sum())
    assert changed > 0  # the states bind the box


def test_box_formula(model):
    """stop_bound_box by hand for one joint, and the solver's box inside the robot's (SafetyEnvelope.bounds with no
    held torque) on random states: stricter in margin, lag and speed, never looser."""
    cfg = load_config()
    bound = solver_bound(model, cfg.safety, cfg.mppi, cfg.robot.period_s)
    guard = guard_parameters(model, cfg.safety, cfg.robot.period_s)
    lim = model.limits
    assert bound.lag_s == pytest.approx(guard.lag_s + cfg.mppi.stop_bound_lag_s)
    margin = cfg.safety.guard_margin_rad + cfg.mppi.stop_bound_margin_rad
    np.testing.assert_allclose(bound.upper, lim.upper_rad - margin)
    q, dq = lim.lower_rad + 0.5, np.full(model.dof, -2.5)
    lo, hi = ref.stop_bound_box(bound, q, dq)
    a, t = bound.decel[6], bound.lag_s
    v = a * (np.sqrt(t * t + 2 * (q[6] - bound.lower[6]) / a) - t)
    assert lo[6] == pytest.approx(np.clip((-min(v, bound.v_max[6]) + 2.5) / bound.dt_s, -10, 10))
    envelope = SafetyEnvelope(model, cfg.safety, cfg.robot.period_s)
    rng = np.random.default_rng(5)
    for _ in range(200):
        q = rng.uniform(lim.lower_rad - 0.05, lim.upper_rad + 0.05)
        dq = rng.uniform(-1.0, 1.0, model.dof) * lim.dq_max_rad_s
        lo_s, hi_s = ref.stop_bound_box(bound, q, dq)
        lo_r, hi_r = (b.copy() for b in envelope.bounds(q, dq))
        assert np.all(hi_s <= hi_r) and np.all(np.minimum(lo_s, hi_s) >= np.minimum(lo_r, hi_r))


def test_u_star_inside_the_box(chain, rng):
    """The command of a solve near the limits lies in the box at the state it answers (eq. 25's weighted mean of
    projected samples), to rounding."""
    cfg = load_config()
    planner = Planner(cfg, chain, "cpu")
    for _ in range(6):
        q, dq = near_limit_state(chain, rng)
        q = np.clip(q, chain.lower_rad + 0.05, chain.upper_rad - 0.05)
        r = planner.solve(q, dq, np.array([0.4, 0.1, 0.5]), np.eye(3))
        lo, hi = ref.stop_bound_box(planner.stop_bound, q, dq)
        assert np.all(r.ddq <= hi + 1e-9) and np.all(r.ddq >= np.minimum(lo, hi) - 1e-9)


def test_off_is_the_papers_samples(chain):
    """mppi.stop_bound = false launches no projection: the samples are the sampler's (the paper's)."""
    cfg = load_config(overrides=["mppi.stop_bound=false"])
    planner = Planner(cfg, chain, "cpu")
    assert planner.stop_bound is None
    assert not any("stop_bound" in str(k) for s in planner.stages() for k in s.kernels)


# From rest near the FR3's joint-7 lower limit toward a goal whose configuration has joint 7 at -2.845 rad (a goal
# of `scripts/bench_goals.py --goals 2 --seed 0`, started where that run was at 2.3 s): the honest solver drives
# joint 7 toward its limit faster than the robot's guard lets it stop.
START_Q = (1.2794, -1.2166, 2.0388, -1.4913, -1.2181, 2.2637, -1.8525)
GOAL_POSITION = (-0.65437, -0.32397, 0.25231)
GOAL_QUATERNION = (0.74048, -0.5193, -0.39308, 0.16584)
DURATION_S = 0.6


@pytest.mark.parametrize("on", [False, True])
def test_honest_run_meets_the_guard_only_without_the_bound(on, model):
    """Lockstep, 0.6 s, seeds pinned (mppi.seed): with mppi.stop_bound off the robot's joint guard holds joint 7
    back (144 ticks measured); on, it never acts, and the arm ends about as close to the goal (1.2 mm off,
    1.5 mm on)."""
    from harness.closed_loop import run_in_process
    from shared.goals import Goal, GoalSchedule

    cfg = load_config(overrides=[f"mppi.stop_bound={str(on).lower()}", f"robot.start_q={list(START_Q)}"])
    run = run_in_process(cfg, model, GoalSchedule([Goal(0.0, GOAL_POSITION, GOAL_QUATERNION)]), DURATION_S)
    envelope = run.summary["robot"]["safety"]
    pos_err = run.loop.trace["pos_err"]
    if on:
        assert envelope["guard_ticks"] == 0 and envelope["velocity_guard_ticks"] == 0, envelope
    else:
        assert envelope["guard_ticks"] > 20, envelope
    assert pos_err[-1] < 0.004
