"""The wire protocol between the robot and the solver: versioned msgpack maps, defined and validated here only.

Two messages cross the link, each a msgpack map of 13 entries:

* ``state`` (robot -> solver), once per control tick::

    {"type": "state", "version": 6, "seq": int, "t_send_ns": int, "goal_id": int, "run": int, "world_rev": int,
     "q": bin, "dq": bin, "goal_pos": bin, "goal_quat": bin, "goal_vel": bin, "world": bin}

  Every float vector is a ``bin`` of little-endian float64 values: ``q`` and ``dq`` dof x 8 bytes [rad], [rad/s];
  ``goal_pos`` 3 [m]; ``goal_quat`` 4, (w, x, y, z), unit length within 1e-3; ``goal_vel`` 6.
  ``t_send_ns`` is the robot's monotonic clock.
  ``goal_vel`` is the goal's velocity, linear [m/s] then angular [rad/s], base frame: zeros for a goal at rest, the
  reference's velocity for a moving goal (a reference trajectory, Fig. 10), along which the solver takes each
  prediction step's goal (cost.tracking.lookahead_s); each part's norm at most GOAL_VEL_MAX_LINEAR /
  GOAL_VEL_MAX_ANGULAR.
  ``run`` is a random id the robot draws at start: a state of an earlier run is told apart from the current one.
  ``world`` is the whole world at this state's time, every tick (shared.world): n <= W_MAX packed rows of 15
  little-endian float64 (id, kind, position, quaternion, size, velocity), n * 120 bytes, empty for no obstacles;
  ``world_rev`` is the robot's world revision (it changes with every accepted add/move/remove). Sending the whole
  world with every state means the solver knows the world of the very state it solves, an update cannot be lost
  (the next state carries it again) and a state stays bounded: the fixed fields 370 bytes for the FR3, the world
  at most W_MAX * 120 = 7680 bytes more (scripts/bench_world.py measures both ways).

* ``command`` (solver -> robot), the answer to one state::

    {"type": "command", "version": 6, "seq": int, "t_recv_ns": int, "t_send_ns": int, "status": int, "run": int,
     "solver_run": int, "solve_us": float, "horizon_s": float, "dt2_s": float, "ess": float, "ddq": bin}

  ``ddq`` is dof little-endian float64 [rad/s^2]; ``seq`` and ``run`` are the answered state's; the two times are
  the solver's monotonic clock; ``status`` holds :class:`Status` flags; ``solver_run`` is the solver process's own
  random id (a restarted solver has a new one); ``ess`` is the effective sample size (sum w)^2 / sum w^2 of the
  solve's eq. 25 weights (0: no finite sample).

The encoders (:func:`encode_state_fields`, :func:`encode_command_fields`) write a fixed layout (shared.wire:
integers as uint64, float scalars as float64, in the order above) into a preallocated buffer; a decoder accepts any
msgpack encoding of the same map, in any key order.

Version 2 added the run ids (version 1 had none); version 3 added ``ess``; version 4 the state's ``world`` and
``world_rev``; version 5 the state's ``goal_vel``; version 6 carries every float vector as raw float64 ``bin``
(they were msgpack float lists). Both messages carry the one PROTOCOL_VERSION. Run ids are integers in [0, 2^63).

``dof`` is the joint count of the configured arm (``model.robot``, shared.arms: 7 for the FR3); both sides decode
with theirs, so a message of another arm (a different number of joints) is rejected as ``wrong_dof``.

Every received message goes through :func:`decode`, which never raises: a bad message comes back as a
:class:`Decoded` with a :class:`Reject` reason and a detail, and :class:`RejectCounter` counts and logs it. A valid
message takes the fast path: msgspec decodes the typed map in C (keys, types, integer ranges), then one vectorised
pass checks the floats (finite, the quaternion's and the velocity's norms), and check_rows the world (a world whose
bytes are the last valid one's is not checked again). Anything the fast path does not accept goes the precise way
(:func:`decode_slow`, field by field), which names the reason.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import secrets
import struct
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import msgpack
import numpy as np

from shared import wire
from shared.errors import ConfigError
from shared.world import ROW, ROW_BYTES, W_MAX, WORLD_MAX_BYTES, check_rows

PROTOCOL_VERSION = wire.VERSION  # 6
# Size cap of one message's fixed fields (an FR3 state encodes to 370 bytes without obstacles, a command to 250); a
# state may carry the world's WORLD_MAX_BYTES on top (decode adds them to the cap of a state).
DEFAULT_MAX_BYTES = 1024
DOF = 7  # joints on the wire unless decode is told the configured arm's (the FR3's); 1 to MAX_JOINTS
MAX_JOINTS = 8
QUAT_NORM_TOLERANCE = 1e-3
GOAL_VEL_MAX_LINEAR = 5.0  # [m/s], |goal_vel[:3]| at most (the FR3's Cartesian limit: 3.0 m/s, docs/fr3.md)
GOAL_VEL_MAX_ANGULAR = 10.0  # [rad/s], |goal_vel[3:]| at most (FR3: 2.5 rad/s)

log = logging.getLogger(__name__)


class Status(enum.IntFlag):
    """Flags of a command's ``status``."""

    OK = 0
    NO_FINITE_SAMPLE = 1  # no rollout had a finite cost: ddq is the warm start unchanged
    OVER_BUDGET = 2  # the solve took longer than the solver's budget
    WARM_START_RESET = 4  # the warm start was reset before this solve (new robot session or a gap)


