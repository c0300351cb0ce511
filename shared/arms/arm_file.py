"""An arm described by data: a small TOML file over a URDF, read, checked and built into a :class:`UrdfArm`.

The file (docs/arms.md is the recipe; ``shared/arms/fr3.toml`` and ``shared/arms/ur5.toml`` are the shipped ones)::

    name = "ur5"                                        # the arm's name (model.robot); default the file's stem
    urdf = "example-robot-data:ur_description/urdf/ur5_robot.urdf"   # or a path (relative to this file)
    frame = "tool0"                                     # the controlled frame: a URDF link (or joint)
    joints = ["shoulder_pan_joint", ...]                # optional: the chain from the base to frame (checked)
    lock = []                                           # movable joints off that chain, locked fixed
    srdf = "example-robot-data:ur_description/srdf/ur5.srdf"         # optional: its disable_collisions pairs
    ignore_pairs = [["a", "b"]]                         # optional: more link pairs never checked for contact
    package_dirs = ["meshes"]                           # optional: where package://NAME/... URIs resolve
    start_q = [0.0, -1.5707963267948966, ...]           # the start pose [rad], inside every limit set

    [limits.ur5]                # limit sets, the first the default; a field left out is the URDF's
    lower = [...]               # [rad]; also upper [rad], velocity [rad/s], effort [Nm]: one value per joint

    [inertials.link]            # optional: a link's inertial replaced (mass [kg], com [m], inertia
    mass = 1.0                  # ixx ixy ixz iyy iyz izz [kg m^2], in the link frame)
    com = [0.0, 0.0, 0.0]
    inertia = [0.01, 0.0, 0.0, 0.01, 0.0, 0.01]

    [plant]                     # optional: the MuJoCo plant's joint dynamics, one number or one per joint;
    damping = 0.003             # [Nm s/rad] a value left out is the URDF's <dynamics damping> (frictionloss:
    armature = 0.0              # [kg m^2]   <dynamics friction>), else 0; armature: 0
    frictionloss = 0.0          # [Nm]

    [config]                    # optional: configuration defaults model.robot = this arm brings
    mppi.sigma = [...]          # (default per-joint vectors: 2 / 0.2 / 0.01, the last three joints 4 / 0.4)

    [derived]                   # optional, paths relative to this file: the derived data
    self_collision = "..."      # eq. 34's network (.npz); absent: the term is off for this arm
    link_spheres = "..."        # the link spheres (.json, shared.link_spheres), the plant file covering the
    link_spheres_plant = "..."  # plant's shapes (the obstacle cost's), the base's (the self-distance brake's);
    base_spheres_plant = "..."  # absent: the obstacle cost and the self-distance brake are off for this arm
    spheres_fit_urdf = "..."    # the URDF whose collision meshes scripts/fit_link_spheres.py fits (default urdf)

:func:`load_arm_file` reads and checks a file without Pinocchio or MuJoCo (the URDF is parsed as XML: a serial
chain from the base to the frame, every other movable joint locked, limits for every joint, meshes MuJoCo can
read, a start pose inside the limits); anything wrong is one :class:`ArmFileError` naming the field and what is
valid. :class:`shared.arms.urdf_arm.UrdfArm` builds the backends from it (shared.arms.Arm). :func:`arm_file_toml`
writes an :class:`ArmFile` back as TOML (loading that gives the same ArmFile).
"""

from __future__ import annotations

import functools
import math
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shared.arms.base import JointLimits, robot_data_file
from shared.errors import ConfigError, ModelError, known_keys

ERD = "example-robot-data:"  # the prefix of a URDF (or SRDF) installed with example-robot-data
KEYS = ("name", "urdf", "frame", "joints", "lock", "srdf", "ignore_pairs", "package_dirs", "start_q", "limits",
        "inertials", "plant", "config", "derived")
LIMIT_FIELDS = ("lower", "upper", "velocity", "effort")  # [rad], [rad], [rad/s], [Nm]
PLANT_FIELDS = ("damping", "armature", "frictionloss")
DERIVED_FIELDS = ("self_collision", "link_spheres", "link_spheres_plant", "base_spheres_plant", "spheres_fit_urdf")
MESH_SUFFIXES = (".stl", ".obj", ".msh")  # what MuJoCo's plant loads
MAX_JOINTS = 8  # the solver kernels' limit (solver_side.kernels.self_collision.MAX_DOF)
MOVABLE = ("revolute", "continuous", "prismatic", "floating", "planar")
# The per-joint vectors an arm file that sets none gets (the pattern of the FR3's and the UR5's: the wrist's three
# joints, light, get twice the noise of the others).
DEFAULT_SIGMA, DEFAULT_SIGMA_WRIST = 2.0, 4.0
DEFAULT_SIGMA_LONG, DEFAULT_SIGMA_LONG_WRIST = 0.2, 0.4
DEFAULT_CONTROL_COST = 0.01


