"""The obstacle collision cost (issue 15, solver_side/kernels/collision.py): each signed distance against its NumPy
twin and against values worked out by hand, the kernels' collision term against the reference on fresh random
states and worlds (both precisions, fused and unfused, single-instance and conventional sampling), moving
obstacles predicted at p + v t, an empty world costing exactly nothing, and a solve that steers around an obstacle
only with the term on."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pytest
import warp as wp

from shared.config import PAPER_SETTINGS, load_config
from shared.errors import ConfigError
from shared.link_spheres import load_link_spheres, plant_spheres_path, world_spheres
from shared.arms.fr3 import READY_Q, FR3
from shared.world import ROW, W_MAX, check_rows
from solver_side import reference as ref
from solver_side.kernels import kernel_set
from solver_side.arm_inputs import arm_spheres
from solver_side.planner import Planner
from tests.conftest import (COST_RTOL, PRECISIONS, TERM_ATOL, U_ATOL, WEIGHT_ATOL, planner_guide, run_python_ok,
                            warp_devices)
from tests.test_kernels import F32_OUTLIERS, random_problem

DEVICES = warp_devices()
COLLISION = ref.TERM_NAMES.index("collision")
DOWN = np.diag([1.0, -1.0, -1.0])  # the flange pointing down


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def quat_about(axis, angle):
    """(w, x, y, z) of a turn by ``angle`` about ``axis``."""
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * unit(axis)])


def row(i, kind, position, size, quaternion=(1.0, 0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)):
    r = np.zeros(ROW)
    r[0], r[1] = i, kind
    r[2:5], r[5:9], r[9:12], r[12:15] = position, quaternion, size, velocity
    return r


def random_size(kind, rng):
    if kind == 0:
        return [rng.uniform(0.02, 0.15), 0.0, 0.0]
    if kind == 1:
        return list(rng.uniform(0.01, 0.15, 3))
    return [rng.uniform(0.02, 0.1), rng.uniform(0.02, 0.2), 0.0]


def world_near_arm(chain, spheres, q, rng, count, speed=0.3):
    """``count`` random obstacles (every kind, random poses and velocities) each placed by one random arm sphere
    at q, its centre 0.5 to 3 obstacle radii beyond the sphere's surface: many pairs fall inside the margin, some
    overlap. The first is a still sphere that overlaps its arm sphere by half its radius, so that every world has
    a contact at q whatever the draws (the other draws alone can all land beyond the margin: seed 2492519346 did).
    Checked as the solver checks a state's world."""
    centres = ref.arm_sphere_centres(chain, spheres, np.asarray(q))
    rows = []
    for i in range(count):
        kind = 0 if i == 0 else int(rng.integers(3))
        size = random_size(kind, rng)
        s = int(rng.integers(len(spheres.radius)))
        reach = spheres.radius[s] + (0.5 if i == 0 else rng.uniform(0.5, 3.0)) * max(size)
        velocity = np.zeros(3) if i == 0 else rng.normal(0.0, speed, 3)
        rows.append(row(i + 1, kind, centres[s] + reach * unit(rng.normal(size=3)), size,
                        unit(rng.normal(size=4)), velocity))
    rows = np.array(rows).reshape(-1, ROW)
    assert check_rows(rows) is None
    return rows


# ---------------------------------------------------------------------------------------------- signed distances

R_ARM = 0.05  # the arm sphere's radius in the hand-worked cases
HAND_CASES = [
    # (what, kind, sphere centre, obstacle position, quaternion, size, distance by hand)
    ("sphere outside", 0, (0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1, 0, 0, 0), (0.2, 0, 0), 0.5 - 0.2 - R_ARM),
    ("sphere touching", 0, (0.3, 0.4, 0.0), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.45, 0, 0), 0.0),
    ("sphere centres equal", 0, (0.1, 0.2, 0.3), (0.1, 0.2, 0.3), (1, 0, 0, 0), (0.2, 0, 0), -0.2 - R_ARM),
    ("box face", 1, (0.5, 0.0, 0.0), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0.3), 0.4 - R_ARM),
    ("box edge", 1, (0.4, 0.6, 0.0), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0.3), 0.5 - R_ARM),
    ("box corner", 1, (0.4, 0.6, 0.7), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0.3), math.sqrt(0.41) - R_ARM),
    ("box on a face", 1, (0.1, 0.05, -0.1), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0.3), -R_ARM),
    ("box inside, nearest face x", 1, (0.05, 0.0, 0.0), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0.3),
     -0.05 - R_ARM),
    ("box inside, nearest face z", 1, (0.0, 0.05, 0.25), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0.3),
     -0.05 - R_ARM),
    ("box moved, turned 90 deg about z", 1, (1.0, 2.5, 3.0), (1.0, 2.0, 3.0), tuple(quat_about([0, 0, 1], np.pi / 2)),
     (0.1, 0.2, 0.3), 0.5 - 0.1 - R_ARM),  # world y is the box's x
    ("capsule middle", 2, (0.5, 0.0, 0.0), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0), 0.5 - 0.1 - R_ARM),
    ("capsule middle, off centre", 2, (0.0, 0.3, 0.15), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0),
     0.3 - 0.1 - R_ARM),
    ("capsule end, on the axis", 2, (0.0, 0.0, 0.6), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0), 0.4 - 0.1 - R_ARM),
    ("capsule end, off the axis", 2, (0.3, 0.0, -0.6), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0),
     0.5 - 0.1 - R_ARM),
    ("capsule touching at its end", 2, (0.0, 0.0, 0.35), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0), 0.0),
    ("capsule inside", 2, (0.0, 0.02, 0.1), (0.0, 0.0, 0.0), (1, 0, 0, 0), (0.1, 0.2, 0), -0.08 - R_ARM),
    ("capsule turned 90 deg about x", 2, (0.0, -0.5, 0.0), (0.0, 0.0, 0.0), tuple(quat_about([1, 0, 0], np.pi / 2)),
     (0.1, 0.2, 0), 0.3 - 0.1 - R_ARM),  # its axis along world -y: the end at y = -0.2
]


