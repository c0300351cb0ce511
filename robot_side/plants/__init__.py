"""Plants the robot loop drives: the MuJoCo FR3 simulation (a real FR3 adapter follows the same interface)."""

from robot_side.plants.base import Plant, PlantState
from robot_side.plants.mujoco_plant import MujocoPlant

__all__ = ["Plant", "PlantState", "MujocoPlant"]
