"""The arm's links as spheres (issue 15): the shipped file, checked on load, and the spheres placed in the world.

``shared/data/<arm>_link_spheres.json`` (written by ``scripts/fit_link_spheres.py``, see docs/link_spheres.md) gives,
per link, spheres ``[x, y, z, r]`` [m] whose union covers every vertex of the link's URDF collision mesh. Centres are
in the link's own frame as Pinocchio names it (the URDF link frame), so a sphere's world centre is
``oMf[link] * (x, y, z)`` and its radius is unchanged. The file::

    {"arm": "fr3", "generated_by": "scripts/fit_link_spheres.py ...", "frame_convention": FRAME_CONVENTION,
     "links": {"panda_link1": [[x, y, z, r], ...], ...},
     "coverage": {"panda_link1": {"vertices": n, "covered": n, "max_outside_m": d, "mesh_volume_m3": v,
                                  "spheres_volume_m3": v, "excess_volume_m3": v, ...}, ...}}
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from typing import Callable, NamedTuple

import numpy as np

from shared.arms.base import frame_index
from shared.errors import ModelError

FRAME_CONVENTION = "centres in the link's own frame as Pinocchio names it (the URDF link frame)"
DATA_DIR = Path(__file__).resolve().parent / "data"
COVERAGE_KEYS = ("vertices", "covered", "max_outside_m", "mesh_volume_m3", "spheres_volume_m3", "excess_volume_m3")


class LinkSpheresError(ModelError):
    """A link-spheres file is malformed: ``field`` (e.g. ``links['panda_link3'][2][3]``) holds ``value``,
    ``valid`` says what would be valid."""

    def __init__(self, source: str, field: str, value: object, valid: str) -> None:
        self.field, self.value, self.valid = field, value, valid
        shown = repr(value)
        super().__init__(f"{source}: invalid {field} = {shown[:80]}{'...' if len(shown) > 80 else ''}: "
                         f"expected {valid}")


@dataclass(frozen=True)
class ArmSpec:
    """What the sphere fit and the loader need of an arm.

    Attributes:
        model: the Pinocchio model whose frames name the links (the one the solver's chain is read from).
        collision_urdf: the URDF whose collision geometry is fitted, with the package folders of its meshes.
        plant: the compiled MuJoCo plant whose collision geoms the plant file also covers (its bodies are the URDF's
            links; a mesh geom collides as its convex hull), or None: the primitive shapes of the arm's own URDF
            as Pinocchio reads them (the FR3: panda_collision.urdf's spheres and cylinders, from which its MuJoCo
            plant is built).
    """

    model: Callable[[], object]
    collision_urdf: Callable[[], tuple[Path, list[str]]]
    plant: Callable[[], object] | None = None
    name: str = ""  # the arm's name (for messages)


def arm_file_spec(af, build: Callable[[], object] | None = None) -> ArmSpec:
    """The fit's view of the arm file ``af`` (a shared.arms.arm_file.ArmFile), registered or not: its arm built by
    ``build`` (default shared.arms.urdf_arm.UrdfArm of the file), the URDF its spheres are fitted to (derived.
    spheres_fit_urdf, else its URDF) and, where its collision shapes are meshes, its MuJoCo plant."""
    from shared.arms.arm_file import _erd_root
    from shared.arms.urdf_arm import UrdfArm

    if build is None:
        def build():
            return UrdfArm(arm_file=af)

    def collision_urdf() -> tuple[Path, list[str]]:
        """The arm file's derived.spheres_fit_urdf (else its URDF) and the folders its package:// paths resolve
        against (the arm file's package_dirs; example-robot-data's share folder for its files)."""
        urdf = af.derived_path("spheres_fit_urdf") or af.urdf_path
        dirs = [str(af.path(d)) for d in af.package_dirs]
        erd = _erd_root(urdf)
        return urdf, dirs + ([str(erd)] if erd is not None else [])

    urdf = ET.fromstring(build().urdf)
    has_meshes = any(True for c in urdf.iter("collision") for _ in c.iter("mesh"))
    return ArmSpec(lambda: build().pinocchio_model(), collision_urdf,
                   (lambda: build().mujoco_model()) if has_meshes else None, name=af.name)


def _spec(name: str) -> ArmSpec:
    """The fit's and the loader's view of the registered arm ``name`` (its arm file's derived data)."""
    from shared.arms import arms

    desc = arms[name]
    return arm_file_spec(desc.arm_file, lambda: desc.model())


class _SphereArms(Mapping):
    """The arms of the registry (shared.arms.arms) whose arm file names link spheres (derived.link_spheres or
    derived.link_spheres_plant), as ArmSpec; an arm registered later from its file is here too. "planar2"
    (shared/arms/planar.py) has none: its rods move in one plane with nothing to hit."""

    def _names(self) -> list[str]:
        from shared.arms import arms

        return [n for n, d in arms.items() if d.arm_file is not None
                and (d.derived_path("link_spheres") or d.derived_path("link_spheres_plant"))]

    def __getitem__(self, name: str) -> ArmSpec:
        if name not in self._names():
            raise KeyError(name)
        return _spec(name)

    def __iter__(self):
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())


ARMS: Mapping[str, ArmSpec] = _SphereArms()


def _derived(arm: str, field: str) -> Path:
    if arm not in ARMS:
        raise ModelError(f"unknown arm {arm!r}: expected one of {sorted(ARMS)} (arms with link spheres)")
    from shared.arms import arms

    path = arms[arm].derived_path(field)
    if path is None:
        raise ModelError(f"arm {arm!r} has no derived.{field} in its arm file {arms[arm].arm_file.source}")
    return path


def spheres_path(arm: str) -> Path:
    """The arm file's derived.link_spheres: each link's mesh covered."""
    return _derived(arm, "link_spheres")


def plant_spheres_path(arm: str) -> Path:
    """The spheres that cover each link's mesh *and* its primitive collision shapes (what the MuJoCo plant
    collides; ``scripts/fit_link_spheres.py --cover-primitives``): the file the solver's collision cost loads
    (docs/collision.md says why); the arm file's derived.link_spheres_plant."""
    return _derived(arm, "link_spheres_plant")


def base_spheres_path(arm: str) -> Path:
    """The spheres of the arm's fixed base alone, covering its mesh and primitive collision shapes as the plant file
    does (``scripts/fit_link_spheres.py --include-base --links <base> --cover-primitives``). Not in the plant file:
    the obstacle cost has nothing to steer at a base that cannot move; the robot's self-distance brake
    (robot_side/self_guard.py) needs it, since a link folding back onto the base is a self-collision. The arm
    file's derived.base_spheres_plant."""
    return _derived(arm, "base_spheres_plant")


class LinkSpheres(NamedTuple):
    """The spheres of one arm, per link (each array (n, 4): x, y, z [m] in the link frame, r [m]; read-only)."""

    arm: str
    generated_by: str
    links: dict[str, np.ndarray]
    coverage: dict[str, dict]

    @property
    def count(self) -> int:
        return sum(len(s) for s in self.links.values())

    def flat(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Every sphere in file order: its link's frame name, its centre (N, 3) in that frame, its radius (N,)."""
        names = [name for name, s in self.links.items() for _ in range(len(s))]
        stacked = np.concatenate(list(self.links.values()))
        return names, stacked[:, :3].copy(), stacked[:, 3].copy()


class JointSpheres(NamedTuple):
    """The spheres in their parent joints' frames: world centre = oMi[joint] * centre (what a chain kernel uses)."""

    joint: np.ndarray  # (N,) int: Pinocchio joint index (1 .. nj; 0 = the fixed base)
    centre: np.ndarray  # (N, 3) [m], in that joint's frame
    radius: np.ndarray  # (N,) [m]
    link: tuple[str, ...]  # (N,) the link each sphere belongs to


def _number(source: str, field: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise LinkSpheresError(source, field, value, "a finite number")
    return float(value)


def parse_link_spheres(data: object, model, arm: str = "fr3", source: str = "link spheres") -> LinkSpheres:
    """Check a decoded link-spheres document against ``model`` (its link frames) and return it.

    Raises:
        LinkSpheresError: naming the first offending field and what would be valid.
    """
    if not isinstance(data, dict):
        raise LinkSpheresError(source, "(document)", type(data).__name__, "a JSON object")
    for key in ("arm", "generated_by", "frame_convention", "links", "coverage"):
        if key not in data:
            raise LinkSpheresError(source, key, None, f"the key {key!r} (missing)")
    if data["arm"] != arm:
        raise LinkSpheresError(source, "arm", data["arm"], repr(arm))
    if not isinstance(data["generated_by"], str):
        raise LinkSpheresError(source, "generated_by", data["generated_by"], "a string (the command)")
    if data["frame_convention"] != FRAME_CONVENTION:
        raise LinkSpheresError(source, "frame_convention", data["frame_convention"], repr(FRAME_CONVENTION))
    links_in = data["links"]
    if not isinstance(links_in, dict) or not links_in:
        raise LinkSpheresError(source, "links", links_in, "a non-empty object of link frame name -> spheres")
    import pinocchio as pin

    bodies = sorted(f.name for f in model.frames if f.type == pin.FrameType.BODY)
    links: dict[str, np.ndarray] = {}
    for name, spheres in links_in.items():
        if name not in bodies:
            raise LinkSpheresError(source, f"links[{name!r}]", name, f"a link frame of the model, one of {bodies}")
        if not isinstance(spheres, list) or not spheres:
            raise LinkSpheresError(source, f"links[{name!r}]", spheres, "a non-empty list of [x, y, z, r]")
        rows = []
        for i, s in enumerate(spheres):
            if not isinstance(s, list) or len(s) != 4:
                raise LinkSpheresError(source, f"links[{name!r}][{i}]", s, "[x, y, z, r], four numbers [m]")
            row = [_number(source, f"links[{name!r}][{i}][{j}]", v) for j, v in enumerate(s)]
            if not row[3] > 0.0:
                raise LinkSpheresError(source, f"links[{name!r}][{i}][3]", s[3], "a radius > 0 [m]")
            rows.append(row)
        arr = np.array(rows, dtype=np.float64)
        arr.setflags(write=False)
        links[name] = arr
    cov_in = data["coverage"]
    if not isinstance(cov_in, dict):
        raise LinkSpheresError(source, "coverage", cov_in, "an object of link frame name -> coverage record")
    coverage: dict[str, dict] = {}
    for name in links:
        rec = cov_in.get(name)
        if not isinstance(rec, dict):
            raise LinkSpheresError(source, f"coverage[{name!r}]", rec, f"a record with {COVERAGE_KEYS}")
        for key in COVERAGE_KEYS:
            if key not in rec:
                raise LinkSpheresError(source, f"coverage[{name!r}][{key!r}]", None, "present (missing)")
            v = _number(source, f"coverage[{name!r}][{key!r}]", rec[key])
            if v < 0:
                raise LinkSpheresError(source, f"coverage[{name!r}][{key!r}]", rec[key], "a number >= 0")
        for key in ("vertices", "covered"):
            if isinstance(rec[key], float):
                raise LinkSpheresError(source, f"coverage[{name!r}][{key!r}]", rec[key], "an integer count")
        coverage[name] = dict(rec)
    extra = sorted(set(cov_in) - set(links))
    if extra:
        raise LinkSpheresError(source, f"coverage[{extra[0]!r}]", extra[0], f"a link of links, one of {list(links)}")
    return LinkSpheres(arm, data["generated_by"], links, coverage)


def load_link_spheres(arm: str = "fr3", path: str | Path | None = None, model=None) -> LinkSpheres:
    """Load and check the spheres of ``arm`` (default: the shipped file) against its Pinocchio model."""
    path = Path(path) if path is not None else spheres_path(arm)
    if model is None:
        if arm not in ARMS:
            raise ModelError(f"unknown arm {arm!r}: expected one of {sorted(ARMS)}")
        model = ARMS[arm].model()
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ModelError(f"cannot read the link spheres {path}: {exc}; regenerate them with "
                         f"scripts/fit_link_spheres.py --arm {arm}") from exc
    return parse_link_spheres(data, model, arm, str(path))


def joint_frame_spheres(spheres: LinkSpheres, model) -> JointSpheres:
    """The spheres moved from their link frames into their parent joints' frames (jMf[link] * centre)."""
    names, centres, radii = spheres.flat()
    joints, out = [], []
    for name, c in zip(names, centres, strict=True):
        frame = model.frames[frame_index(model, name)]
        joints.append(frame.parentJoint)
        out.append(np.asarray(frame.placement.rotation) @ c + np.asarray(frame.placement.translation))
    return JointSpheres(np.array(joints, dtype=np.int64), np.array(out).reshape(-1, 3), radii, tuple(names))


def checked_q(q, nq: int) -> np.ndarray:
    """``q`` as float64 joint angles [rad]; ModelError unless it is ``nq`` finite numbers."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (nq,) or not np.all(np.isfinite(q)):
        raise ModelError(f"q has shape {q.shape}: expected {nq} finite joint angles [rad]")
    return q


def world_spheres(spheres: LinkSpheres, model, data, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The spheres' world centres (N, 3) [m] and radii (N,) at configuration ``q`` (Pinocchio forward kinematics;
    ``data`` is ``model.createData()``, updated in place), in :meth:`LinkSpheres.flat` order."""
    import pinocchio as pin

    q = checked_q(q, model.nq)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    names, centres, radii = spheres.flat()
    world = np.empty_like(centres)
    for i, (name, c) in enumerate(zip(names, centres, strict=True)):
        m = data.oMf[frame_index(model, name)]
        world[i] = np.asarray(m.rotation) @ c + np.asarray(m.translation)
    return world, radii
