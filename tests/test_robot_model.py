"""The FR3 model: MuJoCo, Pinocchio and the Warp kernel agree; the FR3 numbers are the ones in use."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from shared.errors import ModelError
from shared.arms.fr3 import ARM_JOINTS, READY_Q, FR3, joint_limits
from solver_side.kernels import kernel_set
from solver_side.kernels.kinematics import forward_kinematics, make_chain
from tests.conftest import PRECISIONS, warp_devices


def random_configurations(model: FR3, rng, n: int) -> np.ndarray:
    lim = model.limits
    return rng.uniform(lim.lower_rad, lim.upper_rad, size=(n, model.dof))


def rotation_angle_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle of a_i^T b_i for stacks of rotation matrices, from ||a_i - b_i||_F = 2 sqrt(2) sin(angle / 2)
    (well conditioned at small angles, unlike arccos of the trace, which turns a 1e-7 error into 4e-4 rad)."""
    d = np.linalg.norm(a - b, axis=(1, 2)) / (2.0 * np.sqrt(2.0))
    return 2.0 * np.arcsin(np.clip(d, 0.0, 1.0))


def pinocchio_poses(model: FR3, qs: np.ndarray):
    pm = model.pinocchio_model()
    pd = pm.createData()
    fid = model.frame_id()
    rots, poss = [], []
    for q in qs:
        pin.framesForwardKinematics(pm, pd, q)
        rots.append(pd.oMf[fid].rotation.copy())
        poss.append(pd.oMf[fid].translation.copy())
    return np.array(rots), np.array(poss)


def mujoco_poses(model: FR3, qs: np.ndarray):
    m = model.mujoco_model()
    d = mujoco.MjData(m)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "controlled_frame")
    rots, poss = [], []
    for q in qs:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        rots.append(d.site_xmat[site].reshape(3, 3).copy())
        poss.append(d.site_xpos[site].copy())
    return np.array(rots), np.array(poss)


@pytest.mark.parametrize("frame", ["panda_link8", "panda_hand_tcp"])
@pytest.mark.parametrize("device", warp_devices())
@pytest.mark.parametrize("precision", PRECISIONS)
def test_flange_pose_agrees_across_mujoco_pinocchio_and_warp(frame, device, precision, rng):
    """On 1000 random configurations within limits the frame pose agrees to 1e-6 m and 1e-6 rad, Warp's FK in
    either precision (float32 on dev: 3.7e-7 rad at most)."""
    model = FR3(frame=frame)
    qs = random_configurations(model, rng, 1000)
    r_pin, p_pin = pinocchio_poses(model, qs)
    r_mj, p_mj = mujoco_poses(model, qs)
    kin = kernel_set(precision).kinematics
    r_wp, p_wp = kin.forward_kinematics(kin.make_chain(model.kinematic_chain(), device), qs, device)
    for r, p in ((r_mj, p_mj), (r_wp, p_wp)):
        assert np.max(np.linalg.norm(p - p_pin, axis=1)) < 1e-6
        assert np.max(rotation_angle_rows(r_pin, r)) < 1e-6


def test_flange_is_0107_m_past_joint_7(model, rng):
    """The default controlled frame sits 0.107 m along joint 7's z axis (FR3.md)."""
    pm = model.pinocchio_model()
    pd = pm.createData()
    q = random_configurations(model, rng, 1)[0]
    pin.framesForwardKinematics(pm, pd, q)
    j7 = pd.oMi[pm.getJointId("panda_joint7")]
    flange = pd.oMf[model.frame_id()]
    np.testing.assert_allclose(j7.actInv(flange).translation, [0, 0, 0.107], atol=1e-12)


def test_mass_matrix_mujoco_equals_pinocchio_without_armature(rng):
    """MuJoCo's M(q) minus its armature equals Pinocchio's M(q) to 1e-6, with a non-zero plant armature."""
    model = FR3()
    m = model.mujoco_model(armature=0.1)
    d = mujoco.MjData(m)
    pm = model.pinocchio_model()
    pd = pm.createData()
    full = np.zeros((m.nv, m.nv))
    for q in random_configurations(model, rng, 200):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)
        mass_pin = pin.crba(pm, pd, q)
        mass_pin = np.triu(mass_pin) + np.triu(mass_pin, 1).T
        np.testing.assert_allclose(full - np.diag(m.dof_armature), mass_pin, atol=1e-6)


