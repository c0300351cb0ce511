"""The world model: obstacles (spheres, boxes, capsules) around the arm, each with a pose and a linear velocity.

Who owns what:

* the **robot side** owns the world and its time (:class:`World`): a scene file (``--scene FILE``,
  :func:`load_scene`) fills it at start, any client of the live endpoint adds, moves and removes obstacles by id
  while the arm moves (shared.goal_protocol), and every tick the loop advances each obstacle to the tick's plant time
  (p(t) = p_ref + v (t - t_ref)); the MuJoCo plant's mocap bodies are put there, and the tick's state carries the
  current poses to the solver (shared.protocol, field ``world``);
* the **solver side** receives those poses with every state and stores them as fixed-size arrays
  (:class:`WorldArrays`, ``Planner.set_world``) for the collision cost to read; it predicts an obstacle at horizon
  time t (t = 0 at the state's time) as p + v t.

One obstacle (all in the robot's base frame, SI units):

=========== ======================================================================================================
id          an integer in [0, 2^31), chosen by the client; unique in the world
kind        0 sphere, 1 box, 2 capsule (KINDS; names in files and requests: "sphere", "box", "capsule")
position    p (3,) [m] of the obstacle's centre at the state's time; each coordinate within +-MAX_POSITION_M
quaternion  its orientation, (w, x, y, z) (the project's order: docs/paper_readings.md), unit within 1e-3 on input
            and normalised when taken
size        (3,) [m]: sphere (radius, 0, 0); box (half extents x, y, z in its own frame); capsule (radius,
            half length of the segment along its own z, 0). Used entries in (0, MAX_SIZE_M], unused ones exactly 0
velocity    v (3,) [m/s], linear only (no spin); |v| <= MAX_SPEED_M_S
=========== ======================================================================================================

The packed row (the wire's and the tests' form): ROW = 15 float64 values, columns
``[id, kind, px, py, pz, qw, qx, qy, qz, s0, s1, s2, vx, vy, vz]`` (slices COL_*). A world of n obstacles is n rows.

The fixed-size arrays for the collision kernel (:class:`WorldArrays`; ``Planner.set_world`` keeps one host copy
and device copies of the same shapes): W_MAX rows each, rows >= count all zero::

    count       int              active obstacles, 0..W_MAX; rows 0..count-1 hold them, in the robot's order
    rev         int              the world revision of the state (changes with every accepted add/move/remove)
    id          (W_MAX,) int64
    kind        (W_MAX,) int32   0 sphere, 1 box, 2 capsule
    position    (W_MAX, 3)       p [m], world (base) frame, at the state's time
    quaternion  (W_MAX, 4)       (w, x, y, z), unit
    size        (W_MAX, 3)       as above
    velocity    (W_MAX, 3)       v [m/s]: the position at horizon time t is p + v t

Limits (validated on every input, the scene file, the live endpoint and the wire alike): at most W_MAX = 64
obstacles; positions within +-5 m per axis; sizes in (0, 2] m; speeds up to 2 m/s. An obstacle whose motion would
carry it past the position bound stops there (its velocity becomes 0, counted ``stopped_at_bound``), so the world
the robot sends always passes the solver's checks. One that touches the arm in the MuJoCo plant stops where it
touched (:meth:`World.stop`, counted ``stopped_at_contact``; ``plant.stop_obstacles_on_contact``), and one placed
inside the arm is refused (``inside_arm``, shared.arm_clearance): docs/world.md, "Contact".
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from shared.errors import ConfigError

W_MAX = 64  # obstacles at most: the solver's arrays, the plant's mocap bodies and the wire are sized for this
KINDS = ("sphere", "box", "capsule")  # kind code = index
SPHERE, BOX, CAPSULE = 0, 1, 2
MAX_POSITION_M = 5.0  # per axis, base frame
MAX_SIZE_M = 2.0  # radius, half extent or half length
MAX_SPEED_M_S = 2.0
MAX_ID = 2**31 - 1
QUAT_TOLERANCE = 1e-3

ROW = 15
COL_ID, COL_KIND = 0, 1
COL_POS, COL_QUAT, COL_SIZE, COL_VEL = slice(2, 5), slice(5, 9), slice(9, 12), slice(12, 15)
ROW_BYTES = ROW * 8
WORLD_MAX_BYTES = W_MAX * ROW_BYTES  # the world's share of one state message at most (7680 bytes)

# Size fields by kind, as files and requests name them: (field, entries), filling size[0:3] in this order.
SIZE_FIELDS: dict[str, tuple[tuple[str, int], ...]] = {
    "sphere": (("radius", 1),),
    "box": (("half_extents", 3),),
    "capsule": (("radius", 1), ("half_length", 1)),
}
_USED = {SPHERE: 1, BOX: 3, CAPSULE: 2}  # size entries used per kind
_USED_BY_CODE = np.array([_USED[SPHERE], _USED[BOX], _USED[CAPSULE]])
OBSTACLE_FIELDS = ("id", "kind", "position", "quaternion", "velocity", "radius", "half_extents", "half_length")


class WorldReject(ValueError):
    """An obstacle or a world change that was refused: ``reason`` (the counted category), ``field`` (which input)
    and ``detail`` (what was wrong and what would be valid). Nothing was changed."""

    def __init__(self, reason: str, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail}")
        self.reason = reason
        self.field = field
        self.detail = detail


@dataclass(frozen=True)
class Obstacle:
    """One validated obstacle (see the module docstring for units and frames). Build it with :func:`obstacle`."""

    id: int
    kind: int  # SPHERE, BOX or CAPSULE
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]  # (w, x, y, z), unit
    size: tuple[float, float, float]
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def kind_name(self) -> str:
        return KINDS[self.kind]

    def row(self) -> np.ndarray:
        """The packed row (ROW,)."""
        r = np.zeros(ROW)
        r[COL_ID], r[COL_KIND] = self.id, self.kind
        r[COL_POS], r[COL_QUAT], r[COL_SIZE], r[COL_VEL] = self.position, self.quaternion, self.size, self.velocity
        return r

    def as_dict(self) -> dict:
        """The obstacle as a file or a request names it (kind by name, the size fields of its kind)."""
        out: dict[str, Any] = {"id": self.id, "kind": self.kind_name, "position": list(self.position),
                               "quaternion": list(self.quaternion)}
        i = 0
        for name, n in SIZE_FIELDS[self.kind_name]:
            out[name] = self.size[i] if n == 1 else list(self.size[i:i + n])
            i += n
        out["velocity"] = list(self.velocity)
        return out


# -- validation of single values (each raises WorldReject naming the field and what is valid) ---------------------


def _numbers(field: str, value: Any, n: int) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise WorldReject("bad_shape", field, f"a list of {n} numbers, got {_short(value)}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise WorldReject("bad_type", field, f"numbers only, got {_short(v)}")
        if not math.isfinite(v):
            raise WorldReject("non_finite", field, f"finite numbers, got {v}")
        out.append(float(v))
    return tuple(out)


def _short(value: Any) -> str:
    return repr(value)[:40]


def check_id(value: Any, field: str = "id") -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_ID:
        raise WorldReject("bad_id", field, f"an integer in [0, {MAX_ID}], got {_short(value)}")
    return int(value)


def check_position(value: Any, field: str = "position") -> tuple[float, float, float]:
    p = _numbers(field, value, 3)
    if max(abs(v) for v in p) > MAX_POSITION_M:
        raise WorldReject("out_of_bounds", field, f"each coordinate within +-{MAX_POSITION_M} m of the base "
                                                  f"(metres, base frame), got {list(p)}")
    return p  # type: ignore[return-value]


def check_quaternion(value: Any, field: str = "quaternion") -> tuple[float, float, float, float]:
    q = _numbers(field, value, 4)
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUAT_TOLERANCE:
        raise WorldReject("not_unit", field, f"a unit quaternion (w, x, y, z) within {QUAT_TOLERANCE}, got norm "
                                             f"{norm:.6g}")
    return tuple(v / norm for v in q)  # type: ignore[return-value]


def check_velocity(value: Any, field: str = "velocity") -> tuple[float, float, float]:
    v = _numbers(field, value, 3)
    speed = math.sqrt(sum(x * x for x in v))
    if speed > MAX_SPEED_M_S:
        raise WorldReject("too_fast", field, f"a linear velocity [m/s] of at most {MAX_SPEED_M_S} m/s, got "
                                             f"{speed:.6g} m/s")
    return v  # type: ignore[return-value]


def _check_size(field: str, value: Any, n: int) -> tuple[float, ...]:
    raw = [value] if n == 1 and not isinstance(value, (list, tuple)) else value
    s = _numbers(field, raw, n)
    for v in s:
        if v <= 0.0:
            raise WorldReject("bad_size", field, f"sizes > 0 [m], got {v}")
        if v > MAX_SIZE_M:
            raise WorldReject("too_large", field, f"sizes of at most {MAX_SIZE_M} m, got {v}")
    return s


def obstacle(fields: Mapping[str, Any], prefix: str = "") -> Obstacle:
    """An :class:`Obstacle` from named fields (a scene file's ``[[obstacle]]`` table or a live request's
    ``obstacle`` map): ``id``, ``kind``, ``position``, the size fields of the kind (sphere ``radius``; box
    ``half_extents``; capsule ``radius`` and ``half_length``), optional ``quaternion`` (default (1, 0, 0, 0)) and
    ``velocity`` (default 0). Field names in errors carry ``prefix`` (e.g. ``obstacle[2].``)."""
    if not isinstance(fields, Mapping):
        raise WorldReject("bad_type", prefix.rstrip(".") or "obstacle", "a table/map of obstacle fields")
    unknown = [k for k in fields if k not in OBSTACLE_FIELDS]
    if unknown:
        raise WorldReject("unknown_field", f"{prefix}{str(unknown[0])[:20]}",
                          f"one of the obstacle fields {OBSTACLE_FIELDS}")
    kind_name = fields.get("kind")
    if kind_name not in KINDS:
        raise WorldReject("bad_kind", f"{prefix}kind", f"one of {KINDS}, got {_short(kind_name)}")
    for name in ("id", "position"):
        if name not in fields:
            raise WorldReject("missing_field", f"{prefix}{name}", "a value (required for every obstacle)")
    needed = SIZE_FIELDS[kind_name]
    allowed = {name for name, _ in needed}
    for name in ("radius", "half_extents", "half_length"):
        if name in fields and name not in allowed:
            raise WorldReject("unknown_field", f"{prefix}{name}", f"a {kind_name} has the size fields "
                                                                  f"{sorted(allowed)}")
    size: list[float] = []
    for name, n in needed:
        if name not in fields:
            raise WorldReject("missing_field", f"{prefix}{name}", f"a value [m] (required for a {kind_name})")
        size.extend(_check_size(f"{prefix}{name}", fields[name], n))
    size.extend([0.0] * (3 - len(size)))
    return Obstacle(
        id=check_id(fields["id"], f"{prefix}id"),
        kind=KINDS.index(kind_name),
        position=check_position(fields["position"], f"{prefix}position"),
        quaternion=check_quaternion(fields.get("quaternion", (1.0, 0.0, 0.0, 0.0)), f"{prefix}quaternion"),
        size=tuple(size),  # type: ignore[arg-type]
        velocity=check_velocity(fields.get("velocity", (0.0, 0.0, 0.0)), f"{prefix}velocity"),
    )


def load_scene(path: str | Path) -> list[Obstacle]:
    """The obstacles of a TOML scene file (``[[obstacle]]`` tables, see docs/world.md); ConfigError naming the
    field (``obstacle[i].radius``...) and what is valid on any bad entry, a duplicate id or more than W_MAX."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError("--scene", str(path), f"a readable TOML scene file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("--scene", str(path), f"valid TOML ({exc})") from None
    unknown = [k for k in data if k != "obstacle"]
    if unknown:
        raise ConfigError(unknown[0], data[unknown[0]], "only [[obstacle]] tables in a scene file")
    tables = data.get("obstacle", [])
    if not isinstance(tables, list):
        raise ConfigError("obstacle", tables, "[[obstacle]] tables (an array of tables)")
    if len(tables) > W_MAX:
        raise ConfigError("obstacle", f"{len(tables)} obstacles", f"at most {W_MAX} obstacles (W_MAX)")
    out: list[Obstacle] = []
    seen: set[int] = set()
    for i, table in enumerate(tables):
        try:
            ob = obstacle(table, f"obstacle[{i}].")
        except WorldReject as exc:
            value = table.get(exc.field.rsplit(".", 1)[-1]) if isinstance(table, Mapping) else table
            raise ConfigError(exc.field, value, exc.detail) from None
        if ob.id in seen:
            raise ConfigError(f"obstacle[{i}].id", ob.id, "an id not used by another obstacle of the scene")
        seen.add(ob.id)
        out.append(ob)
    return out


