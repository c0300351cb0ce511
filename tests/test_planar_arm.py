"""The 2-DoF planar arm (Table II): one model for Pinocchio, MuJoCo and the solver, its config, and eq. 41-42."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from shared.errors import ConfigError, ModelError
from shared.arms.planar import LINK_LENGTHS_M, START_Q, TABLE2_GOAL, PlanarArm, forward_kinematics_xy
from shared.config import planar_config
from solver_side import reference as ref
from solver_side.kernels.kinematics import forward_kinematics, make_chain
from solver_side.planner import Planner
from tests.conftest import present_warp_devices, warp_devices

DEVICES = warp_devices()


@pytest.fixture(scope="module")
def arm() -> PlanarArm:
    return PlanarArm()


def test_closed_form_matches_pinocchio_mujoco_and_the_solver(arm, rng):
    """Tip position: closed form = Pinocchio frame = MuJoCo site = Warp FK of the chain, at random q."""
    q = rng.uniform(-np.pi, np.pi, (50, 2))
    expect = forward_kinematics_xy(q)
    model, data = arm.pinocchio_model(), arm.pinocchio_model().createData()
    mj = arm.mujoco_model()
    mj_data = mujoco.MjData(mj)
    site = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, "controlled_frame")
    for qi, e in zip(q, expect, strict=True):
        pin.framesForwardKinematics(model, data, qi)
        np.testing.assert_allclose(data.oMf[arm.frame_id()].translation, e, atol=1e-12)
        mj_data.qpos[:] = qi
        mujoco.mj_kinematics(mj, mj_data)
        np.testing.assert_allclose(mj_data.site_xpos[site], e, atol=1e-12)
    for device in present_warp_devices():
        _, pos = forward_kinematics(make_chain(arm.kinematic_chain(), device), q, device)
        np.testing.assert_allclose(pos, expect, atol=1e-12)
    _, pos = ref.forward_kinematics(arm.kinematic_chain(), q)
    np.testing.assert_allclose(pos, expect, atol=1e-12)


def test_jacobian_matches_finite_differences(arm, rng):
    """Pinocchio's world-aligned tip Jacobian (linear rows) = central differences of the closed form."""
    model, data = arm.pinocchio_model(), arm.pinocchio_model().createData()
    for q in rng.uniform(-np.pi, np.pi, (10, 2)):
        jac = pin.computeFrameJacobian(model, data, q, arm.frame_id(), pin.LOCAL_WORLD_ALIGNED)[:3]
        h = 1e-6
        fd = np.column_stack([(forward_kinematics_xy(q + h * e) - forward_kinematics_xy(q - h * e)) / (2 * h)
                              for e in np.eye(2)])
        np.testing.assert_allclose(jac, fd, atol=1e-8)


def test_mass_matrix_agrees_and_matches_two_rods(arm, rng):
    """MuJoCo's and Pinocchio's M(q) agree; at q2 = 0 M11 is the two rods' inertia about the base axis."""
    model, data = arm.pinocchio_model(), arm.pinocchio_model().createData()
    mj = arm.mujoco_model()
    mj_data = mujoco.MjData(mj)
    for q in rng.uniform(-np.pi, np.pi, (10, 2)):
        mj_data.qpos[:] = q
        mujoco.mj_forward(mj, mj_data)
        m_mj = np.zeros((2, 2))
        mujoco.mj_fullM(mj, mj_data, m_mj)
        np.testing.assert_allclose(m_mj, pin.crba(model, data, q), atol=1e-12)
    l1, l2 = LINK_LENGTHS_M
    m1, m2 = 2.0, 1.0
    expect = m1 * l1**2 / 3 + m2 * l2**2 / 12 + m2 * (l1 + l2 / 2) ** 2
    assert pin.crba(model, data, np.zeros(2))[0, 0] == pytest.approx(expect, rel=1e-9)


