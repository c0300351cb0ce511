"""The kernels (and their NumPy twin) against values computed by hand from the paper's equations, not against
each other: eq. 27 at and between eB1 and eB2, eq. 28's three branches, eq. 32's direction, eq. 16 with elapsed
time over both step sizes, and the effective sample size of eq. 25's weights."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from shared.config import load_config
from solver_side import reference as ref
from solver_side.kernels.costs import TERM_CENTERING, CostParams, limit_position_cost, make_cost_params, \
    tracking_cost
from solver_side.kernels.horizon import HorizonParams, dynamic_dt2, make_horizon_params
from solver_side.kernels.layout import RESULT_ESS, RESULT_LAMBDA, result_size
from solver_side.kernels.update import UpdateParams, update_kernel
from solver_side.planner import Planner
from tests.conftest import warp_devices

DEVICES = warp_devices()


@wp.kernel(enable_backward=False)
def dt2_probe(e: wp.array(dtype=wp.float64), p: HorizonParams, out: wp.array(dtype=wp.float64)):
    i = wp.tid()
    out[i] = dynamic_dt2(e[i], p)


@wp.kernel(enable_backward=False)
def tracking_probe(offset: wp.array(dtype=wp.vec3d), rot: wp.array(dtype=wp.mat33d), p: CostParams,
                   out: wp.array(dtype=wp.float64)):
    i = wp.tid()
    goal = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))  # at the origin: e_pos is exact at b1, b2
    out[i] = tracking_cost(goal + offset[i], rot[i], goal, wp.identity(n=3, dtype=wp.float64), p)


@wp.kernel(enable_backward=False)
def limit_probe(theta: wp.array(dtype=wp.float64), dtheta: wp.array(dtype=wp.float64), p: CostParams,
                out: wp.array(dtype=wp.float64)):
    i = wp.tid()
    out[i] = limit_position_cost(theta[i], dtheta[i], wp.float64(-1.0), wp.float64(1.0), p)


def run(kernel, n, device, *inputs):
    arrays = [wp.array(np.asarray(x), dtype=dt, device=device) if dt is not None else x for x, dt in inputs]
    out = wp.zeros(n, dtype=wp.float64, device=device)
    wp.launch(kernel, dim=n, inputs=arrays + [out], device=device)
    return out.numpy()


# eq. 27 with the paper's dt1 = 1 ms, dt2_max = 0.25 s, eB1 = 0.6, eB2 = 0.0125 (eB2 - eB1 = -0.5875):
# dt2 = 0.25 - 0.249 ((e - 0.6) / 0.5875)^2 between them.
EQ27 = [
    (2.0, 0.25),  # above eB1: dt2_max
    (0.6, 0.25),  # at eB1: the parabola's vertex, dt2_max (continuous)
    (0.6 - 0.1 * 0.5875, 0.25 - 0.249 * 0.01),  # a tenth of the way to eB2: 0.24751
    (0.6 - 0.5 * 0.5875, 0.25 - 0.249 * 0.25),  # half way: 0.18775
    (0.6 - 0.9 * 0.5875, 0.25 - 0.249 * 0.81),  # nine tenths: 0.04831
    (0.0125, 0.001),  # at eB2: dt1 (continuous)
    (0.01, 0.001),  # just below eB2: dt1 (the parabola continued would give -0.0011)
    (0.001, 0.001),  # below eB2: dt1
    (0.0, 0.001),
]


@pytest.mark.parametrize("device", DEVICES)
def test_eq27_by_hand(device):
    """Eq. 27 (NOTES.md's reading): dt2_max above and at eB1, the hand-computed parabola between, dt1 at and
    below eB2."""
    cfg = load_config(overrides=["horizon.dt2_max_s=0.25", "horizon.e_b1=0.6", "horizon.e_b2=0.0125"])
    e = np.array([v for v, _ in EQ27])
    expect = np.array([v for _, v in EQ27])
    got = run(dt2_probe, len(e), device, (e, wp.float64), (make_horizon_params(cfg), None))
    np.testing.assert_allclose(got, expect, rtol=1e-12)
    np.testing.assert_allclose([ref.dynamic_dt2(v, cfg) for v in e], expect, rtol=1e-12)


def rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# eq. 28 with w_pos = 300, w_ori = 10, rho_goal = 20, b1 = 0.01 m, b2 = 0.1 m; e_pos is the L1 norm (eq. 26),
# e_ori = sum |R_goal - R| entries: a quarter turn about z from I gives |1-0| + |0+1| + |0-1| + |1-0| = 4.
EQ28 = [
    ((0.005, 0.0, 0.0), 0.0, 0.5 * 300 * 0.005),  # inside b1: w_pos/2 e_pos = 0.75
    ((0.002, -0.003, 0.001), 0.0, 0.5 * 300 * 0.006),  # L1, not Euclidean: 0.9
    ((0.01, 0.0, 0.0), 0.0, 0.5 * 300 * 0.01),  # at b1: still the inner branch, 1.5
    ((0.03, -0.02, 0.0), 0.0, 300 * 0.05 + 20),  # between b1 and b2: + rho_goal, 35
    ((0.1, 0.0, 0.0), 0.0, 300 * 0.1 + 20),  # at b2: the middle branch, 50
    ((0.1, 0.05, -0.05), 0.0, 300 * 0.2 + 400),  # beyond b2: + rho_goal^2, 460
    ((0.005, 0.0, 0.0), np.pi / 2, 0.75 + 10 * 4.0),  # the orientation term in the inner branch: 40.75
    ((0.1, 0.05, -0.05), np.pi / 2, 460 + 10 * 4.0),  # and beyond b2: 500
]


@pytest.mark.parametrize("device", DEVICES)
def test_eq28_branches_by_hand(device):
    """Eq. 28's three branches and their bounds, with the L1 position error and the entry-wise rotation error."""
    cfg = load_config(overrides=["cost.tracking.w_pos=300.0", "cost.tracking.w_ori=10.0",
                                 "cost.tracking.rho_goal=20.0", "cost.tracking.b1_m=0.01", "cost.tracking.b2_m=0.1"])
    offsets = np.array([o for o, _, _ in EQ28])
    rots = np.array([rot_z(a) for _, a, _ in EQ28])
    expect = np.array([v for _, _, v in EQ28])
    got = run(tracking_probe, len(EQ28), device, (offsets, wp.vec3d), (rots, wp.mat33d),
              (make_cost_params(cfg), None))
    np.testing.assert_allclose(got, expect, rtol=1e-12)
    e_pos, e_ori = ref.pose_errors(rots, offsets, np.eye(3), np.zeros(3))
    np.testing.assert_allclose(ref.tracking_cost(e_pos, e_ori, cfg), expect, rtol=1e-12)


# eq. 32 (direction-aware, NOTES.md) for a joint with limits [-1, 1], rho_lim = 1000, rho_v = 100 and the limits
# taken 0.05 inside: only the velocity that pushes further out is charged.
EQ32 = [
    (0.9, 3.0, 0.0),  # inside the margins: free at any speed
    (0.97, 0.5, 1000 + 100 * 0.5),  # past the upper margin, moving out: 1050
    (0.97, -0.5, 1000.0),  # past the upper margin, moving back in: rho_lim alone
    (1.2, 0.0, 1000.0),  # beyond the limit, at rest
    (-0.98, -0.2, 1000 + 100 * 0.2),  # past the lower margin, moving out (negative): 1020
    (-0.98, 0.2, 1000.0),  # past the lower margin, moving back in
]


@pytest.mark.parametrize("device", DEVICES)
def test_eq32_direction_by_hand(device):
    """Eq. 32 charges rho_v only for the velocity that pushes further beyond the limit, on both sides."""
    cfg = load_config(overrides=["cost.limits.rho_lim=1000.0", "cost.limits.rho_v=100.0",
                                 "cost.limits.margin_rad=0.05"])
    theta = np.array([t for t, _, _ in EQ32])
    dtheta = np.array([v for _, v, _ in EQ32])
    expect = np.array([c for _, _, c in EQ32])
    got = run(limit_probe, len(EQ32), device, (theta, wp.float64), (dtheta, wp.float64),
              (make_cost_params(cfg), None))
    np.testing.assert_allclose(got, expect, rtol=1e-12)

    class OneJoint:  # the reference's limit_costs reads the chain's limits
        lower_rad, upper_rad, dq_max_rad_s = np.array([-1.0]), np.array([1.0]), np.array([100.0])

    lim_pos, _ = ref.limit_costs(theta[:, None], dtheta[:, None], OneJoint, cfg)
    np.testing.assert_allclose(lim_pos, expect, rtol=1e-12)


@pytest.mark.parametrize("device", DEVICES)
def test_eq16_elapsed_time_over_both_step_sizes_by_hand(device, chain):
    """Eq. 16 in the solve's own rollout kernel with K1 = 4 steps of dt1 = 1 ms then 2 of dt2 = 0.1 s: joint 1 of
    the zero-offset sample at t_k = 1, 2, 3, 4, 104, 204 ms is theta_0 + t dtheta_0 + t^2/2 a, read back through
    the centering term (eq. 36, w_cen = 1, no discount) with every other joint held at its centre."""
    cfg = load_config(overrides=["mppi.steps=6", "mppi.coarse_steps=2", 'horizon.mode="fixed"',
                                 "horizon.fixed_dt2_s=0.1", "mppi.discount=1.0", "cost.centering.w=1.0",
                                 "cost.self_collision.enabled=false", 'mppi.kernels.precision="float64"'])
    planner = Planner(cfg, chain, device)  # float64 on CUDA too (its "auto" is float32): the times are exact here
    centre = 0.5 * (chain.lower_rad + chain.upper_rad)
    q0, dq0, u = centre.copy(), np.zeros(7), np.zeros(7)
    q0[0] += 0.1  # theta_0 - centre = 0.1 rad, dtheta_0 = 0.5 rad/s, a = u + du_0 = 2 rad/s^2
    dq0[0] = 0.5
    u[0] = 2.0
    planner.set_warm_start(u)
    planner.solve(q0, dq0, np.array([0.5, 0.0, 0.5]), np.eye(3))
    np.testing.assert_allclose(planner.buffers.step_time.numpy(), [0.001, 0.002, 0.003, 0.004, 0.104, 0.204],
                               rtol=1e-12)
    # (0.1 + 0.5 t + t^2)^2 at those t: 0.100501^2, 0.101004^2, 0.101509^2, 0.102016^2, 0.162816^2, 0.243616^2
    expect = np.array([0.010100451001, 0.010201808016, 0.010304077081, 0.010407264256, 0.026509049856,
                       0.059348755456])
    terms = planner.buffers.terms.numpy()[0, :, TERM_CENTERING]
    np.testing.assert_allclose(terms, expect, rtol=1e-10)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("relative", [0, 1])
def test_eq25_and_effective_sample_size_by_hand(device, relative):
    """The update kernel on hand-set costs S~ = (0, ln 3, ln 3, +inf), lambda = 1: w = (1, 1/3, 1/3, 0), so
    ESS = (5/3)^2 / (1 + 2/9) = 25/11, and with du = (0, 3, 6, 100), u = 0.5: u* = 0.5 + (1 + 2) / (5/3) = 2.3.
    The relative temperature gives the same lambda = 1 with kappa = 1 / spread, spread = (0 + 2 ln 3) / 3."""
    params = UpdateParams()
    params.temperature = 1.0 if not relative else 3.0 / (2.0 * np.log(3.0))
    params.relative = relative
    params.exploration, params.ddq_max, params.in_place = 1.0, 10.0, 1
    compensated = wp.array(np.array([0.0, np.log(3.0), np.log(3.0), np.inf]), dtype=wp.float64, device=device)
    du = wp.array(np.array([[0.0], [3.0], [6.0], [100.0]]), dtype=wp.float64, device=device)
    u = wp.array(np.array([0.5]), dtype=wp.float64, device=device)
    u_star = wp.zeros(1, dtype=wp.float64, device=device)
    weights = wp.zeros(4, dtype=wp.float64, device=device)
    result = wp.zeros(result_size(1), dtype=wp.float64, device=device)
    seed = wp.zeros(2, dtype=wp.int32, device=device)
    wp.launch_tiled(update_kernel, dim=[1], inputs=[compensated, du, params, u, u_star, weights, result, seed],
                    block_dim=1 if device == "cpu" else 64, device=device)
    np.testing.assert_allclose(weights.numpy(), np.array([1.0, 1 / 3, 1 / 3, 0.0]) / (5 / 3), rtol=1e-12)
    assert result.numpy()[1 + RESULT_ESS] == pytest.approx(25 / 11, rel=1e-12)
    assert result.numpy()[1 + RESULT_LAMBDA] == pytest.approx(1.0, rel=1e-12)
    assert u_star.numpy()[0] == pytest.approx(2.3, rel=1e-12)
    assert result.numpy()[0] == pytest.approx(2.3, rel=1e-12)