# The flags as plain ints for the solver's per-state path: an IntFlag's | and & build enum members (a turn's four
# flag operations: 3.2 us as IntFlag, 0.12 us as ints; timeit on dev, busy); the wire carries the int either way.
ST_OK, ST_NO_FINITE_SAMPLE, ST_OVER_BUDGET, ST_WARM_START_RESET = (int(Status.OK), int(Status.NO_FINITE_SAMPLE),
                                                                   int(Status.OVER_BUDGET),
                                                                   int(Status.WARM_START_RESET))


class Reject(enum.Enum):
    """Why a received message was rejected."""

    TOO_LARGE = "too_large"
    NOT_MSGPACK = "not_msgpack"
    NOT_A_MAP = "not_a_map"
    BAD_VERSION = "bad_version"
    WRONG_TYPE = "wrong_type"
    MISSING_FIELD = "missing_field"
    UNKNOWN_FIELD = "unknown_field"
    BAD_FIELD = "bad_field"  # wrong Python type or out of range
    BAD_SHAPE = "bad_shape"
    WRONG_DOF = "wrong_dof"  # a joint vector (q, dq, ddq) not of this side's arm's joint count
    NON_FINITE = "non_finite"
    BAD_QUATERNION = "bad_quaternion"
    BAD_OBSTACLE = "bad_obstacle"  # a world row out of its bounds (shared.world.check_rows)
    TOO_MANY_OBSTACLES = "too_many_obstacles"  # more than W_MAX world rows


def new_run_id() -> int:
    """A random run id in [0, 2^63) (``run`` / ``solver_run``)."""
    return secrets.randbits(63)


def _readonly(values: Any, n: int | None) -> np.ndarray:
    """A read-only float64 copy of shape (n,); n = None: a joint vector of 1 to MAX_JOINTS entries."""
    a = np.array(values, dtype=np.float64)
    if n is None:
        if a.ndim != 1 or not 1 <= len(a) <= MAX_JOINTS:
            raise ValueError(f"a joint vector of 1 to {MAX_JOINTS} values, got shape {a.shape}")
    else:
        a = a.reshape(n)
    a.setflags(write=False)
    return a


_NO_WORLD = np.zeros((0, ROW))
_NO_WORLD.setflags(write=False)
_NO_GOAL_VEL = np.zeros(6)
_NO_GOAL_VEL.setflags(write=False)


@dataclass(frozen=True, slots=True)
class StateMsg:
    """The robot's state and goal at one tick. Arrays are float64 and read-only."""

    seq: int
    t_send_ns: int
    q: np.ndarray  # [rad]
    dq: np.ndarray  # [rad/s]
    goal_pos: np.ndarray  # [m], base frame
    goal_quat: np.ndarray  # (w, x, y, z), unit
    goal_id: int
    run: int = 0  # the robot run's id
    # the goal's velocity (6: linear [m/s], angular [rad/s], base frame); zeros: a goal at rest
    goal_vel: np.ndarray = field(default_factory=lambda: _NO_GOAL_VEL)
    # (n, ROW) packed obstacle rows at this state's time (shared.world), n <= W_MAX
    world: np.ndarray = field(default_factory=lambda: _NO_WORLD)
    world_rev: int = 0  # the robot's world revision

    def __post_init__(self) -> None:
        # 1 to MAX_JOINTS joints, q and dq alike; decode checks the wire's against the configured arm.
        object.__setattr__(self, "q", _readonly(self.q, None))
        object.__setattr__(self, "dq", _readonly(self.dq, len(self.q)))
        object.__setattr__(self, "goal_pos", _readonly(self.goal_pos, 3))
        object.__setattr__(self, "goal_quat", _readonly(self.goal_quat, 4))
        if self.goal_vel is not _NO_GOAL_VEL:
            object.__setattr__(self, "goal_vel", _readonly(self.goal_vel, 6))
        if self.world is not _NO_WORLD:  # a copy: the robot's world moves on after this tick
            world = np.array(self.world, dtype=np.float64).reshape(-1, ROW)
            if len(world) > W_MAX:
                raise ValueError(f"a world of at most {W_MAX} obstacles, got {len(world)}")
            world.setflags(write=False)
            object.__setattr__(self, "world", world)


