"""The FR3, described by its arm file ``shared/arms/fr3.toml`` and built once for Pinocchio (robot side), MuJoCo
(the simulated plant) and the solver's kinematic chain.

Source of geometry: example-robot-data's ``panda_collision.urdf`` (the Panda has the FR3's kinematics, see
docs/fr3.md) with its primitive collision shapes. Joint limits and inertials are replaced by the FR3 values of
franka_description (``robots/fr3/joint_limits.yaml`` and ``robots/fr3/inertials.yaml``, Apache-2.0), which the arm
file holds with their source. The fingers are locked (fixed joints, closed), so the model has 7 DoF.

The solver never retypes kinematics: :func:`kinematic_chain` reads joint placements and axes from the Pinocchio
model built here. The pieces every arm shares (JointLimits, KinematicChain, ArmBase, chain_from_pinocchio,
add_torque_motors) live in shared.arms.base.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from shared.arms.arm_file import ArmFile, ignored_pairs, load_arm_file, urdf_text
from shared.arms.arm_file import joint_limits as _file_limits
from shared.arms.base import JointLimits
from shared.arms.urdf_arm import UrdfArm

ARM_FILE = Path(__file__).resolve().parent / "fr3.toml"
FR3_FILE: ArmFile = load_arm_file(ARM_FILE)

ARM_JOINTS: tuple[str, ...] = FR3_FILE.joints
FINGER_JOINTS: tuple[str, ...] = FR3_FILE.lock
DEFAULT_FRAME = FR3_FILE.frame  # the flange, 0.107 m past joint 7
READY_Q: tuple[float, ...] = FR3_FILE.start_q  # the FR3 "ready" pose [rad]
LIMIT_SETS = FR3_FILE.limit_sets  # "fr3": robot system < 5.9.0 (the default); "fr3_wide": >= 5.9.0


def joint_limits(limit_set: str = "fr3") -> JointLimits:
    """The FR3 joint limits of ``limit_set`` ("fr3": robot system < 5.9.0, "fr3_wide": >= 5.9.0)."""
    return _file_limits(FR3_FILE, limit_set)


def disabled_collision_pairs() -> tuple[tuple[str, str], ...]:
    """The link pairs that ``panda.srdf`` disables (adjacent or never in contact)."""
    return ignored_pairs(FR3_FILE)


def fr3_urdf(limit_set: str = "fr3") -> str:
    """URDF text of the FR3: panda_collision.urdf with FR3 limits and inertials, fingers locked, no visuals.

    It also carries the ``<mujoco><compiler .../></mujoco>`` element MuJoCo needs to keep fixed links such as
    ``panda_link8`` (docs/fr3.md).
    """
    return urdf_text(FR3_FILE, limit_set)


@dataclass(frozen=True)
class FR3(UrdfArm):
    """The FR3 with a chosen controlled frame; builds each backend's model from the same URDF text.

    Args:
        frame: name of the controlled frame (default the flange ``panda_link8``; e.g. ``panda_hand_tcp``).
        limit_set: "fr3" (robot system < 5.9.0) or "fr3_wide" (>= 5.9.0).

    The plant's joint dynamics default to the arm's: the URDF's damping 0.003 Nm s/rad (franka_description's),
    no armature or friction loss.
    """

    frame: str = DEFAULT_FRAME
    limit_set: str = "fr3"
    arm_file: ArmFile = field(default=FR3_FILE, kw_only=True)
