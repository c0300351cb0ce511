"""The FR3 built once, for Pinocchio (robot side), MuJoCo (the simulated plant) and the solver's kinematic chain.

Source of geometry: example-robot-data's ``panda_collision.urdf`` (the Panda has the FR3's kinematics, see
docs/fr3.md) with its primitive collision shapes. Joint limits and inertials are replaced by the FR3
values of franka_description (``robots/fr3/joint_limits.yaml`` and ``robots/fr3/inertials.yaml``, Apache-2.0),
copied below with their source. The fingers are locked (fixed joints, closed), so the model has 7 DoF.

The solver never retypes kinematics: :func:`kinematic_chain` reads joint placements and axes from the Pinocchio
model built here.
"""

from __future__ import annotations

import functools
import importlib.metadata
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from shared.errors import ModelError

ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
DEFAULT_FRAME = "panda_link8"  # the flange, 0.107 m past joint 7

# The FR3 "ready" pose [rad].
READY_Q: tuple[float, ...] = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)


class JointLimits(NamedTuple):
    """Per-joint limits of the arm, each a length-7 array."""

    lower_rad: np.ndarray
    upper_rad: np.ndarray
    dq_max_rad_s: np.ndarray
    tau_max_nm: np.ndarray


# franka_description robots/fr3/joint_limits.yaml (robot system < 5.9.0, the default); docs/fr3.md.
_FR3_LOWER = (-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159)
_FR3_UPPER = (2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159)
# Robot system >= 5.9.0 widened position limits (selectable with limits = "fr3_wide").
_FR3_WIDE_LOWER = (-2.9007, -1.8361, -2.9007, -3.0770, -2.8763, 0.4398, -3.0508)
_FR3_WIDE_UPPER = (2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508)
_FR3_DQ_MAX = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
_FR3_TAU_MAX = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)

LIMIT_SETS = ("fr3", "fr3_wide")

# franka_description robots/fr3/inertials.yaml: mass [kg], com xyz [m], ixx ixy ixz iyy iyz izz [kg m^2],
# each in the link's own frame.
_FR3_INERTIALS: dict[str, tuple[float, tuple[float, ...], tuple[float, ...]]] = {
    "panda_link0": (2.3966, (-0.0172, 0.0004, 0.0745), (0.0090, 0.0, 0.0020, 0.0115, 0.0, 0.0085)),
    "panda_link1": (
        2.9274653454,
        (0.0000004128, -0.0181251324, -0.0386035970),
        (0.023927316485107913, 1.3317903455714081e-05, -0.00011404774918616684, 0.0224821613275756,
         -0.0019950320628240115, 0.006350098258530016),
    ),
    "panda_link2": (
        2.9355370338,
        (0.0031828864, -0.0743221644, 0.0088146084),
        (0.041938946257609425, 0.00020257331521090626, 0.004077784227179924, 0.02514514885014724,
         -0.0042252158006570156, 0.06170214472888839),
    ),
    "panda_link3": (
        2.2449013699,
        (0.0407015686, -0.0048200565, -0.0289730823),
        (0.02410142547240885, 0.002404694559042109, -0.002856269270114313, 0.01974053266708178,
         -0.002104212683891874, 0.019044494482244823),
    ),
    "panda_link4": (
        2.6155955791,
        (-0.0459100965, 0.0630492960, -0.0085187868),
        (0.03452998321913202, 0.01322552265982813, 0.01015142998484113, 0.028881621933049058,
         -0.0009762833870704552, 0.04125471171146641),
    ),
    "panda_link5": (
        2.3271207594,
        (-0.0016039605, 0.0292536262, -0.0972965990),
        (0.051610278463662895, -0.005715173387783472, -0.0035673167625872135, 0.04787729713371481,
         0.010673985108535986, 0.016423625579357254),
    ),
    "panda_link6": (
        1.8170376524,
        (0.0597131221, -0.0410294666, -0.0101692726),
        (0.005412333594383447, 0.006193456360285834, 0.0014219289306117652, 0.014058329545509979,
         -0.0013140753741120031, 0.016080817924212554),
    ),
    "panda_link7": (
        0.6271432862,
        (0.0045225817, 0.0086261921, -0.0161633251),
        (0.00021092389150104718, -2.433299114461931e-05, 4.564480393778983e-05, 0.00017718568002411474,
         8.744070223226438e-05, 5.993190599659971e-05),
    ),
    "panda_hand": (0.6544, (-0.0000376, 0.0119128, 0.0207260), (0.00186, 0.0, 0.0, 0.00030, -0.00002, 0.00174)),
    "panda_leftfinger": (0.0291, (0.0, 0.0152850, 0.0219675),
                         (0.00000849, 0.0, 0.0, 0.00000853, -0.00000106, 0.00000177)),
    # Our derivation, not a franka_description number: the right finger's collision shapes in this URDF are the
    # left's mirrored in y, so its com is too (y -> -y flips iyz; ixy = ixz = 0).
    "panda_rightfinger": (0.0291, (0.0, -0.0152850, 0.0219675),
                          (0.00000849, 0.0, 0.0, 0.00000853, 0.00000106, 0.00000177)),
}


