"""The wire protocol between the robot and the solver: versioned msgpack maps, defined and validated here only.

Two messages cross the link:

* ``state`` (robot -> solver), once per control tick::

    {"type": "state", "version": 5, "seq": int, "t_send_ns": int,
     "q": [dof x float], "dq": [dof x float], "goal_pos": [3 x float], "goal_quat": [4 x float], "goal_id": int,
     "goal_vel": [6 x float], "run": int, "world": bin, "world_rev": int}

  ``t_send_ns`` is the robot's monotonic clock; ``goal_quat`` is (w, x, y, z), unit length within 1e-3.
  ``goal_vel`` is the goal's velocity, linear [m/s] then angular [rad/s], base frame: zeros for a goal at rest, the
  reference's velocity for a moving goal (a reference trajectory, Fig. 10), along which the solver takes each
  prediction step's goal (cost.tracking.lookahead_s); each part's norm at most GOAL_VEL_MAX_LINEAR /
  GOAL_VEL_MAX_ANGULAR.
  ``run`` is a random id the robot draws at start: a state of an earlier run is told apart from the current one.
  ``world`` is the whole world at this state's time, every tick (shared.world): n <= W_MAX packed rows of 15
  little-endian float64 (id, kind, position, quaternion, size, velocity), n * 120 bytes, empty for no obstacles;
  ``world_rev`` is the robot's world revision (it changes with every accepted add/move/remove). Sending the whole
  world with every state means the solver knows the world of the very state it solves, an update cannot be lost
  (the next state carries it again) and a state stays bounded: the fixed fields about 330 bytes, the world at most
  W_MAX * 120 = 7680 bytes more (scripts/bench_world.py measures both ways).

* ``command`` (solver -> robot), the answer to one state::

    {"type": "command", "version": 5, "seq": int, "ddq": [dof x float], "t_recv_ns": int, "t_send_ns": int,
     "solve_us": float, "horizon_s": float, "dt2_s": float, "status": int, "run": int, "solver_run": int,
     "ess": float}

  ``seq`` and ``run`` are the answered state's; the two times are the solver's monotonic clock; ``status`` holds
  :class:`Status` flags; ``solver_run`` is the solver process's own random id (a restarted solver has a new one);
  ``ess`` is the effective sample size (sum w)^2 / sum w^2 of the solve's eq. 25 weights (0: no finite sample).

Version 2 added the run ids (version 1 had none); version 3 added ``ess``; version 4 the state's ``world`` and
``world_rev``; version 5 the state's ``goal_vel``. Both messages carry the one PROTOCOL_VERSION. Run ids are
integers in [0, 2^63).

``dof`` is the joint count of the configured arm (``model.robot``, shared.arm: 7 for the FR3); both sides decode
with theirs, so a message of another arm (a different number of joints) is rejected as ``wrong_dof``.

Every received message goes through :func:`decode`, which never raises: a bad message comes back as a
:class:`Decoded` with a :class:`Reject` reason and a detail, and :class:`RejectCounter` counts and logs it.
"""

from __future__ import annotations

import enum
import logging
import math
import secrets
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import msgpack
import numpy as np

from shared.errors import ConfigError
from shared.world import ROW, ROW_BYTES, W_MAX, WORLD_MAX_BYTES, check_rows

PROTOCOL_VERSION = 5
# Size cap of one message's fixed fields (both messages encode to about 330 bytes without obstacles); a state may
# carry the world's WORLD_MAX_BYTES on top (decode adds them to the cap of a state).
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


def encode_state(msg: StateMsg) -> bytes:
    return msgpack.packb({
        "type": "state", "version": PROTOCOL_VERSION, "seq": msg.seq, "t_send_ns": msg.t_send_ns,
        "q": msg.q.tolist(), "dq": msg.dq.tolist(), "goal_pos": msg.goal_pos.tolist(),
        "goal_quat": msg.goal_quat.tolist(), "goal_id": msg.goal_id, "goal_vel": msg.goal_vel.tolist(),
        "run": msg.run,
        "world": np.ascontiguousarray(msg.world, dtype="<f8").tobytes(), "world_rev": msg.world_rev,
    })


