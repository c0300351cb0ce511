"""The wire protocol: round trips, every kind of bad message rejected with its reason, garbage never raises."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.protocol import (DEFAULT_MAX_BYTES, PROTOCOL_VERSION, CommandMsg, Reject, RejectCounter, StateMsg, decode,
                             encode_command, encode_state)
from shared.world import COL_ID, COL_KIND, COL_POS, COL_QUAT, COL_SIZE, COL_VEL, ROW, W_MAX, WORLD_MAX_BYTES
from tests.test_world import random_world


def a_state(rng=None) -> StateMsg:
    rng = rng or np.random.default_rng(0)
    quat = rng.normal(size=4)
    return StateMsg(seq=int(rng.integers(0, 2**40)), t_send_ns=int(rng.integers(0, 2**62)), q=rng.normal(size=7),
                    dq=rng.normal(size=7), goal_pos=rng.normal(size=3), goal_quat=quat / np.linalg.norm(quat),
                    goal_id=3)


def a_command(rng=None) -> CommandMsg:
    rng = rng or np.random.default_rng(0)
    return CommandMsg(seq=12, ddq=rng.normal(size=7), t_recv_ns=5, t_send_ns=9, solve_us=123.5, horizon_s=2.554,
                      dt2_s=0.25, status=4, ess=3.75)


def _f8(values) -> bytes:
    """A float vector as the wire carries it (version 6): little-endian float64 bytes."""
    return np.asarray(values, dtype="<f8").tobytes()


def state_map() -> dict:
    return msgpack.unpackb(encode_state(a_state()))


def test_state_round_trip(rng):
    """A state decodes to exactly what was encoded."""
    msg = a_state(rng)
    got = decode(encode_state(msg), "state").message
    assert got.seq == msg.seq and got.t_send_ns == msg.t_send_ns and got.goal_id == msg.goal_id
    for name in ("q", "dq", "goal_pos", "goal_quat"):
        np.testing.assert_allclose(getattr(got, name), getattr(msg, name), rtol=0, atol=1e-15)


def test_command_round_trip(rng):
    """A command decodes to exactly what was encoded."""
    msg = a_command(rng)
    got = decode(encode_command(msg), "command").message
    np.testing.assert_array_equal(got.ddq, msg.ddq)
    assert (got.seq, got.t_recv_ns, got.t_send_ns, got.solve_us, got.horizon_s, got.dt2_s, got.status,
            got.ess) == (12, 5, 9, 123.5, 2.554, 0.25, 4, 3.75)


def test_command_without_ess_or_with_a_bad_one_is_rejected():
    """Version 3's ess is required, finite and >= 0."""
    good = msgpack.unpackb(encode_command(a_command()))
    for change, reason in (({"ess": _DELETE}, Reject.MISSING_FIELD), ({"ess": -1.0}, Reject.BAD_FIELD),
                           ({"ess": math.nan}, Reject.NON_FINITE), ({"ess": "1"}, Reject.BAD_FIELD)):
        m = dict(good)
        for k, v in change.items():
            if v is _DELETE:
                del m[k]
            else:
                m[k] = v
        got = decode(msgpack.packb(m), "command")
        assert got.message is None and got.reason is reason


def test_message_arrays_are_read_only():
    """Decoded arrays cannot be modified by the receiver."""
    msg = decode(encode_state(a_state()), "state").message
    with pytest.raises(ValueError):
        msg.q[0] = 1.0


def test_messages_fit_the_size_cap():
    """Both messages encode well under the 1024-byte cap."""
    assert len(encode_state(a_state())) < 400 and len(encode_command(a_command())) < 400


def _mutated(**changes) -> bytes:
    m = state_map()
    for k, v in changes.items():
        if v is _DELETE:
            del m[k]
        else:
            m[k] = v
    return msgpack.packb(m)


_DELETE = object()


