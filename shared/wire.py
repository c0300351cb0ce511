"""The wire's byte layouts: fixed-layout msgpack encoders and msgspec's typed decoders (shared.protocol's codec).

shared.protocol defines the messages and validates them; this module only turns fields into bytes and back.

Encoding. Each message is a msgpack map of fixed layout for a given joint count: every integer as uint64
(``0xcf`` + 8 bytes, big-endian), every float scalar as float64 (``0xcb`` + 8 bytes), every float vector as a
``bin 8`` of little-endian float64 values, the state's world last as a ``bin 16`` of packed rows. So an encoder is a
preallocated buffer (one per thread and joint count) whose key bytes are written once: a message is written in
place (one ``struct.pack_into`` for the scalars, one numpy copy per vector) and returned as the one new ``bytes``.
Any msgpack decoder reads it; the decoders here accept any valid msgpack encoding of the same map.

Decoding. :data:`STATE_DECODER` and :data:`COMMAND_DECODER` are msgspec decoders of typed Structs: msgspec checks
in C that the map has exactly these keys, the types and the integer ranges, and hands the ``bin`` fields over as
zero-copy memoryviews. What msgspec does not check (lengths, finiteness, norms, the world's rows) is
shared.protocol's single vectorised pass.
"""

from __future__ import annotations

import struct
import sys
import threading
from typing import Annotated, Literal

import msgspec
import numpy as np

from shared.world import ROW, ROW_BYTES, W_MAX, WORLD_MAX_BYTES

VERSION = 6  # shared.protocol.PROTOCOL_VERSION
F8 = np.dtype("<f8")  # the wire's float64
NATIVE = sys.byteorder == "little"  # the host's doubles are the wire's
FIXMAP_13 = 0x8D  # both messages are maps of 13 entries: their first byte when encoded as a fixmap

_UINT = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
_NONNEG = Annotated[float, msgspec.Meta(ge=0.0, le=sys.float_info.max)]  # finite and >= 0 (NaN fails ge)

# The order of the fields in an encoded message: scalars first (one struct), then the vectors, the world last.
STATE_INTS = ("seq", "t_send_ns", "goal_id", "run", "world_rev")
STATE_VECTORS = ("q", "dq", "goal_pos", "goal_quat", "goal_vel")
COMMAND_INTS = ("seq", "t_recv_ns", "t_send_ns", "status", "run", "solver_run")
COMMAND_FLOATS = ("solve_us", "horizon_s", "dt2_s", "ess")


class StateWire(msgspec.Struct, forbid_unknown_fields=True):
    """A state as msgspec decodes it: types and integer ranges checked, ``bin`` fields as memoryviews."""

    type: Literal["state"]
    version: Literal[6]
    seq: _UINT
    t_send_ns: _UINT
    goal_id: _UINT
    run: _UINT
    world_rev: _UINT
    q: memoryview
    dq: memoryview
    goal_pos: memoryview
    goal_quat: memoryview
    goal_vel: memoryview
    world: bytes  # a copy (a memoryview compares element by element: the last world's check is a memcmp)


class CommandWire(msgspec.Struct, forbid_unknown_fields=True):
    """A command as msgspec decodes it (the float scalars finite and >= 0 already)."""

    type: Literal["command"]
    version: Literal[6]
    seq: _UINT
    t_recv_ns: _UINT
    t_send_ns: _UINT
    status: _UINT
    run: _UINT
    solver_run: _UINT
    solve_us: _NONNEG
    horizon_s: _NONNEG
    dt2_s: _NONNEG
    ess: _NONNEG
    ddq: memoryview


STATE_DECODER = msgspec.msgpack.Decoder(StateWire)
COMMAND_DECODER = msgspec.msgpack.Decoder(CommandWire)
DecodeError = msgspec.MsgspecError


def _key(name: str) -> bytes:
    return bytes([0xA0 | len(name)]) + name.encode()  # a fixstr: every key is shorter than 32 bytes


