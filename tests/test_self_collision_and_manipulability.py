"""The self-collision network (eq. 34) and manipulability (eq. 35): shipped weights, kernels vs NumPy, and both
against independent evidence (exact distances, MuJoCo contacts, Pinocchio's Jacobian)."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from shared.self_collision import CollisionChecker, SelfCollisionNet
from solver_side import reference as ref
from solver_side.kernels import kernel_set
from solver_side.kernels.kinematics import make_chain
from solver_side.kernels.manipulability import manipulability_of
from tests.conftest import PRECISIONS, warp_devices

DEVICES = warp_devices()


@pytest.fixture(scope="module")
def net() -> SelfCollisionNet:
    return SelfCollisionNet.load()


@pytest.fixture(scope="module")
def checker(model) -> CollisionChecker:
    return CollisionChecker(model)


def uniform(model, rng, n):
    return rng.uniform(model.limits.lower_rad, model.limits.upper_rad, size=(n, model.dof))


def test_shipped_network_meets_its_recorded_quality(net):
    """The shipped weights load, and their recorded held-out quality meets recall >= 0.99 and accuracy >= 0.97."""
    held_out = net.metrics["held_out_uniform"]
    assert held_out["samples"] >= 50_000
    assert held_out["recall_colliding"] >= 0.99 and held_out["accuracy"] >= 0.97
    assert net.w1.shape == (7, net.hidden) and net.w2.shape == (net.hidden, 2) and 0.0 < net.threshold < 1.0


def test_network_on_fresh_configurations_against_exact_distances(net, checker, model, rng):
    """On fresh uniform configurations the network finds >= 97 % of the exactly colliding ones."""
    qs = uniform(model, rng, 3000)
    colliding = checker.distances(qs) < 0.0
    found = net.colliding(qs)
    assert colliding.sum() > 100
    assert (found & colliding).sum() / colliding.sum() >= 0.97
    assert np.mean(found == colliding) >= 0.93


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_network_kernel_matches_numpy_forward_pass(net, model, rng, device, precision):
    """The Warp forward pass equals the NumPy one to 1e-5 on random configurations (inside and beyond limits),
    in either precision."""
    qs = np.concatenate([uniform(model, rng, 500), uniform(model, rng, 100) * 1.3])
    sc = kernel_set(precision).self_collision
    got = sc.collision_probability(sc.make_net_params(net, 7, device), qs, device)
    np.testing.assert_allclose(got, net.probability(qs), atol=1e-5)


def test_exact_labels_agree_with_mujoco_contacts(checker, model, rng):
    """Configurations clearly penetrating (< -5 mm) give MuJoCo contacts; clearly free ones (> 5 mm) give none."""
    m = model.mujoco_model()
    d = mujoco.MjData(m)
    qs = uniform(model, rng, 1500)
    dist = checker.distances(qs)
    checked = 0
    for q, dq in zip(qs, dist, strict=True):
        if abs(dq) < 0.005:
            continue
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        assert (d.ncon > 0) == (dq < 0), (q, dq, d.ncon)
        checked += 1
    assert checked > 1000


def test_checker_leaves_out_srdf_pairs(checker):
    """Adjacent and never-colliding link pairs of panda.srdf are not checked."""
    assert ("panda_link0", "panda_link1") not in checker.link_pairs
    assert ("panda_hand", "panda_link7") not in checker.link_pairs
    assert ("panda_link0", "panda_link7") in checker.link_pairs


def pinocchio_manipulability(model, qs):
    pm = model.pinocchio_model()
    pd = pm.createData()
    out = []
    for q in qs:
        jac = pin.computeFrameJacobian(pm, pd, q, model.frame_id(), pin.LOCAL_WORLD_ALIGNED)
        out.append(np.sqrt(np.linalg.det(jac @ jac.T)))
    return np.array(out)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_manipulability_kernel_matches_pinocchio(model, chain, rng, device, precision):
    """sqrt(det(J J^T)) from the kernel's Jacobian equals Pinocchio's frame Jacobian's: to 1e-10 in float64; in
    float32 to 1e-5 for the median configuration and 5e-4 for every one (ill-conditioned near singularities:
    over 20 000 uniform configurations on dev, p50 7.6e-8, p99 5.6e-6, max 2.0e-4: precision_report.py)."""
    qs = uniform(model, rng, 300)
    ks = kernel_set(precision)
    got = ks.manipulability.manipulability_of(ks.kinematics.make_chain(chain, device), qs, device)
    err = np.abs(got - pinocchio_manipulability(model, qs))
    if precision == "float64":
        assert err.max() < 1e-10
    else:
        assert np.median(err) < 1e-6 and err.max() < 5e-4


def test_reference_jacobian_matches_pinocchio_and_finite_differences(model, chain, rng):
    """The NumPy twin's Jacobian equals Pinocchio's, and both the finite-difference derivative of the pose."""
    q = uniform(model, rng, 1)[0]
    rot, pos, axes, origins = ref.forward_kinematics_with_joints(chain, q)
    jac = ref.jacobian(axes, origins, pos)
    pm = model.pinocchio_model()
    np.testing.assert_allclose(jac, pin.computeFrameJacobian(pm, pm.createData(), q, model.frame_id(),
                                                            pin.LOCAL_WORLD_ALIGNED), atol=1e-10)
    eps = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = eps
        rot2, pos2 = ref.forward_kinematics(chain, q + dq)
        np.testing.assert_allclose((pos2 - pos) / eps, jac[:3, j], atol=1e-5)
        skew = (rot2 @ rot.T - np.eye(3)) / eps  # [omega]x
        np.testing.assert_allclose([skew[2, 1], skew[0, 2], skew[1, 0]], jac[3:, j], atol=1e-5)


def test_singular_configuration_has_zero_manipulability(chain):
    """With the arm stretched straight up (joints 2, 4, 6 aligned... as far as limits allow) the manipulability is
    far below that of the ready pose, and a 2-joint chain has none at all."""
    from shared.arms.fr3 import READY_Q

    stretched = np.array([0.0, 0.0, 0.0, -0.1518, 0.0, 0.5445, 0.0])
    m = manipulability_of(make_chain(chain, "cpu"), np.array([READY_Q, stretched]), "cpu")
    assert m[1] < 0.3 * m[0]
    two = chain._replace(placement_rot=chain.placement_rot[:2], placement_pos_m=chain.placement_pos_m[:2],
                         axis=chain.axis[:2], lower_rad=chain.lower_rad[:2], upper_rad=chain.upper_rad[:2],
                         dq_max_rad_s=chain.dq_max_rad_s[:2])
    assert manipulability_of(make_chain(two, "cpu"), np.zeros((1, 2)), "cpu")[0] == 0.0
