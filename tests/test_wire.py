"""The lean codec: the fixed-layout encoders against msgpack's own, and decode's fast path against the precise one."""

from __future__ import annotations

import dataclasses
import math
import tracemalloc

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.protocol import (GOAL_VEL_MAX_ANGULAR, GOAL_VEL_MAX_LINEAR, PROTOCOL_VERSION, QUAT_NORM_TOLERANCE,
                             CommandMsg, StateMsg, _decode_fast, _pack_command, _pack_state, decode, decode_slow,
                             encode_command, encode_command_fields, encode_state, encode_state_fields)
from shared.world import ROW, W_MAX
from tests.test_world import random_world


def _state_fields(rng: np.random.Generator, dof: int = 7, n: int = 0) -> dict:
    quat = rng.normal(size=4)
    world = random_world(rng, n)
    return {"seq": int(rng.integers(0, 2**62)), "t_send_ns": int(rng.integers(0, 2**62)), "q": rng.normal(size=dof),
            "dq": rng.normal(size=dof), "goal_pos": rng.normal(size=3), "goal_quat": quat / np.linalg.norm(quat),
            "goal_id": int(rng.integers(0, 99)), "goal_vel": rng.normal(size=6) * 0.5,
            "run": int(rng.integers(0, 2**62)), "world_rows": world.wire_rows(), "world_rev": world.rev}


def _command_fields(rng: np.random.Generator, dof: int = 7) -> dict:
    return {"seq": int(rng.integers(0, 2**62)), "ddq": rng.normal(size=dof), "t_recv_ns": int(rng.integers(0, 2**62)),
            "t_send_ns": int(rng.integers(0, 2**62)), "solve_us": float(rng.random() * 1e4),
            "horizon_s": float(rng.random()), "dt2_s": float(rng.random()), "status": int(rng.integers(0, 8)),
            "run": int(rng.integers(0, 2**62)), "solver_run": int(rng.integers(0, 2**62)), "ess": float(rng.random())}


def _same(a, b) -> bool:
    """Two decoded messages hold the same values, bit for bit (arrays: dtype, shape, bytes, read-only)."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not (x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
                    and not x.flags.writeable and not y.flags.writeable):
                return False
        elif type(x) is not type(y) or x != y:
            return False
    return True


@pytest.mark.parametrize("dof, n", [(7, 0), (7, 1), (7, W_MAX), (2, 3), (8, 0)])
def test_encode_state_fields_is_encode_state_and_msgpacks_map(rng, dof, n):
    """encode_state_fields gives encode_state's bytes, which msgpack reads as the map its own encoder writes."""
    f = _state_fields(rng, dof, n)
    msg = StateMsg(**{k: v for k, v in f.items() if k != "world_rows"}, world=f["world_rows"])
    data = encode_state_fields(**f)
    assert data == encode_state(msg)
    assert msgpack.unpackb(data) == msgpack.unpackb(_pack_state(*f.values()))
    got = decode(data, "state", dof=dof)
    assert got.reason is None, got.detail
    np.testing.assert_array_equal(got.message.q, f["q"])
    np.testing.assert_array_equal(got.message.goal_vel, f["goal_vel"])
    assert got.message.world.shape == (n, ROW) and got.message.world_rev == f["world_rev"]


def test_encode_command_fields_is_encode_command_and_round_trips(rng):
    """encode_command_fields gives encode_command's bytes (msgpack's map), which decode back to the fields."""
    f = _command_fields(rng)
    data = encode_command_fields(**f)
    assert data == encode_command(CommandMsg(**f))
    assert msgpack.unpackb(data) == msgpack.unpackb(_pack_command(*f.values()))
    got = decode(data, "command").message
    assert all((getattr(got, k) == v).all() if k == "ddq" else getattr(got, k) == v for k, v in f.items())


