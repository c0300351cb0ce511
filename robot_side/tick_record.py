"""One record per tick: the table of what the robot loop keeps of every tick, read by every sink.

:data:`FIELDS` lists each field once: name, width, unit, a one-line description, kind. The robot loop
(robot_side.loop.RobotLoop) fills one float64 row per tick from it, once, and hands that row to each sink chosen at
setup: the ``--trace`` block (saved as .npz, one array per field, under the field's name), the recording's
shared-memory ring (robot_side.recording: the MCAP schema and the writer's decoding are derived from the table),
and the live viewer. ``simppi-report`` reads the names and units back from the recording's schema.

Adding a signal is one :class:`Field` line here and the line in ``RobotLoop._fill`` that puts its value into the
row (``row[c["name"]] = value``); the trace, the recording, read_recording and the report pick it up by themselves.

Widths: 1 (a scalar), an int n (a vector of n), ``"dof"`` (one value per joint: the plant's number of joints, so
the table holds for any arm), or a tuple of those for a matrix (``(3, 3)`` for a rotation). Kinds: ``"float"``,
``"int"`` (counts, ids, revisions) and ``"bool"`` (flags), scalars only for the last two. Every value travels as
float64 in the row (integers exactly up to 2**53); the trace keeps int and bool fields as int32.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from shared.errors import ConfigError

DOF = "dof"  # a width: one value per joint of the plant
KINDS = ("float", "int", "bool")


@dataclass(frozen=True)
class Field:
    """One per-tick signal: ``name`` (a Python identifier: it is an .npz key and a JSON key), ``width`` (1, n,
    "dof" or a tuple of those), ``unit`` ("" for a pure number, an id or a flag), ``doc``, ``kind``."""

    name: str
    width: int | str | tuple[int | str, ...]
    unit: str
    doc: str
    kind: str = "float"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ConfigError("tick field name", self.name, "a Python identifier (an .npz and a JSON key)")
        dims = self.width if isinstance(self.width, tuple) else (self.width,)
        if not dims or not all(d == DOF or (type(d) is int and d >= 1) for d in dims):
            raise ConfigError(f"tick field {self.name}.width", self.width,
                              f'1, a positive int, "{DOF}" or a tuple of those, e.g. (3, 3)')
        if self.kind not in KINDS:
            raise ConfigError(f"tick field {self.name}.kind", self.kind, f"one of {KINDS}")
        if self.kind != "float" and dims != (1,):
            raise ConfigError(f"tick field {self.name}.width", self.width, f"1 for a {self.kind} field (a scalar)")

    def shape(self, dof: int) -> tuple[int, ...]:
        """The field's shape on an arm of ``dof`` joints; () for a scalar."""
        dims = self.width if isinstance(self.width, tuple) else (self.width,)
        shape = tuple(dof if d == DOF else d for d in dims)
        return () if shape == (1,) else shape


# The table. Order is the row's column order (and the order of the recording's fields).
FIELDS: tuple[Field, ...] = (
    Field("t_s", 1, "s", "time of the tick, k x period"),
    Field("goal", 1, "", "id of the goal in force (its index in the goal schedule)", "int"),
    Field("q", DOF, "rad", "joint positions read this tick"),
    Field("dq", DOF, "rad/s", "joint velocities read this tick"),
    Field("ddq_ref", DOF, "rad/s^2", "reference joint acceleration in use (the solver's u*, into eq. 39)"),
    Field("tau", DOF, "N m", "joint torque applied, after the safety envelope (gravity included)"),
    Field("tau_d", DOF, "N m", "joint torque without gravity, as a real FR3 receives it (what the rate limit bounds)"),
    Field("pos", 3, "m", "position of the controlled frame, base frame (Pinocchio)"),
    Field("rot", (3, 3), "", "rotation matrix of the controlled frame, base frame, row-major"),
    Field("goal_pos", 3, "m", "goal position, base frame"),
    Field("goal_quat_wxyz", 4, "", "goal orientation, unit quaternion (w, x, y, z)"),
    Field("pos_err", 1, "m", "position error |p - p_goal|"),
    Field("ori_err", 1, "rad", "orientation error, the angle of R_goal^T R"),
    Field("manipulability", 1, "", "sqrt(det(J J^T)), eq. 35's measure"),
    Field("dt2_s", 1, "s", "second time step dt2 of the command in use (eq. 27)"),
    Field("horizon_s", 1, "s", "horizon length t_K of the command in use"),
    Field("rtt_us", 1, "us", "round trip of the command received this tick (NaN: none received)"),
    Field("solve_us", 1, "us", "the solver's solve time of the command in use"),
    Field("ess", 1, "", "effective sample size of eq. 25's weights of the command in use (NaN: none yet)"),
    Field("on_time", 1, "", "the tick's own command arrived by its deadline", "bool"),
    Field("braking", 1, "", "the loop braked on this tick (watchdog, non-finite torque, contact, self-distance, "
                            "exit)", "bool"),
    Field("fresh", 1, "", "a valid new command (on time or late) was adopted this tick", "bool"),
    Field("contacts", 1, "", "contacts between two links of the arm after the tick (self-contact)", "int"),
    Field("obstacle_contacts", 1, "", "contacts between the arm and an obstacle of the world after the tick", "int"),
    Field("world_rev", 1, "", "revision of the world in the tick's state", "int"),
    Field("world_count", 1, "", "obstacles in the world", "int"),
)


