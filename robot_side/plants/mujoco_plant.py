"""The simulated FR3: the MuJoCo model of :mod:`shared.robot_model`, stepped once per control period."""

from __future__ import annotations

import mujoco
import numpy as np

from robot_side.plants.base import PlantState
from shared.config import PlantConfig
from shared.errors import ConfigError
from shared.robot_model import RobotModel


class MujocoPlant:
    """MuJoCo FR3 with torque motors; ``apply`` steps the simulation by ``period_s``."""

    def __init__(self, model: RobotModel, plant: PlantConfig, period_s: float = 0.001) -> None:
        self.model = model.mujoco_model(damping=plant.damping, armature=plant.armature,
                                        frictionloss=plant.frictionloss)
        steps = period_s / self.model.opt.timestep
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ConfigError("robot.period_s", period_s,
                              f"a multiple of the simulation timestep {self.model.opt.timestep} s")
        self.substeps = int(round(steps))
        self.data = mujoco.MjData(self.model)
        self.dof = self.model.nu

    def reset(self, q0: np.ndarray) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = q0
        mujoco.mj_forward(self.model, self.data)

    def read(self) -> PlantState:
        return PlantState(self.data.qpos.copy(), self.data.qvel.copy(), float(self.data.time))

    def apply(self, tau_nm: np.ndarray) -> None:
        self.data.ctrl[:] = tau_nm
        for _ in range(self.substeps):
            mujoco.mj_step(self.model, self.data)

    def contact_count(self) -> int:
        """Contacts of the last step. The model holds only the robot, with the srdf's adjacent and never-touching
        pairs excluded, so every contact is between two links that should not touch."""
        return int(self.data.ncon)