class ArmFileError(ConfigError):
    """An arm file is invalid: ``field`` (e.g. ``limits.fr3.lower``) holds ``value``; ``valid`` says what is valid."""

    def __init__(self, source: str, field: str, value: object, valid: str) -> None:
        super().__init__(field, value, valid)
        shown = repr(value)
        shown = shown if len(shown) <= 80 else shown[:77] + "..."
        self.args = (f"arm file {source}: invalid {field} = {shown}: expected {valid}",)

    def __str__(self) -> str:
        return self.args[0]


@dataclass(frozen=True)
class ArmFile:
    """An arm file as read and checked (its values as written, lists as tuples; ``joints`` the chain).

    ``base_dir`` is the folder its relative paths resolve against (two files are the same arm only from the same
    folder), ``source`` the file (for messages)."""

    name: str
    urdf: str
    frame: str
    joints: tuple[str, ...]
    start_q: tuple[float, ...]
    lock: tuple[str, ...] = ()
    srdf: str = ""
    ignore_pairs: tuple[tuple[str, str], ...] = ()
    package_dirs: tuple[str, ...] = ()
    limits: tuple[tuple[str, tuple[tuple[str, tuple[float, ...]], ...]], ...] = ()  # set -> ((field, values),)
    inertials: tuple[tuple[str, float, tuple[float, ...], tuple[float, ...]], ...] = ()  # (link, mass, com, I)
    plant: tuple[tuple[str, Any], ...] = ()  # (field, number or tuple)
    config: tuple[tuple[str, Any], ...] = ()  # (dotted key, value)
    derived: tuple[tuple[str, str], ...] = ()  # (field, path as written)
    base_dir: str = "."  # part of the arm: the same text in another folder may name other files
    source: str = field(default="<arm file>", compare=False)

    @property
    def dof(self) -> int:
        return len(self.joints)

    @property
    def limit_sets(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.limits) or (self.name,)

    def path(self, text: str) -> Path:
        """A path of the file (relative to its folder) or an example-robot-data file."""
        return resolve_path(text, Path(self.base_dir), self.source, "path")

    @property
    def urdf_path(self) -> Path:
        return resolve_path(self.urdf, Path(self.base_dir), self.source, "urdf")

    def derived_path(self, name: str) -> Path | None:
        """The derived file ``name`` (DERIVED_FIELDS) the arm file names, or None."""
        written = dict(self.derived).get(name)
        return None if written is None else resolve_path(written, Path(self.base_dir), self.source,
                                                         f"derived.{name}")


def resolve_path(text: str, base_dir: Path, source: str, field_name: str) -> Path:
    """``example-robot-data:DESCRIPTION/PATH`` (the installed file) or a path, relative to ``base_dir``."""
    if text.startswith(ERD):
        description, _, rest = text[len(ERD):].partition("/")
        if not description or not rest:
            raise ArmFileError(source, field_name, text, f"{ERD}DESCRIPTION/PATH, e.g. "
                               f"{ERD}ur_description/urdf/ur5_robot.urdf")
        try:
            return robot_data_file(rest, description)
        except ModelError as exc:
            raise ArmFileError(source, field_name, text, f"a file installed with example-robot-data ({exc})") from None
    path = Path(text).expanduser()
    return path if path.is_absolute() else (base_dir / path).resolve()


# ----------------------------------------------------------------------------------------------------------------
# reading and checking