# -- the robot side's world: owns time ------------------------------------------------------------------------------


class World:
    """The obstacles in force on the robot side, at most W_MAX, with their motion in the robot's (plant) time.

    :attr:`rows` (W_MAX, ROW) holds every obstacle's packed row at the last :meth:`advance` time, rows >= count
    zero; :meth:`wire_rows` is the part a state carries. Every change is validated first and applied whole, or
    refused with a :class:`WorldReject` and nothing changed; each accepted change increments :attr:`rev`.
    Memory is fixed: no allocation per tick.
    """

    def __init__(self, obstacles: tuple[Obstacle, ...] | list[Obstacle] = (), t_s: float = 0.0) -> None:
        self.rows = np.zeros((W_MAX, ROW))
        self._p_ref = np.zeros((W_MAX, 3))  # position at _t_ref
        self._t_ref = np.zeros(W_MAX)
        self._dt = np.zeros(W_MAX)
        self.count = 0
        self.rev = 0
        self.t_s = float(t_s)
        self.stopped_at_bound = 0  # obstacles stopped at the position bound by their own motion
        self.stopped_at_contact = 0  # moving obstacles stopped where they touched the arm (World.stop)
        self.moving = False  # some active obstacle has a nonzero velocity
        for ob in obstacles:
            self.add(ob, t_s)

    # -- queries --------------------------------------------------------------------------------------------------

    def index(self, obstacle_id: int) -> int:
        """Row of ``obstacle_id``, or -1."""
        hits = np.flatnonzero(self.rows[:self.count, COL_ID] == obstacle_id)
        return int(hits[0]) if len(hits) else -1

    def ids(self) -> list[int]:
        return [int(v) for v in self.rows[:self.count, COL_ID]]

    def wire_rows(self) -> np.ndarray:
        """The rows of the active obstacles (count, ROW), a view: what a state carries."""
        return self.rows[:self.count]

    def obstacle_at(self, i: int) -> Obstacle:
        r = self.rows[i]
        return Obstacle(int(r[COL_ID]), int(r[COL_KIND]), tuple(r[COL_POS]), tuple(r[COL_QUAT]), tuple(r[COL_SIZE]),
                        tuple(r[COL_VEL]))

    def obstacles(self) -> list[Obstacle]:
        return [self.obstacle_at(i) for i in range(self.count)]

    def summary(self) -> dict:
        return {"count": self.count, "rev": self.rev, "ids": self.ids(), "stopped_at_bound": self.stopped_at_bound,
                "stopped_at_contact": self.stopped_at_contact}

    # -- changes (each whole or not at all) -----------------------------------------------------------------------

    def add(self, ob: Obstacle, t_s: float, check: Callable[[Obstacle], None] | None = None) -> None:
        """Add ``ob`` from time ``t_s`` on. ``check(ob)``, if given, may refuse it (a WorldReject) before anything
        changes: the robot's inside-the-arm test (shared.arm_clearance)."""
        if self.index(ob.id) >= 0:
            raise WorldReject("duplicate_id", "id", f"an id not in use (obstacle {ob.id} exists: move or remove it)")
        if self.count >= W_MAX:
            raise WorldReject("too_many", "obstacle", f"at most {W_MAX} obstacles (W_MAX); remove one first")
        if check is not None:
            check(ob)
        i = self.count
        self.rows[i] = ob.row()
        self._p_ref[i] = ob.position
        self._t_ref[i] = t_s
        self.count += 1
        self._changed()

    def move(self, obstacle_id: int, t_s: float, position=None, quaternion=None, velocity=None,
             check: Callable[[Obstacle], None] | None = None) -> Obstacle:
        """Give obstacle ``obstacle_id`` a new position, orientation and/or velocity from time ``t_s`` on (None
        keeps the value: an unset position continues the current motion). Returns the obstacle as moved.
        ``check(obstacle as it would be)``, if given, may refuse a move that gives a new position or orientation (a
        WorldReject) before anything changes; a change of velocity alone is not checked (it places nothing)."""
        i = self.index(obstacle_id)
        if i < 0:
            raise WorldReject("unknown_id", "id", f"the id of an obstacle in the world {self.ids()[:16]}, got "
                                                  f"{obstacle_id}")
        if position is None and quaternion is None and velocity is None:
            raise WorldReject("missing_field", "position", "at least one of position, quaternion, velocity")
        p = check_position(position) if position is not None else None
        q = check_quaternion(quaternion) if quaternion is not None else None
        v = check_velocity(velocity) if velocity is not None else None
        now = self._p_ref[i] + self.rows[i, COL_VEL] * (t_s - self._t_ref[i])
        if check is not None and (p is not None or q is not None):
            r = self.rows[i]
            check(Obstacle(int(r[COL_ID]), int(r[COL_KIND]), p if p is not None else tuple(now),
                           q if q is not None else tuple(r[COL_QUAT]), tuple(r[COL_SIZE]),
                           v if v is not None else tuple(r[COL_VEL])))
        self._p_ref[i] = p if p is not None else now
        self._t_ref[i] = t_s
        self.rows[i, COL_POS] = self._p_ref[i]
        if q is not None:
            self.rows[i, COL_QUAT] = q
        if v is not None:
            self.rows[i, COL_VEL] = v
        self._changed()
        return self.obstacle_at(i)

    def stop(self, i: int, t_s: float) -> bool:
        """Stop the obstacle of row ``i`` where it is at time ``t_s`` (velocity 0 from then on), counted
        ``stopped_at_contact``: the robot loop's answer to a moving obstacle that touched the arm (the plant's
        obstacles are mocap bodies, which would push on through the arm with unbounded force). Whether it was
        moving (a resting one is left as it is)."""
        if not np.any(self.rows[i, COL_VEL] != 0.0):
            return False
        self._p_ref[i] = self._p_ref[i] + self.rows[i, COL_VEL] * (t_s - self._t_ref[i])
        self._t_ref[i] = t_s
        self.rows[i, COL_POS] = self._p_ref[i]
        self.rows[i, COL_VEL] = 0.0
        self.stopped_at_contact += 1
        self._changed()
        return True

    def remove(self, obstacle_id: int) -> None:
        i = self.index(obstacle_id)
        if i < 0:
            raise WorldReject("unknown_id", "id", f"the id of an obstacle in the world {self.ids()[:16]}, got "
                                                  f"{obstacle_id}")
        n = self.count
        for a in (self.rows, self._p_ref, self._t_ref):  # keep the order of the others
            a[i:n - 1] = a[i + 1:n]
            a[n - 1] = 0
        self.count -= 1
        self._changed()

    def clear(self) -> None:
        self.rows[:] = 0
        self._p_ref[:] = 0
        self._t_ref[:] = 0
        self.count = 0
        self._changed()

    def _changed(self) -> None:
        self.rev += 1
        self.moving = bool(np.any(self.rows[:self.count, COL_VEL] != 0.0))

    # -- time -----------------------------------------------------------------------------------------------------

    def advance(self, t_s: float) -> None:
        """Put every obstacle where its motion has taken it at time ``t_s`` (p_ref + v (t - t_ref)). One that would
        leave the +-MAX_POSITION_M box stops on its edge: velocity 0 from then on (``stopped_at_bound``)."""
        self.t_s = t_s
        if not self.moving:
            return
        n = self.count
        pos = self.rows[:n, COL_POS]
        np.subtract(t_s, self._t_ref[:n], out=self._dt[:n])
        np.multiply(self.rows[:n, COL_VEL], self._dt[:n, None], out=pos)
        pos += self._p_ref[:n]
        if np.any(np.abs(pos) > MAX_POSITION_M):
            for i in np.flatnonzero(np.any(np.abs(self.rows[:n, COL_POS]) > MAX_POSITION_M, axis=1)):
                self.rows[i, COL_POS] = np.clip(self.rows[i, COL_POS], -MAX_POSITION_M, MAX_POSITION_M)
                self.rows[i, COL_VEL] = 0.0
                self._p_ref[i] = self.rows[i, COL_POS]
                self._t_ref[i] = t_s
                self.stopped_at_bound += 1
            self._changed()