def joint_limits(limit_set: str = "fr3") -> JointLimits:
    """The FR3 joint limits of ``limit_set`` ("fr3": robot system < 5.9.0, "fr3_wide": >= 5.9.0)."""
    if limit_set == "fr3":
        lower, upper = _FR3_LOWER, _FR3_UPPER
    elif limit_set == "fr3_wide":
        lower, upper = _FR3_WIDE_LOWER, _FR3_WIDE_UPPER
    else:
        raise ModelError(f"unknown limit set {limit_set!r}: expected one of {LIMIT_SETS}")
    return JointLimits(*(np.array(v, dtype=np.float64) for v in (lower, upper, _FR3_DQ_MAX, _FR3_TAU_MAX)))


@functools.cache
def _robot_data_file(name: str, description: str = "panda_description") -> Path:
    """Path of an installed example-robot-data file under ``description`` (found, not guessed)."""
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError as exc:
        raise ModelError("example-robot-data is not installed: pip install example-robot-data") from exc
    for f in files:
        if str(f).endswith(f"{description}/{name}"):
            return Path(str(f.locate()))
    raise ModelError(f"example-robot-data has no {description}/{name}")


def disabled_collision_pairs() -> tuple[tuple[str, str], ...]:
    """The link pairs that ``panda.srdf`` disables (adjacent or never in contact)."""
    root = ET.parse(_robot_data_file("srdf/panda.srdf")).getroot()
    return tuple((e.get("link1"), e.get("link2")) for e in root.iter("disable_collisions"))


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


@functools.cache
def fr3_urdf(limit_set: str = "fr3") -> str:
    """URDF text of the FR3: panda_collision.urdf with FR3 limits and inertials, fingers locked, no visuals.

    It also carries the ``<mujoco><compiler .../></mujoco>`` element MuJoCo needs to keep fixed links such as
    ``panda_link8`` (docs/fr3.md).
    """
    limits = joint_limits(limit_set)
    root = ET.parse(_robot_data_file("urdf/panda_collision.urdf")).getroot()
    for link in root.iter("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
        name = link.get("name")
        if name in _FR3_INERTIALS:
            mass, com, inertia = _FR3_INERTIALS[name]
            for old in link.findall("inertial"):
                link.remove(old)
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "origin", xyz=_fmt(com), rpy="0 0 0")
            ET.SubElement(inertial, "mass", value=repr(mass))
            keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
            ET.SubElement(inertial, "inertia", {k: repr(v) for k, v in zip(keys, inertia, strict=True)})
    for joint in root.iter("joint"):
        name = joint.get("name")
        if name in FINGER_JOINTS:
            joint.set("type", "fixed")
            for tag in ("axis", "limit", "mimic", "dynamics"):
                for child in joint.findall(tag):
                    joint.remove(child)
        elif name in ARM_JOINTS:
            i = ARM_JOINTS.index(name)
            limit = joint.find("limit")
            limit.set("lower", repr(float(limits.lower_rad[i])))
            limit.set("upper", repr(float(limits.upper_rad[i])))
            limit.set("velocity", repr(float(limits.dq_max_rad_s[i])))
            limit.set("effort", repr(float(limits.tau_max_nm[i])))
            for child in joint.findall("safety_controller"):
                joint.remove(child)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", fusestatic="false", discardvisual="true", balanceinertia="false")
    return ET.tostring(root, encoding="unicode")


