"""What every arm is built from, whatever describes it: the limits and kinematic-chain types, the base class of a
built arm (shared.arms.Arm), the solver's chain read from a Pinocchio model, and the MuJoCo plant's motors.

Light at import (no Pinocchio, no MuJoCo): shared.config and shared.arms import it.
"""

from __future__ import annotations

import functools
import importlib.metadata
from pathlib import Path
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from shared.errors import ModelError


class JointLimits(NamedTuple):
    """Per-joint limits of the arm, each a length-7 array."""

    lower_rad: np.ndarray
    upper_rad: np.ndarray
    dq_max_rad_s: np.ndarray
    tau_max_nm: np.ndarray



@functools.cache
def robot_data_file(name: str, description: str = "panda_description") -> Path:
    """Path of an installed example-robot-data file under ``description`` (found, not guessed)."""
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError as exc:
        raise ModelError("example-robot-data is not installed: pip install example-robot-data") from exc
    for f in files:
        if str(f).endswith(f"{description}/{name}"):
            return Path(str(f.locate()))
    raise ModelError(f"example-robot-data has no {description}/{name}")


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


def frame_index(model, name: str) -> int:
    """Pinocchio's id of frame ``name``: the one frame of that name, or the link's (BODY) where a joint of the URDF
    has the link's name too (e.g. the Z1's fixed joint and link ``gripperStator``)."""
    matches = [i for i, f in enumerate(model.frames) if f.name == name]
    if len(matches) > 1:
        import pinocchio as pin

        bodies = [i for i in matches if model.frames[i].type == pin.FrameType.BODY]
        if bodies:
            return bodies[0]
    return matches[0] if matches else model.getFrameId(name)


@runtime_checkable
class Arm(Protocol):
    """An arm built for one controlled frame and limit set (shared.arms.fr3.FR3 and its kin)."""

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

    def mujoco_spec(self, damping: Any = None, armature: Any = None, frictionloss: Any = None) -> Any:
        """A ``mujoco.MjSpec`` of the plant: dof torque motors, a site ``controlled_frame``, ignored pairs excluded."""

    def mujoco_model(self, **joint_dynamics: float) -> Any:
        """The compiled MuJoCo model."""

    def ignored_collision_pairs(self) -> tuple[tuple[str, str], ...]:
        """Link pairs whose contact is never checked (adjacent links, or pairs that cannot touch)."""


class ArmBase:
    """What every arm (shared.arms.Arm) derives alike from its joints, limits, Pinocchio model and MuJoCo spec: the
    joint count, the controlled frame's id, the solver's kinematic chain and the compiled plant model. A subclass
    gives ``frame``, ``joints``, ``limits``, ``urdf``, ``pinocchio_model()``, ``mujoco_spec()`` and
    ``ignored_collision_pairs()``."""

    frame: str

    @property
    def dof(self) -> int:
        return len(self.joints)  # type: ignore[attr-defined]

    def frame_id(self) -> int:
        """Pinocchio's id of the controlled frame."""
        return frame_index(self.pinocchio_model(), self.frame)  # type: ignore[attr-defined]

    def kinematic_chain(self) -> KinematicChain:
        """The solver's chain, read from the Pinocchio model (never retyped)."""
        return chain_from_pinocchio(self.pinocchio_model(), self.frame, self.limits)  # type: ignore[attr-defined]

    def mujoco_model(self, **joint_dynamics):
        """The compiled MuJoCo model (see ``mujoco_spec``)."""
        return self.mujoco_spec(**joint_dynamics).compile()  # type: ignore[attr-defined]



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
    placement = model.frames[frame_index(model, frame)]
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


def per_joint(value, n: int, name: str) -> tuple[float, ...]:
    """A joint-dynamics value as ``n`` floats: one number for every joint, or a sequence of ``n``."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (float(value),) * n
    values = tuple(float(v) for v in value)
    if len(values) != n:
        raise ModelError(f"plant {name}: {len(values)} values for {n} joints: expected one number or {n}")
    return values


def add_torque_motors(spec, joints, tau_max, damping, armature, frictionloss) -> None:
    """The plant's simulation options (1 ms, gravity, implicit-fast) and, per joint, its dynamics and a torque motor
    limited to ``tau_max`` (named motor1..N): what every simppi MuJoCo plant is built with. ``damping`` [Nm s/rad],
    ``armature`` [kg m^2] and ``frictionloss`` [Nm] are each one number for every joint or one per joint."""
    import mujoco

    n = len(joints)
    damping, armature, frictionloss = (per_joint(v, n, k) for v, k in ((damping, "damping"),
                                                                        (armature, "armature"),
                                                                        (frictionloss, "frictionloss")))
    spec.option.timestep = 0.001
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for i, name in enumerate(joints):
        joint = spec.joint(name)
        joint.damping = [damping[i], 0.0, 0.0]  # MuJoCo 4: [linear, quadratic, cubic] coefficients
        joint.armature = armature[i]
        joint.frictionloss = frictionloss[i]
        act = spec.add_actuator()
        act.name = f"motor{i + 1}"
        act.target = name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_motor()
        act.ctrllimited = True
        act.ctrlrange = [-tau_max[i], tau_max[i]]