# -- the solver side's fixed-size arrays ----------------------------------------------------------------------------


class WorldArrays(NamedTuple):
    """The world as fixed-size arrays (W_MAX rows each, rows >= count zero); see the module docstring."""

    count: int
    rev: int
    id: np.ndarray  # (W_MAX,) int64
    kind: np.ndarray  # (W_MAX,) int32
    position: np.ndarray  # (W_MAX, 3) [m]
    quaternion: np.ndarray  # (W_MAX, 4) (w, x, y, z)
    size: np.ndarray  # (W_MAX, 3) [m]
    velocity: np.ndarray  # (W_MAX, 3) [m/s]

    @classmethod
    def empty(cls) -> WorldArrays:
        return cls(0, 0, np.zeros(W_MAX, dtype=np.int64), np.zeros(W_MAX, dtype=np.int32), np.zeros((W_MAX, 3)),
                   np.zeros((W_MAX, 4)), np.zeros((W_MAX, 3)), np.zeros((W_MAX, 3)))

    def filled(self, rows: np.ndarray, rev: int) -> WorldArrays:
        """Write validated packed rows (n <= W_MAX, ROW) into these arrays in place (no allocation); returns the
        tuple with the new count and revision (its arrays are this one's)."""
        n = len(rows)
        if n > W_MAX or (n and rows.shape[1] != ROW):
            raise ValueError(f"a world of at most {W_MAX} rows of {ROW} values, got shape {rows.shape}")
        self.id[:n] = rows[:, COL_ID]
        self.kind[:n] = rows[:, COL_KIND]
        self.position[:n] = rows[:, COL_POS]
        self.quaternion[:n] = rows[:, COL_QUAT]
        self.size[:n] = rows[:, COL_SIZE]
        self.velocity[:n] = rows[:, COL_VEL]
        for a in (self.id, self.kind, self.position, self.quaternion, self.size, self.velocity):
            a[n:] = 0
        return self._replace(count=n, rev=int(rev))