@dataclass(frozen=True, slots=True)
class CommandMsg:
    """The solver's answer to the state with the same ``seq``."""

    seq: int
    ddq: np.ndarray  # reference joint acceleration [rad/s^2]
    t_recv_ns: int  # solver clock: state received
    t_send_ns: int  # solver clock: command sent
    solve_us: float
    horizon_s: float  # predicted time span t_K
    dt2_s: float  # eq. 27
    status: int  # Status flags
    run: int = 0  # the answered state's run id
    solver_run: int = 0  # the answering solver process's id
    ess: float = 0.0  # effective sample size of eq. 25's weights, in [1, N] (0: no finite sample)

    def __post_init__(self) -> None:
        object.__setattr__(self, "ddq", _readonly(self.ddq, None))  # the arm's dof on the wire (decode checks)


class Decoded(NamedTuple):
    """Result of :func:`decode`: a message, or a reject reason with a detail."""

    message: StateMsg | CommandMsg | None
    reason: Reject | None = None
    detail: str = ""


_JOINTS = "joints"  # a field kind: a float vector of the arm's dof
_STATE_FIELDS = {"type": str, "version": int, "seq": int, "t_send_ns": int, "q": _JOINTS, "dq": _JOINTS,
                 "goal_pos": 3, "goal_quat": 4, "goal_id": int, "goal_vel": 6, "run": int, "world": bytes,
                 "world_rev": int}
_COMMAND_FIELDS = {"type": str, "version": int, "seq": int, "ddq": _JOINTS, "t_recv_ns": int, "t_send_ns": int,
                   "solve_us": float, "horizon_s": float, "dt2_s": float, "status": int, "run": int,
                   "solver_run": int, "ess": float}
_FIELDS = {"state": _STATE_FIELDS, "command": _COMMAND_FIELDS}
_INT_MAX = 2**63 - 1


# -- encoding ------------------------------------------------------------------------------------------------------


def encode_state_fields(seq: int, t_send_ns: int, q, dq, goal_pos, goal_quat, goal_id: int, goal_vel, run: int,
                        world_rows, world_rev: int) -> bytes:
    """A state message straight from its fields (StateMsg's, arrays or sequences; ``world_rows`` (n, ROW) with
    n <= W_MAX, possibly n = 0): written into this thread's preallocated buffer, so the one allocation is the
    returned bytes (the robot's 1 kHz tick calls this). ValueError on a vector or world of the wrong shape."""
    dof = len(q)
    if not 1 <= dof <= MAX_JOINTS:
        raise ValueError(f"q must have 1 to {MAX_JOINTS} joints, got {dof}")
    lay = wire.state_layout(dof)
    d = lay.doubles
    try:  # float64 arrays of the right lengths: checked copies into the buffer
        d[0][:], d[1][:], d[2][:], d[3][:], d[4][:] = q, dq, goal_pos, goal_quat, goal_vel
    except (TypeError, ValueError, BufferError):  # anything else: converted, or a ValueError naming the field
        wire.put_vectors(lay, (q, dq, goal_pos, goal_quat, goal_vel), wire.STATE_VECTORS)
    rows = wire.world_rows(world_rows)
    n = len(rows)
    if n:
        lay.world[:n] = rows
    k = lay.keys
    try:
        lay.scalars.pack_into(lay.buf, lay.scalars_at, k[0], seq, k[1], t_send_ns, k[2], goal_id, k[3], run, k[4],
                              world_rev)
    except struct.error:  # an integer outside the layout's uint64: msgpack's own encoding (the receiver rejects it)
        return _pack_state(seq, t_send_ns, q, dq, goal_pos, goal_quat, goal_id, goal_vel, run, rows, world_rev)
    struct.pack_into(">H", lay.buf, lay.world_len_at, n * ROW_BYTES)
    return bytes(lay.out[n])


def encode_state(msg: StateMsg) -> bytes:
    return encode_state_fields(msg.seq, msg.t_send_ns, msg.q, msg.dq, msg.goal_pos, msg.goal_quat, msg.goal_id,
                               msg.goal_vel, msg.run, msg.world, msg.world_rev)


