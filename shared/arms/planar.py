"""A 2-DoF planar arm (the paper's Table II, section IV-C.1), built once for Pinocchio, MuJoCo and the solver.

Two revolute joints about the base z axis, two uniform rods in the horizontal x-y plane, the controlled frame
``tip`` at the end of the second rod. The paper gives no dimensions; these are ours: rods of L1 = 0.5 m, 2 kg and
L2 = 0.4 m, 1 kg. Gravity acts along -z, so it exerts no joint torque. Forward kinematics (closed form, for tests):

    x = L1 cos q1 + L2 cos(q1 + q2),   y = L1 sin q1 + L2 sin(q1 + q2),   z = 0.

:class:`PlanarArm` is an :class:`shared.arms.Arm` (registered as "planar2" in ``shared.arms.arms``), so the same
MujocoPlant, ControlLaw and FrameKinematics drive it. ``shared.config.planar_config()`` is a complete configuration
for it (Table II's, the preset shared/presets/planar.toml).
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from shared.errors import ModelError
from shared.geometry import quat_wxyz_from_rotation
from shared.arms.base import ArmBase, JointLimits, add_torque_motors

LINK_LENGTHS_M = (0.5, 0.4)
LINK_MASSES_KG = (2.0, 1.0)
JOINTS = ("joint1", "joint2")
FRAME = "tip"
# Limits (ours): the elbow stops short of folding onto the first rod.
LOWER_RAD = (-math.pi, -2.8)
UPPER_RAD = (math.pi, 2.8)
DQ_MAX_RAD_S = (3.0, 3.0)
TAU_MAX_NM = (50.0, 30.0)
LIMIT_SET = "planar2"  # the arm's one limit set (model.limits)
# The plant's joint damping [Nm s/rad]: the FR3's franka_description value, which every arm's plant had before the
# plant's dynamics belonged to the arm; kept so that Table II runs as measured (the rods have no URDF dynamics).
PLANT_DAMPING_NM_S_RAD = 0.003
START_Q = (0.0, math.pi / 2)  # tip at (0.5, 0.4, 0)
TABLE2_GOAL = (0.35, 0.55, 0.0)  # 0.21 m from the start, inside the annulus 0.1 m < r < 0.9 m

# What model.robot = "planar2" alone brings (shared.arms.ArmDescription.config_defaults): per-joint vectors of its two
# joints (shared/presets/planar.toml's), its start pose, no self-collision term (the network is the FR3's).
ARM_DEFAULTS: tuple[str, ...] = (
    "mppi.sigma=[1.0, 1.0]", "mppi.sigma_long=[1.0, 1.0]", "mppi.control_cost=[1.0, 1.0]",
    f"robot.start_q=[{START_Q[0]!r}, {START_Q[1]!r}]", "cost.self_collision.enabled=false",
)


def joint_limits(limit_set: str = LIMIT_SET) -> JointLimits:
    """The arm's limits (its only set is LIMIT_SET)."""
    if limit_set != LIMIT_SET:
        raise ModelError(f"unknown limit set {limit_set!r} of the planar arm: expected {LIMIT_SET!r}")
    return JointLimits(*(np.array(v, dtype=np.float64) for v in (LOWER_RAD, UPPER_RAD, DQ_MAX_RAD_S, TAU_MAX_NM)))


def forward_kinematics_xy(q: np.ndarray) -> np.ndarray:
    """Closed-form tip position (..., 3) for joint angles q (..., 2) (the module docstring's formula)."""
    q = np.asarray(q, dtype=np.float64)
    l1, l2 = LINK_LENGTHS_M
    a, b = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([l1 * np.cos(a) + l2 * np.cos(b), l1 * np.sin(a) + l2 * np.sin(b), np.zeros(a.shape)], axis=-1)


def _rod_inertial(link: ET.Element, length: float, mass: float) -> None:
    """A uniform rod along x from the link origin: com at L/2, I_yy = I_zz = m L^2 / 12 (I_xx small, not 0)."""
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=f"{length / 2!r} 0 0", rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=repr(mass))
    i_rod = mass * length * length / 12.0
    ET.SubElement(inertial, "inertia", ixx=repr(1e-4 * mass), ixy="0", ixz="0", iyy=repr(i_rod), iyz="0",
                  izz=repr(i_rod))


