"""The control law eq. 39-40 and the brake, checked against MuJoCo's own dynamics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from robot_side.control_law import ControlLaw
from robot_side.plants.mujoco_plant import MujocoPlant
from shared.config import load_config
from shared.arms.fr3 import READY_Q


def law_and_plant(model, overrides=(), damping=0.0):
    cfg = load_config(overrides=[*overrides, f"plant.damping={damping}"])
    return ControlLaw(model, cfg.law, cfg.brake, 0.001), MujocoPlant(model, cfg.plant), cfg


def test_torque_is_mass_matrix_times_accel_plus_bias(model, rng):
    """The RNEA torque equals M(q) a + h(q, dq) formed from crba and nonLinearEffects."""
    law, _, _ = law_and_plant(model)
    dyn = law.dynamics
    for _ in range(20):
        q = rng.uniform(model.limits.lower_rad, model.limits.upper_rad)
        dq, a = rng.normal(size=7), rng.normal(size=7)
        np.testing.assert_allclose(dyn.inverse_dynamics(q, dq, a), dyn.mass_matrix(q) @ a + dyn.bias(q, dq),
                                   atol=1e-9)


def test_as_written_law_realises_the_reference_acceleration_in_mujoco(model, rng):
    """With kv = 1/dt and kp = 0, eq. 39-40 as written makes MuJoCo's joint acceleration the reference
    (constraints off: random configurations may touch themselves)."""
    law, plant, _ = law_and_plant(model)
    plant.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    for _ in range(20):
        q = rng.uniform(model.limits.lower_rad + 0.3, model.limits.upper_rad - 0.3)
        dq = rng.normal(0.0, 0.5, 7)
        ddq_d = rng.normal(0.0, 2.0, 7)
        tau = law.torque(q, dq, ddq_d)
        d = plant.data
        d.qpos[:], d.qvel[:] = q, dq
        d.ctrl[:] = tau
        mujoco.mj_forward(plant.model, d)
        if np.all(np.abs(tau) < model.limits.tau_max_nm):
            np.testing.assert_allclose(d.qacc, ddq_d, atol=1e-6)


def test_as_written_kp_term_is_velocity_feedback(model, rng):
    """Eq. 40 as written: kp (theta_d - theta) = kp (dt dtheta + dt^2/2 a): the commanded acceleration is
    kp dt dtheta + (kv dt + kp dt^2 / 2) a (docs/paper_readings.md)."""
    from shared.config import BrakeConfig, LawConfig

    law = ControlLaw(model, LawConfig(kp=400.0, kv=900.0), BrakeConfig(), 0.001)  # Config refuses it; the law not
    q, dq, a = np.array(READY_Q), rng.normal(size=7), rng.normal(size=7)
    dyn = law.dynamics
    expect = dyn.inverse_dynamics(q, dq, 400 * 0.001 * dq + (900 * 0.001 + 400 * 0.001**2 / 2) * a)
    np.testing.assert_allclose(law.torque(q, dq, a), expect, atol=1e-9)


def test_integrated_reference_tracks_its_own_integral(model):
    """The integrated-reference form integrates (theta_d, dtheta_d) from the reset state."""
    law, _, _ = law_and_plant(model, ['law.form="integrated_reference"', "law.kp=100.0", "law.kv=20.0"])
    q0 = np.array(READY_Q)
    law.reset(q0, np.zeros(7))
    a = np.full(7, 2.0)
    for _ in range(10):
        q_d, dq_d = law.desired_state(q0, np.zeros(7), a)
    np.testing.assert_allclose(dq_d, 10 * 0.001 * a)
    np.testing.assert_allclose(q_d, q0 + 0.001**2 * a * np.arange(1, 11).sum())


@pytest.mark.parametrize("form", ["as_written", "integrated_reference"])
def test_brake_brings_the_arm_to_rest_and_holds(model, form):
    """From 1 rad/s on every joint the brake reaches rest, within torque limits, and then holds position."""
    law, plant, cfg = law_and_plant(model, [f'law.form="{form}"'], damping=0.003)
    plant.reset(np.array(READY_Q))
    plant.data.qvel[:] = np.array([0.5, -0.5, 0.5, 0.5, -1.0, 1.0, -1.0])
    hold = None
    for _ in range(2000):
        q, dq, _ = plant.read()
        if hold is None and np.max(np.abs(dq)) < cfg.brake.rest_speed:
            hold = q.copy()
        tau = law.brake_torque(q, dq, hold)
        assert np.all(np.abs(tau) <= model.limits.tau_max_nm)
        plant.apply(tau)
    q, dq, _ = plant.read()
    assert hold is not None and np.max(np.abs(dq)) < 1e-3 and np.max(np.abs(q - hold)) < 1e-3


def _arm_and_config(name):
    from shared.arms.planar import PlanarArm
    from shared.config import planar_config

    if name == "planar2":
        return PlanarArm(), planar_config()
    from shared.arms.fr3 import FR3

    return FR3(), load_config()


def test_kv_defaults_to_one_over_the_period():
    """law.kv unset is 1 / robot.period_s (eq. 40 as written needs kv * period = 1); a given kv is kept."""
    from shared.config import planar_config

    assert load_config().law.kv == 1000.0
    assert planar_config().law.kv * planar_config().robot.period_s == pytest.approx(1.0, abs=1e-12)
    assert load_config(overrides=["robot.period_s=0.002", "mppi.dt1_s=0.002"]).law.kv == 500.0
    assert load_config(overrides=["robot.period_s=0.002", "mppi.dt1_s=0.002", "law.kv=20.0"]).law.kv == 20.0
    from robot_side.control_law import ControlLaw as Law
    from shared.config import BrakeConfig, LawConfig
    from shared.arms.fr3 import FR3

    assert Law(FR3(), LawConfig(), BrakeConfig(), 0.004).kv == 250.0


@pytest.mark.parametrize("arm_name", ["fr3", "planar2"])
def test_configured_law_realises_the_reference_acceleration_on_both_arms(arm_name, rng):
    """Each arm's own configuration (FR3 at 1 kHz, the planar arm at 100 Hz; law.kv not given) makes MuJoCo's
    joint acceleration the reference: instantly (mj_forward) and as the mean over one control period of the
    plant (the velocity change / period). The bug of commit 1ff2894 (kv = 1000 on the 100 Hz arm) gives 10x."""
    arm, cfg = _arm_and_config(arm_name)
    period = cfg.robot.period_s
    law = ControlLaw(arm, cfg.law, cfg.brake, period)
    plant = MujocoPlant(arm, cfg.plant, period)
    plant.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    plant.model.dof_damping[:] = 0.0  # the law knows no joint damping (the plant's 0.003 Nm s/rad)
    lo, hi = arm.limits.lower_rad, arm.limits.upper_rad
    checked = 0
    for _ in range(20):
        q = rng.uniform(lo + 0.3, hi - 0.3)
        dq = rng.normal(0.0, 0.05, arm.dof)
        ddq_d = rng.normal(0.0, 2.0, arm.dof)
        tau = law.torque(q, dq, ddq_d)
        if np.any(np.abs(tau) >= arm.limits.tau_max_nm):
            continue
        d = plant.data
        mujoco.mj_resetData(plant.model, d)
        d.qpos[:], d.qvel[:] = q, dq
        d.ctrl[:] = tau
        mujoco.mj_forward(plant.model, d)
        np.testing.assert_allclose(d.qacc, ddq_d, atol=1e-6)
        plant.apply(tau)  # one control period with the torque held, as the loop does
        mean_accel = (d.qvel - dq) / period
        np.testing.assert_allclose(mean_accel, ddq_d, atol=0.02 * np.max(np.abs(ddq_d)) + 0.05)
        checked += 1
    assert checked >= 10