def encode_command_fields(seq: int, ddq, t_recv_ns: int, t_send_ns: int, solve_us: float, horizon_s: float,
                          dt2_s: float, status: int, run: int, solver_run: int, ess: float) -> bytes:
    """A command message straight from its fields (CommandMsg's), written as :func:`encode_state_fields` does."""
    dof = len(ddq)
    if not 1 <= dof <= MAX_JOINTS:
        raise ValueError(f"ddq must have 1 to {MAX_JOINTS} joints, got {dof}")
    lay = wire.command_layout(dof)
    try:
        lay.doubles[0][:] = ddq
    except (TypeError, ValueError, BufferError):
        wire.put_vectors(lay, (ddq,), ("ddq",))
    k = lay.keys
    try:
        lay.scalars.pack_into(lay.buf, lay.scalars_at, k[0], seq, k[1], t_recv_ns, k[2], t_send_ns, k[3], status,
                              k[4], run, k[5], solver_run, k[6], solve_us, k[7], horizon_s, k[8], dt2_s, k[9], ess)
    except struct.error:
        return _pack_command(seq, ddq, t_recv_ns, t_send_ns, solve_us, horizon_s, dt2_s, status, run, solver_run,
                             ess)
    return bytes(lay.out[0])


def encode_command(msg: CommandMsg) -> bytes:
    return encode_command_fields(msg.seq, msg.ddq, msg.t_recv_ns, msg.t_send_ns, msg.solve_us, msg.horizon_s,
                                 msg.dt2_s, msg.status, msg.run, msg.solver_run, msg.ess)


def _f8_bytes(values) -> bytes:
    return np.ascontiguousarray(values, dtype=wire.F8).tobytes()


def _pack_state(seq, t_send_ns, q, dq, goal_pos, goal_quat, goal_id, goal_vel, run, world_rows, world_rev) -> bytes:
    """The same map through msgpack's own encoder (the fixed layout's fallback, and a reference for tests)."""
    return msgpack.packb({
        "type": "state", "version": PROTOCOL_VERSION, "seq": seq, "t_send_ns": t_send_ns, "q": _f8_bytes(q),
        "dq": _f8_bytes(dq), "goal_pos": _f8_bytes(goal_pos), "goal_quat": _f8_bytes(goal_quat), "goal_id": goal_id,
        "goal_vel": _f8_bytes(goal_vel), "run": run, "world": _f8_bytes(world_rows), "world_rev": world_rev})


def _pack_command(seq, ddq, t_recv_ns, t_send_ns, solve_us, horizon_s, dt2_s, status, run, solver_run,
                  ess) -> bytes:
    return msgpack.packb({
        "type": "command", "version": PROTOCOL_VERSION, "seq": seq, "ddq": _f8_bytes(ddq), "t_recv_ns": t_recv_ns,
        "t_send_ns": t_send_ns, "solve_us": solve_us, "horizon_s": horizon_s, "dt2_s": dt2_s, "status": status,
        "run": run, "solver_run": solver_run, "ess": ess})


# -- decoding: a fast path for valid messages, the precise one for the reason of any other ------------------------


def decode(data: bytes, expect: str, max_bytes: int = DEFAULT_MAX_BYTES, dof: int = DOF) -> Decoded:
    """Decode and validate one message of kind ``expect`` ("state" or "command") of an arm of ``dof`` joints (the
    configured arm's, ``cfg.model.dof``). Never raises on bad data; a ``dof`` out of range is the caller's bug.

    A message that msgspec decodes to its typed Struct and that passes one vectorised check is accepted at once
    (:func:`_decode_fast`); any other goes through :func:`decode_slow`, which finds the reason (or accepts an
    unusual but valid encoding). Both build the message the same way, so they accept the same messages."""
    if isinstance(dof, bool) or not isinstance(dof, int) or not 1 <= dof <= MAX_JOINTS:
        raise ValueError(f"dof must be an integer in [1, {MAX_JOINTS}], got {dof!r}")  # a caller's bug, not input
    if type(data) is not bytes and isinstance(data, (bytearray, memoryview)):
        data = bytes(data)  # immutable: the decoded arrays may be views of it
    if type(data) is bytes and len(data) <= (max_bytes + WORLD_MAX_BYTES if expect == "state" else max_bytes):
        msg = _decode_fast(data, expect, dof)
        if msg is not None:
            return Decoded(msg)
    return decode_slow(data, expect, max_bytes, dof)