@pytest.mark.parametrize("data, reason", [
    (b"\x00" * (DEFAULT_MAX_BYTES + WORLD_MAX_BYTES + 1), Reject.TOO_LARGE),
    (b"\xc1", Reject.NOT_MSGPACK),  # never-used msgpack byte
    (msgpack.packb(state_map())[:-3], Reject.NOT_MSGPACK),  # truncated
    (msgpack.packb(state_map()) + b"\x01", Reject.NOT_MSGPACK),  # trailing data
    (msgpack.packb([1, 2, 3]), Reject.NOT_A_MAP),
    (_mutated(version=PROTOCOL_VERSION + 1), Reject.BAD_VERSION),
    (_mutated(version=_DELETE), Reject.BAD_VERSION),
    (_mutated(type="command"), Reject.WRONG_TYPE),
    (_mutated(goal_id=_DELETE), Reject.MISSING_FIELD),
    (_mutated(extra=1), Reject.UNKNOWN_FIELD),
    (_mutated(seq=-1), Reject.BAD_FIELD),
    (_mutated(seq=1.5), Reject.BAD_FIELD),
    (_mutated(seq=True), Reject.BAD_FIELD),
    (_mutated(q="0000000"), Reject.BAD_FIELD),
    (_mutated(q=_f8([0.0] * 6)), Reject.WRONG_DOF),
    (_mutated(q=_f8([0.0] * 8)), Reject.WRONG_DOF),
    (_mutated(q=[0.0] * 7), Reject.BAD_FIELD),  # version 5's float list
    (_mutated(dq=[0.0] * 6 + ["x"]), Reject.BAD_FIELD),
    (_mutated(dq=_f8([0.0] * 7)[:-3]), Reject.BAD_SHAPE),  # not whole float64 values
    (_mutated(goal_pos=_f8([0.0] * 4)), Reject.BAD_SHAPE),
    (_mutated(dq=_f8([0.0] * 6 + [math.nan])), Reject.NON_FINITE),
    (_mutated(goal_pos=_f8([math.inf, 0.0, 0.0])), Reject.NON_FINITE),
    (_mutated(goal_quat=_f8([0.0, 0.0, 0.0, 0.0])), Reject.BAD_QUATERNION),
    (_mutated(goal_quat=_f8([1.0, 1.0, 0.0, 0.0])), Reject.BAD_QUATERNION),
])
def test_each_kind_of_bad_state_is_rejected_with_its_reason(data, reason):
    """Every bad state is rejected, with the expected reason and a detail."""
    got = decode(data, "state")
    assert got.message is None and got.reason is reason and got.detail


def test_a_command_has_no_world_allowance():
    """The world's share of the size cap is a state's only: a command above 1024 bytes is too large."""
    assert decode(b"\x00" * (DEFAULT_MAX_BYTES + 1), "command").reason is Reject.TOO_LARGE
    assert decode(b"\x00" * (DEFAULT_MAX_BYTES + 1), "state").reason is Reject.NOT_MSGPACK  # read, then refused


@pytest.mark.parametrize("n", [0, 1, 16, W_MAX])
def test_state_world_round_trip(rng, n):
    """A state's world of 0 to W_MAX random obstacles decodes to the rows sent (quaternions renormalised only)."""
    world = random_world(rng, n)
    msg = StateMsg(**{**_fields(a_state(rng)), "world": world.wire_rows(), "world_rev": world.rev})
    data = encode_state(msg)
    assert len(data) <= DEFAULT_MAX_BYTES + WORLD_MAX_BYTES
    got = decode(data, "state")
    assert got.reason is None, got.detail
    assert got.message.world.shape == (n, ROW) and got.message.world_rev == world.rev
    np.testing.assert_allclose(got.message.world, world.wire_rows(), rtol=0, atol=1e-15)
    assert not got.message.world.flags.writeable


def test_state_world_is_a_copy_of_the_robots():
    """The message keeps the world of its tick: the robot's world moving on does not change a sent state."""
    rows = np.zeros((1, ROW))
    rows[0, COL_QUAT] = (1, 0, 0, 0)
    rows[0, COL_SIZE] = (0.1, 0, 0)
    msg = StateMsg(**{**_fields(a_state()), "world": rows})
    rows[0, COL_POS] = (1, 2, 3)
    assert np.all(msg.world[0, COL_POS] == 0)


def _fields(msg: StateMsg) -> dict:
    return {k: getattr(msg, k) for k in ("seq", "t_send_ns", "q", "dq", "goal_pos", "goal_quat", "goal_id", "run")}


def _world_bytes(rng, change) -> bytes:
    rows = random_world(rng, 4).wire_rows().copy()
    change(rows)
    return rows.astype("<f8").tobytes()


