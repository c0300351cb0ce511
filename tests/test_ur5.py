"""The UR5: MuJoCo, Pinocchio, the Warp kernel and the NumPy reference agree; Jacobians match finite differences; the
limits are the URDF's and the start pose is well conditioned and collision-free."""

from __future__ import annotations

import coal
import mujoco
import numpy as np
import pinocchio as pin
import pytest

from shared.arms import arms, build_arm
from shared.config import load_config
from shared.errors import ConfigError, ModelError
from shared.arms.ur5 import JOINTS, START_Q, UR5, joint_limits
from solver_side import reference as ref
from solver_side.kernels import kernel_set
from tests.conftest import PRECISIONS, warp_devices
from tests.test_robot_model import mujoco_poses, pinocchio_poses, rotation_angle_rows

FRAMES = ("tool0", "ee_link")


def random_q(arm: UR5, rng, n: int) -> np.ndarray:
    return rng.uniform(arm.limits.lower_rad, arm.limits.upper_rad, size=(n, arm.dof))


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("device", warp_devices())
@pytest.mark.parametrize("precision", PRECISIONS)
def test_pose_agrees_across_mujoco_pinocchio_warp_and_reference(frame, device, precision, rng):
    """On 500 random configurations the frame pose agrees to 1e-6 m and 1e-6 rad: Pinocchio, the MuJoCo site,
    Warp's FK of the solver's chain (either precision) and the NumPy reference."""
    arm = UR5(frame=frame)
    qs = random_q(arm, rng, 500)
    r_pin, p_pin = pinocchio_poses(arm, qs)
    kin = kernel_set(precision).kinematics
    chain = arm.kinematic_chain()
    others = (mujoco_poses(arm, qs), kin.forward_kinematics(kin.make_chain(chain, device), qs, device),
              ref.forward_kinematics(chain, qs))
    for r, p in others:
        assert np.max(np.linalg.norm(p - p_pin, axis=1)) < 1e-6
        assert np.max(rotation_angle_rows(r_pin, r)) < 1e-6


def test_jacobian_matches_finite_differences_of_the_solver_chain(rng):
    """Pinocchio's world-aligned frame Jacobian = central differences of the solver chain's FK (NumPy reference):
    linear rows from the position, angular rows from log(R(q + h e_j) R(q - h e_j)^T) / 2h."""
    arm = UR5()
    pm = arm.pinocchio_model()
    pd = pm.createData()
    chain = arm.kinematic_chain()
    h = 1e-6
    for q in random_q(arm, rng, 20):
        jac = pin.computeFrameJacobian(pm, pd, q, arm.frame_id(), pin.LOCAL_WORLD_ALIGNED)
        steps = np.eye(arm.dof) * h
        r_plus, p_plus = ref.forward_kinematics(chain, q + steps)
        r_minus, p_minus = ref.forward_kinematics(chain, q - steps)
        linear = ((p_plus - p_minus) / (2 * h)).T
        angular = np.column_stack([pin.log3(r_plus[j] @ r_minus[j].T) / (2 * h) for j in range(arm.dof)])
        np.testing.assert_allclose(jac[:3], linear, atol=1e-7)
        np.testing.assert_allclose(jac[3:], angular, atol=1e-7)