def _decode_fast(data: bytes, expect: str, dof: int) -> StateMsg | CommandMsg | None:
    """The message if ``data`` (within its size cap) is a valid one in the usual encoding (a map of 13 entries
    whose every key is a field: so no key twice), else None (the caller asks :func:`decode_slow` why)."""
    if not data or data[0] != wire.FIXMAP_13:
        return None
    try:
        if expect == "state":
            w = wire.STATE_DECODER.decode(data)
        elif expect == "command":
            w = wire.COMMAND_DECODER.decode(data)
        else:
            return None
    except wire.DecodeError:
        return None
    n = 8 * dof
    if expect == "command":
        if len(w.ddq) != n:
            return None
        return _command_message(w.seq, w.ddq, w.t_recv_ns, w.t_send_ns, w.solve_us, w.horizon_s, w.dt2_s, w.status,
                                w.run, w.solver_run, w.ess, check=True)
    if (len(w.q) != n or len(w.dq) != n or len(w.goal_pos) != 24 or len(w.goal_quat) != 32 or len(w.goal_vel) != 48
            or len(w.world) % ROW_BYTES):
        return None
    rows = _fast_world(w.world)
    if rows is None:
        return None
    floats = b"".join((w.q, w.dq, w.goal_pos, w.goal_quat, w.goal_vel))
    return _state_message(w.seq, w.t_send_ns, floats, w.goal_id, w.run, rows, w.world_rev, dof, check=True)


# The last valid world the fast path took: its bytes and its rows as decoded. A world that does not change from
# state to state (a scene without motion) is validated once; any other is checked in full.
_last_world: tuple[bytes, np.ndarray] = (b"", _NO_WORLD)


def _fast_world(raw: bytes) -> np.ndarray | None:
    """A state's world as decoded (valid rows, quaternions normalised), or None if it is not valid."""
    global _last_world
    if not len(raw):
        return _NO_WORLD
    last = _last_world  # one read: another thread may replace it
    if raw == last[0]:
        return last[1]
    if len(raw) % ROW_BYTES:
        return None
    rows = np.frombuffer(raw, wire.F8).reshape(-1, ROW)
    if check_rows(rows) is not None:
        return None
    rows = _world_message(rows)
    _last_world = (raw, rows)
    return rows


def _world_message(rows: np.ndarray) -> np.ndarray:
    """Valid world rows as a message holds them: a read-only copy, unit quaternions (checked within 1e-3, as the
    goal's)."""
    if not len(rows):
        return _NO_WORLD
    rows = rows.copy()
    q = rows[:, 5:9]
    q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    rows.setflags(write=False)
    return rows


def _segments(dof: int) -> np.ndarray:
    """Where each of a state's packed float vectors starts: q, dq, goal_pos, goal_quat, goal_vel's linear and its
    angular part (np.ufunc.reduceat's indices)."""
    return np.array([0, dof, 2 * dof, 2 * dof + 3, 2 * dof + 7, 2 * dof + 10])


_SEGMENTS = {dof: _segments(dof) for dof in range(1, MAX_JOINTS + 1)}
# The fast check's bounds on norms, a relative 1e-9 inside decode_slow's: a message at a bound within rounding
# goes the precise way, so the fast path never accepts what the precise one rejects.
_MARGIN = 1e-9
_QUAT_NORM = ((1.0 - QUAT_NORM_TOLERANCE) * (1.0 + _MARGIN), (1.0 + QUAT_NORM_TOLERANCE) * (1.0 - _MARGIN))
_LINEAR = GOAL_VEL_MAX_LINEAR * (1.0 - _MARGIN)
_ANGULAR = GOAL_VEL_MAX_ANGULAR * (1.0 - _MARGIN)


def goal_velocity_excess(vel) -> tuple[str, float, float, str] | None:
    """The rule for a goal's velocity (6: linear [m/s], angular [rad/s]), one place for the wire and goal files:
    None if each part's norm is within its cap (GOAL_VEL_MAX_LINEAR / GOAL_VEL_MAX_ANGULAR), else (part, norm, cap,
    unit) of the first part over it."""
    for part, lo, cap, unit in (("linear", 0, GOAL_VEL_MAX_LINEAR, "m/s"), ("angular", 3, GOAL_VEL_MAX_ANGULAR,
                                                                           "rad/s")):
        speed = math.sqrt(sum(float(x) * float(x) for x in vel[lo:lo + 3]))
        if speed > cap:
            return part, speed, cap, unit
    return None


_QUAT = struct.Struct("<4d")
# The messages' slot setters in field order: a decoded message is built from validated read-only arrays directly
# (its __post_init__ would copy each again).
_STATE_SETTERS = tuple(StateMsg.__dict__[name].__set__ for name in (
    "seq", "t_send_ns", "q", "dq", "goal_pos", "goal_quat", "goal_id", "run", "goal_vel", "world", "world_rev"))
_COMMAND_SETTERS = tuple(CommandMsg.__dict__[name].__set__ for name in (
    "seq", "ddq", "t_recv_ns", "t_send_ns", "solve_us", "horizon_s", "dt2_s", "status", "run", "solver_run", "ess"))
