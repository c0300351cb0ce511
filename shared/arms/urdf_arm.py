"""The arm of an arm file (shared.arms.arm_file), built: :class:`UrdfArm`, the Pinocchio model, the MuJoCo plant and
the solver's chain from the file's URDF text; :func:`check_arm` builds each backend once."""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

from shared.arms.arm_file import ArmFile, ignored_pairs, joint_limits, plant_dynamics, urdf_text
from shared.arms.base import ArmBase, JointLimits, add_torque_motors, frame_index
from shared.errors import ModelError
from shared.geometry import quat_wxyz_from_rotation


@functools.cache
def _pinocchio_model(af: ArmFile, limit_set: str):
    import pinocchio as pin

    try:
        model = pin.buildModelFromXML(urdf_text(af, limit_set))
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f"arm file {af.source}: Pinocchio cannot build the URDF {af.urdf}: {exc}") from None
    if tuple(model.names[1:]) != af.joints:
        raise ModelError(f"arm file {af.source}: expected the joints {af.joints}, Pinocchio built "
                         f"{tuple(model.names[1:])}")
    return model


@dataclass(frozen=True)
class UrdfArm(ArmBase):
    """The arm of an arm file with a chosen controlled frame ("" = the file's) and limit set ("" = the first);
    a :class:`shared.arms.base.Arm`."""

    frame: str = ""
    limit_set: str = ""
    arm_file: ArmFile | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        af = self.arm_file
        if af is None:
            raise ModelError("UrdfArm needs arm_file (an ArmFile: shared.arms.arm_file.load_arm_file)")
        object.__setattr__(self, "frame", self.frame or af.frame)
        object.__setattr__(self, "limit_set", self.limit_set or af.limit_sets[0])
        joint_limits(af, self.limit_set)  # validates the name
        model = self.pinocchio_model()
        past = sorted({f.name for f in model.frames if f.parentJoint == model.njoints - 1})
        if not model.existFrame(self.frame):
            raise ModelError(f"unknown frame {self.frame!r} of arm {af.name!r}: expected one past its last joint, "
                             f"one of {past}")
        if model.frames[frame_index(model, self.frame)].parentJoint != model.njoints - 1:
            raise ModelError(f"frame {self.frame!r} of arm {af.name!r} is not past the last joint: expected one of "
                             f"{past}")

    @property
    def name(self) -> str:
        return self.arm_file.name

    @property
    def urdf(self) -> str:
        return urdf_text(self.arm_file, self.limit_set)

    @property
    def joints(self) -> tuple[str, ...]:
        return self.arm_file.joints

    @property
    def limits(self) -> JointLimits:
        return joint_limits(self.arm_file, self.limit_set)

    def ignored_collision_pairs(self) -> tuple[tuple[str, str], ...]:
        """The SRDF's disabled pairs and the file's ignore_pairs."""
        return ignored_pairs(self.arm_file)

    def pinocchio_model(self):
        """The Pinocchio model (nq = dof) used for M(q) and h(q, dq)."""
        return _pinocchio_model(self.arm_file, self.limit_set)

    def plant_dynamics(self) -> dict[str, tuple[float, ...]]:
        """The plant's per-joint damping, armature, frictionloss (:func:`plant_dynamics`)."""
        return {k: v for k, (v, _) in plant_dynamics(self.arm_file).items()}

    def mujoco_spec(self, damping=None, armature=None, frictionloss=None):
        """A ``mujoco.MjSpec`` of the plant: one torque motor per joint limited to the effort limits, timestep 1 ms,
        gravity, implicit-fast integration, the collision shapes with the ignored pairs excluded, and a site
        ``controlled_frame`` on the controlled frame. Joint dynamics (damping [Nm s/rad], armature [kg m^2],
        frictionloss [Nm]; one number or one per joint) are the plant's, not the controller's; None takes the
        arm's (:func:`plant_dynamics`)."""
        import mujoco

        own = self.plant_dynamics()
        try:
            spec = mujoco.MjSpec.from_string(self.urdf)
        except ValueError as exc:
            raise ModelError(f"arm file {self.arm_file.source}: MuJoCo cannot read the URDF "
                             f"{self.arm_file.urdf}: {exc}") from None
        spec.modelname = self.name
        add_torque_motors(spec, self.joints, self.limits.tau_max_nm, own["damping"] if damping is None else damping,
                          own["armature"] if armature is None else armature,
                          own["frictionloss"] if frictionloss is None else frictionloss)
        for a, b in self.ignored_collision_pairs():
            spec.add_exclude(bodyname1=a, bodyname2=b)
        # The site sits on the body of the frame's name where MuJoCo kept it (fusestatic = false keeps the links of
        # fixed joints), else on the body of the frame's parent joint (its child link) at the frame's placement.
        model = self.pinocchio_model()
        placement = model.frames[self.frame_id()]
        if spec.body(self.frame) is not None:
            import pinocchio as pin

            body, pose = self.frame, pin.SE3.Identity()
        else:
            joint = model.names[placement.parentJoint]
            body = ET.fromstring(self.urdf).find(f"joint[@name='{joint}']/child").get("link")
            pose = placement.placement
        site = spec.body(body).add_site()
        site.name = "controlled_frame"
        site.pos = pose.translation.tolist()
        site.quat = quat_wxyz_from_rotation(pose.rotation).tolist()
        return spec

    def mujoco_model(self, **joint_dynamics):
        """The compiled MuJoCo model (see ``mujoco_spec``); a mesh MuJoCo cannot load is a ModelError."""
        spec = self.mujoco_spec(**joint_dynamics)
        try:
            return spec.compile()
        except ValueError as exc:
            raise ModelError(f"arm file {self.arm_file.source}: MuJoCo cannot build the plant of "
                             f"{self.arm_file.urdf}: {exc}") from None


def check_arm(af: ArmFile) -> UrdfArm:
    """Build every backend of ``af`` once (Pinocchio, the solver's chain, the MuJoCo plant): the arm, or a
    ModelError naming what does not load."""
    arm = UrdfArm(arm_file=af)
    arm.kinematic_chain()
    arm.mujoco_model()
    return arm