def _bounds() -> tuple[np.ndarray, np.ndarray]:
    """Per kind, the lowest and highest value of each packed column (3, ROW): check_rows' one-pass test. Sizes
    used by the kind lie in [smallest positive float, MAX_SIZE_M], unused ones in [0, 0]; quaternion and velocity
    entries are bounded here only loosely, their norms are checked apart."""
    lo, hi = np.zeros((3, ROW)), np.zeros((3, ROW))
    for k in (SPHERE, BOX, CAPSULE):
        lo[k, COL_ID], hi[k, COL_ID] = 0, MAX_ID
        lo[k, COL_KIND] = hi[k, COL_KIND] = k
        lo[k, COL_POS], hi[k, COL_POS] = -MAX_POSITION_M, MAX_POSITION_M
        lo[k, COL_QUAT], hi[k, COL_QUAT] = -1.0 - QUAT_TOLERANCE, 1.0 + QUAT_TOLERANCE
        used = np.arange(3) < _USED[k]
        lo[k, COL_SIZE] = np.where(used, np.nextafter(0.0, 1.0), 0.0)
        hi[k, COL_SIZE] = np.where(used, MAX_SIZE_M, 0.0)
        lo[k, COL_VEL], hi[k, COL_VEL] = -MAX_SPEED_M_S, MAX_SPEED_M_S
    return lo, hi