if len(_STATE_SETTERS) != len(dataclasses.fields(StateMsg)) or len(_COMMAND_SETTERS) != len(
        dataclasses.fields(CommandMsg)):
    raise RuntimeError("shared.protocol: a message field has no setter in _STATE_SETTERS / _COMMAND_SETTERS")


def _state_message(seq: int, t_send_ns: int, floats: bytes, goal_id: int, run: int, world: np.ndarray,
                   world_rev: int, dof: int, check: bool) -> StateMsg | None:
    """The StateMsg of validated fields; ``floats`` is q, dq, goal_pos, goal_quat and goal_vel packed (immutable
    bytes: the message's arrays are views of it, read-only), ``world`` as :func:`_world_message` makes it. With
    ``check``, None unless all the floats are finite and the goal's quaternion and velocity norms are within
    bounds: one vectorised pass, each vector's Euclidean norm (hypot of the values / 8: no overflow, so no
    warning, whatever they are; NaN and inf propagate)."""
    a = np.frombuffer(floats, wire.F8)
    nq, ndq, npos, nquat, nlin, nang = np.hypot.reduceat(a * 0.125, _SEGMENTS[dof]).tolist()
    if check and not (nq + ndq + npos < math.inf and _QUAT_NORM[0] < 8.0 * nquat < _QUAT_NORM[1]
                      and 8.0 * nlin < _LINEAR and 8.0 * nang < _ANGULAR):
        return None  # a NaN fails every comparison
    quat, norm = a[2 * dof + 3:2 * dof + 7], 8.0 * nquat
    if norm != 1.0:  # normalised (a unit one, as the robot sends, is its own normalisation: x / 1 == x)
        w, x, y, z = _QUAT.unpack_from(floats, 8 * (2 * dof + 3))
        quat = np.frombuffer(_QUAT.pack(w / norm, x / norm, y / norm, z / norm), wire.F8)
    msg = object.__new__(StateMsg)  # the fields are validated read-only arrays: no __post_init__ copies
    s_seq, s_t_send_ns, s_q, s_dq, s_goal_pos, s_goal_quat, s_goal_id, s_run, s_goal_vel, s_world, s_world_rev = \
        _STATE_SETTERS
    s_seq(msg, seq)
    s_t_send_ns(msg, t_send_ns)
    s_q(msg, a[:dof])
    s_dq(msg, a[dof:2 * dof])
    s_goal_pos(msg, a[2 * dof:2 * dof + 3])
    s_goal_quat(msg, quat)
    s_goal_id(msg, goal_id)
    s_run(msg, run)
    s_goal_vel(msg, a[2 * dof + 7:])
    s_world(msg, world)
    s_world_rev(msg, world_rev)
    return msg


def _command_message(seq: int, ddq: bytes | memoryview, t_recv_ns: int, t_send_ns: int, solve_us: float,
                     horizon_s: float, dt2_s: float, status: int, run: int, solver_run: int, ess: float,
                     check: bool) -> CommandMsg | None:
    """The CommandMsg of validated fields (``ddq`` a read-only buffer); with ``check``, None unless ddq is finite."""
    a = np.frombuffer(ddq, wire.F8)
    if check and not np.isfinite(a).all():
        return None
    msg = object.__new__(CommandMsg)
    s_seq, s_ddq, s_t_recv_ns, s_t_send_ns, s_solve_us, s_horizon_s, s_dt2_s, s_status, s_run, s_solver_run, s_ess = \
        _COMMAND_SETTERS
    s_seq(msg, seq)
    s_ddq(msg, a)
    s_t_recv_ns(msg, t_recv_ns)
    s_t_send_ns(msg, t_send_ns)
    s_solve_us(msg, solve_us)
    s_horizon_s(msg, horizon_s)
    s_dt2_s(msg, dt2_s)
    s_status(msg, status)
    s_run(msg, run)
    s_solver_run(msg, solver_run)
    s_ess(msg, ess)
    return msg


class _Bad(Exception):
    def __init__(self, reason: Reject, detail: str) -> None:
        self.reason = reason
        self.detail = detail