def test_gravity_and_bias_agree(model, rng):
    """MuJoCo's bias force qfrc_bias equals Pinocchio's h(q, dq) (gravity + Coriolis)."""
    m = model.mujoco_model(damping=0.0)
    d = mujoco.MjData(m)
    pm = model.pinocchio_model()
    pd = pm.createData()
    for q in random_configurations(model, rng, 50):
        dq = rng.normal(0.0, 1.0, model.dof)
        d.qpos[:], d.qvel[:] = q, dq
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(d.qfrc_bias, pin.nonLinearEffects(pm, pd, q, dq), atol=1e-6)


def test_fr3_limits_and_inertials_replace_the_panda_ones(model):
    """Joint limits, torque limits and link masses are the FR3's, in both backends."""
    lim = joint_limits("fr3")
    pm = model.pinocchio_model()
    np.testing.assert_array_equal(pm.lowerPositionLimit, lim.lower_rad)
    np.testing.assert_array_equal(pm.upperPositionLimit, lim.upper_rad)
    np.testing.assert_array_equal(pm.velocityLimit, lim.dq_max_rad_s)
    np.testing.assert_array_equal(pm.effortLimit, lim.tau_max_nm)
    assert lim.upper_rad[3] == -0.1518 and lim.lower_rad[5] == 0.5445
    m = model.mujoco_model()
    np.testing.assert_array_equal(m.jnt_range, np.stack([lim.lower_rad, lim.upper_rad], axis=1))
    np.testing.assert_array_equal(m.actuator_ctrlrange[:, 1], lim.tau_max_nm)
    assert m.body("panda_link1").mass[0] == pytest.approx(2.9274653454)
    assert m.body("panda_hand").mass[0] == pytest.approx(0.6544)
    # moving mass: links 1..7 + hand + two fingers, the same in both backends
    moving = sum(pm.inertias[i].mass for i in range(1, pm.njoints))
    assert moving == pytest.approx(sum(m.body_mass[m.body("panda_link1").id:]), abs=1e-9)


def test_model_is_seven_dof_with_fingers_locked(model):
    """Seven revolute arm joints, in order; the fingers are fixed."""
    pm = model.pinocchio_model()
    assert tuple(pm.names[1:]) == ARM_JOINTS
    m = model.mujoco_model()
    assert m.nq == m.nv == m.nu == 7


def test_chain_is_read_from_pinocchio(model, chain):
    """The solver's chain reproduces Pinocchio's joint placements and z axes."""
    pm = model.pinocchio_model()
    for j in range(7):
        placement = pm.jointPlacements[j + 1]
        np.testing.assert_array_equal(chain.placement_rot[j], placement.rotation)
        np.testing.assert_array_equal(chain.placement_pos_m[j], placement.translation)
        np.testing.assert_array_equal(chain.axis[j], [0.0, 0.0, 1.0])


def test_ready_pose_is_collision_free(model):
    """At the FR3 ready pose MuJoCo reports no contacts (the srdf pairs are excluded)."""
    m = model.mujoco_model()
    d = mujoco.MjData(m)
    d.qpos[:] = READY_Q
    mujoco.mj_forward(m, d)
    assert d.ncon == 0


def test_unknown_frame_names_the_valid_ones():
    """A bad frame name fails with the list of frames."""
    with pytest.raises(ModelError, match="panda_link8"):
        FR3(frame="no_such_frame")


def test_wide_limit_set_is_selectable():
    """limit_set='fr3_wide' gives the robot system >= 5.9.0 limits."""
    lim = FR3(limit_set="fr3_wide").limits
    assert lim.upper_rad[0] == 2.9007 and lim.lower_rad[5] == 0.4398


def test_z_aligned_chain_has_the_same_kinematics(chain, rng):
    """Turning arbitrary joint axes onto z (what the kernels assume) leaves the frame pose and the joints' world axes
    unchanged, on the Warp kernel and the NumPy twin."""
    from solver_side import reference as ref

    axes = rng.normal(size=(7, 3))
    tilted = chain._replace(axis=axes / np.linalg.norm(axes, axis=1, keepdims=True))
    qs = rng.uniform(-3, 3, size=(50, 7))
    r0, p0, a0, o0 = ref.forward_kinematics_with_joints(tilted, qs)
    r1, p1, a1, o1 = ref.forward_kinematics_with_joints(tilted.z_aligned(), qs)
    for x, y in ((r0, r1), (p0, p1), (a0, a1), (o0, o1)):
        np.testing.assert_allclose(x, y, atol=1e-12)
    r2, p2 = forward_kinematics(make_chain(tilted, "cpu"), qs, "cpu")
    np.testing.assert_allclose(r2, r0, atol=1e-12)
    np.testing.assert_allclose(p2, p0, atol=1e-12)