class KinematicChain(NamedTuple):
    """A serial chain of revolute joints as the solver sees it (all arrays float64).

    ``T_base_tip(q) = prod_j [placement_j * Rot(axis_j, q_j)] * tip``, with ``placement_j`` the pose of joint
    j's frame in joint j-1's frame (Pinocchio's ``jointPlacements``). :meth:`z_aligned` gives the same chain with
    every axis turned onto z (the kernels' form).
    """

    placement_rot: np.ndarray  # (nj, 3, 3)
    placement_pos_m: np.ndarray  # (nj, 3)
    axis: np.ndarray  # (nj, 3), unit
    tip_rot: np.ndarray  # (3, 3): controlled frame in the last joint's frame
    tip_pos_m: np.ndarray  # (3,)
    lower_rad: np.ndarray  # (nj,)
    upper_rad: np.ndarray  # (nj,)
    dq_max_rad_s: np.ndarray  # (nj,)

    @property
    def dof(self) -> int:
        return self.axis.shape[0]

    def z_aligned(self) -> KinematicChain:
        """The same kinematics with every joint axis along z.

        With Q_j a rotation taking z onto axis_j, Rot(axis_j, q) = Q_j Rz(q) Q_j^T, so folding Q_j into placement j
        and Q_j^T into placement j+1 (or the tip) leaves T_base_tip(q) unchanged. Joint frames turn by Q_j; their
        origins and z axes in the world are the joints' origins and axes.
        """
        rots, poss = [], []
        prev = np.eye(3)
        for j in range(self.dof):
            q_j = _rotation_z_to(self.axis[j])
            rots.append(prev.T @ self.placement_rot[j] @ q_j)
            poss.append(prev.T @ self.placement_pos_m[j])
            prev = q_j
        z = np.tile([0.0, 0.0, 1.0], (self.dof, 1))
        return self._replace(placement_rot=np.array(rots), placement_pos_m=np.array(poss), axis=z,
                             tip_rot=prev.T @ self.tip_rot, tip_pos_m=prev.T @ self.tip_pos_m)


def _rotation_z_to(axis: np.ndarray) -> np.ndarray:
    """A rotation matrix whose third column is the unit vector ``axis`` (identity for z)."""
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    if np.allclose(a, [0.0, 0.0, 1.0]):
        return np.eye(3)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, a)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(a, x), a])


_AXES = {"RX": (1.0, 0.0, 0.0), "RY": (0.0, 1.0, 0.0), "RZ": (0.0, 0.0, 1.0)}


class ArmBase:
    """What every arm (shared.arm.Arm) derives alike from its joints, limits, Pinocchio model and MuJoCo spec: the
    joint count, the controlled frame's id, the solver's kinematic chain and the compiled plant model. A subclass
    gives ``frame``, ``joints``, ``limits``, ``urdf``, ``pinocchio_model()``, ``mujoco_spec()`` and
    ``ignored_collision_pairs()``."""

    frame: str

    @property
    def dof(self) -> int:
        return len(self.joints)  # type: ignore[attr-defined]

    def frame_id(self) -> int:
        """Pinocchio's id of the controlled frame."""
        return self.pinocchio_model().getFrameId(self.frame)  # type: ignore[attr-defined]

    def kinematic_chain(self) -> KinematicChain:
        """The solver's chain, read from the Pinocchio model (never retyped)."""
        return chain_from_pinocchio(self.pinocchio_model(), self.frame, self.limits)  # type: ignore[attr-defined]

    def mujoco_model(self, **joint_dynamics):
        """The compiled MuJoCo model (see ``mujoco_spec``)."""
        return self.mujoco_spec(**joint_dynamics).compile()  # type: ignore[attr-defined]


