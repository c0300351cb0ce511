"""The Universal Robots UR5 (6 DoF), built once for Pinocchio, MuJoCo and the solver's kinematic chain.

Source: example-robot-data's ``ur_description/urdf/ur5_robot.urdf`` (kinematics, inertials, limits and the
collision meshes), read unchanged except that visual elements are dropped and MuJoCo is told where the collision
meshes lie. The limits are the URDF's: +-2 pi rad for every joint but the elbow (+-pi), 3.15 rad/s (joints 1-3) and
3.2 rad/s (4-6), 150 Nm (1-3) and 28 Nm (4-6). The URDF has no joint to lock (no gripper), so the model has the six
arm joints. The controlled frame defaults to ``tool0``, the flange frame (z out of the flange, 0.0823 m past
wrist 3's axis); ``ee_link`` (x out of the flange) is the other frame past the last joint. The link pairs to ignore
are those ``ur_description/srdf/ur5.srdf`` disables (the self-collision check, shared.self_collision, also leaves
out adjacent links).

:class:`UR5` is a :class:`shared.arm.Arm` (registered as "ur5" in ``shared.arm.arms``).
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from shared.errors import ModelError
from shared.robot_model import ArmBase, JointLimits, _robot_data_file, _rot_to_quat_wxyz, add_torque_motors

DESCRIPTION = "ur_description"
JOINTS: tuple[str, ...] = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                           "wrist_2_joint", "wrist_3_joint")
FRAME = "tool0"
LIMIT_SET = "ur5"  # the URDF's limits, the arm's one limit set (model.limits)
# The start pose [rad]: shoulder lifted a quarter turn, elbow bent a quarter turn, the tool pointing down; away from
# the UR5's three singularities (wrist 2 at 0 or pi aligns wrists 1 and 3; elbow at 0 stretches the arm; the
# wrist centre over the base axis). tests/test_ur5.py checks its conditioning and that it is collision-free.
START_Q: tuple[float, ...] = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)

# What model.robot = "ur5" alone brings (shared.arm.ArmDescription.config_defaults), ours: the FR3's noise and
# control cost split between the three big joints and the wrist's three, and the start pose. Eq. 34's term stays on
# with the UR5's own network (shared/data/ur5_self_collision.npz, docs/self_collision.md).
ARM_DEFAULTS: tuple[str, ...] = (
    "mppi.sigma=[2.0, 2.0, 2.0, 4.0, 4.0, 4.0]", "mppi.sigma_long=[0.2, 0.2, 0.2, 0.4, 0.4, 0.4]",
    "mppi.control_cost=[0.01, 0.01, 0.01, 0.01, 0.01, 0.01]",
    f"robot.start_q=[{', '.join(repr(v) for v in START_Q)}]",
)


def _urdf_path():
    return _robot_data_file("urdf/ur5_robot.urdf", DESCRIPTION)


@functools.cache
def _urdf_limits() -> tuple[tuple[float, ...], ...]:
    """(lower, upper, velocity, effort) of each joint, as the URDF's ``<limit>`` elements give them."""
    root = ET.parse(_urdf_path()).getroot()
    by_name = {j.get("name"): j for j in root.findall("joint")}  # not the <transmission>s' <joint> references
    return tuple(tuple(float(by_name[name].find("limit").get(k)) for k in ("lower", "upper", "velocity", "effort"))
                 for name in JOINTS)


def joint_limits(limit_set: str = LIMIT_SET) -> JointLimits:
    """The URDF's limits of the six joints (the only set, LIMIT_SET); fresh arrays on every call."""
    if limit_set != LIMIT_SET:
        raise ModelError(f"unknown limit set {limit_set!r} of the UR5: expected {LIMIT_SET!r}")
    return JointLimits(*(np.array(column, dtype=np.float64) for column in zip(*_urdf_limits(), strict=True)))


def disabled_collision_pairs() -> tuple[tuple[str, str], ...]:
    """The link pairs that ``ur5.srdf`` disables (adjacent, or never in contact)."""
    root = ET.parse(_robot_data_file("srdf/ur5.srdf", DESCRIPTION)).getroot()
    return tuple((e.get("link1"), e.get("link2")) for e in root.iter("disable_collisions"))


def collision_mesh_dir() -> str:
    """The folder of the UR5's collision meshes (STL)."""
    return str(_robot_data_file("meshes/ur5/collision/base.stl", DESCRIPTION).parent)