def kernel_distances(precision, device, cases):
    """obstacle_distance in the kernel set of ``precision`` for HAND_CASES-like rows (arm sphere radius R_ARM)."""
    columns = list(zip(*cases, strict=True))
    return kernel_set(precision).collision.obstacle_distances(columns[2], [R_ARM] * len(cases), columns[1],
                                                              columns[3], columns[4], columns[5], device)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_signed_distances_by_hand(device, precision):
    """Sphere, box and capsule distances at values worked out by hand (outside, touching, inside; box face, edge,
    corner; capsule middle and both ends; a turned box and capsule, which also fixes the (w, x, y, z) order), in
    the kernels and in the NumPy twin."""
    got = kernel_distances(precision, device, HAND_CASES)
    tol = 1e-12 if precision == "float64" else 2e-7
    for (what, kind, c, p, quat, size, expect), d in zip(HAND_CASES, got, strict=True):
        assert d == pytest.approx(expect, abs=tol), what
        twin = ref.obstacle_distance(np.array(c), R_ARM, kind, np.array(p), np.array(quat), np.array(size))
        assert float(twin) == pytest.approx(expect, abs=1e-12), what


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_signed_distances_match_numpy_twin(device, precision, rng):
    """On 3000 fresh random spheres and obstacles of each kind (random poses and sizes, a third or so overlapping),
    the kernels' distances equal the NumPy twin's: float64 to 1e-12 m, float32 to 1e-6 m."""
    n = 3000
    kind = rng.integers(3, size=n)
    size = np.array([random_size(k, rng) for k in kind])
    position = rng.uniform(-1.0, 1.0, (n, 3))
    quaternion = np.array([unit(x) for x in rng.normal(size=(n, 4))])
    centre = position + rng.normal(0.0, 0.1, (n, 3))
    radius = rng.uniform(0.01, 0.1, n)
    got = kernel_set(precision).collision.obstacle_distances(centre, radius, kind, position, quaternion, size, device)
    expect = np.array([ref.obstacle_distance(centre[i], radius[i], int(kind[i]), position[i], quaternion[i], size[i])
                       for i in range(n)])
    assert 0.15 < np.mean(expect < 0) < 0.85
    np.testing.assert_allclose(got, expect, atol=1e-12 if precision == "float64" else 1e-6)


def test_numpy_box_distance_against_sampled_surface(rng):
    """The twin's box distance (outside) equals the distance to the nearest of 200000 points on the box's surface
    to within their spacing, and inside it is minus the distance to the nearest face."""
    half = np.array([0.1, 0.2, 0.05])
    pts = (rng.random((200000, 3)) * 2 - 1) * half
    axis = rng.integers(3, size=len(pts))
    pts[np.arange(len(pts)), axis] = np.sign(rng.random(len(pts)) - 0.5) * half[axis]
    for c in rng.uniform(-0.4, 0.4, (30, 3)):
        d = float(ref.sphere_box_distance(c, 0.0, np.zeros(3), np.eye(3), half))
        if d > 0:
            assert d == pytest.approx(np.linalg.norm(pts - c, axis=1).min(), abs=2e-3)
        else:
            assert d == pytest.approx(-np.min(half - np.abs(c)), abs=1e-15)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_pair_cost_by_hand(precision):
    """The per-pair cost: w (margin - d)^2 / margin^2 inside the margin, 0 beyond it, contact_cost added for d < 0
    (w = 100, margin 0.05 m, contact 1000: d = 0.025 gives 25; d = 0 gives 100; d = -0.05 gives 1400)."""
    cfg = load_config(overrides=["cost.collision.weight=100.0", "cost.collision.margin_m=0.05",
                                 "cost.collision.contact_cost=1000.0"])
    d = np.array([0.2, 0.05, 0.025, 0.0, -1e-6, -0.05])
    expect = np.array([0.0, 0.0, 25.0, 100.0, 100.0 * (0.050001 / 0.05) ** 2 + 1000.0, 1400.0])
    np.testing.assert_allclose(ref.collision_pair_cost(d, cfg), expect, rtol=1e-12)
    ks = kernel_set(precision)
    params = ks.collision.make_collision_params(cfg, None, _empty_world(ks, "cpu"), wp.zeros(1, dtype=ks.dtypes.scalar),
                                                "cpu")
    out = wp.zeros(len(d), dtype=ks.dtypes.scalar)
    wp.launch(ks.collision.pair_cost_kernel, dim=len(d), inputs=[params, wp.array(d, dtype=ks.dtypes.scalar), out])
    np.testing.assert_allclose(out.numpy(), expect, rtol=1e-12 if precision == "float64" else 1e-6)


def _empty_world(ks, device):
    from solver_side.staging import WorldDevice

    vec3, vec4 = ks.dtypes.vec3, ks.dtypes.vec4
    return WorldDevice(wp.zeros(1, dtype=wp.int32, device=device), wp.zeros(W_MAX, dtype=wp.int32, device=device),
                       *(wp.zeros(W_MAX, dtype=t, device=device) for t in (vec3, vec4, vec3, vec3)))


# ------------------------------------------------------------------------------------------ the arm's spheres


def test_reference_sphere_centres_agree_with_pinocchio(chain):
    """The reference places each link sphere through the solver's chain (joint frames) where Pinocchio's frame
    placements put it (shared.link_spheres.world_spheres), at random q, to 1e-12 m."""
    model = FR3().pinocchio_model()
    shipped = load_link_spheres("fr3", path=plant_spheres_path("fr3"), model=model)
    js = arm_spheres(load_config())
    assert len(js.radius) == shipped.count
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(chain.lower_rad, chain.upper_rad)
        expect, radii = world_spheres(shipped, model, model.createData(), q)
        np.testing.assert_allclose(ref.arm_sphere_centres(chain, js, q), expect, atol=1e-12)
        np.testing.assert_array_equal(js.radius, radii)


def test_solver_loads_the_plant_covering_spheres():
    """By default the solver's collision term uses the spheres that also cover the plant's primitive shapes
    (docs/collision.md); cost.collision.spheres picks another file; off, or for the planar arm, none."""
    js = arm_spheres(load_config())
    assert len(js.radius) == load_link_spheres("fr3", path=plant_spheres_path("fr3")).count
    from shared.link_spheres import spheres_path

    other = arm_spheres(load_config(overrides=[f'cost.collision.spheres="{spheres_path("fr3")}"']))
    assert len(other.radius) == load_link_spheres("fr3").count != len(js.radius)
    assert arm_spheres(load_config(overrides=["cost.collision.enabled=false"])) is None
    from shared.config import planar_config

    assert arm_spheres(planar_config()) is None