def _put(rows, row, col, value) -> None:
    rows[row, col] = value


def _set(col, value, row=2):
    def change(rows):
        rows[row, col] = value
    return change


@pytest.mark.parametrize("change, reason", [
    (_set(COL_POS, [math.nan, 0.0, 0.0]), Reject.NON_FINITE),
    (_set(COL_VEL, [0.0, math.inf, 0.0]), Reject.NON_FINITE),
    (_set(COL_KIND, 3), Reject.BAD_OBSTACLE),  # no such kind
    (_set(COL_KIND, 0.5), Reject.BAD_OBSTACLE),
    (_set(COL_ID, -1), Reject.BAD_OBSTACLE),
    (_set(COL_ID, 2.5), Reject.BAD_OBSTACLE),
    (_set(COL_ID, 2.0**31), Reject.BAD_OBSTACLE),
    (lambda rows: _put(rows, 1, COL_ID, rows[0, COL_ID]), Reject.BAD_OBSTACLE),  # a duplicate id
    (lambda rows: _put(rows, 0, COL_SIZE, [0.0, 0.0, 0.0]), Reject.BAD_OBSTACLE),  # size 0
    (lambda rows: _put(rows, 0, COL_SIZE, [-0.1, 0.1, 0.1]), Reject.BAD_OBSTACLE),
    (lambda rows: _put(rows, 0, COL_SIZE, [2.5, 0.1, 0.1]), Reject.BAD_OBSTACLE),  # oversized
    (lambda rows: _put(rows, 0, COL_KIND, 0) or _put(rows, 0, COL_SIZE, [0.1, 0.1, 0.0]),
     Reject.BAD_OBSTACLE),  # a sphere with a second size entry
    (_set(COL_POS, [5.5, 0.0, 0.0]), Reject.BAD_OBSTACLE),
    (_set(COL_VEL, [2.5, 0.0, 0.0]), Reject.BAD_OBSTACLE),
    (_set(COL_QUAT, [0.0, 0.0, 0.0, 0.0]), Reject.BAD_QUATERNION),
    (_set(COL_QUAT, [1.0, 1.0, 0.0, 0.0]), Reject.BAD_QUATERNION),
])
def test_each_kind_of_bad_world_is_rejected_with_its_reason(rng, change, reason):
    """Every malformed world row is rejected with its reason and a detail naming the row."""
    got = decode(_mutated(world=_world_bytes(rng, change)), "state")
    assert got.message is None and got.reason is reason and "world" in got.detail


def test_bad_world_shapes_and_counts_are_rejected(rng):
    """Not binary, not whole rows, more than W_MAX rows, a bad revision, a missing world: each its reason."""
    good = random_world(rng, W_MAX).wire_rows().astype("<f8").tobytes()
    extra = random_world(rng, 2).wire_rows().copy()
    extra[:, COL_ID] += 10_000  # unique ids
    too_many = good + extra[:1].astype("<f8").tobytes()
    for data, reason in ((_mutated(world=[0.0] * ROW), Reject.BAD_FIELD),
                         (_mutated(world="abc"), Reject.BAD_FIELD),
                         (_mutated(world=good[:-8]), Reject.BAD_SHAPE),
                         (_mutated(world=too_many), Reject.TOO_MANY_OBSTACLES),
                         (_mutated(world_rev=-1), Reject.BAD_FIELD),
                         (_mutated(world_rev=0.5), Reject.BAD_FIELD),
                         (_mutated(world=_DELETE), Reject.MISSING_FIELD),
                         (_mutated(world_rev=_DELETE), Reject.MISSING_FIELD)):
        got = decode(data, "state")
        assert got.message is None and got.reason is reason, (reason, got)
    assert decode(_mutated(world=good), "state").message.world.shape == (W_MAX, ROW)


def test_bad_command_fields_are_rejected():
    """A command with a negative solve time or a NaN acceleration is rejected."""
    m = msgpack.unpackb(encode_command(a_command()))
    assert decode(msgpack.packb({**m, "solve_us": -1.0}), "command").reason is Reject.BAD_FIELD
    assert decode(msgpack.packb({**m, "ddq": _f8([0.0] * 6 + [math.nan])}), "command").reason is Reject.NON_FINITE
    assert decode(msgpack.packb(m), "state").reason is Reject.WRONG_TYPE