def test_mass_matrix_and_bias_agree(rng):
    """MuJoCo's M(q) minus armature = Pinocchio's crba; MuJoCo's qfrc_bias = Pinocchio's h(q, dq)."""
    arm = UR5()
    m = arm.mujoco_model(armature=0.05)
    d = mujoco.MjData(m)
    pm = arm.pinocchio_model()
    pd = pm.createData()
    full = np.zeros((m.nv, m.nv))
    for q in random_q(arm, rng, 50):
        dq = rng.normal(0.0, 1.0, arm.dof)
        d.qpos[:], d.qvel[:] = q, dq
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)
        mass = pin.crba(pm, pd, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        np.testing.assert_allclose(full - np.diag(m.dof_armature), mass, atol=1e-6)
        np.testing.assert_allclose(d.qfrc_bias, pin.nonLinearEffects(pm, pd, q, dq), atol=1e-6)


def test_limits_are_the_urdfs():
    """+-2 pi (elbow +-pi), 3.15 / 3.2 rad/s, 150 / 28 Nm; Pinocchio's model carries the same, the chain too."""
    lim = joint_limits()
    two_pi = 2 * np.pi
    np.testing.assert_allclose(lim.lower_rad, [-two_pi, -two_pi, -np.pi, -two_pi, -two_pi, -two_pi], atol=1e-10)
    np.testing.assert_allclose(lim.upper_rad, -lim.lower_rad)
    np.testing.assert_array_equal(lim.dq_max_rad_s, [3.15, 3.15, 3.15, 3.2, 3.2, 3.2])
    np.testing.assert_array_equal(lim.tau_max_nm, [150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
    pm = UR5().pinocchio_model()
    np.testing.assert_array_equal(pm.lowerPositionLimit, lim.lower_rad)
    np.testing.assert_array_equal(pm.effortLimit, lim.tau_max_nm)
    np.testing.assert_array_equal(UR5().kinematic_chain().dq_max_rad_s, lim.dq_max_rad_s)
    lim.lower_rad[0] = 0.0  # a caller's copy: the next call is unchanged
    assert joint_limits().lower_rad[0] == pytest.approx(-two_pi, abs=1e-10)


def test_mujoco_plant_has_six_torque_motors_at_the_urdf_efforts():
    """Six motors on the six joints in order, ctrlrange = +-effort, 1 ms step, gravity."""
    m = UR5().mujoco_model()
    assert m.nu == 6 and m.opt.timestep == 0.001 and tuple(m.opt.gravity) == (0.0, 0.0, -9.81)
    assert tuple(m.joint(int(m.actuator(i).trnid[0])).name for i in range(m.nu)) == JOINTS
    np.testing.assert_array_equal(m.actuator_ctrlrange[:, 1], joint_limits().tau_max_nm)


def test_tool0_is_00823_m_past_wrist_3(rng):
    """tool0 sits 0.0823 m along wrist 3's axis (y of wrist_3_link), z out of the flange."""
    arm = UR5()
    pm = arm.pinocchio_model()
    pd = pm.createData()
    q = random_q(arm, rng, 1)[0]
    pin.framesForwardKinematics(pm, pd, q)
    rel = pd.oMi[pm.getJointId("wrist_3_joint")].actInv(pd.oMf[arm.frame_id()])
    np.testing.assert_allclose(rel.translation, [0.0, 0.0823, 0.0], atol=1e-12)
    np.testing.assert_allclose(rel.rotation[:, 2], [0.0, 1.0, 0.0], atol=1e-9)  # tool z = wrist 3's axis


def _exact_distances(arm: UR5, q: np.ndarray) -> dict[tuple[str, str], float]:
    """Signed distances (coal) between the collision meshes' convex hulls (the shapes MuJoCo collides) of every
    link pair not ignored, not on one joint and not on adjacent joints (MuJoCo's parent filter)."""
    pm = arm.pinocchio_model()
    gm = pin.buildGeomFromUrdfString(pm, arm.urdf, pin.GeometryType.COLLISION)
    for g in gm.geometryObjects:
        if isinstance(g.geometry, coal.BVHModelBase):
            g.geometry.buildConvexHull(True, "Qt")
            g.geometry = g.geometry.convex
    gm.addAllCollisionPairs()
    gd = pin.GeometryData(gm)
    pin.computeDistances(pm, pm.createData(), gm, gd, q)
    links = [pm.frames[g.parentFrame].name for g in gm.geometryObjects]
    joints = [g.parentJoint for g in gm.geometryObjects]
    ignored = {frozenset(p) for p in arm.ignored_collision_pairs()}
    out = {}
    for k, cp in enumerate(gm.collisionPairs):
        pair = (links[cp.first], links[cp.second])
        ja, jb = joints[cp.first], joints[cp.second]
        if frozenset(pair) not in ignored and pm.parents[ja] != jb and pm.parents[jb] != ja:
            out[pair] = gd.distanceResults[k].min_distance
    return out


def test_start_pose_is_well_conditioned_and_collision_free():
    """At START_Q the 6x6 Jacobian's smallest singular value is above 0.2, every checked link pair is over 1 cm
    apart (exact distances of the meshes' convex hulls), and MuJoCo finds no contact."""
    arm = UR5()
    q = np.array(START_Q)
    pm = arm.pinocchio_model()
    jac = pin.computeFrameJacobian(pm, pm.createData(), q, arm.frame_id(), pin.LOCAL_WORLD_ALIGNED)
    assert np.linalg.svd(jac, compute_uv=False)[-1] > 0.2
    distances = _exact_distances(arm, q)
    assert len(distances) > 10 and min(distances.values()) > 0.01, distances
    m = arm.mujoco_model()
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    assert d.ncon == 0


def test_a_folded_pose_is_seen_colliding():
    """The check above can fail: the elbow folded back (pi - 0.1 rad) puts the forearm into the upper arm's
    neighbours, a negative exact distance and MuJoCo contacts."""
    arm = UR5()
    q = np.array([0.0, -np.pi / 2, np.pi - 0.1, 0.0, 0.0, 0.0])
    assert min(_exact_distances(arm, q).values()) < 0.0
    m = arm.mujoco_model()
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    assert d.ncon > 0


def test_frame_must_exist_and_be_past_the_last_joint():
    """An unknown frame lists the valid ones; a frame before wrist 3 is refused."""
    with pytest.raises(ModelError, match="tool0"):
        UR5(frame="flange")
    with pytest.raises(ModelError, match="not past the last joint"):
        UR5(frame="forearm_link")


def test_config_selects_the_ur5():
    """model.robot = "ur5" alone takes tool0, the "ur5" limit set, 6-joint vectors and START_Q (the arm's
    defaults), with the self-collision term on (the UR5's own network); a 7-joint vector set over them is refused
    by name."""
    cfg = load_config(overrides=['model.robot="ur5"'])
    assert (cfg.model.frame, cfg.model.limits, cfg.model.dof) == ("tool0", "ur5", 6)
    assert cfg.robot.start_q == START_Q and len(cfg.mppi.sigma) == 6 and cfg.cost.self_collision.enabled
    assert isinstance(build_arm(cfg.model), UR5) and arms["ur5"].dof == 6
    with pytest.raises(ConfigError) as err:
        load_config(overrides=['model.robot="ur5"', "mppi.control_cost=[0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01]"])
    assert err.value.field == "mppi.control_cost" and "ur5" in str(err.value)


UR5_GOAL = ("0.29165", "0.26822", "0.39776", "0.14215", "-0.67110", "0.71956", "0.10792")  # FK of START_Q + a step


def test_loopback_reaches_a_6d_goal_on_the_ur5(tmp_path):
    """The two processes over localhost with model.robot = "ur5" alone (lockstep, CPU, the UR5's self-collision
    network on): tool0 reaches a reachable 6-D goal within 1 mm / 0.01 rad, every tick answered, both sides
    reject nothing (6-joint messages on the wire), no joint leaves its limits."""
    from tests.test_e2e import loopback

    s = loopback(tmp_path, "--mode", "lockstep", "--duration", "2.5", "--set", 'model.robot="ur5"', "--goal", *UR5_GOAL)
    goal = s["goals"][0]
    assert goal["converged"] and goal["final_pos_err_m"] <= 1e-3 and goal["final_ori_err_rad"] <= 0.01
    r, sv = s["robot"], s["solver"]
    assert r["ticks"] == 2500 and r["deadline_misses"] == 0 and r["rejected"] == 0 and sv["rejected"] == 0
    assert s["joint_limit_violations"] == 0 and s["contact_ticks"] == 0


@pytest.mark.parametrize("args, field", [
    (["--plant", "franka_sim"], "--plant"),
    (["--start-q", "0", "0", "0", "0", "0", "0", "0"], "robot.start_q"),
    (["--set", 'model.frame="panda_link8"'], "panda_link8"),
])
def test_robot_cli_refuses_what_the_ur5_cannot_take(args, field):
    """The FR3's plants, a 7-joint start and an FR3 frame are refused for the UR5 (exit 2, the field named)."""
    import subprocess
    import sys

    from tests.test_e2e import ROOT, env

    proc = subprocess.run([sys.executable, "-m", "robot_side.cli", "--set", 'model.robot="ur5"', *args], env=env(),
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert field in proc.stderr and "error:" in proc.stderr


def test_collision_checker_takes_the_ur5(rng):
    """shared.self_collision.CollisionChecker on the UR5 (what bench_goals draws goals with) checks the pairs not
    ignored by ur5.srdf nor adjacent, and gives this module's exact distances: to 1e-12 when apart; to 1e-6 when
    penetrating, where coal's EPA stops at its tolerance from a start that the checker's reused data carries over
    from the previous configuration (up to 2.7e-7 apart on 300 random configurations on dev)."""
    from shared.self_collision import CollisionChecker

    arm = UR5()
    checker = CollisionChecker(arm)
    ignored = {frozenset(p) for p in arm.ignored_collision_pairs()}
    assert checker.link_pairs and not any(frozenset(p) in ignored for p in checker.link_pairs)
    for q in [np.array(START_Q), *random_q(arm, rng, 5)]:
        expect = min(_exact_distances(arm, q).values())
        assert checker.distance(q) == pytest.approx(expect, abs=1e-12 if expect > 0.0 else 1e-6)
