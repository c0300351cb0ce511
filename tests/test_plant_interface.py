"""The Plant interface: each plant declares what the robot loop uses of it, for the arm it is built for."""

from __future__ import annotations

import numpy as np
import pytest

from robot_side.plants import franka_sim
from robot_side.plants.base import ContactPlant, PacedPlant, Plant, StoppablePlant, WorldPlant
from robot_side.plants.franka import FrankaPlant
from robot_side.plants.mujoco_plant import MujocoPlant
from shared.arms import arms
from shared.config import load_config


@pytest.mark.parametrize("name", tuple(arms))
def test_the_mujoco_plant_of_each_arm_is_a_plant_of_its_dof(name):
    """MujocoPlant is a Plant with worlds and contacts, not paced, of the arm's dof: it starts at rest where it is
    reset and one apply advances its clock one period."""
    cfg = load_config(overrides=[f'model.robot="{name}"'])
    arm = arms[name].model()
    plant = MujocoPlant(arm, cfg.plant, cfg.robot.period_s)
    assert isinstance(plant, Plant) and isinstance(plant, WorldPlant) and isinstance(plant, ContactPlant)
    assert not isinstance(plant, PacedPlant) and not isinstance(plant, StoppablePlant)
    assert plant.dof == arm.dof
    plant.reset(np.asarray(cfg.robot.start_q))
    q, dq, t_s = plant.read()
    np.testing.assert_array_equal(q, cfg.robot.start_q)
    assert q.shape == dq.shape == (arm.dof,) and not dq.any()
    plant.apply(np.zeros(arm.dof))
    assert plant.read().t_s == pytest.approx(t_s + cfg.robot.period_s)
    # built without a world (no robot.scene): no obstacle slots, nothing staged, nothing overflowed
    assert plant.summary() == {"obstacle_slots": 0, "world_const_updates": 0, "world_overflow": 0}


def test_the_franka_adapter_is_a_paced_stoppable_plant():
    """FrankaPlant (over the simulated robot) is a Plant, paced by the robot and stoppable, with no world or
    contacts of its own; 7 joints."""
    cfg = load_config(overrides=['franka.robot_ip="sim"'])
    plant = FrankaPlant(arms["fr3"].model(), cfg.franka, 1.0, api=franka_sim)
    assert isinstance(plant, Plant) and isinstance(plant, PacedPlant) and isinstance(plant, StoppablePlant)
    assert not isinstance(plant, WorldPlant) and not isinstance(plant, ContactPlant)
    assert plant.dof == 7 and plant.paced
    plant.stop()