def test_near_unit_quaternion_is_normalised():
    """A quaternion within the tolerance of unit norm is accepted and normalised."""
    got = decode(_mutated(goal_quat=_f8([0.0, 1.0005, 0.0, 0.0])), "state").message
    np.testing.assert_allclose(got.goal_quat, [0.0, 1.0, 0.0, 0.0])


def test_reject_counter_counts_by_reason():
    """The counter tallies each reason."""
    c = RejectCounter("test")
    c.add(Reject.NON_FINITE, "x")
    c.add(Reject.NON_FINITE, "y")
    c.add(Reject.TOO_LARGE, "z")
    assert c.total == 3 and c.summary()["by_reason"] == {"non_finite": 2, "too_large": 1}


json_like = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats(allow_nan=True) | st.text(max_size=20)
    | st.binary(max_size=20),
    lambda children: st.lists(children, max_size=10) | st.dictionaries(st.text(max_size=10), children, max_size=10),
    max_leaves=30)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=1500))
def test_random_bytes_never_raise(data):
    """Arbitrary bytes decode to a message or a reject, never an exception."""
    for kind in ("state", "command"):
        got = decode(data, kind)
        assert (got.message is None) == (got.reason is not None)


@settings(max_examples=200, deadline=None)
@given(json_like)
def test_random_msgpack_values_never_raise(value):
    """Any msgpack value decodes to a reject (or, by chance, a valid message), never an exception."""
    data = msgpack.packb(value)
    for kind in ("state", "command"):
        got = decode(data, kind)
        assert (got.message is None) == (got.reason is not None)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(sorted(state_map())), json_like)
def test_any_single_field_replaced_is_handled(key, value):
    """Replacing one field of a valid state with anything never raises; a changed field is valid or rejected."""
    got = decode(msgpack.packb({**state_map(), key: value}), "state")
    assert (got.message is None) == (got.reason is not None)


def _arm_state(dof: int) -> StateMsg:
    return StateMsg(seq=1, t_send_ns=2, q=np.linspace(-1.0, 1.0, dof), dq=np.zeros(dof), goal_pos=[0.5, 0.0, 0.5],
                    goal_quat=[0.0, 1.0, 0.0, 0.0], goal_id=0)


def _arm_command(dof: int) -> CommandMsg:
    return CommandMsg(seq=1, ddq=np.arange(dof, dtype=float), t_recv_ns=1, t_send_ns=2, solve_us=1.0, horizon_s=0.1,
                      dt2_s=0.001, status=0)


@pytest.mark.parametrize("dof", [2, 6, 7])
def test_messages_of_the_configured_arm_round_trip(dof):
    """A state and a command of an arm of dof joints decode with that dof, to what was sent."""
    state = decode(encode_state(_arm_state(dof)), "state", dof=dof)
    assert state.reason is None, state.detail
    np.testing.assert_array_equal(state.message.q, _arm_state(dof).q)
    cmd = decode(encode_command(_arm_command(dof)), "command", dof=dof)
    assert cmd.reason is None, cmd.detail
    np.testing.assert_array_equal(cmd.message.ddq, np.arange(dof))


@pytest.mark.parametrize("sent, expected", [(7, 6), (6, 7), (2, 7), (7, 2)])
def test_a_message_of_another_arm_is_rejected_with_its_reason(sent, expected):
    """A state or command with another joint count is wrong_dof, its detail naming both counts."""
    for data, kind in ((encode_state(_arm_state(sent)), "state"), (encode_command(_arm_command(sent)), "command")):
        got = decode(data, kind, dof=expected)
        assert got.message is None and got.reason is Reject.WRONG_DOF
        assert f"has {sent} joints" in got.detail and f"arm has {expected}" in got.detail


def test_dq_of_another_length_than_q_is_wrong_dof():
    """q of the arm's joint count but dq of another is rejected too."""
    assert decode(_mutated(dq=_f8([0.0] * 6)), "state").reason is Reject.WRONG_DOF


def test_decode_refuses_an_impossible_dof():
    """A dof outside 1..MAX_JOINTS is the caller's error (ValueError), not a rejected message."""
    for dof in (0, 9, 7.0, True):
        with pytest.raises(ValueError, match="dof"):
            decode(encode_state(a_state()), "state", dof=dof)