def test_planar_config_and_per_joint_vectors():
    """planar_config is valid for 2 joints; a 7-entry vector for the planar arm names the field and the robot."""
    cfg = planar_config()
    assert cfg.model.dof == 2 and cfg.mppi.sigma == (1.0, 1.0) and cfg.cost.tracking.form == "eq41"
    from shared.arms import build_arm

    assert isinstance(build_arm(cfg.model), PlanarArm)
    with pytest.raises(ConfigError) as err:
        planar_config(["mppi.control_cost=[1, 1, 1, 1, 1, 1, 1]"])
    assert err.value.field == "mppi.control_cost" and "planar2" in str(err.value)
    with pytest.raises(ConfigError) as err:
        planar_config(['model.robot="scara"'])
    assert err.value.field == "model.robot"
    with pytest.raises(ModelError):
        PlanarArm("panda_link8")


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("method", ["single_instance", "conventional"])
def test_eq41_solve_matches_reference(device, method, arm, rng):
    """The planar solve with eq. 41-42 (costs, weights, u*) matches the NumPy reference on the same samples (in
    float64 on every device: these tolerances are float64's; test_kernels checks float32)."""
    cfg = planar_config([f'mppi.method="{method}"', "mppi.samples=64", "mppi.steps=12",
                         'mppi.kernels.precision="float64"'])
    chain = arm.kinematic_chain()
    planner = Planner(cfg, chain, device)
    for _ in range(3):
        q, dq = rng.uniform(-2.0, 2.0, 2), rng.normal(0.0, 0.5, 2)
        goal = np.array([*rng.uniform(-0.6, 0.6, 2), 0.0])
        u = rng.normal(0.0, 1.0, planner.control_len)
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal, np.eye(3))
        expect = ref.solve(chain, cfg, q, dq, goal, np.eye(3), u, planner.last_samples())
        costs, compensated, _, weights = planner.last_costs()
        np.testing.assert_allclose(costs, expect.costs, rtol=1e-9)
        np.testing.assert_allclose(compensated, expect.compensated, rtol=1e-9)
        np.testing.assert_allclose(weights, expect.weights, atol=1e-9)
        np.testing.assert_allclose(result.ddq, expect.u[:2], atol=1e-9)


@pytest.mark.parametrize("device", DEVICES)
def test_eq42_terminal_cost_is_the_last_step_only(device, arm, rng):
    """With Q1 = 0 and Q2 = 1 each sample's cost is ||x_K - x_ref||^2 of its eq. 16 rollout (closed-form FK)."""
    cfg = planar_config(["mppi.samples=32", "mppi.steps=8", "cost.tracking.w_pos=0.0",
                         "cost.tracking.w_terminal=1.0", 'mppi.kernels.precision="float64"'])
    planner = Planner(cfg, arm.kinematic_chain(), device)
    q, dq, goal = np.array(START_Q), rng.normal(0.0, 0.5, 2), np.asarray(TABLE2_GOAL)
    planner.solve(q, dq, goal, np.eye(3))
    t_k = cfg.mppi.steps * cfg.mppi.dt1_s
    q_k = q + t_k * dq + 0.5 * t_k**2 * planner.last_samples()  # warm start 0 after construction
    expect = ((forward_kinematics_xy(q_k) - goal) ** 2).sum(axis=-1)
    np.testing.assert_allclose(planner.last_costs()[0], expect, rtol=1e-9)


def test_solver_and_robot_processes_refuse_the_planar_arm():
    """The CLIs' configuration names model.robot for the planar arm (the wire protocol carries 7 joints)."""
    import argparse

    from shared.cli import build_config
    from shared.config import PLANAR_DEFAULTS

    args = argparse.Namespace(config=None, overrides=list(PLANAR_DEFAULTS))
    with pytest.raises(ConfigError) as err:
        build_config(args, {})
    assert err.value.field == "model.robot" and "fr3" in str(err.value)


def _realised_accel(tr, dt: float) -> np.ndarray:
    """Per tick: the constant acceleration that takes (q[k], dq[k]) to q[k + 1] in one period."""
    return 2.0 * (tr.q[1:] - tr.q[:-1] - tr.dq[:-1] * dt) / (dt * dt)


def test_ideal_plant_realises_the_commanded_acceleration(arm):
    """harness.ideal_plant through run_closed_loop's ``plant``: eq. 39-40 (as written, kv = 1 / dt) on the law's own
    model realises every tick's command to rounding, so a Table II run on it has no plant mismatch; the MuJoCo
    plant (the default when ``plant`` is not given) does not (1 ms semi-implicit Euler substeps under a torque held
    for 10 ms: the position advances about 10 % more than a constant acceleration would take it)."""
    from harness.closed_loop import run_closed_loop
    from harness.ideal_plant import IdealPlant

    cfg = planar_config(['mppi.method="single_instance"', "mppi.samples=32", "mppi.steps=10"])
    dt = cfg.robot.period_s
    goal = (np.asarray(TABLE2_GOAL), np.eye(3))
    ideal = run_closed_loop(cfg, arm, lambda t: goal, 0.3, plant=IdealPlant(arm, dt))
    mujoco_run = run_closed_loop(cfg, arm, lambda t: goal, 0.3)
    for tr in (ideal, mujoco_run):
        assert np.max(np.abs(tr.ddq[:-1])) > 0.1  # the arm is driven, not at rest
    err_ideal = np.max(np.abs(_realised_accel(ideal, dt) - ideal.ddq[:-1]))
    err_mujoco = np.max(np.abs(_realised_accel(mujoco_run, dt) - mujoco_run.ddq[:-1]))
    assert err_ideal < 1e-9
    assert err_mujoco > 1e-3
    # the ideal plant's velocity advances by exactly the command too
    np.testing.assert_allclose((ideal.dq[1:] - ideal.dq[:-1]) / dt, ideal.ddq[:-1], atol=1e-9)
