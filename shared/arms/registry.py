"""One interface for every arm simppi drives, and the registry ``arms`` of those it knows by name.

An arm is a URDF plus a small description: an arm file (shared.arms.arm_file: a TOML file naming the URDF, the
controlled frame, the joints to lock, the limits where the URDF has none, the start pose, the plant's joint
dynamics, the derived data). The shipped ones are ``shared/arms/*.toml`` (the FR3, the UR5), registered by their
names; ``model.arm = FILE`` (``--arm FILE``) registers the user's. The registry holds each as an
:class:`ArmDescription` (the planar arm of Table II is described in Python, shared/arms/planar.py). Built for one
controlled frame and limit set, it is an :class:`Arm`: what both sides use of it (the joint count and limits, the
Pinocchio model for M(q) and h(q, dq), the solver's kinematic chain, the MuJoCo plant's model and the link pairs
whose contact is ignored). The number of joints of everything else (configuration vectors, the wire, the
recording, the kernels) comes from ``Arm.dof``.

This module is light (no Pinocchio, no MuJoCo at import): shared.config validates ``model.robot`` against
``arms`` and takes each arm's joint count and limits from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from shared.arms.arm_file import (ArmFile, ArmFileError, arm_notes, config_defaults, load_arm_file,
                                  plant_dynamics)
from shared.arms.arm_file import joint_limits as file_limits
from shared.arms.base import Arm, JointLimits
from shared.errors import ModelError

ARMS_DIR = Path(__file__).resolve().parent  # the shipped arm files, shared/arms/*.toml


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
        config_values: the same as (dotted key, value) pairs (an arm file's: shared.arms.arm_file.config_defaults).
        processes: whether the solver and robot processes run it (the planar arm's Table II goals are positions
            in its plane, which the CLIs' 6-D goals do not express: it runs in one process).
        arm_file: the arm file it was read from (None: described in Python).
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
    config_values: tuple[tuple[str, Any], ...] = ()
    processes: bool = True
    arm_file: ArmFile | None = None
    plant_values: tuple[tuple[str, float], ...] = ()

    def plant_dynamics(self) -> dict[str, tuple[float, ...]]:
        """The plant's own per-joint damping, armature, frictionloss (an arm file's:
        shared.arms.arm_file.plant_dynamics; a Python arm's plant_values, one number per field)."""
        if self.arm_file is not None:
            return {k: v for k, (v, _) in plant_dynamics(self.arm_file).items()}
        given = dict(self.plant_values)
        return {k: (float(given.get(k, 0.0)),) * self.dof for k in ("damping", "armature", "frictionloss")}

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

    def derived_path(self, name: str) -> Path | None:
        """The derived file ``name`` (shared.arms.arm_file.DERIVED_FIELDS) its arm file names, or None."""
        return None if self.arm_file is None else self.arm_file.derived_path(name)

    def notes(self) -> list[str]:
        """What this arm lacks, in words (shared.arms.arm_file.arm_notes); both sides say them at start."""
        return [] if self.arm_file is None else arm_notes(self.arm_file)

    def _limit_set(self, limit_set: str) -> str:
        if not limit_set:
            return self.limit_sets[0]
        if limit_set not in self.limit_sets:
            raise ModelError(f"unknown limit set {limit_set!r} of arm {self.name!r}: expected one of "
                             f"{self.limit_sets}")
        return limit_set


def describe_arm_file(af: ArmFile, arm_class: Callable[..., Arm] | None = None) -> ArmDescription:
    """The description of an arm file; its arms are ``arm_class`` (default shared.arms.urdf_arm.UrdfArm)."""
    if arm_class is None:
        from shared.arms.urdf_arm import UrdfArm as arm_class
    return ArmDescription(
        name=af.name, joints=af.joints, frame=af.frame, start_q=af.start_q, limit_sets=af.limit_sets,
        fixed_joints=af.lock, joint_limits=lambda limit_set: file_limits(af, limit_set),
        build=lambda frame, limit_set: arm_class(frame=frame, limit_set=limit_set, arm_file=af),
        config_values=config_defaults(af), arm_file=af)


def _shipped_class(name: str) -> Callable[..., Arm] | None:
    """The Python class of a shipped arm (its module keeps the names other code imports), else None."""
    if name == "fr3":
        from shared.arms.fr3 import FR3

        return FR3
    if name == "ur5":
        from shared.arms.ur5 import UR5

        return UR5
    return None


def _planar2() -> ArmDescription:
    import shared.arms.planar as planar

    return ArmDescription(
        name="planar2", joints=planar.JOINTS, frame=planar.FRAME, start_q=planar.START_Q,
        limit_sets=(planar.LIMIT_SET,), fixed_joints=(), joint_limits=planar.joint_limits,
        build=lambda frame, limit_set: planar.PlanarArm(frame), config_defaults=planar.ARM_DEFAULTS,
        processes=False, plant_values=(("damping", planar.PLANT_DAMPING_NM_S_RAD),))


def _registry() -> dict[str, ArmDescription]:
    found = [_planar2()]
    for path in sorted(ARMS_DIR.glob("*.toml")):
        af = load_arm_file(path)
        found.append(describe_arm_file(af, _shipped_class(af.name)))
    return {d.name: d for d in sorted(found, key=lambda d: d.name)}


# Every arm this process knows: the shipped ones (fr3, planar2, ur5), then those registered from arm files.
arms: dict[str, ArmDescription] = _registry()
SHIPPED: tuple[str, ...] = tuple(arms)


def process_arms() -> tuple[str, ...]:
    """The names of the shipped arms the solver and robot processes run (not the one-process planar arm): the
    one list tests and scripts iterate over."""
    return tuple(name for name in SHIPPED if arms[name].processes)


def register_arm_file(path: str | Path) -> ArmDescription:
    """Read, check and register the arm file ``path`` under its name; the same file again is the same arm. A name
    another arm has is an ArmFileError naming ``name``."""
    af = load_arm_file(path)
    known = arms.get(af.name)
    if known is not None:
        if known.arm_file == af:
            return known
        where = f"the shipped arm shared/arms/{af.name}.toml" if af.name in SHIPPED else (
            f"the arm of {known.arm_file.source}" if known.arm_file is not None else "an arm described in Python")
        raise ArmFileError(af.source, "name", af.name, f"a name no other arm has ({af.name!r} is {where})")
    desc = describe_arm_file(af)
    arms[af.name] = desc
    return desc


def arm_description(name: str) -> ArmDescription:
    """The registered arm ``name``; ModelError naming the known ones otherwise."""
    try:
        return arms[name]
    except (KeyError, TypeError):
        raise ModelError(f"unknown arm {name!r}: expected one of {tuple(arms)} (or an arm file: model.arm = FILE)") \
            from None


def build_arm(model_cfg: Any) -> Arm:
    """The arm of a ``shared.config.ModelConfig`` (its robot, frame and limit set)."""
    return arm_description(model_cfg.robot).model(model_cfg.frame, model_cfg.limits)