class _Layout:
    """One message's preallocated buffer for one joint count: the constant head, the scalars' struct (each key
    with its value; ``keys`` are the key bytes to pass between the values), the vectors' numpy views."""

    def __init__(self, kind: str, ints: tuple[str, ...], floats: tuple[str, ...], vectors: tuple[tuple[str, int], ...],
                 world: bool) -> None:
        head = bytes([FIXMAP_13]) + _key("type") + _key(kind) + _key("version") + bytes([VERSION])
        self.scalars_at = len(head)
        fmt, keys = ">", []
        for names, code, marker in ((ints, "Q", b"\xcf"), (floats, "d", b"\xcb")):
            for name in names:
                keys.append(_key(name) + marker)
                fmt += f"{len(keys[-1])}s{code}"
        self.keys = tuple(keys)
        self.scalars = struct.Struct(fmt)
        buf = bytearray(head) + bytes(self.scalars.size)
        offsets = []
        for name, n in vectors:
            buf += _key(name) + bytes([0xC4, 8 * n])
            offsets.append((len(buf), n))
            buf += bytes(8 * n)
        self.world_len_at = -1
        if world:
            buf += _key("world") + b"\xc5"
            self.world_len_at = len(buf)
            buf += b"\x00\x00"
        self.size = len(buf)  # without the world's rows
        self.buf = buf + bytes(WORLD_MAX_BYTES if world else 0)
        self.vectors = [np.frombuffer(self.buf, F8, n, off) for off, n in offsets]  # writable views into buf
        # the same as memoryviews of C doubles: assigning a float64 array of the right length to one is a checked
        # copy (shape and dtype) of a fraction of numpy's cost; little-endian hosts only (the wire's byte order)
        self.doubles = [memoryview(self.buf)[off:off + 8 * n].cast("d") for off, n in offsets] if NATIVE else (
            [_NoDoubles()] * len(offsets))
        self.world = np.frombuffer(self.buf, F8, W_MAX * ROW, self.size).reshape(W_MAX, ROW) if world else None
        view = memoryview(self.buf)
        self.out = [view[:self.size + i * ROW_BYTES] for i in range(W_MAX + 1 if world else 1)]  # by world rows


class _NoDoubles:
    """A big-endian host's stand-in for a layout's doubles: every assignment goes the converting way."""

    def __setitem__(self, index, value) -> None:
        raise TypeError("the host's doubles are not the wire's")


class _Layouts(threading.local):
    def __init__(self) -> None:
        self.state: dict[int, _Layout] = {}
        self.command: dict[int, _Layout] = {}


_layouts = _Layouts()


def state_layout(dof: int) -> _Layout:
    lay = _layouts.state.get(dof)
    if lay is None:
        vectors = (("q", dof), ("dq", dof), ("goal_pos", 3), ("goal_quat", 4), ("goal_vel", 6))
        lay = _layouts.state[dof] = _Layout("state", STATE_INTS, (), vectors, world=True)
    return lay


def command_layout(dof: int) -> _Layout:
    lay = _layouts.command.get(dof)
    if lay is None:
        lay = _layouts.command[dof] = _Layout("command", COMMAND_INTS, COMMAND_FLOATS, (("ddq", dof),), world=False)
    return lay


def put_vectors(lay: _Layout, values: tuple, names: tuple[str, ...]) -> None:
    """Copy float vectors into a layout, each converted to float64 (lists, other dtypes, a big-endian host);
    ValueError naming the first of the wrong shape. (The encoders first try the layout's ``doubles``: a float64
    array of the right length is copied as it is, a fraction of this cost.)"""
    for view, value, name in zip(lay.vectors, values, names, strict=True):
        view[:] = vector(value, len(view), name)


def vector(value, n: int, name: str) -> np.ndarray:
    """``value`` as a float64 vector of n entries (a float64 array of that shape passes as it is); ValueError
    naming the field otherwise."""
    if getattr(value, "shape", None) == (n,) and getattr(value, "dtype", None) == F8:
        return value
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (n,):
        raise ValueError(f"{name} must be a vector of {n} numbers, got {np.shape(value) if a is not None else value!r}")
    return a


def world_rows(value) -> np.ndarray:
    """``value`` as packed world rows (n <= W_MAX, ROW); ValueError otherwise."""
    a = value if getattr(value, "dtype", None) == F8 else np.asarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != ROW or len(a) > W_MAX:
        raise ValueError(f"world rows must be an (n, {ROW}) array with n <= {W_MAX}, got shape {a.shape}")
    return a