@functools.cache
def planar_urdf() -> str:
    """URDF text of the arm (with the ``<mujoco>`` compiler element that keeps the fixed ``tip`` link)."""
    root = ET.Element("robot", name="planar2")
    ET.SubElement(root, "link", name="base")
    parent = "base"
    offset = 0.0
    for i, name in enumerate(JOINTS):
        link = ET.SubElement(root, "link", name=f"link{i + 1}")
        _rod_inertial(link, LINK_LENGTHS_M[i], LINK_MASSES_KG[i])
        joint = ET.SubElement(root, "joint", name=name, type="revolute")
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=f"link{i + 1}")
        ET.SubElement(joint, "origin", xyz=f"{offset!r} 0 0", rpy="0 0 0")
        ET.SubElement(joint, "axis", xyz="0 0 1")
        ET.SubElement(joint, "limit", lower=repr(LOWER_RAD[i]), upper=repr(UPPER_RAD[i]),
                      effort=repr(TAU_MAX_NM[i]), velocity=repr(DQ_MAX_RAD_S[i]))
        parent, offset = f"link{i + 1}", LINK_LENGTHS_M[i]
    ET.SubElement(root, "link", name=FRAME)
    tip = ET.SubElement(root, "joint", name="tip_joint", type="fixed")
    ET.SubElement(tip, "parent", link=parent)
    ET.SubElement(tip, "child", link=FRAME)
    ET.SubElement(tip, "origin", xyz=f"{offset!r} 0 0", rpy="0 0 0")
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", fusestatic="false", discardvisual="true", balanceinertia="false")
    return ET.tostring(root, encoding="unicode")


@functools.cache
def _pinocchio_model():
    import pinocchio as pin

    model = pin.buildModelFromXML(planar_urdf())
    if model.nq != len(JOINTS):
        raise ModelError(f"expected a 2-DoF model, Pinocchio built nq = {model.nq}")
    return model


@dataclass(frozen=True)
class PlanarArm(ArmBase):
    """The 2-DoF planar arm; ``frame`` must be "tip" (kept for the same constructor as FR3)."""

    frame: str = FRAME

    def __post_init__(self) -> None:
        if self.frame != FRAME:
            raise ModelError(f"unknown frame {self.frame!r} of the planar arm: expected {FRAME!r}")

    @property
    def urdf(self) -> str:
        return planar_urdf()

    @property
    def joints(self) -> tuple[str, ...]:
        return JOINTS

    @property
    def limits(self) -> JointLimits:
        return joint_limits()

    def ignored_collision_pairs(self) -> tuple[tuple[str, str], ...]:
        return ()  # no collision geometry

    def pinocchio_model(self):
        return _pinocchio_model()

    def mujoco_spec(self, damping=None, armature=None, frictionloss=None):
        """A ``mujoco.MjSpec`` of the arm: timestep 1 ms, torque motors limited to TAU_MAX_NM, no collision
        geometry (the rods move in one plane; nothing to hit), a site ``controlled_frame`` on the tip. Joint
        dynamics: None takes the arm's own (PLANT_DAMPING_NM_S_RAD, no armature or friction loss)."""
        import mujoco

        damping = PLANT_DAMPING_NM_S_RAD if damping is None else damping
        armature = 0.0 if armature is None else armature
        frictionloss = 0.0 if frictionloss is None else frictionloss

        spec = mujoco.MjSpec.from_string(self.urdf)
        spec.modelname = "planar2"
        add_torque_motors(spec, JOINTS, TAU_MAX_NM, damping, armature, frictionloss)
        site = spec.body(FRAME).add_site()
        site.name = "controlled_frame"
        site.pos = [0.0, 0.0, 0.0]
        site.quat = quat_wxyz_from_rotation(np.eye(3)).tolist()
        return spec
