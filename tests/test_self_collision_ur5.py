"""The UR5's self-collision network (eq. 34): its shipped weights and quality, the exact labels against MuJoCo's
contacts, the Warp forward pass against NumPy for 6 joints, and the UR5 planner that loads and uses it."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from shared.arms import build_arm
from shared.config import load_config
from shared.errors import ConfigError, ModelError
from shared.self_collision import WEIGHTS_PATH, CollisionChecker, SelfCollisionNet, weights_path
from shared.arms.ur5 import JOINTS, START_Q, UR5
from solver_side import reference as ref
from solver_side.kernels import kernel_set
from solver_side.planner import Planner
from tests.conftest import PRECISIONS, planner_guide, warp_devices
from tests.test_kernels import check_solve

DEVICES = warp_devices()
# the elbow folded back (pi - 0.1 rad): the forearm in the upper arm's neighbours (tests/test_ur5.py)
FOLDED_Q = np.array([0.0, -math.pi / 2, math.pi - 0.1, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def arm() -> UR5:
    return UR5()


@pytest.fixture(scope="module")
def net() -> SelfCollisionNet:
    return SelfCollisionNet.load(weights_path("ur5"))


@pytest.fixture(scope="module")
def checker(arm) -> CollisionChecker:
    return CollisionChecker(arm)


def uniform(arm, rng, n):
    return rng.uniform(arm.limits.lower_rad, arm.limits.upper_rad, size=(n, arm.dof))


def ur5_planner(*overrides: str) -> Planner:
    cfg = load_config(overrides=['model.robot="ur5"', *overrides])
    return Planner(cfg, build_arm(cfg.model).kinematic_chain(), "cpu")


def test_each_arm_has_its_weights_file():
    """The FR3 keeps shared/data/self_collision.npz (a 7-input network recording no arm); the UR5's is
    ur5_self_collision.npz; a name that cannot be a file's is a ModelError."""
    assert weights_path("fr3") == WEIGHTS_PATH and WEIGHTS_PATH.name == "self_collision.npz"
    assert weights_path("ur5") == WEIGHTS_PATH.with_name("ur5_self_collision.npz")
    fr3 = SelfCollisionNet.load()
    assert fr3.w1.shape[0] == 7 and "arm" not in fr3.metrics
    with pytest.raises(ModelError, match="arm name"):
        weights_path("../fr3")


def test_shipped_network_meets_its_recorded_quality(net):
    """The UR5's weights take its 6 joints and record, on 100000 held-out uniform configurations, recall >= 0.99
    and accuracy >= 0.92 (17 % of them collide; docs/self_collision.md)."""
    assert net.metrics["arm"] == "ur5" and tuple(net.metrics["joints"]) == JOINTS
    assert net.w1.shape == (6, net.hidden) and net.w2.shape == (net.hidden, 2) and 0.0 < net.threshold < 1.0
    held_out = net.metrics["held_out_uniform"]
    assert held_out["samples"] >= 50_000 and held_out["colliding_fraction"] > 0.1
    assert held_out["recall_colliding"] >= 0.99 and held_out["accuracy"] >= 0.92


def test_network_on_fresh_configurations_against_exact_distances(net, checker, arm, rng):
    """On fresh uniform configurations the network finds >= 97 % of the exactly colliding ones."""
    qs = uniform(arm, rng, 3000)
    colliding = checker.distances(qs) < 0.0
    found = net.colliding(qs)
    assert colliding.sum() > 300
    assert (found & colliding).sum() / colliding.sum() >= 0.97
    assert np.mean(found == colliding) >= 0.9


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_network_kernel_matches_numpy_forward_pass(net, arm, rng, device, precision):
    """The Warp forward pass, built for 6 joints, equals the NumPy one to 1e-5 on random configurations (inside
    and beyond the limits), in either precision."""
    qs = np.concatenate([uniform(arm, rng, 500), uniform(arm, rng, 100) * 1.3])
    sc = kernel_set(precision).self_collision
    got = sc.collision_probability(sc.make_net_params(net, 6, device), qs, device)
    np.testing.assert_allclose(got, net.probability(qs), atol=1e-5)