# ---------------------------------------------------------------------------------------- the term in the solve


FUSIONS = ["off", "on", "full"]
METHOD_OVERRIDES = {"single_instance": [], "conventional": ['mppi.method="conventional"']}
PARALLEL = ["off", "on"]  # cost.collision.parallel: inside the cost kernels, or the "collision" stage
# The manipulability term's total against the twin on random q, for this file's whole-solve checks (not about that
# term; test_kernels holds it to COST_RTOL on its own states):
# SIMPPI_TEST_SEED=469354924 gave 2.5e-10 relative in one sample (the kernel and the twin compute eq. 35 by other
# routes; near a singular configuration the last bits grow), above COST_RTOL; the collision term there agreed to
# 2.1e-15 relative per step.
MANIPULABILITY_RTOL = 1e-8
ALL_METHODS = {**METHOD_OVERRIDES, "spline": ['mppi.method="spline"']}


# float32 places a sphere (FK through 7 joints, positions up to ~1 m) and measures its distance to within a few
# 1e-7 m: the bound below carries 3e-7 m through the cost's slope. Measured (dev, fusion "on", 30 solves of random
# worlds of 1-16 obstacles, 3840 samples): the error is a median 0.07 and a 99th percentile 0.14 of the bound with
# 2e-7 m; 3 samples beyond it (contact flips, relative error up to 2.9e-3 of the term).
F32_DISTANCE_ROUNDING = 3e-7


class Solved(NamedTuple):
    result: object  # PlanResult
    expect: ref.ReferenceResult
    u: np.ndarray
    du: np.ndarray
    theta: np.ndarray  # (N, K, nj) the predicted joint angles (reference)


def solve_with_world(planner, chain, cfg, rng, rows, q):
    """One solve from q (random velocity, goal and warm start) with ``rows`` as the world, and its reference."""
    dq = rng.normal(0.0, 0.5, chain.dof)
    _, _, goal_pos, goal_rot, _ = random_problem(chain, rng)
    u = rng.normal(0.0, 1.0, planner.control_len)
    planner.set_world(rows, 1)
    planner.set_warm_start(u)
    result = planner.solve(q, dq, goal_pos, goal_rot)
    du = planner.last_samples()
    expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net, guide=planner_guide(planner),
                       world=planner.world,
                       spheres=planner.joint_spheres)
    theta, _ = ref.predicted_trajectory(cfg.mppi.method, q, dq, u[None, :] + du, ref.step_times(expect.dt2_s, cfg))
    return Solved(result, expect, u, du, theta)


def collision_slope(chain, cfg, spheres, world, theta, dt2):
    """Per sample, the sum over the evaluated (discounted, strided) states and the pairs of |d cost / d distance|
    = 2 w max(0, margin - d) / margin^2."""
    c = cfg.cost.collision
    t = ref.step_times(dt2, cfg)
    w = ref.strided_weights(cfg) * cfg.mppi.discount ** np.arange(1, cfg.mppi.steps + 1)
    centres = ref.arm_sphere_centres(chain, spheres, theta)
    slope = np.zeros(theta.shape[:2])
    for o in range(world.count):
        p = world.position[o] + t[:, None] * world.velocity[o]
        d = ref.obstacle_distance(centres, spheres.radius, int(world.kind[o]), p[None, :, None, :],
                                  world.quaternion[o], world.size[o])
        slope += (2.0 * c.weight * np.maximum(c.margin_m - d, 0.0) / c.margin_m ** 2).sum(axis=-1)
    return slope @ w


def check_collision_term(planner, chain, cfg, solved):
    """The kernel's collision totals (N,) against the reference's: float64 to the kernel tests' tolerances
    (tests/conftest.py); float32 per sample within 2e-6 of S_n plus F32_DISTANCE_ROUNDING through the cost's
    slope, except for at most 5 % of the samples (a distance within rounding of 0 that adds or drops
    contact_cost: the kernel tests' outlier allowance, F32_OUTLIERS)."""
    got = planner.last_costs()[2][:, COLLISION]
    want = solved.expect.term_costs[:, COLLISION]
    if planner.precision == "float64":
        np.testing.assert_allclose(got, want, rtol=COST_RTOL, atol=TERM_ATOL)
        return
    slope = collision_slope(chain, cfg, planner.joint_spheres, planner.world, solved.theta, solved.expect.dt2_s)
    bound = 2e-6 * np.abs(solved.expect.costs) + F32_DISTANCE_ROUNDING * slope + 1e-6
    bad = np.abs(got - want) > bound
    assert bad.sum() <= F32_OUTLIERS * len(got), (bad.sum(), (np.abs(got - want) / bound).max())


MANIPULABILITY = ref.TERM_NAMES.index("manipulability")


def check_rest_of_solve(planner, solved, manipulability_rtol=MANIPULABILITY_RTOL):
    """float64: S_n, S~_n and every per-term total against the reference (tests/conftest.py tolerances; the
    manipulability term's at ``manipulability_rtol``), and eq. 25 (weights, u*) on the kernel's own S~.
    (test_kernels.check_solve holds the weights and u* to the reference's own S~ instead: with obstacles S_n
    reaches 1e5 - 1e6, whose last-bit differences, through exp(-S~ / lambda) with lambda = 1, move a weight by more
    than its 1e-10 tolerance.)"""
    costs, compensated, terms, weights = planner.last_costs()
    e = solved.expect
    np.testing.assert_allclose(costs, e.costs, rtol=COST_RTOL)
    np.testing.assert_allclose(compensated, e.compensated, rtol=COST_RTOL)
    others = np.arange(terms.shape[1]) != MANIPULABILITY
    np.testing.assert_allclose(terms[:, others], e.term_costs[:, others], rtol=COST_RTOL, atol=TERM_ATOL)
    np.testing.assert_allclose(terms[:, MANIPULABILITY], e.term_costs[:, MANIPULABILITY], rtol=manipulability_rtol,
                               atol=TERM_ATOL)
    u_own, w_own, _, _ = ref.update(compensated, solved.u, solved.du, planner.cfg)
    np.testing.assert_allclose(weights, w_own, atol=WEIGHT_ATOL)
    np.testing.assert_allclose(planner.last_u_star(), u_own, atol=U_ATOL)
    assert solved.result.e_cur == pytest.approx(e.e_cur, rel=1e-9, abs=1e-12)
    assert solved.result.dt2_s == pytest.approx(e.dt2_s, rel=1e-9)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("method", list(METHOD_OVERRIDES))