def encode_state_fields(seq, t_send_ns, q, dq, goal_pos, goal_quat, goal_id, goal_vel, run, world_rows,
                        world_rev) -> bytes:
    """:func:`encode_state` from the fields (arrays as they are), without building a StateMsg."""
    return msgpack.packb({
        "type": "state", "version": PROTOCOL_VERSION, "seq": seq, "t_send_ns": t_send_ns,
        "q": q.tolist(), "dq": dq.tolist(), "goal_pos": goal_pos.tolist(), "goal_quat": goal_quat.tolist(),
        "goal_id": goal_id, "goal_vel": goal_vel.tolist(), "run": run,
        "world": np.ascontiguousarray(world_rows, dtype="<f8").tobytes(), "world_rev": world_rev,
    })


def encode_command(msg: CommandMsg) -> bytes:
    return msgpack.packb({
        "type": "command", "version": PROTOCOL_VERSION, "seq": msg.seq, "ddq": msg.ddq.tolist(),
        "t_recv_ns": msg.t_recv_ns, "t_send_ns": msg.t_send_ns, "solve_us": float(msg.solve_us),
        "horizon_s": float(msg.horizon_s), "dt2_s": float(msg.dt2_s), "status": int(msg.status),
        "run": int(msg.run), "solver_run": int(msg.solver_run), "ess": float(msg.ess),
    })


class _Bad(Exception):
    def __init__(self, reason: Reject, detail: str) -> None:
        self.reason = reason
        self.detail = detail


def _check_value(name: str, kind: Any, value: Any, dof: int) -> Any:
    if kind == _JOINTS:
        if isinstance(value, list) and len(value) != dof:
            raise _Bad(Reject.WRONG_DOF, f"{name} has {len(value)} joints, this side's arm has {dof} "
                                         "(model.robot: the peer runs another arm)")
        kind = dof
    if isinstance(kind, int) and not isinstance(kind, bool):  # a float vector of this length
        if not isinstance(value, list):
            raise _Bad(Reject.BAD_FIELD, f"{name} must be a list of {kind} numbers, got {type(value).__name__}")
        if len(value) != kind:
            raise _Bad(Reject.BAD_SHAPE, f"{name} must have {kind} values, got {len(value)}")
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise _Bad(Reject.BAD_FIELD, f"{name} must hold numbers, got {type(v).__name__}")
            if not math.isfinite(v):
                raise _Bad(Reject.NON_FINITE, f"{name} holds {v}")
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


def decode(data: bytes, expect: str, max_bytes: int = DEFAULT_MAX_BYTES, dof: int = DOF) -> Decoded:
    """Decode and validate one message of kind ``expect`` ("state" or "command") of an arm of ``dof`` joints (the
    configured arm's, ``cfg.model.dof``). Never raises on bad data; a ``dof`` out of range is the caller's bug."""
    if isinstance(dof, bool) or not isinstance(dof, int) or not 1 <= dof <= MAX_JOINTS:
        raise ValueError(f"dof must be an integer in [1, {MAX_JOINTS}], got {dof!r}")  # a caller's bug, not input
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
                              max_bin_len=cap if expect == "state" else 0, max_ext_len=0, max_array_len=16,
                              max_map_len=16)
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
    values = {k: _check_value(k, kind, obj[k], dof) for k, kind in fields.items() if k not in ("type", "version")}
    if expect == "state":
        norm = math.sqrt(sum(v * v for v in values["goal_quat"]))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            raise _Bad(Reject.BAD_QUATERNION, f"goal_quat has norm {norm:.6g}, expected 1 within "
                                              f"{QUAT_NORM_TOLERANCE}")
        values["goal_quat"] = [v / norm for v in values["goal_quat"]]
        vel = values["goal_vel"]
        for part, lo, cap, unit in (("linear", 0, GOAL_VEL_MAX_LINEAR, "m/s"), ("angular", 3, GOAL_VEL_MAX_ANGULAR,
                                                                               "rad/s")):
            speed = math.sqrt(sum(v * v for v in vel[lo:lo + 3]))
            if speed > cap:
                raise _Bad(Reject.BAD_FIELD, f"goal_vel's {part} part has norm {speed:.6g} {unit}, at most {cap}")
        world = values["world"]
        if len(world):  # unit quaternions (checked within 1e-3 above), as the goal's
            world = world.copy()
            quat = world[:, 5:9]
            quat /= np.sqrt(np.einsum("ij,ij->i", quat, quat))[:, None]
        values["world"] = world
        return Decoded(StateMsg(**values))
    return Decoded(CommandMsg(**values))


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