_LO, _HI = _bounds()
_NORM2_RANGE = ((1.0 - QUAT_TOLERANCE) ** 2, (1.0 + QUAT_TOLERANCE) ** 2)


def check_rows(rows: np.ndarray) -> tuple[str, str] | None:
    """Validate packed rows as the solver receives them: (reason, detail) of the first problem, or None.

    Reasons: ``too_many_obstacles`` (more than W_MAX), ``non_finite``, ``bad_quaternion`` (norm not within 1e-3 of
    1), ``bad_obstacle`` (an id outside [0, 2^31) or not an integer or not unique, an unknown kind, a used size
    entry outside (0, MAX_SIZE_M] or an unused one not 0, a position outside +-MAX_POSITION_M, a speed above
    MAX_SPEED_M_S). A valid world takes one vectorised pass (a few numpy operations, whatever n); the detail of a
    bad one is found by :func:`_diagnose`."""
    n = len(rows)
    if n > W_MAX:
        return "too_many_obstacles", f"{n} obstacles > W_MAX = {W_MAX}"
    if n == 0:
        return None
    if not np.isfinite(rows).all():
        return _diagnose(rows)
    k = np.clip(rows[:, COL_KIND], 0, 2).astype(np.intp)
    ids = rows[:, COL_ID]
    q, v = rows[:, COL_QUAT], rows[:, COL_VEL]
    qq = np.einsum("ij,ij->i", q, q)
    if (((rows >= _LO[k]) & (rows <= _HI[k])).all() and (ids == np.floor(ids)).all()
            and (qq >= _NORM2_RANGE[0]).all() and (qq <= _NORM2_RANGE[1]).all()
            and (np.einsum("ij,ij->i", v, v) <= MAX_SPEED_M_S ** 2).all()):
        s = np.sort(ids)
        if (s[1:] != s[:-1]).all():
            return None
    return _diagnose(rows)