def load_arm_file(path: str | Path, need_start: bool = True) -> ArmFile:
    """Read and check the arm file ``path`` (no Pinocchio, no MuJoCo); ArmFileError naming the field if invalid.
    ``need_start``: see :func:`parse_arm_file`."""
    p = Path(path).expanduser()
    source = str(path)
    if p.is_dir():
        raise ArmFileError(source, "model.arm", source, "a TOML arm file, not a directory")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ArmFileError(source, "model.arm", source, "an existing arm file (TOML)") from None
    except (UnicodeDecodeError, OSError) as exc:
        raise ArmFileError(source, "model.arm", source, f"a readable UTF-8 TOML file ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ArmFileError(source, "model.arm", source, f"valid TOML ({exc})") from None
    return parse_arm_file(data, p.resolve().parent, source, default_name=p.stem, need_start=need_start)


def parse_arm_file(data: dict[str, Any], base_dir: Path, source: str = "<arm file>",
                   default_name: str = "", need_start: bool = True) -> ArmFile:
    """Check the table of an arm file (see the module docstring) against its URDF. ``need_start = False`` accepts a
    file without ``start_q`` (its start_q is then empty: for :func:`search_start_pose`, not for running)."""
    def bad(name: str, value: object, valid: str) -> ArmFileError:
        return ArmFileError(source, name, value, valid)

    unknown = [k for k in data if k not in KEYS]
    if unknown:
        raise bad(unknown[0], data[unknown[0]], known_keys(unknown[0], KEYS))
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name.isidentifier():
        raise bad("name", name, "a name of letters, digits and _ (not starting with a digit), e.g. \"my_arm\"")
    for key in ("urdf", "frame"):
        if key not in data:
            raise bad(key, None, {"urdf": f"the arm's URDF: a path or {ERD}DESCRIPTION/PATH",
                                  "frame": "the controlled frame: a link of the URDF"}[key])
        if not isinstance(data[key], str) or not data[key]:
            raise bad(key, data[key], "a non-empty string")
    urdf = _Urdf.read(resolve_path(data["urdf"], base_dir, source, "urdf"), source)
    strings = {k: _string_list(data, k, source) for k in ("lock", "package_dirs")}
    frame = data["frame"]
    chain = urdf.chain(frame, strings["lock"], source)
    if "joints" in data:
        joints = tuple(_string_list(data, "joints", source))
        if joints != chain:
            raise bad("joints", list(joints), f"the movable joints from the base to frame {frame!r}, base first: "
                      f"{list(chain)} (or leave joints out)")
    dof = len(chain)
    if dof > MAX_JOINTS:
        raise bad("frame", frame, f"a frame at most {MAX_JOINTS} movable joints from the base (the solver's kernels' "
                  f"limit; the chain to {frame!r} has {dof}: lock some)")
    limits = _limits(data.get("limits"), name, chain, urdf, source)
    if "start_q" not in data and not need_start:
        start_q: tuple[float, ...] = ()
    else:
        start_q = _vector(data.get("start_q"), dof, "start_q", source, "the start pose [rad] (scripts/"
                          "arm_start_pose.py searches one)")
    for set_name, lim in limits.items():
        for i, v in enumerate(start_q):
            if not lim["lower"][i] <= v <= lim["upper"][i]:
                raise bad("start_q", list(start_q), f"a pose inside every limit set (joint {i + 1} {chain[i]!r}: "
                          f"{v} is outside [{lim['lower'][i]:.4f}, {lim['upper'][i]:.4f}] rad of limits.{set_name})")
    written_limits = tuple((s, tuple((f, tuple(float(x) for x in v)) for f, v in table.items()))
                           for s, table in (data.get("limits") or {}).items())
    srdf = data.get("srdf", "")
    if not isinstance(srdf, str):
        raise bad("srdf", srdf, f"a path or {ERD}DESCRIPTION/PATH of an SRDF, or leave it out")
    pairs = _pairs(data.get("ignore_pairs", []), urdf, source)
    if srdf:
        _srdf_pairs(resolve_path(srdf, base_dir, source, "srdf"), source)
    af = ArmFile(
        name=name, urdf=data["urdf"], frame=frame, joints=chain, start_q=start_q, lock=tuple(strings["lock"]),
        srdf=srdf, ignore_pairs=pairs, package_dirs=tuple(strings["package_dirs"]), limits=written_limits,
        inertials=_inertials(data.get("inertials", {}), urdf, source), plant=_plant(data.get("plant", {}), dof, source),
        config=_config(data.get("config", {}), source), derived=_derived(data.get("derived", {}), source),
        base_dir=str(base_dir), source=source)
    urdf.check_masses(af)
    urdf.check_meshes(af)
    return af


def _string_list(data: dict, key: str, source: str) -> list[str]:
    value = data.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ArmFileError(source, key, value, "a list of names (strings)")
    return value


def _finite(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _vector(value: object, n: int, name: str, source: str, what: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n or not all(_finite(v) for v in value):
        raise ArmFileError(source, name, value, f"{what}: a list of {n} finite numbers, one per joint")
    return tuple(float(v) for v in value)


def _limits(table: object, arm_name: str, chain: tuple[str, ...], urdf: _Urdf, source: str) -> dict[str, dict]:
    """Each limit set's four per-joint vectors: the file's, else the URDF's <limit>; absent in both is an error."""
    if table is None:
        table = {arm_name: {}}
    if not isinstance(table, dict) or not table or not all(isinstance(v, dict) for v in table.values()):
        raise ArmFileError(source, "limits", table, "tables [limits.NAME] (the first the default), each with "
                           "lower, upper, velocity, effort lists where the URDF has none")
    out = {}
    for set_name, values in table.items():
        if not set_name.isidentifier():
            raise ArmFileError(source, f"limits.{set_name}", values, "a limit set named by letters, digits and _")
        for key in values:
            if key not in LIMIT_FIELDS:
                raise ArmFileError(source, f"limits.{set_name}.{key}", values[key], f"one of {list(LIMIT_FIELDS)}")
        resolved = {}
        for f in LIMIT_FIELDS:
            where = f"limits.{set_name}.{f}"
            if f in values:
                resolved[f] = _vector(values[f], len(chain), where, source, f"the {f} limit")
                continue
            column = []
            for j in chain:
                v = urdf.limit(j, f)
                if v is None:
                    raise ArmFileError(source, where, None, f"a list of {len(chain)} numbers: the URDF gives no {f} "
                                       f"limit for joint {j!r}")
                column.append(v)
            resolved[f] = tuple(column)
        for i, j in enumerate(chain):
            if not resolved["lower"][i] < resolved["upper"][i]:
                raise ArmFileError(source, f"limits.{set_name}.upper", list(resolved["upper"]),
                                   f"each above its lower limit (joint {j!r}: {resolved['upper'][i]} <= "
                                   f"{resolved['lower'][i]})")
            for f in ("velocity", "effort"):
                if not resolved[f][i] > 0:
                    raise ArmFileError(source, f"limits.{set_name}.{f}", list(resolved[f]),
                                       f"positive limits (joint {j!r}: {resolved[f][i]})")
        out[set_name] = resolved
    return out


def _pairs(value: object, urdf: _Urdf, source: str) -> tuple[tuple[str, str], ...]:
    ok = isinstance(value, list) and all(isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) for x in p)
                                         for p in value)
    if not ok:
        raise ArmFileError(source, "ignore_pairs", value, "a list of [link, link] pairs")
    for p in value:
        for link in p:
            if link not in urdf.links:
                raise ArmFileError(source, "ignore_pairs", value, f"links of the URDF ({link!r} is none)")
    return tuple((a, b) for a, b in value)


def _srdf_pairs(path: Path, source: str) -> tuple[tuple[str, str], ...]:
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ArmFileError(source, "srdf", str(path), f"a readable SRDF (XML) file ({exc})") from None
    return tuple((e.get("link1"), e.get("link2")) for e in root.iter("disable_collisions"))


def _inertials(table: object, urdf: _Urdf, source: str) -> tuple:
    if not isinstance(table, dict):
        raise ArmFileError(source, "inertials", table, "tables [inertials.LINK] with mass, com, inertia")
    out = []
    for link, t in table.items():
        where = f"inertials.{link}"
        if link not in urdf.links:
            raise ArmFileError(source, where, t, f"a link of the URDF, one of {sorted(urdf.links)}")
        if not isinstance(t, dict) or sorted(t) != ["com", "inertia", "mass"]:
            raise ArmFileError(source, where, t, "a table of exactly mass [kg], com [m] (3), inertia [kg m^2] "
                               "(ixx ixy ixz iyy iyz izz)")
        if not _finite(t["mass"]) or t["mass"] <= 0:
            raise ArmFileError(source, f"{where}.mass", t["mass"], "a positive mass [kg]")
        com = _vector(t["com"], 3, f"{where}.com", source, "the centre of mass [m]")
        inertia = _vector(t["inertia"], 6, f"{where}.inertia", source, "ixx ixy ixz iyy iyz izz [kg m^2]")
        out.append((link, float(t["mass"]), com, inertia))
    return tuple(out)


def _plant(table: object, dof: int, source: str) -> tuple:
    if not isinstance(table, dict):
        raise ArmFileError(source, "plant", table, f"a table of {list(PLANT_FIELDS)}")
    out = []
    for key, v in table.items():
        if key not in PLANT_FIELDS:
            raise ArmFileError(source, f"plant.{key}", v, f"one of {list(PLANT_FIELDS)}")
        if _finite(v) and v >= 0:
            out.append((key, float(v)))
        elif isinstance(v, list) and len(v) == dof and all(_finite(x) and x >= 0 for x in v):
            out.append((key, tuple(float(x) for x in v)))
        else:
            raise ArmFileError(source, f"plant.{key}", v, f"one number >= 0 or a list of {dof}, one per joint")
    return tuple(out)


def _config(table: object, source: str) -> tuple:
    if not isinstance(table, dict):
        raise ArmFileError(source, "config", table, "a table of configuration defaults, e.g. mppi.sigma = [...]")
    out = []

    def walk(node: dict, prefix: str) -> None:
        for key, value in node.items():
            dotted = f"{prefix}.{key}" if prefix else key
            if isinstance(value, dict):
                walk(value, dotted)
            elif "." not in dotted:
                raise ArmFileError(source, f"config.{dotted}", value, "section.field = value, e.g. "
                                   "mppi.sigma = [...]")
            else:
                out.append((dotted, tuple(value) if isinstance(value, list) else value))

    walk(table, "")
    return tuple(out)


def _derived(table: object, source: str) -> tuple:
    if not isinstance(table, dict):
        raise ArmFileError(source, "derived", table, f"a table of paths: {list(DERIVED_FIELDS)}")
    for key, v in table.items():
        if key not in DERIVED_FIELDS:
            raise ArmFileError(source, f"derived.{key}", v, f"one of {list(DERIVED_FIELDS)}")
        if not isinstance(v, str) or not v:
            raise ArmFileError(source, f"derived.{key}", v, "a path (relative to the arm file)")
    return tuple(table.items())


class _Urdf:
    """The parts of a URDF the checks need, parsed as XML."""

    def __init__(self, path: Path, root: ET.Element, source: str) -> None:
        self.path, self.root, self.source = path, root, source
        self.links = {link.get("name") for link in root.findall("link")}
        self.joints = {j.get("name"): j for j in root.findall("joint")}  # not the <transmission>s' references
        self.parent_joint: dict[str, str] = {}
        for name, j in self.joints.items():
            child = j.find("child")
            parent = j.find("parent")
            if child is None or parent is None:
                raise ArmFileError(source, "urdf", str(path), f"joint {name!r} with a <parent> and a <child> link")
            c = child.get("link")
            if c in self.parent_joint:
                raise ArmFileError(source, "urdf", str(path), f"a serial chain (a tree): link {c!r} is the child of "
                                   f"joints {self.parent_joint[c]!r} and {name!r}")
            self.parent_joint[c] = name
        roots = sorted(self.links - set(self.parent_joint))
        if len(roots) != 1:
            raise ArmFileError(source, "urdf", str(path), f"one base link (a link that is no joint's child), not "
                               f"{roots}")

    @classmethod
    @functools.cache
    def read(cls, path: Path, source: str) -> _Urdf:
        try:
            root = ET.parse(path).getroot()
        except FileNotFoundError:
            raise ArmFileError(source, "urdf", str(path), "an existing URDF file") from None
        except (OSError, ET.ParseError) as exc:
            raise ArmFileError(source, "urdf", str(path), f"a readable URDF (XML) file ({exc})") from None
        if root.tag != "robot":
            raise ArmFileError(source, "urdf", str(path), f"a URDF (its root element <robot>, not <{root.tag}>)")
        return cls(path, root, source)

    def type(self, joint: str) -> str:
        return self.joints[joint].get("type", "")

    def chain(self, frame: str, lock: list[str], source: str) -> tuple[str, ...]:
        """The movable joints from the base to ``frame``'s link, base first; every other movable joint locked."""
        if frame in self.links:
            link = frame
        elif frame in self.joints:
            link = self.joints[frame].find("child").get("link")
        else:
            raise ArmFileError(source, "frame", frame, f"a link of the URDF, one of {sorted(self.links)}")
        path = []
        while link in self.parent_joint:
            j = self.parent_joint[link]
            path.append(j)
            link = self.joints[j].find("parent").get("link")
        path.reverse()
        chain = tuple(j for j in path if self.type(j) in MOVABLE)
        for j in chain:
            if self.type(j) not in ("revolute", "continuous"):
                raise ArmFileError(source, "frame", frame, f"a frame whose chain has revolute joints only (joint {j!r} "
                                   f"is {self.type(j)}: simppi drives revolute joints)")
        if not chain:
            raise ArmFileError(source, "frame", frame, "a frame past at least one movable joint of the URDF")
        for j in lock:
            if j not in self.joints or self.type(j) not in MOVABLE:
                movable = sorted(n for n in self.joints if self.type(n) in MOVABLE and n not in chain)
                raise ArmFileError(source, "lock", lock, f"movable joints of the URDF off the chain to {frame!r} "
                                   f"({j!r} is none; those are {movable})")
            if j in chain:
                raise ArmFileError(source, "lock", lock, f"joints off the chain to {frame!r} ({j!r} is on it: an "
                                   "actuated joint)")
        loose = sorted(j for j in self.joints if self.type(j) in MOVABLE and j not in chain and j not in lock)
        if loose:
            raise ArmFileError(source, "lock", lock, f"every movable joint off the serial chain from the base to "
                               f"{frame!r} locked: add {loose} (or choose a frame past them)")
        return chain

    def limit(self, joint: str, name: str) -> float | None:
        """The URDF's <limit> value (None where it gives none: a continuous joint's position, a 0 speed or effort)."""
        if self.type(joint) == "continuous" and name in ("lower", "upper"):
            return None
        el = self.joints[joint].find("limit")
        raw = None if el is None else el.get(name)
        if raw is None:
            return None
        try:
            v = float(raw)
        except ValueError:
            return None
        if not math.isfinite(v) or (name in ("velocity", "effort") and v <= 0):
            return None
        return v

    def dynamics(self, joint: str, name: str) -> float | None:
        el = self.joints[joint].find("dynamics")
        raw = None if el is None else el.get(name)
        try:
            return None if raw is None else float(raw)
        except ValueError:
            return None

    def mass(self, link: str) -> float:
        """The link's <inertial><mass> [kg] (0 where it gives none)."""
        el = next((x for x in self.root.findall("link") if x.get("name") == link), None)
        m = None if el is None else el.find("inertial/mass")
        try:
            return 0.0 if m is None else float(m.get("value", 0.0))
        except ValueError:
            return 0.0

    def check_masses(self, af: ArmFile) -> None:
        """Each actuated joint moves some mass before the next one (its child link and the links fixed to it, the
        file's inertials counted): without it M(q) of eq. 39 is singular (``urdf``, or ``inertials.LINK``)."""
        given = {link: m for link, m, _, _ in af.inertials}
        children: dict[str, list[str]] = {}
        for name, j in self.joints.items():
            children.setdefault(j.find("parent").get("link"), []).append(name)
        for joint in af.joints:
            stack, total = [self.joints[joint].find("child").get("link")], 0.0
            while stack:
                link = stack.pop()
                total += given.get(link, self.mass(link))
                stack += [self.joints[c].find("child").get("link") for c in children.get(link, ())
                          if self.type(c) == "fixed" or c in af.lock]
            if not total > 0:
                child = self.joints[joint].find("child").get("link")
                raise ArmFileError(af.source, f"inertials.{child}", None, f"a link with mass: joint {joint!r} moves "
                                   "no link with an <inertial> mass > 0 before the next joint (give it one)")

    def check_meshes(self, af: ArmFile) -> None:
        """Every collision mesh resolves to a file MuJoCo reads (``urdf``: which link's, and what is valid)."""
        for link in self.root.findall("link"):
            for mesh in (m for c in link.findall("collision") for m in c.iter("mesh")):
                path = resolve_mesh(mesh.get("filename", ""), af)
                if path is None or not path.is_file():
                    raise ArmFileError(af.source, "urdf", mesh.get("filename"), f"collision meshes that exist (link "
                                       f"{link.get('name')!r}'s does not resolve: a path relative to the URDF, or "
                                       "package://NAME/... found under package_dirs or example-robot-data)")
                if path.suffix.lower() not in MESH_SUFFIXES:
                    suffix = path.suffix or "without suffix"
                    raise ArmFileError(af.source, "urdf", str(path), f"collision meshes MuJoCo loads "
                                       f"({' '.join(MESH_SUFFIXES)}; link {link.get('name')!r}'s is {suffix}): "
                                       "convert it, or give the link a primitive shape")


def _erd_root(path: Path) -> Path | None:
    """The folder holding ``example-robot-data`` above an installed example-robot-data file, or None."""
    for parent in path.parents:
        if parent.name == "example-robot-data":
            return parent.parent
    return None


def resolve_mesh(filename: str, af: ArmFile) -> Path | None:
    """The file a URDF mesh ``filename`` names: package://NAME/REST under the arm file's package_dirs (as
    DIR/NAME/REST or DIR/REST) or example-robot-data's share folder; file://PATH; a path relative to the URDF."""
    urdf = af.urdf_path
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        pkg, _, tail = rest.partition("/")
        roots = [af.path(d) for d in af.package_dirs]
        erd = _erd_root(urdf)
        if erd is not None:
            roots.append(erd)
        for root in roots:
            for candidate in (root / pkg / tail, root / tail):
                if candidate.is_file():
                    return candidate
        return None
    filename = filename.removeprefix("file://")
    if not filename:
        return None
    p = Path(filename)
    return p if p.is_absolute() else urdf.parent / p


# ----------------------------------------------------------------------------------------------------------------
# what an arm file gives


@functools.cache
def _resolved_limits(af: ArmFile) -> dict[str, dict[str, tuple[float, ...]]]:
    urdf = _Urdf.read(af.urdf_path, af.source)
    return _limits({s: {f: list(v) for f, v in t} for s, t in af.limits} or None, af.name, af.joints, urdf,
                   af.source)


def joint_limits(af: ArmFile, limit_set: str = "") -> JointLimits:
    """The limits of ``limit_set`` ("" = the first); fresh arrays on every call."""
    sets = _resolved_limits(af)
    name = limit_set or af.limit_sets[0]
    if name not in sets:
        raise ModelError(f"unknown limit set {name!r} of arm {af.name!r}: expected one of {af.limit_sets}")
    lim = sets[name]
    return JointLimits(*(np.array(lim[f], dtype=np.float64) for f in LIMIT_FIELDS))


@functools.cache
def plant_dynamics(af: ArmFile) -> dict[str, tuple[tuple[float, ...], str]]:
    """The plant's joint dynamics: field -> (per-joint values, where they come from: "arm file", "URDF" or
    "default 0"). A field the file leaves out takes the URDF's <dynamics> (damping; friction for frictionloss) for
    the joints that give it, else 0 (armature: 0, the URDF has none)."""
    urdf = _Urdf.read(af.urdf_path, af.source)
    written = dict(af.plant)
    out = {}
    for name, urdf_name in (("damping", "damping"), ("armature", None), ("frictionloss", "friction")):
        if name in written:
            v = written[name]
            out[name] = ((v,) * af.dof if isinstance(v, float) else tuple(v), "arm file")
            continue
        values = [None if urdf_name is None else urdf.dynamics(j, urdf_name) for j in af.joints]
        source = "URDF" if all(v is not None for v in values) else (
            "default 0" if all(v is None for v in values) else "URDF, default 0 where it gives none")
        out[name] = (tuple(0.0 if v is None else v for v in values), source)
    return out


def config_defaults(af: ArmFile) -> tuple[tuple[str, Any], ...]:
    """The configuration defaults ``model.robot`` = this arm brings: its start pose, the per-joint vectors (the
    file's [config], else DEFAULT_*), eq. 34's term off where the file names no network, then the file's [config]."""
    n = af.dof
    wrist = [i >= n - 3 for i in range(n)]
    out: list[tuple[str, Any]] = [
        ("robot.start_q", af.start_q),
        ("mppi.sigma", tuple(DEFAULT_SIGMA_WRIST if w else DEFAULT_SIGMA for w in wrist)),
        ("mppi.sigma_long", tuple(DEFAULT_SIGMA_LONG_WRIST if w else DEFAULT_SIGMA_LONG for w in wrist)),
        ("mppi.control_cost", (DEFAULT_CONTROL_COST,) * n),
    ]
    if af.derived_path("self_collision") is None:
        out.append(("cost.self_collision.enabled", False))
    return (*out, *af.config)


def arm_notes(af: ArmFile) -> list[str]:
    """What this arm lacks, in words (said at start by both sides): the cost terms and checks that are off for it,
    and plant dynamics that are defaults rather than the arm's."""
    notes = []
    if af.derived_path("self_collision") is None:
        notes.append(f"arm {af.name!r} has no self-collision network (derived.self_collision): eq. 34's term is off "
                     "(cost.self_collision.enabled = false)")
    if af.derived_path("link_spheres_plant") is None:
        notes.append(f"arm {af.name!r} has no link spheres (derived.link_spheres_plant): the obstacle cost is off "
                     "and obstacles are not kept away from the arm")
    if af.derived_path("base_spheres_plant") is None:
        notes.append(f"arm {af.name!r} has no base spheres (derived.base_spheres_plant): the robot's self-distance "
                     "brake is off")
    for name, (values, source) in plant_dynamics(af).items():
        if source.startswith("URDF, default") or (source == "default 0" and name != "armature"):
            notes.append(f"arm {af.name!r}: the plant's joint {name} is {source} ({list(values)}): set [plant] "
                         f"{name} in the arm file to change it")
        elif source == "URDF" and name == "frictionloss" and any(v > 0 for v in values):
            notes.append(f"arm {af.name!r}: the plant's joint friction loss is the URDF's <dynamics friction> "
                         f"({list(values)} Nm), which the control law does not compensate (a URDF's simulator "
                         "values can stall a light arm): set [plant] frictionloss in the arm file to change it")
    return notes


def arm_file_toml(af: ArmFile) -> str:
    """The arm file as TOML text (loading it, from ``af.base_dir``, gives ``af`` again)."""
    import tomli_w

    def plain(v: Any) -> Any:
        return [plain(x) for x in v] if isinstance(v, tuple) else v

    data: dict[str, Any] = {"name": af.name, "urdf": af.urdf, "frame": af.frame, "joints": list(af.joints)}
    for key in ("lock", "package_dirs"):
        if getattr(af, key):
            data[key] = list(getattr(af, key))
    if af.srdf:
        data["srdf"] = af.srdf
    if af.ignore_pairs:
        data["ignore_pairs"] = plain(af.ignore_pairs)
    data["start_q"] = list(af.start_q)
    if af.limits:
        data["limits"] = {s: {f: list(v) for f, v in t} for s, t in af.limits}
    if af.inertials:
        data["inertials"] = {link: {"mass": m, "com": list(c), "inertia": list(i)} for link, m, c, i in af.inertials}
    for key in ("plant", "derived"):
        if getattr(af, key):
            data[key] = {k: plain(v) for k, v in getattr(af, key)}
    if af.config:
        table: dict[str, Any] = {}
        for dotted, value in af.config:
            node = table
            *parents, leaf = dotted.split(".")
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = plain(value)
        data["config"] = table
    return tomli_w.dumps(data)


# ----------------------------------------------------------------------------------------------------------------
# the built arm


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


@functools.cache
def urdf_text(af: ArmFile, limit_set: str) -> str:
    """The URDF text all three backends are built from: the file's URDF without visuals; collision meshes named by
    their files; the file's inertials; its locked joints fixed; the limits the file gives written in (their
    safety controllers dropped; a continuous joint with position limits becomes revolute); and the
    ``<mujoco><compiler .../></mujoco>`` element that keeps fixed links (the controlled frame) and points MuJoCo at
    the meshes."""
    root = ET.fromstring(ET.tostring(_Urdf.read(af.urdf_path, af.source).root))  # a copy: the parse is cached
    inertials = {link: (m, c, i) for link, m, c, i in af.inertials}
    mesh_dirs = set()
    for link in root.iter("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
        for mesh in link.iter("mesh"):
            path = resolve_mesh(mesh.get("filename", ""), af)
            mesh.set("filename", str(path))
            mesh_dirs.add(str(path.parent))
        name = link.get("name")
        if name in inertials:
            mass, com, inertia = inertials[name]
            for old in link.findall("inertial"):
                link.remove(old)
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "origin", xyz=_fmt(com), rpy="0 0 0")
            ET.SubElement(inertial, "mass", value=repr(mass))
            keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
            ET.SubElement(inertial, "inertia", {k: repr(v) for k, v in zip(keys, inertia, strict=True)})
    given = dict(dict(af.limits).get(limit_set, ()))
    limits = joint_limits(af, limit_set)
    for joint in root.findall("joint"):
        name = joint.get("name")
        if name in af.lock:
            joint.set("type", "fixed")
            for tag in ("axis", "limit", "mimic", "dynamics"):
                for child in joint.findall(tag):
                    joint.remove(child)
        elif name in af.joints and given:
            i = af.joints.index(name)
            limit = joint.find("limit")
            if limit is None:
                limit = ET.SubElement(joint, "limit")
            for f, column in zip(LIMIT_FIELDS, limits, strict=True):
                limit.set(f, repr(float(column[i])))
            if joint.get("type") == "continuous":
                joint.set("type", "revolute")
            for child in joint.findall("safety_controller"):
                joint.remove(child)
    mj = ET.SubElement(root, "mujoco")
    if len(mesh_dirs) == 1:  # MuJoCo finds each mesh by its file name in their one folder
        where = {"meshdir": mesh_dirs.pop(), "strippath": "true"}
    else:  # none, or in several folders: each named by its full path
        where = {"strippath": "false"} if mesh_dirs else {}
    ET.SubElement(mj, "compiler", **where, fusestatic="false", discardvisual="true", balanceinertia="false")
    return ET.tostring(root, encoding="unicode")


@functools.cache
def ignored_pairs(af: ArmFile) -> tuple[tuple[str, str], ...]:
    srdf = () if not af.srdf else _srdf_pairs(resolve_path(af.srdf, Path(af.base_dir), af.source, "srdf"),
                                              af.source)
    return (*srdf, *af.ignore_pairs)


__all__ = ["ArmFile", "ArmFileError", "arm_file_toml", "arm_notes", "config_defaults", "ignored_pairs", "joint_limits",
           "load_arm_file", "parse_arm_file", "plant_dynamics", "urdf_text"]
