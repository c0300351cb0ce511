"""One interface for every arm simppi drives, and the registry ``arms`` of those it knows by name.

An arm is a URDF plus a small description (:class:`ArmDescription`): its actuated joints (base to tip), the limits
where the URDF has none, the start pose, the default controlled frame, the joints locked fixed. Built for one
controlled frame and limit set, it is an :class:`Arm`: what both sides use of it (the joint count and limits, the
Pinocchio model for M(q) and h(q, dq), the solver's kinematic chain, the MuJoCo plant's model and the link pairs
whose contact is ignored). The number of joints of everything else (configuration vectors, the wire, the
recording, the kernels) comes from ``Arm.dof``.

This module is light (no Pinocchio, no MuJoCo at import): shared.config validates ``model.robot`` against
``arms`` and takes each arm's joint count and limits from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol, runtime_checkable

from shared.errors import ModelError
from shared.robot_model import JointLimits, KinematicChain


@runtime_checkable
class Arm(Protocol):
    """An arm built for one controlled frame and limit set (shared.robot_model.RobotModel and its kin)."""

    frame: str  # the controlled frame (a Pinocchio frame past the last joint)

    @property
    def dof(self) -> int:
        """Actuated joints."""

    @property
    def joints(self) -> tuple[str, ...]:
        """Names of the actuated joints, base to tip (the order of q everywhere)."""

    @property
    def urdf(self) -> str:
        """The URDF text all three backends are built from."""

    @property
    def limits(self) -> JointLimits:
        """Per-joint position, velocity and torque limits (each of length dof)."""

    def pinocchio_model(self) -> Any:
        """The Pinocchio model (nq = dof) of the robot side's dynamics."""

    def frame_id(self) -> int:
        """Pinocchio's id of the controlled frame."""

    def kinematic_chain(self) -> KinematicChain:
        """The solver's chain, read from the Pinocchio model."""

    def mujoco_spec(self, damping: float = ..., armature: float = ..., frictionloss: float = ...) -> Any:
        """A ``mujoco.MjSpec`` of the plant: dof torque motors, a site ``controlled_frame``, ignored pairs excluded."""

    def mujoco_model(self, **joint_dynamics: float) -> Any:
        """The compiled MuJoCo model."""

    def ignored_collision_pairs(self) -> tuple[tuple[str, str], ...]:
        """Link pairs whose contact is never checked (adjacent links, or pairs that cannot touch)."""


@dataclass(frozen=True)
class ArmDescription:
    """What simppi knows of an arm beyond its URDF, and how to build it.

    Args:
        name: the registry key (``model.robot``).
        joints: actuated joints, base to tip.
        frame: the default controlled frame.
        start_q: the default start configuration [rad] (``robot.start_q``), inside every limit set.
        limit_sets: names of the limit sets ``model.limits`` may choose; the first is the default.
        fixed_joints: URDF joints locked fixed in the model (e.g. the FR3's fingers).
        joint_limits: limit set name -> JointLimits (no Pinocchio needed: Config checks start_q with it).
        build: (frame, limit set) -> the Arm.
        config_defaults: ``section.field=value`` overrides that load_config applies under the user's when
            ``model.robot`` is this arm (its per-joint vectors, start pose, the cost terms it has no model for).
        processes: whether the solver and robot processes run it (the planar arm's Table II goals are positions
            in its plane, which the CLIs' 6-D goals do not express: it runs in one process).
    """

    name: str
    joints: tuple[str, ...]
    frame: str
    start_q: tuple[float, ...]
    limit_sets: tuple[str, ...]
    fixed_joints: tuple[str, ...]
    joint_limits: Callable[[str], JointLimits]
    build: Callable[[str, str], Arm]
    config_defaults: tuple[str, ...] = ()
    processes: bool = True

    def __post_init__(self) -> None:
        if len(self.start_q) != len(self.joints):
            raise ModelError(f"arm {self.name!r}: start_q has {len(self.start_q)} values for {len(self.joints)} "
                             "joints")
        if not self.limit_sets:
            raise ModelError(f"arm {self.name!r}: no limit set")

    @property
    def dof(self) -> int:
        return len(self.joints)

    def limits(self, limit_set: str = "") -> JointLimits:
        """The limits of ``limit_set`` ("" = the default set); ModelError naming the valid sets if unknown."""
        return self.joint_limits(self._limit_set(limit_set))

    def model(self, frame: str = "", limit_set: str = "") -> Arm:
        """The arm for ``frame`` and ``limit_set`` ("" = the defaults)."""
        return self.build(frame or self.frame, self._limit_set(limit_set))

    def _limit_set(self, limit_set: str) -> str:
        if not limit_set:
            return self.limit_sets[0]
        if limit_set not in self.limit_sets:
            raise ModelError(f"unknown limit set {limit_set!r} of arm {self.name!r}: expected one of "
                             f"{self.limit_sets}")
        return limit_set


def _fr3() -> ArmDescription:
    from shared import robot_model as fr3

    return ArmDescription(
        name="fr3", joints=fr3.ARM_JOINTS, frame=fr3.DEFAULT_FRAME, start_q=fr3.READY_Q, limit_sets=fr3.LIMIT_SETS,
        fixed_joints=fr3.FINGER_JOINTS, joint_limits=fr3.joint_limits,
        build=lambda frame, limit_set: fr3.RobotModel(frame=frame, limit_set=limit_set))


def _planar2() -> ArmDescription:
    from shared import planar_arm as planar

    return ArmDescription(
        name="planar2", joints=planar.JOINTS, frame=planar.FRAME, start_q=planar.START_Q,
        limit_sets=(planar.LIMIT_SET,), fixed_joints=(), joint_limits=planar.joint_limits,
        build=lambda frame, limit_set: planar.PlanarArm(frame), config_defaults=planar.ARM_DEFAULTS,
        processes=False)


def _ur5() -> ArmDescription:
    from shared import ur5

    return ArmDescription(
        name="ur5", joints=ur5.JOINTS, frame=ur5.FRAME, start_q=ur5.START_Q, limit_sets=(ur5.LIMIT_SET,),
        fixed_joints=(), joint_limits=ur5.joint_limits,
        build=lambda frame, limit_set: ur5.UR5(frame=frame, limit_set=limit_set), config_defaults=ur5.ARM_DEFAULTS)


arms: dict[str, ArmDescription] = {d.name: d for d in (_fr3(), _planar2(), _ur5())}


def arm_description(name: str) -> ArmDescription:
    """The registered arm ``name``; ModelError naming the known ones otherwise."""
    try:
        return arms[name]
    except (KeyError, TypeError):
        raise ModelError(f"unknown arm {name!r}: expected one of {tuple(arms)}") from None


def build_arm(model_cfg: Any) -> Arm:
    """The arm of a ``shared.config.ModelConfig`` (its robot, frame and limit set)."""
    return arm_description(model_cfg.robot).model(model_cfg.frame, model_cfg.limits)