def _diagnose(rows: np.ndarray) -> tuple[str, str] | None:
    """The first problem of rows that failed check_rows' fast test, with a detail naming the row."""
    n = len(rows)
    if not np.all(np.isfinite(rows)):
        i = int(np.flatnonzero(~np.all(np.isfinite(rows), axis=1))[0])
        return "non_finite", f"world row {i} holds a non-finite value"
    ids, kinds = rows[:, COL_ID], rows[:, COL_KIND]
    bad = (ids != np.floor(ids)) | (ids < 0) | (ids > MAX_ID)
    if bad.any():
        return "bad_obstacle", f"world row {int(np.flatnonzero(bad)[0])}: id must be an integer in [0, {MAX_ID}]"
    if len(np.unique(ids)) != n:
        return "bad_obstacle", "world ids must be unique"
    bad = ~np.isin(kinds, (SPHERE, BOX, CAPSULE))
    if bad.any():
        return "bad_obstacle", f"world row {int(np.flatnonzero(bad)[0])}: kind must be 0 (sphere), 1 (box) or " \
                               f"2 (capsule)"
    norms = np.linalg.norm(rows[:, COL_QUAT], axis=1)
    bad = np.abs(norms - 1.0) > QUAT_TOLERANCE
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        return "bad_quaternion", f"world row {i}: quaternion norm {norms[i]:.6g}, expected 1 within {QUAT_TOLERANCE}"
    size = rows[:, COL_SIZE]
    used = np.arange(3)[None, :] < _USED_BY_CODE[kinds.astype(np.intp)][:, None]
    bad = np.any(np.where(used, (size <= 0.0) | (size > MAX_SIZE_M), size != 0.0), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        return "bad_obstacle", f"world row {i}: size {size[i].tolist()} of a {KINDS[int(kinds[i])]} must hold " \
                               f"{_USED[int(kinds[i])]} entries in (0, {MAX_SIZE_M}] m, the rest 0"
    bad = np.any(np.abs(rows[:, COL_POS]) > MAX_POSITION_M, axis=1)
    if bad.any():
        return "bad_obstacle", f"world row {int(np.flatnonzero(bad)[0])}: position outside +-{MAX_POSITION_M} m"
    bad = np.linalg.norm(rows[:, COL_VEL], axis=1) > MAX_SPEED_M_S
    if bad.any():
        return "bad_obstacle", f"world row {int(np.flatnonzero(bad)[0])}: speed above {MAX_SPEED_M_S} m/s"
    return "bad_obstacle", "a world row outside its bounds"  # not reached: the fast test and these agree
