"""The arms simppi drives: one module per arm, the base they share, and the registry ``arms`` of those it knows by
name.

    shared/arms/base.py        the Arm interface, ArmBase, JointLimits, KinematicChain, the plant's motors
    shared/arms/arm_file.py    an arm described by data: a TOML file over a URDF, read and checked (docs/arms.md)
    shared/arms/urdf_arm.py    an arm file's arm, built (Pinocchio, MuJoCo, the solver's chain)
    shared/arms/start_pose.py  a start pose for an arm file that has none
    shared/arms/fr3.py         the FR3 (fr3.toml), class FR3
    shared/arms/ur5.py         the UR5 (ur5.toml), class UR5
    shared/arms/planar.py      the 2-DoF planar arm of Table II, class PlanarArm (described in Python)
    shared/arms/registry.py    ArmDescription, the registry ``arms``, build_arm

Light at import (no Pinocchio, no MuJoCo): shared.config validates ``model.robot`` against ``arms``.
"""

from shared.arms.base import Arm, JointLimits, KinematicChain
from shared.arms.registry import (ARMS_DIR, SHIPPED, ArmDescription, arm_description, arms, build_arm,
                                  describe_arm_file, process_arms, register_arm_file)

__all__ = ["ARMS_DIR", "SHIPPED", "Arm", "ArmDescription", "JointLimits", "KinematicChain", "arm_description", "arms",
           "build_arm", "describe_arm_file", "process_arms", "register_arm_file"]