class TickLayout:
    """The table resolved for an arm of ``dof`` joints: where each field lies in the one float64 row.

    ``fields`` defaults to this module's :data:`FIELDS` as it is at construction (a test may patch it).
    :attr:`columns` maps a name to its column (an int for a scalar: the loop's fast path) or its slice."""

    def __init__(self, dof: int, fields: Sequence[Field] | None = None) -> None:
        fields = tuple(sys.modules[__name__].FIELDS if fields is None else fields)
        if type(dof) is not int or dof < 1:
            raise ConfigError("dof", dof, "a positive number of joints")
        names = [f.name for f in fields]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigError("tick fields", twice, "each name once")
        self.fields, self.dof = fields, dof
        self.shapes: dict[str, tuple[int, ...]] = {}
        self.slices: dict[str, slice] = {}
        self.columns: dict[str, int | slice] = {}
        at = 0
        for f in fields:
            shape = f.shape(dof)
            size = int(np.prod(shape)) if shape else 1
            self.shapes[f.name] = shape
            self.slices[f.name] = slice(at, at + size)
            self.columns[f.name] = at if not shape else slice(at, at + size)
            at += size
        self.width = at
        self.by_name = {f.name: f for f in fields}

    def _key(self) -> tuple:
        return self.dof, tuple((f.name, self.shapes[f.name], f.kind, f.unit, f.doc) for f in self.fields)

    def __eq__(self, other: object) -> bool:
        """The same resolved layout: names, shapes, kinds, units and descriptions in the same order."""
        return isinstance(other, TickLayout) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def blank(self) -> np.ndarray:
        """A row before anything is written: NaN in float fields, 0 in int and bool fields."""
        row = np.full(self.width, np.nan)
        for f in self.fields:
            if f.kind != "float":
                row[self.slices[f.name]] = 0.0
        return row

    def unpack(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Rows (n, width) as {name: array (n, *shape)}: float64, int and bool fields as int32 (the trace)."""
        rows = np.asarray(rows, dtype=np.float64).reshape(-1, self.width)
        out = {}
        for f in self.fields:
            a = rows[:, self.slices[f.name]].reshape(len(rows), *self.shapes[f.name])
            out[f.name] = a.astype(np.int32) if f.kind != "float" else np.ascontiguousarray(a)
        return out

    # -- the recording's schema -----------------------------------------------------------------------------------

    def schema(self, version: int) -> dict:
        """The JSON schema of one /simppi/tick message (a JSON object per row), with the table itself under
        "x-simppi" (version, dof, and each field's name, shape, kind, unit, doc in row order)."""
        props = {}
        for f in self.fields:
            item = {"type": {"float": ["number", "null"], "int": ["integer", "null"],
                             "bool": ["boolean", "null"]}[f.kind],
                    "description": f"{f.doc} [{f.unit}]" if f.unit else f.doc}
            for n in reversed(self.shapes[f.name]):
                item = {"type": "array", "items": item, "minItems": n, "maxItems": n}
            props[f.name] = item
        return {"title": "simppi.Tick", "type": "object", "properties": props,
                "x-simppi": {"version": version, "dof": self.dof,
                             "fields": [{"name": f.name, "shape": list(self.shapes[f.name]), "kind": f.kind,
                                         "unit": f.unit, "doc": f.doc} for f in self.fields]}}

    @classmethod
    def from_schema(cls, schema: dict) -> TickLayout:
        """The layout a :meth:`schema` describes (the recording writer and reader build theirs from it)."""
        try:
            info = schema["x-simppi"]
            fields = [Field(d["name"], tuple(d["shape"]) or 1, d["unit"], d["doc"], d["kind"]) for d in info["fields"]]
            return cls(int(info["dof"]), fields)
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError("simppi.Tick schema", schema.get("x-simppi") if isinstance(schema, dict) else schema,
                              "a schema written by TickLayout.schema (x-simppi: version, dof, fields)") from exc

    def encoder(self) -> Callable[[np.ndarray], dict]:
        """A function: one row -> its /simppi/tick message (a dict for json.dumps; non-finite numbers as null, ints
        as int, flags as bool, matrices nested)."""
        plan = [(f.name, self.slices[f.name].start, self.slices[f.name].stop, f.kind, self.shapes[f.name])
                for f in self.fields]

        def encode(row: np.ndarray) -> dict:
            vals = row.tolist()
            if not np.isfinite(row).all():
                vals = [v if v - v == 0 else None for v in vals]
            out = {}
            for name, a, b, kind, shape in plan:
                if not shape:
                    v = vals[a]
                    out[name] = v if v is None or kind == "float" else (int(v) if kind == "int" else v > 0.5)
                elif len(shape) == 1:
                    out[name] = vals[a:b]
                else:
                    out[name] = _nest(vals[a:b], shape)
            return out

        return encode


def _nest(flat: list, shape: tuple[int, ...]) -> list:
    """A flat row-major list as nested lists of ``shape``."""
    if len(shape) == 1:
        return flat
    step = len(flat) // shape[0]
    return [_nest(flat[i * step:(i + 1) * step], shape[1:]) for i in range(shape[0])]