@pytest.mark.parametrize("fusion", FUSIONS)
def test_collision_term_matches_reference(device, precision, method, fusion, chain, rng):
    """On fresh random states and worlds of 1 to 12 obstacles next to the arm (moving, every kind), the kernels'
    collision totals per sample match the reference's (check_collision_term), and the whole solve still matches
    (check_rest_of_solve, float64)."""
    if method == "conventional" and fusion == "full":
        pytest.skip("fusion 'full' differs from 'on' only for single-instance sampling")
    cfg = load_config(overrides=[*METHOD_OVERRIDES[method], f'mppi.kernels.fusion="{fusion}"',
                                 f'mppi.kernels.precision="{precision}"', "mppi.samples=64"])
    planner = Planner(cfg, chain, device)
    active = 0
    for _ in range(3):
        q = rng.uniform(chain.lower_rad, chain.upper_rad)
        rows = world_near_arm(chain, planner.joint_spheres, q, rng, int(rng.integers(1, 13)))
        solved = solve_with_world(planner, chain, cfg, rng, rows, q)
        check_collision_term(planner, chain, cfg, solved)
        active += np.count_nonzero(solved.expect.term_costs[:, COLLISION])
        if precision == "float64":  # and the rest of the solve, with the term in S_n
            check_rest_of_solve(planner, solved)
    assert active > cfg.mppi.samples  # the term acted in many samples


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_collision_term_with_a_full_world(device, precision, chain, rng):
    """W_MAX = 64 obstacles around the arm: the term matches the reference."""
    cfg = load_config(overrides=[f'mppi.kernels.precision="{precision}"', "mppi.samples=32"])
    planner = Planner(cfg, chain, device)
    q = rng.uniform(chain.lower_rad, chain.upper_rad)
    rows = world_near_arm(chain, planner.joint_spheres, q, rng, W_MAX)
    solved = solve_with_world(planner, chain, cfg, rng, rows, q)
    check_collision_term(planner, chain, cfg, solved)
    assert planner.world.count == W_MAX and np.all(solved.expect.term_costs[:, COLLISION] > 0)


@pytest.mark.parametrize("device", DEVICES)
def test_moving_obstacle_is_predicted_at_p_plus_vt(device, chain, rng):
    """A sphere moving at v: the collision term of step k equals that of a resting sphere placed at p + v t_k
    (each step's own prediction), for every evaluated step; the obstacle starts clear of the arm's margin and
    only its predicted motion brings it in, so the term is 0 with v = 0."""
    cfg = load_config(overrides=["mppi.samples=8", 'horizon.mode="fixed"', "horizon.fixed_dt2_s=0.05",
                                 # on CUDA too: p + v t_k and p' differ by rounding
                                 'mppi.kernels.precision="float64"'])
    planner = Planner(cfg, chain, device)
    q, dq = np.asarray(READY_Q), np.zeros(chain.dof)
    centres = ref.arm_sphere_centres(chain, planner.joint_spheres, q)
    hand = int(np.argmax(centres[:, 0]))  # the sphere farthest out along x
    start = centres[hand] + np.array([0.0, 0.0, 0.5])  # 0.5 m above it, radius 0.1: far beyond the margin
    v = np.array([0.0, 0.0, -1.2])  # downwards; reaches the arm within the 0.554 s horizon
    goal_pos, goal_rot = ref.forward_kinematics(chain, q)[1], ref.forward_kinematics(chain, q)[0]

    def per_step(rows):
        planner.set_world(np.array(rows).reshape(-1, ROW), 1)
        planner.reset()
        planner.solve(q, dq, goal_pos, goal_rot)
        return planner.buffers.terms.numpy()[:, :, COLLISION].copy()

    moving = per_step([row(1, 0, start, (0.1, 0, 0), velocity=v)])
    assert np.all(per_step([row(1, 0, start, (0.1, 0, 0))]) == 0.0)
    t = planner.buffers.step_time.numpy()
    evaluated = np.flatnonzero(ref.strided_weights(cfg) > 0)
    hit = [k for k in evaluated if moving[0, k] > 0]
    assert len(hit) >= 3 and moving[0, 0] == 0.0
    for k in hit:
        resting = per_step([row(1, 0, start + v * t[k], (0.1, 0, 0))])
        np.testing.assert_allclose(moving[:, k], resting[:, k], rtol=1e-12)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("parallel", PARALLEL)