def test_exact_labels_agree_with_mujoco_contacts(checker, arm, rng):
    """Configurations clearly penetrating (< -5 mm) give MuJoCo contacts; clearly free ones (> 5 mm) give none:
    the checker collides the meshes' convex hulls, as MuJoCo does (with the triangle meshes themselves, coal
    reports overlapping meshes as touching, and this fails)."""
    m = arm.mujoco_model()
    d = mujoco.MjData(m)
    qs = uniform(arm, rng, 1500)
    dist = checker.distances(qs)
    checked = colliding = 0
    for q, dq in zip(qs, dist, strict=True):
        if abs(dq) < 0.005:
            continue
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        assert (d.ncon > 0) == (dq < 0), (q, dq, d.ncon)
        checked += 1
        colliding += dq < 0
    assert checked > 1000 and colliding > 100


def test_checker_pairs_leave_out_srdf_and_adjacent_links(checker, arm):
    """The pairs ur5.srdf disables and adjacent links (ee_link is fixed to wrist 3, the child of wrist 2) are not
    checked; the base against the forearm and the flange against the forearm are."""
    ignored = {frozenset(p) for p in arm.ignored_collision_pairs()}
    assert not any(frozenset(p) in ignored for p in checker.link_pairs)
    assert ("ee_link", "wrist_2_link") not in checker.link_pairs
    assert ("base_link", "forearm_link") in checker.link_pairs and ("ee_link", "forearm_link") in checker.link_pairs


def test_planner_loads_the_ur5_network_and_predicts_with_it():
    """model.robot = "ur5" alone keeps eq. 34 on; the planner loads the UR5's network, and its device copy calls
    the folded elbow colliding and START_Q free (as the NumPy pass does)."""
    planner = ur5_planner()
    assert planner.cfg.cost.self_collision.enabled and planner.net.metrics["arm"] == "ur5"
    qs = np.array([FOLDED_Q, START_Q])
    sc = planner.kernels.self_collision
    p = sc.collision_probability(planner.buffers.net_params, qs, "cpu")
    np.testing.assert_allclose(p, planner.net.probability(qs), atol=1e-5)
    assert p[0] >= planner.net.threshold > p[1]


def test_a_network_of_another_arm_is_refused_by_field():
    """The FR3's file given to the UR5, or the term on for the planar arm (no network), is a ConfigError naming
    the field."""
    with pytest.raises(ConfigError) as err:
        ur5_planner(f'cost.self_collision.network="{WEIGHTS_PATH}"')
    assert err.value.field == "cost.self_collision.network" and "'ur5'" in str(err.value)
    cfg = load_config(overrides=['model.robot="planar2"', "cost.self_collision.enabled=true"])
    with pytest.raises(ConfigError) as err:
        Planner(cfg, build_arm(cfg.model).kinematic_chain(), "cpu")
    assert err.value.field == "cost.self_collision.enabled" and "planar2" in str(err.value)


def test_self_collision_cost_changes_a_ur5_solve():
    """The elbow folding at 1 rad/s towards a goal only the folded, colliding pose reaches: with eq. 34 on, most
    samples pay the penalty and the solve brakes the elbow; with it off, none does and it folds on. goal_ik off,
    so that only the rollout cost differs, and the self-distance term off (it brakes that fold too)."""
    arm = UR5()
    goal_rot, goal_pos = ref.forward_kinematics(arm.kinematic_chain(), FOLDED_Q)
    q = np.array([0.0, -math.pi / 2, math.pi - 1.5, 0.0, 0.0, 0.0])
    dq = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    term = ref.TERM_NAMES.index("self_collision")
    elbow, hit = {}, {}
    for on in (True, False):
        planner = ur5_planner('mppi.goal_ik.mode="off"', f"cost.self_collision.enabled={str(on).lower()}",
                              "cost.self_distance.enabled=false")
        elbow[on] = planner.solve(q, dq, goal_pos, goal_rot).ddq[2]
        hit[on] = float(np.mean(planner.last_costs()[2][:, term] > 0.0))
    assert hit[True] > 0.3 and hit[False] == 0.0
    assert elbow[True] < 0.0 < elbow[False]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("fusion", ["auto", "full"])
