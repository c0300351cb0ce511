"""The Universal Robots UR5 (6 DoF), described by its arm file ``shared/arms/ur5.toml`` and built once for
Pinocchio, MuJoCo and the solver's kinematic chain.

Source: example-robot-data's ``ur_description/urdf/ur5_robot.urdf`` (kinematics, inertials, limits and the
collision meshes), read unchanged except that visual elements are dropped and MuJoCo is told where the collision
meshes lie. The limits are the URDF's: +-2 pi rad for every joint but the elbow (+-pi), 3.15 rad/s (joints 1-3) and
3.2 rad/s (4-6), 150 Nm (1-3) and 28 Nm (4-6). The URDF has no joint to lock (no gripper), so the model has the six
arm joints. The controlled frame defaults to ``tool0``, the flange frame (z out of the flange, 0.0823 m past
wrist 3's axis); ``ee_link`` (x out of the flange) is the other frame past the last joint. The link pairs to ignore
are those ``ur_description/srdf/ur5.srdf`` disables (the self-collision check, shared.self_collision, also leaves
out adjacent links).

:class:`UR5` is a :class:`shared.arms.Arm` (registered as "ur5" in ``shared.arms.arms``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from shared.arms.arm_file import ArmFile, ignored_pairs, load_arm_file, urdf_text
from shared.arms.arm_file import joint_limits as _file_limits
from shared.arms.base import JointLimits
from shared.arms.urdf_arm import UrdfArm

ARM_FILE = Path(__file__).resolve().parent / "ur5.toml"
UR5_FILE: ArmFile = load_arm_file(ARM_FILE)
DESCRIPTION = "ur_description"
JOINTS: tuple[str, ...] = UR5_FILE.joints
FRAME = UR5_FILE.frame
LIMIT_SET = UR5_FILE.limit_sets[0]  # the URDF's limits, the arm's one limit set (model.limits)
# The start pose [rad] (the arm file's): shoulder lifted a quarter turn, elbow bent a quarter turn, the tool
# pointing down; tests/test_ur5.py checks its conditioning and that it is collision-free.
START_Q: tuple[float, ...] = UR5_FILE.start_q


def _urdf_path() -> Path:
    return UR5_FILE.urdf_path


def joint_limits(limit_set: str = LIMIT_SET) -> JointLimits:
    """The URDF's limits of the six joints (the only set, LIMIT_SET); fresh arrays on every call."""
    return _file_limits(UR5_FILE, limit_set)


def disabled_collision_pairs() -> tuple[tuple[str, str], ...]:
    """The link pairs that ``ur5.srdf`` disables (adjacent, or never in contact)."""
    return ignored_pairs(UR5_FILE)


def ur5_urdf() -> str:
    """URDF text of the UR5: ur5_robot.urdf without visuals, its collision meshes named by their installed paths,
    with the ``<mujoco><compiler .../></mujoco>`` element that keeps the fixed links (tool0, ee_link) and points
    MuJoCo at the meshes' folder."""
    return urdf_text(UR5_FILE, LIMIT_SET)


def joint_child_links(urdf: str) -> dict[str, str]:
    """Each URDF joint's child link (a MuJoCo body of the same name)."""
    root = ET.fromstring(urdf)
    return {j.get("name"): j.find("child").get("link") for j in root.findall("joint")}


@dataclass(frozen=True)
class UR5(UrdfArm):
    """The UR5 with a chosen controlled frame (a frame past wrist 3: ``tool0`` by default, or ``ee_link``). The
    plant's joint dynamics default to the arm file's (damping 0.003 Nm s/rad, docs/arms.md)."""

    frame: str = FRAME
    limit_set: str = LIMIT_SET
    arm_file: ArmFile = field(default=UR5_FILE, kw_only=True)