def test_empty_world_costs_exactly_nothing(device, precision, parallel, chain, rng):
    """With no obstacles the collision term is exactly 0 and every solve is bit-equal to the same solve with
    cost.collision.enabled = false; a world that is later emptied again costs nothing again (either path of
    cost.collision.parallel)."""
    plans = {on: Planner(load_config(overrides=[f"cost.collision.enabled={on}", f'mppi.kernels.precision="{precision}"',
                                                f'cost.collision.parallel="{parallel}"']),
                         chain, device) for on in ("true", "false")}
    assert plans["true"].buffers.collision.on == 1 and plans["false"].buffers.collision.on == 0
    q, dq = rng.uniform(chain.lower_rad, chain.upper_rad), rng.normal(0.0, 0.3, chain.dof)
    rows = world_near_arm(chain, plans["true"].joint_spheres, q, rng, 8)
    for i, world in enumerate([np.zeros((0, ROW)), np.zeros((0, ROW)), rows, np.zeros((0, ROW))]):
        out = {}
        u = rng.normal(0.0, 1.0, chain.dof)  # the same warm start for both (u* of a world differs)
        for name, p in plans.items():
            p.set_world(world, i)
            p.set_warm_start(u)
            res = p.solve(q, dq, np.array([0.5, 0.0, 0.5]), DOWN)
            out[name] = (res, p.last_costs(), p.last_samples(), p.buffers.terms.numpy())
        stages = [s.name for s in plans["true"].stages()]
        assert ("collision" in stages) == (parallel == "on" and len(world) > 0)
        if len(world):  # with obstacles the term acts, and only where it is on
            assert np.all(out["true"][1][2][:, COLLISION] > 0) and np.all(out["false"][1][2][:, COLLISION] == 0)
            continue
        assert np.all(out["true"][3][:, :, COLLISION] == 0.0)
        np.testing.assert_array_equal(out["true"][0].ddq, out["false"][0].ddq)
        assert out["true"][0][1:] == out["false"][0][1:]
        for a, b in zip(out["true"][1], out["false"][1], strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(out["true"][2], out["false"][2])


@pytest.mark.parametrize("precision", PRECISIONS)
def test_fused_solve_with_a_world_is_bit_equal_to_unfused_on_the_cpu(precision, chain, rng):
    """With obstacles, fusion "on" and "off" still give bit-equal costs, terms and u* on the CPU."""
    plans = {f: Planner(load_config(overrides=[f'mppi.kernels.fusion="{f}"', f'mppi.kernels.precision="{precision}"']),
                        chain, "cpu") for f in ("off", "on")}
    for _ in range(3):
        q, dq = rng.uniform(chain.lower_rad, chain.upper_rad), rng.normal(0.0, 0.3, chain.dof)
        rows = world_near_arm(chain, plans["on"].joint_spheres, q, rng, int(rng.integers(1, 10)))
        out = {}
        for f, p in plans.items():
            p.set_world(rows, 1)
            res = p.solve(q, dq, np.array([0.4, 0.2, 0.6]), DOWN)
            out[f] = (res.ddq, *p.last_costs(), p.buffers.terms.numpy())
        assert np.any(out["on"][3][..., COLLISION] > 0)  # (N, K, terms)
        for a, b in zip(out["on"], out["off"], strict=True):
            np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------- the two paths: inline and the parallel stage

def crowded_world(chain, spheres, q, rng, count):
    """world_near_arm's ``count`` obstacles plus one still sphere overlapping an arm sphere of a joint that the
    first obstacle's contact is not on: every world has contacts on at least two joints (and near pairs on
    others, moving obstacles, every kind). Returns the rows and, at q, the joints with a pair within the margin
    and those with a pair in contact."""
    rows = world_near_arm(chain, spheres, q, rng, count)
    centres = ref.arm_sphere_centres(chain, spheres, np.asarray(q))
    first = np.flatnonzero(ref.obstacle_distance(centres, spheres.radius, 0, rows[0, 2:5], rows[0, 5:9],
                                                 rows[0, 9:12]) < 0)
    others = np.flatnonzero(~np.isin(spheres.joint, spheres.joint[first]))
    s = int(rng.choice(others if len(others) else len(spheres.radius)))  # (none: the first touches every joint)
    extra = row(count + 1, 0, centres[s] + 0.5 * spheres.radius[s] * unit(rng.normal(size=3)), (0.03, 0, 0))
    rows = np.vstack([rows, extra])
    assert check_rows(rows) is None
    near, contact = set(), set()
    for r in rows:
        d = ref.obstacle_distance(centres, spheres.radius, int(r[1]), r[2:5], r[5:9], r[9:12])
        near |= set(spheres.joint[d < 0.05].tolist())
        contact |= set(spheres.joint[d < 0].tolist())
    return rows, near, contact


def reference_steps(planner, chain, cfg, solved):
    """The NumPy twin's collision term of every (sample, step), discounted and strided as eq. 18 sums it:
    gamma^(k+1) stride_w(k) collision(x_k) (0 off the stride)."""
    t = ref.step_times(solved.expect.dt2_s, cfg)
    w = ref.strided_weights(cfg) * cfg.mppi.discount ** np.arange(1, cfg.mppi.steps + 1)
    return ref.collision_cost(chain, planner.joint_spheres, planner.world, solved.theta, t, cfg) * w


def kernel_steps(planner):
    return planner.buffers.terms.numpy()[:, :, COLLISION].astype(np.float64)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("parallel", PARALLEL)
@pytest.mark.parametrize("method", list(ALL_METHODS))
def test_both_paths_match_reference_per_step(device, parallel, method, chain, rng):
    """float64: each (sample, step)'s collision term, computed inline or by the collision stage, equals the NumPy
    twin's (to 1e-10 relative, 1e-9 absolute: a float32 port or a 1e-6 systematic error fails) on fresh random
    states and worlds (every kind, moving, contacts on two joints or more, near pairs on more), for each sampling
    method; the collision stage is in the solve exactly when the path is "on"."""
    cfg = load_config(overrides=[*ALL_METHODS[method], f'cost.collision.parallel="{parallel}"',
                                 'mppi.kernels.precision="float64"', "mppi.samples=48"])
    planner = Planner(cfg, chain, device)
    assert planner.collision_parallel == (parallel == "on")
    evaluated = ref.strided_weights(cfg) > 0
    for _ in range(2):
        q = rng.uniform(chain.lower_rad, chain.upper_rad)
        rows, near, contact = crowded_world(chain, planner.joint_spheres, q, rng, int(rng.integers(4, 13)))
        assert len(contact) >= 2 and len(near) >= len(contact)
        solved = solve_with_world(planner, chain, cfg, rng, rows, q)
        assert ("collision" in [s.name for s in planner.stages()]) == (parallel == "on")
        got, want = kernel_steps(planner), reference_steps(planner, chain, cfg, solved)
        np.testing.assert_allclose(got, want, rtol=COST_RTOL, atol=TERM_ATOL)
        assert np.all(got[:, ~evaluated] == 0.0) and np.count_nonzero(want) > want.shape[0]  # the term acts
        check_rest_of_solve(planner, solved)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("method", list(METHOD_OVERRIDES))
def test_parallel_stage_float32_matches_reference(device, method, chain, rng):
    """float32, the collision stage: the per-sample collision totals match the twin within the float32 bound of
    check_collision_term."""
    cfg = load_config(overrides=[*METHOD_OVERRIDES[method], 'cost.collision.parallel="on"',
                                 'mppi.kernels.precision="float32"', "mppi.samples=64"])
    planner = Planner(cfg, chain, device)
    for _ in range(2):
        q = rng.uniform(chain.lower_rad, chain.upper_rad)
        rows, _, _ = crowded_world(chain, planner.joint_spheres, q, rng, int(rng.integers(4, 13)))
        solved = solve_with_world(planner, chain, cfg, rng, rows, q)
        check_collision_term(planner, chain, cfg, solved)
        assert np.count_nonzero(solved.expect.term_costs[:, COLLISION]) > cfg.mppi.samples // 2


def same_solve_both_paths(chain, device, overrides, rng, counts, collision_lanes=None):
    """Two planners, cost.collision.parallel off and on, given the same states, warm starts and worlds of
    ``counts`` obstacles in turn (worlds of one crowded draw, cut to each count): per solve, both planners' per-step
    collision terms, costs and u*, and the on planner's stage names."""
    plans = {par: Planner(load_config(overrides=[*overrides, f'cost.collision.parallel="{par}"']), chain, device)
             for par in PARALLEL}
    if collision_lanes is not None:
        plans["on"].collision_lanes = collision_lanes
    q = rng.uniform(chain.lower_rad, chain.upper_rad)
    rows, _, _ = crowded_world(chain, plans["on"].joint_spheres, q, rng, max(counts))
    out = []
    for count in counts:
        dq = rng.normal(0.0, 0.5, chain.dof)
        u = rng.normal(0.0, 1.0, plans["on"].control_len)
        _, _, goal_pos, goal_rot, _ = random_problem(chain, rng)
        solve = {}
        for par, p in plans.items():
            p.set_world(rows[:count], count)
            p.set_warm_start(u)
            res = p.solve(q, dq, goal_pos, goal_rot)
            solve[par] = (kernel_steps(p), p.last_costs()[0], res.ddq)
        out.append((count, solve, [s.name for s in plans["on"].stages()]))
    return plans, out


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("method", list(ALL_METHODS))
@pytest.mark.parametrize("fusion", FUSIONS)
def test_parallel_path_equals_inline_path(device, method, fusion, chain, rng):
    """float64: the collision stage gives the inline path's per-step terms to 1e-12 relative (the CPU runs a block
    as one lane, which adds the very numbers the inline path adds in its order: bit-equal there), and so the same
    costs and u*; with fusion off, on and full and every method; worlds of 1, 8 and 16 obstacles (cut from one
    crowded world)."""
    if method != "single_instance" and fusion == "full":
        pytest.skip("fusion 'full' differs from 'on' only for single-instance sampling")
    _, out = same_solve_both_paths(chain, device, [*ALL_METHODS[method], f'mppi.kernels.fusion="{fusion}"',
                                                   'mppi.kernels.precision="float64"', "mppi.samples=40"], rng,
                                   [1, 8, 16])
    for count, solve, names in out:
        (on_steps, on_costs, on_u), (off_steps, off_costs, off_u) = solve["on"], solve["off"]
        assert "collision" in names and np.count_nonzero(off_steps) > 0, count
        if device == "cpu":
            np.testing.assert_array_equal(on_steps, off_steps)
            np.testing.assert_array_equal(on_u, off_u)
        else:
            np.testing.assert_allclose(on_steps, off_steps, rtol=1e-12, atol=0)
            np.testing.assert_allclose(on_costs, off_costs, rtol=1e-12)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("graph", ["off", "on"])
@pytest.mark.parametrize("method", ["single_instance", "conventional"])
def test_count_changing_between_solves(device, graph, method, chain, rng):
    """cost.collision.parallel on, the world going 0 -> 5 -> 0 -> 16 -> 0 -> 5 obstacles between solves, with
    graphs on (one per stage list, both captured after the first solve, then replayed) and off: every solve's
    per-step terms match the twin (float64), a solve without obstacles has no collision stage and a zero term,
    and one with obstacles has the stage."""
    cfg = load_config(overrides=[*METHOD_OVERRIDES[method], 'cost.collision.parallel="on"',
                                 f'mppi.kernels.graph="{graph}"',
                                 'mppi.kernels.precision="float64"', "mppi.samples=32"])
    planner = Planner(cfg, chain, device)
    q = rng.uniform(chain.lower_rad, chain.upper_rad)
    rows, _, _ = crowded_world(chain, planner.joint_spheres, q, rng, 15)
    for i, count in enumerate((0, 5, 0, 16, 0, 5)):
        solved = solve_with_world(planner, chain, cfg, rng, rows[:count], q)
        if i == 0:
            assert set(planner.graphs) == ({False, True} if graph == "on" else set())
            graphs = dict(planner.graphs)
        assert planner.world.count == count
        assert ("collision" in [s.name for s in planner.stages()]) == (count > 0)
        got, want = kernel_steps(planner), reference_steps(planner, chain, cfg, solved)
        np.testing.assert_allclose(got, want, rtol=COST_RTOL, atol=TERM_ATOL)
        assert (np.count_nonzero(got) > 0) == (count > 0), count
        check_rest_of_solve(planner, solved)
    assert planner.graphs == graphs  # replayed, never captured again


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("method", list(ALL_METHODS))
def test_no_obstacles_no_collision_work(device, method, chain, rng, monkeypatch):
    """cost.collision.parallel on: a solve with an empty world issues exactly the kernels of the inline planner's
    solve (no collision stage, no extra launch); with obstacles it adds the collision kernel, once, before the
    cost. Graphs off: a replayed graph launches nothing through wp.launch, so only plain launches can be counted
    (the graphs' own replay is checked above)."""
    from tests.test_sampling_methods import LaunchRecorder

    plans = {par: Planner(load_config(overrides=[*ALL_METHODS[method], f'cost.collision.parallel="{par}"',
                                                 'mppi.kernels.graph="off"']), chain, device) for par in PARALLEL}
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    for p in plans.values():  # the first solve of a goal also solves its q* (mppi.goal_ik.mode): not timed here
        p.solve(q, dq, goal_pos, goal_rot)
    recorder = LaunchRecorder(monkeypatch)
    launched = {}
    for par, p in plans.items():
        p.solve(q, dq, goal_pos, goal_rot)
        launched[par] = recorder.take()
    assert launched["on"] == launched["off"]
    assert [s.kernels for s in plans["on"].stages()] == [s.kernels for s in plans["off"].stages()]
    p = plans["on"]
    p.set_world(world_near_arm(chain, p.joint_spheres, q, rng, 3), 1)
    p.solve(q, dq, goal_pos, goal_rot)
    with_world = recorder.take()
    stage = next(s for s in p.stages() if s.name == "collision")
    extra = [k for k in with_world if k not in launched["off"]]
    assert extra == list(stage.kernels) and len(with_world) == len(launched["off"]) + 1
    names = [s.name for s in p.stages()]
    assert names.index("collision") == names.index("cost") - 1


@pytest.mark.parametrize("device", DEVICES)
def test_parallel_auto_is_on_for_cuda_only(device, chain):
    """cost.collision.parallel "auto" (the default): the stage on CUDA, inline on the CPU; "on" and "off" as
    given; neither when the term is off."""
    cfg = load_config()
    assert cfg.cost.collision.parallel == "auto"
    assert Planner(cfg, chain, device).collision_parallel == (device != "cpu")
    for par in PARALLEL:
        assert Planner(load_config(overrides=[f'cost.collision.parallel="{par}"']), chain,
                       device).collision_parallel == (par == "on")
    off = Planner(load_config(overrides=['cost.collision.parallel="on"', "cost.collision.enabled=false"]), chain,
                  device)
    assert not off.collision_parallel
    off.set_world(world_near_arm(chain, arm_spheres(load_config()), np.asarray(READY_Q), np.random.default_rng(0),
                                 2), 1)
    assert "collision" not in [s.name for s in off.stages()]


def predicted_collision(chain, cfg, spheres, world, q, dq, u_star, dt2):
    """The collision cost (eq. 18's discounted, strided sum) of the single rollout that holds u* (eq. 16)."""
    t = ref.step_times(dt2, cfg)
    theta, _ = ref.rollout(q, dq, u_star[None, :], t)
    w = ref.strided_weights(cfg) * cfg.mppi.discount ** np.arange(1, cfg.mppi.steps + 1)
    return float(ref.collision_cost(chain, spheres, world, theta, t, cfg)[0] @ w)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("settings, bound", [("paper", 0.25), ("defaults", 0.6)])
def test_solve_steers_around_an_obstacle_only_with_the_term_on(device, settings, bound, chain):
    """From the ready pose, moving towards a goal 0.3 m along +y, with a 6 cm sphere 0.2 m along +y on the flange's
    straight path: with cost.collision on, the u* of each of 6 seeds predicts a lower collision cost (eq. 18's sum
    over the rollout that holds u*) than the same solve (same samples) with the term off, on average less than
    ``bound`` of it. With the paper's settings (best-sample update) dev measured 0.04 to 0.07 of it; with the
    defaults 0.40 to 0.50: the informed samples and the guide head straight for q*, through the sphere, and the
    relative lambda averages them in. With the term off both solves are the same and this fails."""
    base = list(PAPER_SETTINGS) if settings == "paper" else []
    q = np.asarray(READY_Q, dtype=float)
    rot, pos = ref.forward_kinematics(chain, q)
    goal_pos = pos + np.array([0.0, 0.3, 0.0])
    dq = np.zeros(chain.dof)
    dq[0] = 0.3  # joint 1 already swings the flange towards +y at about 0.09 m/s
    rows = np.array([row(1, 0, pos + np.array([0.0, 0.2, 0.0]), (0.06, 0, 0))])
    ratios = []
    for seed in range(6):
        plans = {on: Planner(load_config(overrides=[*base, f"cost.collision.enabled={on}", f"mppi.seed={seed}"]),
                             chain, device) for on in ("true", "false")}
        spheres = plans["true"].joint_spheres
        cost = {}
        for on, p in plans.items():
            p.set_world(rows, 1)
            res = p.solve(q, dq, goal_pos, rot)
            cost[on] = predicted_collision(chain, p.cfg, spheres, plans["true"].world, q, dq, res.ddq, res.dt2_s)
        assert cost["false"] > 0.0
        assert cost["true"] < cost["false"], (seed, cost)
        ratios.append(cost["true"] / cost["false"])
    assert np.mean(ratios) < bound, ratios


# --------------------------------------------------------------------------------------------------- the config


@pytest.mark.parametrize("field,value,valid", [
    ("enabled", "1", "true or false"),
    ("weight", -1.0, ">= 0"),
    ("margin_m", 0.0, "(0.0, 1.0]"),
    ("margin_m", 2.0, "(0.0, 1.0]"),
    ("contact_cost", float("nan"), ">= 0"),
    ("spheres", 3, "link spheres file"),
    ("parallel", "fast", "one of ('auto', 'off', 'on')"),
    ("parallel", True, "one of ('auto', 'off', 'on')"),
])
def test_bad_collision_settings_name_the_field(field, value, valid):
    """Each bad cost.collision value is a ConfigError naming the field and what would be valid."""
    text = f'"{value}"' if isinstance(value, str) else ("nan" if value != value else repr(value))
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[f"cost.collision.{field}={text}"])
    assert f"cost.collision.{field}" in str(err.value) and valid in str(err.value)