def _check_value(name: str, kind: Any, value: Any, dof: int) -> Any:
    if kind == _JOINTS or (isinstance(kind, int) and not isinstance(kind, bool)):  # a float64 vector
        n = dof if kind == _JOINTS else kind
        if not isinstance(value, bytes):
            raise _Bad(Reject.BAD_FIELD, f"{name} must be binary ({n} little-endian float64), got "
                                         f"{type(value).__name__}")
        if len(value) % 8:
            raise _Bad(Reject.BAD_SHAPE, f"{name} must hold whole float64 values (8 bytes each), got {len(value)} "
                                         "bytes")
        if len(value) != 8 * n:
            if kind == _JOINTS:
                raise _Bad(Reject.WRONG_DOF, f"{name} has {len(value) // 8} joints, this side's arm has {dof} "
                                             "(model.robot: the peer runs another arm)")
            raise _Bad(Reject.BAD_SHAPE, f"{name} must have {n} values, got {len(value) // 8}")
        a = np.frombuffer(value, wire.F8)
        finite = np.isfinite(a)
        if not finite.all():
            raise _Bad(Reject.NON_FINITE, f"{name} holds {a[~finite][0]}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= _INT_MAX:
            raise _Bad(Reject.BAD_FIELD, f"{name} must be an integer in [0, 2^63), got {value!r:.40}")
        return value
    if kind is bytes:  # the world: packed float64 rows
        if not isinstance(value, bytes):
            raise _Bad(Reject.BAD_FIELD, f"{name} must be binary (packed rows of {ROW} float64), got "
                                         f"{type(value).__name__}")
        if len(value) % ROW_BYTES:
            raise _Bad(Reject.BAD_SHAPE, f"{name} must hold whole rows of {ROW_BYTES} bytes, got {len(value)}")
        rows = np.frombuffer(value, dtype="<f8").reshape(-1, ROW)
        problem = check_rows(rows)
        if problem is not None:
            raise _Bad(Reject(problem[0]), f"{name}: {problem[1]}")
        return rows
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _Bad(Reject.BAD_FIELD, f"{name} must be a number, got {type(value).__name__}")
        if not math.isfinite(value):
            raise _Bad(Reject.NON_FINITE, f"{name} is {value}")
        if value < 0:
            raise _Bad(Reject.BAD_FIELD, f"{name} must be >= 0, got {value}")
        return float(value)
    return value


def decode_slow(data: bytes, expect: str, max_bytes: int = DEFAULT_MAX_BYTES, dof: int = DOF) -> Decoded:
    """:func:`decode` by the precise path only: each field checked in turn, the first problem's reason and detail
    (what :func:`decode` answers for any message its fast path does not accept)."""
    try:
        return _decode(data, expect, max_bytes, dof)
    except _Bad as bad:
        return Decoded(None, bad.reason, bad.detail)


def _decode(data: bytes, expect: str, max_bytes: int, dof: int) -> Decoded:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise _Bad(Reject.NOT_MSGPACK, f"expected bytes, got {type(data).__name__}")
    cap = max_bytes + WORLD_MAX_BYTES if expect == "state" else max_bytes  # a state's world comes on top
    if len(data) > cap:
        raise _Bad(Reject.TOO_LARGE, f"{len(data)} bytes > {cap}")
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=True, max_str_len=64,
                              max_bin_len=cap, max_ext_len=0, max_array_len=16, max_map_len=16)
    except Exception as exc:  # the decoder's whole failure surface: truncated, extra data, limits, bad UTF-8...
        raise _Bad(Reject.NOT_MSGPACK, f"{type(exc).__name__}: {exc}"[:120]) from None
    if not isinstance(obj, dict):
        raise _Bad(Reject.NOT_A_MAP, f"top level is {type(obj).__name__}")
    if obj.get("version") != PROTOCOL_VERSION:
        raise _Bad(Reject.BAD_VERSION, f"version {obj.get('version')!r:.40}, this side speaks {PROTOCOL_VERSION}")
    if obj.get("type") != expect:
        raise _Bad(Reject.WRONG_TYPE, f"type {obj.get('type')!r:.40}, expected {expect!r}")
    fields = _FIELDS[expect]
    missing = [k for k in fields if k not in obj]
    if missing:
        raise _Bad(Reject.MISSING_FIELD, f"missing {missing}")
    unknown = [k for k in obj if k not in fields]
    if unknown:
        raise _Bad(Reject.UNKNOWN_FIELD, f"unknown {[str(k)[:20] for k in unknown]}")
    v = {k: _check_value(k, kind, obj[k], dof) for k, kind in fields.items() if k not in ("type", "version")}
    if expect == "command":
        return Decoded(_command_message(v["seq"], v["ddq"], v["t_recv_ns"], v["t_send_ns"], v["solve_us"],
                                        v["horizon_s"], v["dt2_s"], v["status"], v["run"], v["solver_run"], v["ess"],
                                        check=False))
    quat = np.frombuffer(v["goal_quat"], wire.F8).tolist()
    norm = math.sqrt(sum(x * x for x in quat))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise _Bad(Reject.BAD_QUATERNION, f"goal_quat has norm {norm:.6g}, expected 1 within {QUAT_NORM_TOLERANCE}")
    too_fast = goal_velocity_excess(np.frombuffer(v["goal_vel"], wire.F8).tolist())
    if too_fast is not None:
        part, speed, cap, unit = too_fast
        raise _Bad(Reject.BAD_FIELD, f"goal_vel's {part} part has norm {speed:.6g} {unit}, at most {cap}")
    floats = b"".join((v["q"], v["dq"], v["goal_pos"], v["goal_quat"], v["goal_vel"]))
    return Decoded(_state_message(v["seq"], v["t_send_ns"], floats, v["goal_id"], v["run"],
                                  _world_message(v["world"]), v["world_rev"], dof, check=False))


