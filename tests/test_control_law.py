"""The control law eq. 39-40 and the brake, checked against MuJoCo's own dynamics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from robot_side.control_law import ControlLaw
from robot_side.plants.mujoco_plant import MujocoPlant
from shared.config import load_config
from shared.robot_model import READY_Q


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
    kp dt dtheta + (kv dt + kp dt^2 / 2) a (NOTES.md)."""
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