def test_a_spheres_file_that_does_not_exist_is_refused(tmp_path):
    """cost.collision.spheres naming a missing file fails at planner construction with the path named."""
    from shared.errors import ModelError

    with pytest.raises(ModelError, match="missing.json"):
        arm_spheres(load_config(overrides=[f'cost.collision.spheres="{tmp_path / "missing.json"}"']))


def test_collision_term_with_several_lanes_per_block():
    """Warp's CPU blocks on (as CUDA runs the fused kernels: the rollout's steps split over the lanes of a block,
    the per-term sums combined by tile reductions): the collision totals of fusion "full", "on" and "off",
    single-instance and conventional, float64 and float32, match the reference on worlds next to the arm. In a
    subprocess: the option changes how every kernel is compiled."""
    code = (
        "import warp as wp; wp.config.enable_cpu_blocks = True\n"
        "import numpy as np\n"
        "from shared.config import load_config\n"
        "from shared.arms.fr3 import FR3\n"
        "from solver_side.planner import Planner\n"
        "from tests.test_collision_cost import check_collision_term, solve_with_world, world_near_arm, COLLISION\n"
        "chain = FR3().kinematic_chain()\n"
        "rng = np.random.default_rng(21)\n"
        "runs = [('single_instance', 'full', 'float64'), ('single_instance', 'on', 'float64'),\n"
        "        ('single_instance', 'off', 'float64'), ('conventional', 'on', 'float64'),\n"
        "        ('single_instance', 'full', 'float32')]\n"
        "for method, fusion, precision in runs:\n"
        "    cfg = load_config(overrides=[f'mppi.method=\"{method}\"', f'mppi.kernels.fusion=\"{fusion}\"',\n"
        "                                 f'mppi.kernels.precision=\"{precision}\"', 'mppi.kernels.block_dim=32',\n"
        "                                 'mppi.kernels.rollout_block_dim=32', 'mppi.samples=40', 'mppi.steps=40',\n"
        "                                 'mppi.coarse_steps=8'])\n"
        "    planner = Planner(cfg, chain, 'cpu')\n"
        "    assert planner.buffers.rollout_lanes == 64\n"
        "    for _ in range(2):\n"
        "        q = rng.uniform(chain.lower_rad, chain.upper_rad)\n"
        "        solved = solve_with_world(planner, chain, cfg, rng, world_near_arm(chain, planner.joint_spheres, q,\n"
        "                                  rng, 10), q)\n"
        "        check_collision_term(planner, chain, cfg, solved)\n"
        "        assert np.count_nonzero(solved.expect.term_costs[:, COLLISION]) > 0\n"
        "print('ok')\n")
    run_python_ok(code)