def test_encoders_take_lists_and_other_dtypes_and_refuse_wrong_shapes(rng):
    """Sequences and integer arrays are converted; a vector or world of the wrong shape is a ValueError naming it,
    and the next message encodes as if nothing happened."""
    f = _state_fields(rng)
    good = encode_state_fields(**f)
    assert encode_state_fields(**{**f, "q": f["q"].tolist(), "goal_pos": np.arange(3)}) == encode_state_fields(
        **{**f, "goal_pos": np.arange(3.0)})
    for name, bad in (("dq", np.zeros(6)), ("goal_pos", 0.0), ("goal_quat", np.zeros((4, 1))),
                      ("goal_vel", ["x"] * 6), ("world_rows", np.zeros((2, ROW - 1))),
                      ("world_rows", np.zeros((W_MAX + 1, ROW)))):
        with pytest.raises(ValueError, match=name.split("_rows")[0]):
            encode_state_fields(**{**f, name: bad})
    assert encode_state_fields(**f) == good
    with pytest.raises(ValueError, match="ddq"):
        encode_command_fields(**{**_command_fields(rng), "ddq": np.zeros(9)})


def test_out_of_layout_integers_are_encoded_for_the_receiver_to_reject(rng):
    """An integer outside [0, 2^63) or not an integer is encoded (by msgpack where the uint64 layout cannot hold
    it), and decode rejects it."""
    f = _state_fields(rng)
    for change in ({"seq": -1}, {"run": 1.5}, {"world_rev": 2**63}):
        got = decode(encode_state_fields(**{**f, **change}), "state")
        assert got.message is None and got.reason.value == "bad_field"


def test_encode_state_fields_allocates_only_its_bytes(rng):
    """Once warm, a state's encoding allocates its returned bytes and little else (no per-tick lists or arrays)."""
    args = tuple(_state_fields(rng, 7, 4).values())
    encode_state_fields(*args)
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        data = encode_state_fields(*args)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak - before <= len(data) + 256


# -- the fast path never accepts what the precise path rejects, and accepts the valid messages ----------------------

_ODD = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(), st.text(max_size=8),
                 st.binary(max_size=80), st.lists(st.floats(), max_size=8))
_FLOAT = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324])


@st.composite
def _bin(draw, n: int) -> bytes:
    """A float64 vector of n (sometimes another count, or a cut one) as the wire carries it."""
    k = draw(st.sampled_from([n, n, n, n - 1, n + 1, 0]))
    data = np.array(draw(st.lists(_FLOAT, min_size=max(k, 0), max_size=max(k, 0))), dtype="<f8").tobytes()
    return data[:-draw(st.integers(1, 7))] if data and draw(st.integers(0, 9)) == 0 else data


@st.composite
def _wire_message(draw, kind: str) -> tuple[bytes, int]:
    """A valid message of a random arm (floats at and near the bounds), then maybe mutated: a field replaced by
    anything, removed, added, the keys reordered, bytes flipped or cut, a map16 header."""
    dof = draw(st.integers(1, 8))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "state":
        f = _state_fields(rng, dof, draw(st.sampled_from([0, 0, 1, 3])))
        f["goal_quat"] = f["goal_quat"] * draw(st.sampled_from(
            [1.0, 1.0 - QUAT_NORM_TOLERANCE, 1.0 + QUAT_NORM_TOLERANCE, 1.0 + 1.01 * QUAT_NORM_TOLERANCE, 0.5]))
        lin, ang = draw(st.sampled_from([0.0, 1.0, 1.0 + 1e-15, 2.0])), draw(st.sampled_from([0.0, 1.0, 1.0 - 1e-16]))
        f["goal_vel"] = np.array([GOAL_VEL_MAX_LINEAR * lin, 0.0, 0.0, 0.0, 0.0, -GOAL_VEL_MAX_ANGULAR * ang])
        f["q"][draw(st.integers(0, dof - 1))] = draw(_FLOAT)
        data = encode_state_fields(**f)
        sizes = {"q": dof, "dq": dof, "goal_pos": 3, "goal_quat": 4, "goal_vel": 6, "world": 15}
    else:
        f = _command_fields(rng, dof)
        f["ddq"][0] = draw(_FLOAT)
        f["ess"] = draw(st.sampled_from([f["ess"], 0.0, -0.0, -1.0, math.inf, math.nan, 3]))
        data = encode_command_fields(**f)
        sizes = {"ddq": dof}
    how = draw(st.sampled_from(["none", "none", "replace", "bin", "remove", "add", "reorder", "flip", "cut",
                                "map16"]))
    m = msgpack.unpackb(data)
    key = draw(st.sampled_from(sorted(m)))
    if how == "replace":
        m[key] = draw(_ODD)
    elif how == "bin":
        m[key] = draw(_bin(sizes.get(key, 1)))
    elif how == "remove":
        del m[key]
    elif how == "add":
        m[draw(st.sampled_from(["extra", "type", "version"]))] = draw(_ODD)
    elif how in ("flip", "cut"):
        b = bytearray(data)
        if how == "flip":
            b[draw(st.integers(0, len(b) - 1))] = draw(st.integers(0, 255))
        else:
            b = b[:draw(st.integers(0, len(b) - 1))]
        return bytes(b), dof
    if how == "reorder":
        m = dict(reversed(list(m.items())))
    packed = msgpack.packb(m)
    if how == "map16" and packed[0] & 0xF0 == 0x80:
        packed = bytes([0xDE, 0, packed[0] & 0x0F]) + packed[1:]
    return (data if how == "none" else packed), dof