class RejectCounter:
    """Counts rejected messages by reason and logs them without flooding (the first few, then every 1000th)."""

    def __init__(self, side: str, log_first: int = 5) -> None:
        self.side = side
        self.log_first = log_first
        self.counts: dict[str, int] = {r.value: 0 for r in Reject}

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def add(self, reason: Reject, detail: str) -> None:
        n = self.counts[reason.value] = self.counts[reason.value] + 1
        if n <= self.log_first or n % 1000 == 0:
            log.warning("%s rejected a message (%s, #%d): %s", self.side, reason.value, n, detail)

    def summary(self) -> dict[str, Any]:
        return {"total": self.total, "by_reason": {k: v for k, v in self.counts.items() if v}}


# -- authentication and encryption: ZeroMQ CURVE ----------------------------------------------------------------
#
# The solver's ROUTER is a CURVE server with its own key pair; a ZAP handler accepts only the robot public keys
# found in one directory. The robot's DEALER is a CURVE client with its own key pair and the solver's public key,
# so it talks to that solver only. Key files are ZeroMQ's certificate format (NAME.key public, NAME.key_secret
# both), written by ``simppi-keygen``.


class CurveKeys(NamedTuple):
    """A CURVE key pair (Z85 text, 40 bytes each)."""

    public: bytes
    secret: bytes


def _require_curve(field_name: str, path: str) -> None:
    import zmq

    if not zmq.has("curve"):
        raise ConfigError(field_name, path, "no CURVE key: this libzmq was built without CURVE (libsodium)")


def load_secret_key(path: str, field_name: str) -> CurveKeys:
    """The key pair in a ``.key_secret`` file; ConfigError naming ``field_name`` if it is missing or bad."""
    import zmq.auth

    _require_curve(field_name, path)
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(field_name, path, f"a CURVE secret key file written by simppi-keygen ({exc})") from None
    if secret is None:
        raise ConfigError(field_name, path, "a CURVE *secret* key file (NAME.key_secret), not a public one")
    return CurveKeys(public, secret)


def load_public_key(path: str, field_name: str) -> bytes:
    """The public key in a ``.key`` (or ``.key_secret``) file; ConfigError naming ``field_name`` if bad."""
    import zmq.auth

    _require_curve(field_name, path)
    try:
        public, _ = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(field_name, path, f"a CURVE public key file written by simppi-keygen ({exc})") from None
    return public


def _write_new_file(path: str, text: str, mode: int, force: bool) -> None:
    """Write ``text`` to ``path`` created with ``mode`` from the start (never wider), atomically: a temporary file
    in the same folder, then a rename (``force``) or a hard link that fails if ``path`` exists."""
    import os

    tmp = f"{path}.{os.getpid()}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)  # whatever the umask
        if force:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # FileExistsError if it exists
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def generate_key_pair(directory: str, name: str, force: bool = False) -> tuple[str, str]:
    """Write ``directory/name.key`` (public, 0644) and ``directory/name.key_secret`` (0600 from creation on, never
    readable by others), each atomically; an existing pair is kept unless ``force``. Returns both paths."""
    import datetime
    import os

    import zmq

    _require_curve("--name", name)
    if not name or os.sep in name or name.startswith("."):
        raise ConfigError("--name", name, "a plain file name such as 'solver' or 'robot1'")
    os.makedirs(directory, exist_ok=True)
    public_path = os.path.join(directory, f"{name}.key")
    secret_path = os.path.join(directory, f"{name}.key_secret")
    existing = [p for p in (public_path, secret_path) if os.path.exists(p)]
    if existing and not force:
        raise ConfigError("--force", False, f"--force to overwrite the existing key file {existing[0]} (a new "
                          "pair locks out every host holding the old one)")
    public, secret = zmq.curve_keypair()
    stamp = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    head = f"#   ZeroMQ CURVE {{}} certificate, written by simppi-keygen on {stamp}\n"
    body_public = f'metadata\ncurve\n    public-key = "{public.decode()}"\n'
    _write_new_file(secret_path, head.format("**secret**") + "#   keep this file on its own host only, mode 0600\n"
                    + body_public + f'    secret-key = "{secret.decode()}"\n', 0o600, force)
    _write_new_file(public_path, head.format("public") + body_public, 0o644, force)
    return public_path, secret_path