def test_parallel_stage_with_several_lanes_per_block():
    """Warp's CPU blocks on (as CUDA runs the collision stage: a block per state, its lanes splitting the
    obstacles, one tile reduction): float64, the stage's per-step terms equal the inline path's to 1e-12 relative
    and its costs too, every method, the world going 0 -> 5 -> 0 -> 16, with the planner's 32 lanes, a lane per
    obstacle slot (64) and 8 lanes (each lane then takes every 8th obstacle); float32 within the per-sample bound
    of the twin. In a subprocess: the option changes how every kernel is compiled."""
    code = (
        "import warp as wp; wp.config.enable_cpu_blocks = True\n"
        "import numpy as np\n"
        "from shared.config import load_config\n"
        "from shared.arms.fr3 import FR3\n"
        "from solver_side.planner import Planner\n"
        "from tests.test_collision_cost import (ALL_METHODS, check_collision_term, crowded_world,\n"
        "                                       same_solve_both_paths, solve_with_world)\n"
        "chain = FR3().kinematic_chain()\n"
        "rng = np.random.default_rng(23)\n"
        "small = ['mppi.samples=24', 'mppi.steps=40', 'mppi.coarse_steps=8']\n"
        "for method, lanes in (('single_instance', None), ('single_instance', 8), ('conventional', 64),\n"
        "                      ('spline', 8)):\n"
        "    plans, out = same_solve_both_paths(chain, 'cpu', [*ALL_METHODS[method],\n"
        "                                       'mppi.kernels.precision=\"float64\"',\n"
        "                                       *small], rng, [0, 5, 0, 16], collision_lanes=lanes)\n"
        "    assert plans['on'].collision_lanes == (lanes or 32) and plans['on'].collision_parallel\n"
        "    split = 0\n"
        "    for count, solve, names in out:\n"
        "        (on_steps, on_costs, _), (off_steps, off_costs, _) = solve['on'], solve['off']\n"
        "        assert ('collision' in names) == (count > 0)\n"
        "        assert (np.count_nonzero(off_steps) > 0) == (count > 0)\n"
        "        np.testing.assert_allclose(on_steps, off_steps, rtol=1e-12, atol=0)\n"
        "        np.testing.assert_allclose(on_costs, off_costs, rtol=1e-12)\n"
        "        split += int(not np.array_equal(on_steps, off_steps))\n"
        "    assert split > 0  # the lanes really split the obstacles: the sums' order differs from inline\n"
        "cfg = load_config(overrides=['cost.collision.parallel=\"on\"', 'mppi.kernels.precision=\"float32\"',\n"
        "                             *small])\n"
        "planner = Planner(cfg, chain, 'cpu')\n"
        "q = rng.uniform(chain.lower_rad, chain.upper_rad)\n"
        "rows, _, _ = crowded_world(chain, planner.joint_spheres, q, rng, 12)\n"
        "check_collision_term(planner, chain, cfg, solve_with_world(planner, chain, cfg, rng, rows, q))\n"
        "print('ok')\n")
    run_python_ok(code)