@dataclass(frozen=True)
class RobotModel(ArmBase):
    """The FR3 with a chosen controlled frame; builds each backend's model from the same URDF text.

    Args:
        frame: name of the controlled frame (default the flange ``panda_link8``; e.g. ``panda_hand_tcp``).
        limit_set: "fr3" (robot system < 5.9.0) or "fr3_wide" (>= 5.9.0).
    """

    frame: str = DEFAULT_FRAME
    limit_set: str = "fr3"

    def __post_init__(self) -> None:
        joint_limits(self.limit_set)  # validates the name
        model = self.pinocchio_model()
        if not model.existFrame(self.frame):
            names = sorted({f.name for f in model.frames})
            raise ModelError(f"unknown frame {self.frame!r}: expected one of {names}")

    @property
    def urdf(self) -> str:
        return fr3_urdf(self.limit_set)

    @property
    def limits(self) -> JointLimits:
        return joint_limits(self.limit_set)

    @property
    def joints(self) -> tuple[str, ...]:
        return ARM_JOINTS

    def ignored_collision_pairs(self) -> tuple[tuple[str, str], ...]:
        """The pairs ``panda.srdf`` disables (:func:`disabled_collision_pairs`)."""
        return disabled_collision_pairs()

    def pinocchio_model(self):
        """The Pinocchio model (7 DoF) used for M(q) and h(q, dq)."""
        return _pinocchio_model(self.limit_set)

    def mujoco_spec(self, damping: float = 0.003, armature: float = 0.0, frictionloss: float = 0.0):
        """A ``mujoco.MjSpec`` of the FR3 plant.

        7 torque motors limited to the FR3 torques, timestep 1 ms, gravity, implicit-fast integration, the
        primitive collision shapes with the pairs of ``panda.srdf`` excluded, and a site on the controlled frame
        (named ``controlled_frame``). Joint dynamics (damping [Nm s/rad], armature [kg m^2], frictionloss [Nm])
        are the plant's and not part of the controller's model; the defaults are franka_description's.
        """
        import mujoco

        spec = mujoco.MjSpec.from_string(self.urdf)
        spec.modelname = "fr3"
        add_torque_motors(spec, ARM_JOINTS, self.limits.tau_max_nm, damping, armature, frictionloss)
        for a, b in self.ignored_collision_pairs():
            spec.add_exclude(bodyname1=a, bodyname2=b)
        placement = self.pinocchio_model().frames[self.frame_id()]
        # Attach the site to the body of the same name if MuJoCo kept it, else to the parent joint's body.
        body_name = self.frame if spec.body(self.frame) is not None else None
        if body_name is None:
            model = self.pinocchio_model()
            body_name = model.names[placement.parentJoint].replace("joint", "link")
            site_pose = placement.placement
        else:
            import pinocchio as pin

            site_pose = pin.SE3.Identity()
        site = spec.body(body_name).add_site()
        site.name = "controlled_frame"
        site.pos = site_pose.translation.tolist()
        site.quat = _rot_to_quat_wxyz(site_pose.rotation).tolist()
        return spec


def chain_from_pinocchio(model, frame: str, limits: JointLimits) -> KinematicChain:
    """The solver's chain of a Pinocchio model of revolute joints, ending at ``frame`` (used by every robot)."""
    rots, poss, axes = [], [], []
    for j in range(1, model.njoints):
        short = model.joints[j].shortname().removeprefix("JointModel")
        if short in _AXES:
            axis = np.array(_AXES[short])
        elif short == "RevoluteUnaligned":
            axis = np.asarray(model.joints[j].extract().axis, dtype=np.float64)
        else:
            raise ModelError(f"joint {model.names[j]} is {short}: the solver handles revolute joints only")
        placement = model.jointPlacements[j]
        rots.append(np.array(placement.rotation))
        poss.append(np.array(placement.translation))
        axes.append(axis / np.linalg.norm(axis))
    placement = model.frames[model.getFrameId(frame)]
    if placement.parentJoint != model.njoints - 1:
        raise ModelError(f"frame {frame!r} is not attached past the last joint")
    return KinematicChain(
        placement_rot=np.array(rots),
        placement_pos_m=np.array(poss),
        axis=np.array(axes),
        tip_rot=np.array(placement.placement.rotation),
        tip_pos_m=np.array(placement.placement.translation),
        lower_rad=limits.lower_rad.copy(),
        upper_rad=limits.upper_rad.copy(),
        dq_max_rad_s=limits.dq_max_rad_s.copy(),
    )


@functools.cache
def _pinocchio_model(limit_set: str):
    import pinocchio as pin

    model = pin.buildModelFromXML(fr3_urdf(limit_set))
    if model.nq != len(ARM_JOINTS):
        raise ModelError(f"expected a 7-DoF model, Pinocchio built nq = {model.nq}")
    return model


def _rot_to_quat_wxyz(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    import mujoco

    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot, dtype=np.float64).reshape(9))
    return quat


def add_torque_motors(spec, joints, tau_max, damping: float, armature: float, frictionloss: float) -> None:
    """The plant's simulation options (1 ms, gravity, implicit-fast) and, per joint, its dynamics and a torque motor
    limited to ``tau_max`` (named motor1..N): what every simppi MuJoCo plant is built with."""
    import mujoco

    spec.option.timestep = 0.001
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for i, name in enumerate(joints):
        joint = spec.joint(name)
        joint.damping = [damping, 0.0, 0.0]  # MuJoCo 4: [linear, quadratic, cubic] coefficients
        joint.armature = armature
        joint.frictionloss = frictionloss
        act = spec.add_actuator()
        act.name = f"motor{i + 1}"
        act.target = name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_motor()
        act.ctrllimited = True
        act.ctrlrange = [-tau_max[i], tau_max[i]]