def _agree(data: bytes, kind: str, dof: int) -> None:
    fast = _decode_fast(data, kind, dof)
    slow = decode_slow(data, kind, dof=dof)
    got = decode(data, kind, dof=dof)
    if fast is not None:
        assert slow.message is not None and _same(fast, slow.message), (slow, fast)
    assert (got.reason, got.detail) == (slow.reason, slow.detail)
    assert (got.message is None) == (slow.message is None)
    if got.message is not None:
        assert _same(got.message, slow.message)


@settings(max_examples=400, deadline=None)
@given(_wire_message("state"))
def test_fast_and_precise_state_decoders_agree(sample):
    """On valid and mutated states, decode's answer is the precise path's (accept or reject, reason, detail, the
    message bit for bit), and what the fast path accepts the precise path accepts identically."""
    _agree(sample[0], "state", sample[1])


@settings(max_examples=300, deadline=None)
@given(_wire_message("command"))
def test_fast_and_precise_command_decoders_agree(sample):
    """The same for commands."""
    _agree(sample[0], "command", sample[1])


def test_valid_messages_take_the_fast_path(rng):
    """Ordinary valid messages (any key order, every arm, with a world) are accepted by the fast path itself."""
    for dof in range(1, 9):
        f = _state_fields(rng, dof, int(rng.integers(0, 5)))
        data = encode_state_fields(**f)
        reordered = msgpack.packb(dict(reversed(list(msgpack.unpackb(data).items()))))
        for d in (data, reordered, _pack_state(*f.values())):
            assert _decode_fast(d, "state", dof) is not None
        assert _decode_fast(encode_command_fields(**_command_fields(rng, dof)), "command", dof) is not None
    assert PROTOCOL_VERSION == 6


def test_an_unchanged_world_is_validated_once_and_any_change_in_full(rng):
    """The fast path reuses the last valid world only for the very same bytes: the same world decodes to equal
    rows; the same world with one obstacle made invalid is rejected with its reason, and the valid one after it
    decodes as before."""
    f = _state_fields(rng, 7, 5)
    first = decode(encode_state_fields(**f), "state").message.world
    again = decode(encode_state_fields(**{**f, "seq": f["seq"] + 1}), "state").message.world
    np.testing.assert_array_equal(again, first)
    assert not again.flags.writeable
    bad = f["world_rows"].copy()
    bad[3, 9:12] = (3.0, 0.0, 0.0)  # a size beyond MAX_SIZE_M
    got = decode(encode_state_fields(**{**f, "world_rows": bad}), "state")
    assert got.message is None and got.reason.value == "bad_obstacle" and "world row 3" in got.detail
    np.testing.assert_array_equal(decode(encode_state_fields(**f), "state").message.world, first)