def test_bench_solver_times_obstacle_counts(tmp_path):
    """scripts/bench_solver.py --obstacles 0 4 --collision-ab off on times ours with each world and each
    cost.collision.parallel setting (interleaved), writes each one's timings, its ratio to the first count, how
    many pairs of its world lie within the margin, which path ran and its stages ("collision" only for "on" with
    obstacles); a single count, one above W_MAX, or --collision-ab with one setting or without --obstacles is
    refused naming the flag. No timing is asserted."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    script = str(root / "scripts" / "bench_solver.py")
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = tmp_path / "bench.json"
    cmd = [sys.executable, script, "--device", "cpu", "--methods", "ours", "--no-sweep", "--solves", "3", "--warmup",
           "1", "--stage-solves", "1", "--obstacles", "0", "4", "--collision-ab", "off", "on", "--json", str(out)]
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = json.loads(out.read_text())
    res = data["obstacles"]["float64"]  # the first setting's
    assert sorted(res) == ["0", "4"] and res["0"]["ratio_p50"] == 1.0 and res["4"]["solves"] == 3
    assert res["0"]["pairs_within_margin_at_ready"] == 0 < res["4"]["pairs_within_margin_at_ready"]
    ab = data["collision_ab"]["float64"]
    assert sorted(ab) == ["off", "on"] and ab["off"] == res
    assert {r["collision_path"] for r in ab["off"].values()} == {"inline"}
    assert {r["collision_path"] for r in ab["on"].values()} == {"parallel"}
    assert "collision" in ab["on"]["4"]["stages"] and "cost" in ab["on"]["4"]["stages"]
    assert "collision" not in ab["on"]["0"]["stages"] and "collision" not in ab["off"]["4"]["stages"]
    assert "obstacles 0 / 4" in proc.stdout and "on=parallel" in proc.stdout and "off=inline" in proc.stdout
    for bad, flag in ((["--obstacles", "4"], "--obstacles"), (["--obstacles", "0", "65"], "--obstacles"),
                      (["--obstacles", "0", "4", "--collision-ab", "on"], "--collision-ab"),
                      (["--collision-ab", "off", "on"], "--collision-ab")):
        proc = subprocess.run([sys.executable, script, "--device", "cpu", *bad], cwd=root, env=env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2 and flag in proc.stderr, bad