@functools.cache
def ur5_urdf() -> str:
    """URDF text of the UR5: ur5_robot.urdf without visuals, its collision meshes named by their installed paths,
    with the ``<mujoco><compiler .../></mujoco>`` element that keeps the fixed links (tool0, ee_link) and points
    MuJoCo at the meshes' folder."""
    root = ET.parse(_urdf_path()).getroot()
    mesh_dir = collision_mesh_dir()
    for link in root.iter("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
        for mesh in link.iter("mesh"):  # package://... -> the installed file (Pinocchio needs no package dirs)
            mesh.set("filename", f"{mesh_dir}/{mesh.get('filename').rsplit('/', 1)[-1]}")
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", meshdir=collision_mesh_dir(), strippath="true", fusestatic="false",
                  discardvisual="true", balanceinertia="false")
    return ET.tostring(root, encoding="unicode")


def joint_child_links(urdf: str) -> dict[str, str]:
    """Each URDF joint's child link (a MuJoCo body of the same name)."""
    root = ET.fromstring(urdf)
    return {j.get("name"): j.find("child").get("link") for j in root.findall("joint")}


@functools.cache
def _pinocchio_model():
    import pinocchio as pin

    model = pin.buildModelFromXML(ur5_urdf())
    if model.nq != len(JOINTS) or tuple(model.names[1:]) != JOINTS:
        raise ModelError(f"expected the UR5's joints {JOINTS}, Pinocchio built {tuple(model.names[1:])}")
    return model


@dataclass(frozen=True)
class UR5(ArmBase):
    """The UR5 with a chosen controlled frame (a frame past wrist 3: ``tool0`` by default, or ``ee_link``)."""

    frame: str = FRAME
    limit_set: str = LIMIT_SET

    def __post_init__(self) -> None:
        joint_limits(self.limit_set)  # validates the name
        model = self.pinocchio_model()
        if not model.existFrame(self.frame):
            names = sorted({f.name for f in model.frames})
            raise ModelError(f"unknown frame {self.frame!r} of the UR5: expected one of {names}")
        if model.frames[model.getFrameId(self.frame)].parentJoint != model.njoints - 1:
            raise ModelError(f"frame {self.frame!r} of the UR5 is not past the last joint: expected 'tool0', "
                             "'ee_link' or 'wrist_3_link'")

    @property
    def urdf(self) -> str:
        return ur5_urdf()

    @property
    def joints(self) -> tuple[str, ...]:
        return JOINTS

    @property
    def limits(self) -> JointLimits:
        return joint_limits(self.limit_set)

    def ignored_collision_pairs(self) -> tuple[tuple[str, str], ...]:
        return disabled_collision_pairs()

    def pinocchio_model(self):
        """The Pinocchio model (6 DoF) used for M(q) and h(q, dq)."""
        return _pinocchio_model()

    def mujoco_spec(self, damping: float = 0.0, armature: float = 0.0, frictionloss: float = 0.0):
        """A ``mujoco.MjSpec`` of the UR5 plant, built as the FR3's: six torque motors limited to the URDF's efforts,
        timestep 1 ms, gravity, implicit-fast integration, the collision meshes with the pairs of ``ur5.srdf``
        excluded, and a site ``controlled_frame`` on the controlled frame. Joint dynamics (damping [Nm s/rad],
        armature [kg m^2], frictionloss [Nm]) are the plant's; the URDF gives none, so the defaults are 0."""
        import mujoco

        spec = mujoco.MjSpec.from_string(self.urdf)
        spec.modelname = "ur5"
        add_torque_motors(spec, JOINTS, self.limits.tau_max_nm, damping, armature, frictionloss)
        for a, b in self.ignored_collision_pairs():
            spec.add_exclude(bodyname1=a, bodyname2=b)
        # The site sits on the body of the controlled frame's parent joint (that joint's child link), at the frame's
        # placement in the joint's frame (Pinocchio's), whether or not MuJoCo kept the frame's own link as a body.
        model = self.pinocchio_model()
        placement = model.frames[self.frame_id()]
        body = joint_child_links(self.urdf)[model.names[placement.parentJoint]]
        site = spec.body(body).add_site()
        site.name = "controlled_frame"
        site.pos = placement.placement.translation.tolist()
        site.quat = _rot_to_quat_wxyz(placement.placement.rotation).tolist()
        return spec