def test_ur5_solve_matches_reference_where_the_network_collides(device, precision, fusion, net, arm, rng):
    """From starts the network calls colliding, where eq. 34 acts on many samples and steps, a UR5 solve (the
    network's first layer along the rollouts with fusion "auto" on the CPU; per predicted state with "full")
    matches the NumPy reference term by term (tests/test_kernels.py's check_solve)."""
    cfg = load_config(overrides=['model.robot="ur5"', f'mppi.kernels.precision="{precision}"',
                                 f'mppi.kernels.fusion="{fusion}"'])
    chain = arm.kinematic_chain()
    planner = Planner(cfg, chain, device)
    assert planner.per_state_net == (fusion == "full")
    term = ref.TERM_NAMES.index("self_collision")
    qs = uniform(arm, rng, 4000)
    # starts deep in what the network calls colliding (p >= 0.9, its threshold is lower): from one at the boundary
    # the samples can leave at once (SIMPPI_TEST_SEED=3522784335: 1 of 128 samples saw the term)
    deep = qs[net.probability(qs) >= max(0.9, net.threshold)][:3]
    assert len(deep) == 3
    for q in deep:
        dq = rng.normal(0.0, 0.3, arm.dof)
        goal_rot, goal_pos = ref.forward_kinematics(chain, uniform(arm, rng, 1)[0])
        u = rng.normal(0.0, 1.0, arm.dof)
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        du = planner.last_samples()
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net, guide=planner_guide(planner))
        assert np.count_nonzero(expect.term_costs[:, term]) > cfg.mppi.samples // 2  # the term really acts
        check_solve(planner, cfg, result, expect, u, du)


def test_ur5_goal_ik_scores_its_targets_with_the_ur5_network(net, arm, rng):
    """The goal-time target q* (mppi.goal_ik.mode, on by default), whose score and path check use eq. 34's network,
    equals reference.goal_ik with the UR5's network (float64): the same choice, candidates and network hits on the path,
    and a q* the network calls free; the network changes some restart's score (without it the scores differ)."""
    cfg = load_config(overrides=['model.robot="ur5"', 'mppi.kernels.precision="float64"', "mppi.goal_ik.restarts=32"])
    chain = arm.kinematic_chain()
    planner = Planner(cfg, chain, "cpu")
    acted = False
    for _ in range(3):
        while True:
            q_goal = rng.uniform(chain.lower_rad + 0.2, chain.upper_rad - 0.2)
            if not net.colliding(q_goal):
                break
        goal_rot, goal_pos = ref.forward_kinematics(chain, q_goal)
        q0 = uniform(arm, rng, 1)[0]
        planner.set_state(q0, np.zeros(arm.dof), goal_pos, goal_rot)
        planner.solve_goal_ik()
        got = planner.goal_target()
        expect = ref.goal_ik(chain, cfg, q0, goal_pos, goal_rot, planner.net)
        acted |= not np.array_equal(ref.goal_ik(chain, cfg, q0, goal_pos, goal_rot, None).scores, expect.scores)
        assert got.converged == expect.converged
        assert got.candidates == expect.candidates and got.path_hits == expect.path_hits
        if expect.converged:
            assert not net.colliding(got.q)
        if got.best == expect.best:
            np.testing.assert_allclose(got.q, expect.target, atol=1e-9)
        else:  # two restarts reached the same solution: their scores tie to rounding
            assert got.score == pytest.approx(float(expect.scores[expect.best]), rel=1e-9)
    assert acted and planner.net.metrics["arm"] == "ur5"
