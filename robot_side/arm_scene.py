"""The arm for Foxglove's 3D panel: its URDF, and from a tick's joint state the transforms of every link.

The recording's writer process (robot_side.recording) builds one :class:`ArmScene` and writes, off the 1 kHz loop:

- ``/robot_description`` once: :func:`display_urdf`, the URDF the model is built from (the kinematics the robot
  and the solver use, its collision shapes) with the ``<visual>`` meshes of the file it came from put back, their
  ``package://example-robot-data/...`` paths rewritten as ``file://`` URIs of the installed example-robot-data;
- ``/tf``: ``foxglove.FrameTransforms``, one transform per URDF joint (parent link -> child link, the joint's
  position included, as a robot_state_publisher would) and ``world`` -> the root link: a tree rooted at
  :data:`WORLD_FRAME`, the plant's world frame, in which the goal and the obstacles are written too;
- ``/joint_states``: ``foxglove.JointStates`` (position, velocity, effort of each actuated joint).

The transforms come from MuJoCo's kinematics of the arm's own model (``mj_kinematics``: its bodies are the URDF's
links, fixed ones kept), so they are the plant's link poses. Messages are encoded as protobuf by foxglove-sdk
(``foxglove.messages``), whose schemas the file carries.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from shared.arms import arm_description

WORLD_FRAME = "world"  # the root of the recording's frames: the plant's world (the arm's base sits at its origin)
_PACKAGE = "package://example-robot-data/robots/"


class LinkTransform(NamedTuple):
    """One edge of the frame tree: ``child``'s pose in ``parent`` (translation [m], unit quaternion w, x, y, z)."""

    parent: str
    child: str
    translation: np.ndarray
    quat_wxyz: np.ndarray


def _mesh_uri(filename: str, robots_dir: Path) -> str:
    """A mesh path as a URI Foxglove fetches on this machine: package://example-robot-data/robots/... and absolute
    paths become file:// URIs of the installed files."""
    if filename.startswith(_PACKAGE):
        return (robots_dir / filename[len(_PACKAGE):]).resolve().as_uri()
    if filename.startswith("/"):
        return Path(filename).as_uri()
    return filename


def display_urdf(robot: str, urdf: str) -> str:
    """The URDF for /robot_description: ``urdf`` (the model's) without its ``<mujoco>`` element, with the visuals of
    the URDF the arm file names (the model's URDF drops them) put back on their links, and every mesh named by a
    file:// URI. An arm without an arm file (the planar arm) keeps its collision shapes only (Foxglove draws those
    when a link has no visual); a visual mesh that does not resolve keeps its name."""
    from shared.arms.arm_file import resolve_mesh

    root = ET.fromstring(urdf)
    for mj in root.findall("mujoco"):
        root.remove(mj)
    af = arm_description(robot).arm_file
    if af is not None:
        source = ET.parse(af.urdf_path).getroot()
        visuals = {link.get("name"): link.findall("visual") for link in source.iter("link")}
        for link in root.iter("link"):
            for i, visual in enumerate(visuals.get(link.get("name"), ())):
                for mesh in visual.iter("mesh"):
                    path = resolve_mesh(mesh.get("filename", ""), af)
                    if path is not None and path.is_file():
                        mesh.set("filename", str(path.resolve()))
                link.insert(i, visual)
    for mesh in root.iter("mesh"):
        mesh.set("filename", _mesh_uri(mesh.get("filename"), Path("/")))
    return ET.tostring(root, encoding="unicode")


class ArmScene:
    """The arm ``robot`` (a shared.arms name) with limit set ``limits``: its description and its link transforms.

    Args:
        robot: "fr3", "ur5" (any arm of shared.arms.arms).
        limits: its limit set ("" = the default; it changes the URDF's <limit> values only).
    """

    def __init__(self, robot: str, limits: str = "") -> None:
        arm = arm_description(robot).model(limit_set=limits)
        self.robot = robot
        self.joints: tuple[str, ...] = tuple(arm.joints)
        self.urdf = display_urdf(robot, arm.urdf)
        self._model = arm.mujoco_model()
        self._data = mujoco.MjData(self._model)
        self._qadr = np.array([self._model.joint(j).qposadr[0] for j in self.joints])
        m = self._model
        self.links: tuple[str, ...] = tuple(m.body(b).name for b in range(1, m.nbody))  # body 0 is the world
        self._parents = [WORLD_FRAME if m.body_parentid[b] == 0 else m.body(m.body_parentid[b]).name
                         for b in range(1, m.nbody)]
        self._parent_ids = m.body_parentid[1:].copy()

    def link_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each link's pose in the world at ``q`` [rad]: positions (n, 3) [m], quaternions (n, 4) (w, x, y, z), in
        the order of ``links``."""
        self._data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self._model, self._data)
        return self._data.xpos[1:].copy(), self._data.xquat[1:].copy()

    def transforms(self, q: np.ndarray) -> list[LinkTransform]:
        """The frame tree at ``q``: for each link, its pose in its parent link (the root link's in WORLD_FRAME)."""
        self.link_poses(q)
        xpos, xquat = self._data.xpos, self._data.xquat
        out, inv, rel, t = [], np.zeros(4), np.zeros(4), np.zeros(3)
        for i, (parent, child) in enumerate(zip(self._parents, self.links, strict=True)):
            p, b = self._parent_ids[i], i + 1
            mujoco.mju_negQuat(inv, xquat[p])
            mujoco.mju_mulQuat(rel, inv, xquat[b])
            mujoco.mju_rotVecQuat(t, xpos[b] - xpos[p], inv)
            out.append(LinkTransform(parent, child, t.copy(), rel.copy()))
        return out

    def frame_transforms(self, t_ns: int, q: np.ndarray) -> bytes:
        """``foxglove.FrameTransforms`` of :meth:`transforms` at ``q``, stamped ``t_ns``, encoded (protobuf)."""
        import foxglove.messages as fm

        stamp = fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)
        return fm.FrameTransforms(transforms=[
            fm.FrameTransform(timestamp=stamp, parent_frame_id=e.parent, child_frame_id=e.child,
                              translation=fm.Vector3(x=float(e.translation[0]), y=float(e.translation[1]),
                                                     z=float(e.translation[2])),
                              rotation=fm.Quaternion(x=float(e.quat_wxyz[1]), y=float(e.quat_wxyz[2]),
                                                     z=float(e.quat_wxyz[3]), w=float(e.quat_wxyz[0])))
            for e in self.transforms(q)]).encode()

    def joint_states(self, t_ns: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> bytes:
        """``foxglove.JointStates`` of the actuated joints (position [rad], velocity [rad/s], effort [N m]),
        stamped ``t_ns``, encoded (protobuf)."""
        import foxglove.messages as fm

        return fm.JointStates(timestamp=fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000),
                              joints=[fm.JointState(name=n, position=float(a), velocity=float(v), effort=float(e))
                                      for n, a, v, e in zip(self.joints, q, dq, tau, strict=True)]).encode()


def foxglove_schema(name: str):
    """The foxglove-sdk schema of message ``name`` ("FrameTransforms", "JointStates"): (name, encoding, data)."""
    import foxglove.messages as fm

    schema = getattr(fm, name).get_schema()
    return schema.name, schema.encoding, bytes(schema.data)
