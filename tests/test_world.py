"""The world model (shared.world): scene files and every validation error, the robot's world and its time, live
add/move/remove over real sockets (the goal endpoint in-process, and a real robot and solver as processes), the
solver receiving the world (Planner.set_world), and the obstacles in the MuJoCo plant (mocap bodies that follow
p + v t, counted arm-obstacle contacts)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import mujoco
import numpy as np
import pytest
import zmq

from shared.config import load_config
from shared.errors import ConfigError
from shared.goal_protocol import GoalReject, decode_reply, encode_request, parse_request
from shared.goals import Goal, GoalSchedule
from shared.arms.fr3 import READY_Q
from shared.world import (BOX, CAPSULE, COL_ID, COL_POS, COL_QUAT, COL_SIZE, COL_VEL, KINDS, MAX_POSITION_M, ROW,
                          SPHERE, W_MAX, Obstacle, World, WorldArrays, WorldReject, check_rows, load_scene, obstacle)
from tests.conftest import PLAIN, free_tcp_port

ROOT = Path(__file__).resolve().parents[1]


def random_obstacle(rng, oid: int, kind: str | None = None) -> Obstacle:
    """A valid obstacle of a random kind (or ``kind``), pose, size and velocity."""
    kind = kind or KINDS[int(rng.integers(0, 3))]
    q = rng.normal(size=4)
    fields = {"id": oid, "kind": kind, "position": rng.uniform(-1.0, 1.0, 3).tolist(),
              "quaternion": (q / np.linalg.norm(q)).tolist(), "velocity": rng.uniform(-0.5, 0.5, 3).tolist()}
    if kind == "box":
        fields["half_extents"] = rng.uniform(0.01, 0.5, 3).tolist()
    else:
        fields["radius"] = float(rng.uniform(0.01, 0.3))
        if kind == "capsule":
            fields["half_length"] = float(rng.uniform(0.01, 0.3))
    return obstacle(fields)


def random_world(rng, n: int) -> World:
    """A world of ``n`` random obstacles (distinct random ids), advanced to a random time."""
    ids = rng.choice(2**31 - 1, size=n, replace=False)
    world = World([random_obstacle(rng, int(i)) for i in ids])
    world.advance(float(rng.uniform(0.0, 1.0)))
    return world


def snapshot(world: World) -> tuple:
    return world.rows.copy(), world.count, world.rev, world.stopped_at_bound


# -- scene files ----------------------------------------------------------------------------------------------------

SCENE = """
[[obstacle]]
id = 1
kind = "sphere"
position = [0.5, 0.0, 0.3]
radius = 0.05

[[obstacle]]
id = 2
kind = "box"
position = [0.4, 0.3, 0.2]
quaternion = [0.0, 0.0, 0.0, 2.0005e-0]
half_extents = [0.1, 0.05, 0.2]

[[obstacle]]
id = 3
kind = "capsule"
position = [0.5, -0.3, 0.4]
radius = 0.04
half_length = 0.1
velocity = [0.0, 0.05, 0.0]
"""


def test_scene_file_loads_every_kind(tmp_path):
    """A scene with a sphere, a box and a capsule loads with its defaults (identity, at rest) and sizes padded."""
    path = tmp_path / "scene.toml"
    path.write_text(SCENE.replace("2.0005e-0", "1.0005"))
    obs = load_scene(path)
    assert [o.id for o in obs] == [1, 2, 3] and [o.kind for o in obs] == [SPHERE, BOX, CAPSULE]
    assert obs[0].quaternion == (1.0, 0.0, 0.0, 0.0) and obs[0].velocity == (0.0, 0.0, 0.0)
    assert obs[0].size == (0.05, 0.0, 0.0) and obs[1].size == (0.1, 0.05, 0.2) and obs[2].size == (0.04, 0.1, 0.0)
    assert obs[1].quaternion == (0.0, 0.0, 0.0, 1.0)  # within 1e-3 of unit: normalised
    assert obs[2].velocity == (0.0, 0.05, 0.0)
    assert obs[2].as_dict() == {"id": 3, "kind": "capsule", "position": [0.5, -0.3, 0.4],
                                "quaternion": [1.0, 0.0, 0.0, 0.0], "radius": 0.04, "half_length": 0.1,
                                "velocity": [0.0, 0.05, 0.0]}
    assert obstacle(obs[2].as_dict()) == obs[2]  # a reply's form is a request's form


SPHERE_TABLE = '[[obstacle]]\nid = 1\nkind = "sphere"\nposition = [0.5, 0.0, 0.3]\nradius = 0.05\n'


@pytest.mark.parametrize("text, field, valid", [
    (SPHERE_TABLE.replace("0.5, 0.0", "nan, 0.0"), "obstacle[0].position", "finite"),
    (SPHERE_TABLE.replace("0.5, 0.0", "inf, 0.0"), "obstacle[0].position", "finite"),
    (SPHERE_TABLE.replace("[0.5, 0.0, 0.3]", "[0.5, 0.0]"), "obstacle[0].position", "3 numbers"),
    (SPHERE_TABLE.replace("0.5, 0.0, 0.3", '0.5, "a", 0.3'), "obstacle[0].position", "numbers"),
    (SPHERE_TABLE.replace("0.5, 0.0, 0.3", "6.0, 0.0, 0.3"), "obstacle[0].position", "within +-5.0 m"),
    (SPHERE_TABLE.replace("0.05", "2.5"), "obstacle[0].radius", "at most 2.0 m"),
    (SPHERE_TABLE.replace("0.05", "0.0"), "obstacle[0].radius", "> 0"),
    (SPHERE_TABLE.replace("0.05", "-0.1"), "obstacle[0].radius", "> 0"),
    (SPHERE_TABLE.replace("0.05", "nan"), "obstacle[0].radius", "finite"),
    (SPHERE_TABLE.replace('"sphere"', '"cone"'), "obstacle[0].kind", "one of ('sphere', 'box', 'capsule')"),
    (SPHERE_TABLE.replace("id = 1\n", ""), "obstacle[0].id", "required"),
    (SPHERE_TABLE.replace("id = 1", "id = -1"), "obstacle[0].id", "an integer in [0, 2147483647]"),
    (SPHERE_TABLE.replace("id = 1", 'id = "a"'), "obstacle[0].id", "an integer"),
    (SPHERE_TABLE.replace("radius = 0.05\n", ""), "obstacle[0].radius", "required for a sphere"),
    (SPHERE_TABLE + "half_extents = [0.1, 0.1, 0.1]\n", "obstacle[0].half_extents", "['radius']"),
    (SPHERE_TABLE + "colour = 3\n", "obstacle[0].colour", "one of the obstacle fields"),
    (SPHERE_TABLE + "quaternion = [0.0, 2.0, 0.0, 0.0]\n", "obstacle[0].quaternion", "unit quaternion"),
    (SPHERE_TABLE + "velocity = [3.0, 0.0, 0.0]\n", "obstacle[0].velocity", "at most 2.0 m/s"),
    (SPHERE_TABLE + SPHERE_TABLE, "obstacle[1].id", "not used by another"),
    (SPHERE_TABLE * (W_MAX + 1), "obstacle", "at most 64 obstacles"),
    ("goal = 1\n" + SPHERE_TABLE, "goal", "only [[obstacle]] tables"),
    ("obstacle = 3\n", "obstacle", "array of tables"),
    ("[[obstacle]\n", "--scene", "valid TOML"),
])
def test_every_bad_scene_is_refused_naming_the_field(tmp_path, text, field, valid):
    """Each bad scene entry fails with a ConfigError naming the field and saying what is valid."""
    path = tmp_path / "scene.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scene(path)
    assert info.value.field == field and valid in info.value.valid, str(info.value)


def test_the_documented_scene_example_loads(tmp_path):
    """The scene file shown in docs/world.md ("In short") is a valid scene."""
    text = (ROOT / "docs" / "world.md").read_text()
    block = text[text.index("## In short: a scene file"):]
    block = block[block.index("```toml") + len("```toml"):]
    path = tmp_path / "scene.toml"
    path.write_text(block[:block.index("```")])
    obs = load_scene(path)
    assert [(o.id, o.kind_name) for o in obs] == [(1, "sphere"), (2, "capsule")]


def test_robot_scene_setting_is_a_path():
    """robot.scene takes a path string ("" = none); anything else is refused naming the field."""
    assert load_config(overrides=['robot.scene="a.toml"']).robot.scene == "a.toml"
    with pytest.raises(ConfigError) as info:
        load_config(overrides=["robot.scene=3"])
    assert info.value.field == "robot.scene"


def test_a_missing_scene_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="--scene"):
        load_scene(tmp_path / "absent.toml")


def test_robot_refuses_a_bad_scene_before_anything_moves(tmp_path):
    """simppi-robot --scene with a bad entry exits 2 with one line naming the field; no solver is ever needed."""
    path = tmp_path / "scene.toml"
    path.write_text(SPHERE_TABLE.replace("0.05", "2.5"))
    proc = subprocess.run([sys.executable, "-m", "robot_side.cli", "--scene", str(path), "--duration", "0.1",
                           "--endpoint", "tcp://127.0.0.1:9"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "obstacle[0].radius" in proc.stderr and "at most 2.0 m" in proc.stderr


# -- the robot's world ------------------------------------------------------------------------------------------------


def test_world_follows_p_plus_v_t_and_moves_from_now_on(rng):
    """Positions are p_ref + v (t - t_ref) at every advance; a move restarts the motion from its own time."""
    world = random_world(rng, 5)
    p0 = world.rows[:5, COL_POS].copy() - world.rows[:5, COL_VEL] * world.t_s
    for t in rng.uniform(0.0, 2.0, 20):
        world.advance(float(t))
        np.testing.assert_allclose(world.rows[:5, COL_POS], p0 + world.rows[:5, COL_VEL] * t, rtol=0, atol=1e-14)
    oid, rev = world.ids()[2], world.rev
    at_3 = p0[2] + world.rows[2, COL_VEL] * 3.0
    world.move(oid, 3.0, velocity=[0.1, 0.0, 0.0])  # position unset: where its motion had taken it at t = 3
    world.advance(4.0)
    np.testing.assert_allclose(world.rows[2, COL_POS], at_3 + [0.1, 0.0, 0.0], rtol=0, atol=1e-14)
    assert world.rev == rev + 1 and world.obstacle_at(2).velocity == (0.1, 0.0, 0.0)


def test_a_move_keeps_the_motion_until_its_time():
    """Move without a position: the obstacle continues from where its motion had taken it at the move's time."""
    world = World([obstacle({"id": 4, "kind": "sphere", "position": [0.0, 0.0, 0.0], "radius": 0.1,
                             "velocity": [1.0, 0.0, 0.0]})])
    world.move(4, 0.5, velocity=[0.0, 1.0, 0.0])
    world.advance(1.5)
    np.testing.assert_allclose(world.rows[0, COL_POS], [0.5, 1.0, 0.0], atol=1e-15)
    world.move(4, 2.0, position=[0.1, 0.2, 0.3], quaternion=[0.0, 1.0, 0.0, 0.0])
    world.advance(2.0)
    np.testing.assert_allclose(world.rows[0, COL_POS], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(world.rows[0, COL_QUAT], [0.0, 1.0, 0.0, 0.0])


def test_an_obstacle_stops_at_the_bound_and_is_counted():
    """Motion never carries an obstacle past +-5 m: it stops on the bound (velocity 0), counted, a new revision."""
    world = World([obstacle({"id": 1, "kind": "sphere", "position": [4.9, 0.0, 0.0], "radius": 0.1,
                             "velocity": [1.0, 0.5, 0.0]})])
    rev = world.rev
    world.advance(0.5)
    assert world.rows[0, COL_POS][0] == MAX_POSITION_M and world.rows[0, COL_POS][1] == 0.25
    assert np.all(world.rows[0, COL_VEL] == 0) and world.stopped_at_bound == 1 and world.rev == rev + 1
    world.advance(10.0)
    assert world.rows[0, COL_POS][0] == MAX_POSITION_M and world.stopped_at_bound == 1
    assert check_rows(world.wire_rows()) is None  # what is sent always passes the solver's checks


def test_remove_keeps_the_order_and_clear_empties():
    world = World([obstacle({"id": i, "kind": "sphere", "position": [0.1 * i, 0, 0], "radius": 0.1})
                   for i in range(5)])
    world.remove(2)
    assert world.ids() == [0, 1, 3, 4] and world.count == 4 and np.all(world.rows[4:] == 0)
    np.testing.assert_allclose(world.rows[:4, COL_POS][:, 0], [0.0, 0.1, 0.3, 0.4])
    world.clear()
    assert world.count == 0 and np.all(world.rows == 0)


@pytest.mark.parametrize("change, reason", [
    (lambda w: w.add(obstacle({"id": 1, "kind": "sphere", "position": [0, 0, 0], "radius": 0.1}), 0.0),
     "duplicate_id"),
    (lambda w: w.move(99, 0.0, position=[0, 0, 0]), "unknown_id"),
    (lambda w: w.remove(99), "unknown_id"),
    (lambda w: w.move(1, 0.0), "missing_field"),
    (lambda w: w.move(1, 0.0, position=[0, math.nan, 0]), "non_finite"),
    (lambda w: w.move(1, 0.0, position=[9, 0, 0]), "out_of_bounds"),
    (lambda w: w.move(1, 0.0, position=[0, 0, 0], velocity=[5, 0, 0]), "too_fast"),
    (lambda w: w.move(1, 0.0, quaternion=[1, 1, 0, 0]), "not_unit"),
])
def test_a_refused_change_changes_nothing(change, reason):
    """Every refused change raises its reason and leaves the world exactly as it was."""
    world = World([obstacle({"id": 1, "kind": "box", "position": [0.3, 0, 0.2], "half_extents": [0.1, 0.1, 0.1],
                             "velocity": [0.1, 0, 0]})])
    world.advance(0.2)
    before = snapshot(world)
    with pytest.raises(WorldReject) as info:
        change(world)
    assert info.value.reason == reason and info.value.field
    after = snapshot(world)
    assert all(np.array_equal(a, b) for a, b in zip(before, after, strict=True))


def test_too_many_obstacles_are_refused(rng):
    """W_MAX obstacles fit; the next is refused (too_many) and nothing changes."""
    world = random_world(rng, W_MAX)
    before = snapshot(world)
    with pytest.raises(WorldReject) as info:
        world.add(obstacle({"id": 2**31 - 1, "kind": "sphere", "position": [0, 0, 0], "radius": 0.1}), 0.0)
    assert info.value.reason == "too_many" and "64" in info.value.detail
    assert all(np.array_equal(a, b) for a, b in zip(before, snapshot(world), strict=True))


def test_fixed_arrays_hold_the_rows_and_zeros_beyond(rng):
    """WorldArrays: W_MAX rows each, the rows' values in their columns, zero past count, filled in place."""
    arrays = WorldArrays.empty()
    ids = [id(a) for a in arrays[2:]]
    for n in (7, 3, 0):
        rows = random_world(rng, n).wire_rows()
        arrays = arrays.filled(rows, rev=11)
        assert arrays.count == n and arrays.rev == 11 and [id(a) for a in arrays[2:]] == ids
        assert all(len(a) == W_MAX for a in arrays[2:])
        np.testing.assert_array_equal(arrays.id[:n], rows[:, COL_ID])
        np.testing.assert_array_equal(arrays.position[:n], rows[:, COL_POS])
        np.testing.assert_array_equal(arrays.quaternion[:n], rows[:, COL_QUAT])
        np.testing.assert_array_equal(arrays.size[:n], rows[:, COL_SIZE])
        np.testing.assert_array_equal(arrays.velocity[:n], rows[:, COL_VEL])
        for a in arrays[2:]:
            assert not np.any(a[n:])


def _reference_ok(rows: np.ndarray) -> bool:
    """check_rows' rules written out per value in plain Python (the independent twin)."""
    if len(rows) > W_MAX:
        return False
    used = {0: 1, 1: 3, 2: 2}
    seen = set()
    for r in rows.tolist():
        if not all(math.isfinite(x) for x in r):
            return False
        oid, kind = r[0], r[1]
        if oid != int(oid) or not 0 <= oid <= 2**31 - 1 or oid in seen or kind not in (0.0, 1.0, 2.0):
            return False
        seen.add(oid)
        if any(abs(x) > MAX_POSITION_M for x in r[2:5]):
            return False
        if abs(math.sqrt(sum(x * x for x in r[5:9])) - 1.0) > 1e-3:
            return False
        for j, x in enumerate(r[9:12]):
            if (j < used[int(kind)] and not 0.0 < x <= 2.0) or (j >= used[int(kind)] and x != 0.0):
                return False
        if math.sqrt(sum(x * x for x in r[12:15])) > 2.0:
            return False
    return True


def test_check_rows_agrees_with_a_plain_python_twin(rng):
    """On 3000 random worlds, each with one value perturbed (near each bound, NaN, inf, anything), the vectorised
    check accepts exactly the worlds the per-value twin accepts, and gives every refusal a reason and a row."""
    specials = [0.0, -0.0, 1e-300, 2.0, 2.0 + 1e-12, 5.0, 5.0 + 1e-9, -5.0, 1.0, 1.001, 0.999, 3.0, 0.5, -1.0,
                2.0**31 - 1, 2.0**31, math.nan, math.inf, -math.inf]
    accepted = refused = 0
    for _ in range(3000):
        rows = random_world(rng, int(rng.integers(1, 9))).wire_rows().copy()
        i, j = int(rng.integers(len(rows))), int(rng.integers(ROW))
        rows[i, j] = specials[int(rng.integers(len(specials)))] if rng.random() < 0.7 else rng.normal() * 3
        if rng.random() < 0.1:
            rows[(i + 1) % len(rows), 0] = rows[i, 0]
        got = check_rows(rows)
        assert (got is None) == _reference_ok(rows), (rows[i], j, got)
        if got is None:
            accepted += 1
        else:
            refused += 1
            assert got[0] in ("non_finite", "bad_quaternion", "bad_obstacle") and "world" in got[1]
    assert accepted > 300 and refused > 300


# -- the live endpoint's world requests -------------------------------------------------------------------------------

ADD = {"v": 1, "type": "obstacle_add",
       "obstacle": {"id": 5, "kind": "sphere", "position": [0.5, 0.0, 0.3], "radius": 0.05}}


@pytest.mark.parametrize("request_map, reason", [
    ({**ADD, "obstacle": {**ADD["obstacle"], "radius": 3.0}}, "too_large"),
    ({**ADD, "obstacle": {**ADD["obstacle"], "radius": 0.0}}, "bad_size"),
    ({**ADD, "obstacle": {**ADD["obstacle"], "position": [0.5, float("nan"), 0.3]}}, "non_finite"),
    ({**ADD, "obstacle": {**ADD["obstacle"], "position": [0.5, 0.3]}}, "bad_shape"),
    ({**ADD, "obstacle": {**ADD["obstacle"], "kind": "torus"}}, "bad_kind"),
    ({**ADD, "obstacle": {**ADD["obstacle"], "id": -4}}, "bad_id"),
    ({**ADD, "obstacle": {**ADD["obstacle"], "velocity": [9.0, 0.0, 0.0]}}, "too_fast"),
    ({**ADD, "obstacle": {k: v for k, v in ADD["obstacle"].items() if k != "radius"}}, "missing_field"),
    ({**ADD, "obstacle": 3}, "bad_type"),
    ({"v": 1, "type": "obstacle_add"}, "missing_field"),
    ({**ADD, "extra": 1}, "unknown_field"),
    ({"v": 1, "type": "obstacle_move", "id": 5}, "missing_field"),
    ({"v": 1, "type": "obstacle_move", "id": "5", "position": [0, 0, 0]}, "bad_id"),
    ({"v": 1, "type": "obstacle_move", "id": 5, "quaternion": [0, 0, 0, 0]}, "not_unit"),
    ({"v": 1, "type": "obstacle_remove"}, "missing_field"),
])
def test_bad_world_requests_are_refused_with_their_reason(request_map, reason):
    with pytest.raises(GoalReject) as info:
        parse_request(msgpack.packb(request_map))
    assert info.value.reason == reason and info.value.detail


def test_good_world_requests_decode():
    r = parse_request(msgpack.packb(ADD))
    assert r.kind == "obstacle_add" and r.obstacle.id == 5 and r.obstacle.size == (0.05, 0.0, 0.0)
    r = parse_request(encode_request("obstacle_move", id=5, velocity=[0.0, 0.1, 0.0]))
    assert (r.obstacle_id, r.position, r.velocity) == (5, None, (0.0, 0.1, 0.0))
    assert parse_request(encode_request("obstacle_remove", id=5)).obstacle_id == 5
    assert parse_request(encode_request("world_query")).kind == "world_query"


class _Endpoint:
    """The goal endpoint in this process with a DEALER client, polled by hand as the loop polls it each tick."""

    def __init__(self, world: World) -> None:
        from robot_side.goal_server import GoalServer

        self.ctx = zmq.Context()
        self.schedule = GoalSchedule([Goal(0.0, (0.5, 0.0, 0.5), (0.0, 1.0, 0.0, 0.0))])
        self.server = GoalServer(f"tcp://127.0.0.1:{free_tcp_port()}", self.schedule, context=self.ctx, world=world)
        self.client = self.ctx.socket(zmq.DEALER)
        self.client.setsockopt(zmq.LINGER, 0)
        self.client.connect(self.server.endpoint)
        self.tick = 0

    def ask(self, kind: str, **fields) -> dict:
        self.client.send_multipart([b"", encode_request(kind, **fields)])
        end = time.monotonic() + 10.0
        while not self.client.poll(0):
            assert time.monotonic() < end, "no reply"
            self.tick += 1
            self.server.poll(self.tick, self.tick * 1e-3, 0, lambda: (np.eye(3), np.zeros(3)))
            time.sleep(0.001)
        return decode_reply(self.client.recv_multipart()[-1])

    def close(self) -> None:
        self.client.close(0)
        self.server.close()
        self.ctx.destroy(linger=0)


def test_live_add_move_remove_over_the_goal_endpoint():
    """Over real sockets: add, move, remove and query change the world at the tick that read them; every bad
    request is answered with its reason and a detail, counted, and changes nothing."""
    world = World()
    ep = _Endpoint(world)
    try:
        got = ep.ask("obstacle_add", obstacle={"id": 5, "kind": "box", "position": [0.5, 0.0, 0.3],
                                               "half_extents": [0.1, 0.2, 0.05], "velocity": [0.0, 0.1, 0.0]})
        assert got["ok"] and got["world"]["count"] == 1 and got["world"]["obstacle"]["id"] == 5
        t_add = got["t_s"]
        assert world.ids() == [5] and world.rev == 1
        got = ep.ask("world_query")
        assert got["ok"] and len(got["world"]["obstacles"]) == 1
        np.testing.assert_allclose(got["world"]["obstacles"][0]["position"], [0.5, 0.1 * (got["t_s"] - t_add), 0.3],
                                   atol=1e-15)
        got = ep.ask("obstacle_move", id=5, position=[0.4, 0.0, 0.2], velocity=[0.0, 0.0, 0.0])
        assert got["ok"] and got["world"]["obstacle"]["position"] == [0.4, 0.0, 0.2] and world.rev == 2
        before = snapshot(world)
        bad = [ep.ask("obstacle_move", id=6, position=[0.0, 0.0, 0.0]),
               ep.ask("obstacle_add", obstacle={"id": 5, "kind": "sphere", "position": [0, 0, 0], "radius": 0.1}),
               ep.ask("obstacle_add", obstacle={"id": 7, "kind": "sphere", "position": [0, 0, 0], "radius": 5.0}),
               ep.ask("obstacle_add", obstacle={"id": 8, "kind": "sphere", "position": [0, 0, float("inf")],
                                                "radius": 0.1}),
               ep.ask("obstacle_remove", id=77)]
        assert [b["ok"] for b in bad] == [False] * 5
        assert [b["reason"] for b in bad] == ["unknown_id", "duplicate_id", "too_large", "non_finite", "unknown_id"]
        assert all(b["detail"] for b in bad)
        assert "radius" in bad[2]["detail"] and "at most 2.0 m" in bad[2]["detail"]
        assert all(np.array_equal(a, b) for a, b in zip(before, snapshot(world), strict=True))
        for i in range(W_MAX - 1):
            assert ep.ask("obstacle_add", obstacle={"id": 100 + i, "kind": "sphere", "position": [0, 0, -1],
                                                    "radius": 0.01})["ok"]
        full = ep.ask("obstacle_add", obstacle={"id": 999, "kind": "sphere", "position": [0, 0, 0], "radius": 0.1})
        assert not full["ok"] and full["reason"] == "too_many" and world.count == W_MAX
        got = ep.ask("obstacle_remove", id=5)
        assert got["ok"] and world.count == W_MAX - 1 and 5 not in world.ids()
        assert ep.ask("world_clear")["ok"] and world.count == 0
        s = ep.server.summary()
        assert s["accepted"]["obstacle_add"] == W_MAX and s["accepted"]["obstacle_move"] == 1
        assert s["accepted"]["obstacle_remove"] == 1 and s["accepted"]["world_clear"] == 1
        assert s["rejected_by_reason"] == {"unknown_id": 2, "duplicate_id": 1, "too_large": 1, "non_finite": 1,
                                           "too_many": 1}
        assert s["world"]["count"] == 0
    finally:
        ep.close()


# -- the solver receives the world -------------------------------------------------------------------------------------


def test_solver_server_gives_the_planner_the_world_it_received(chain, rng):
    """A real SolverServer on 127.0.0.1: Planner.set_world holds the rows of the state it solved (host and device
    arrays); a state with a malformed world is rejected, counted, and leaves the planner's world as it was."""
    from solver_side.planner import Planner
    from solver_side.server import SolverServer
    from shared.protocol import StateMsg, encode_state

    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    cfg = load_config(overrides=[f'server.endpoint="{endpoint}"', PLAIN, "mppi.samples=16", "mppi.steps=8",
                                 "mppi.coarse_steps=2"])
    ctx = zmq.Context()
    srv = SolverServer(cfg, Planner(cfg, chain, "cpu"), context=ctx)
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    try:
        for seq, n in enumerate((W_MAX, 16, 0)):
            world = random_world(rng, n)
            sent = world.wire_rows().copy()
            sock.send(encode_state(StateMsg(seq=seq, t_send_ns=0, q=READY_Q, dq=np.zeros(7),
                                            goal_pos=[0.5, 0.0, 0.5], goal_quat=[0.0, 1.0, 0.0, 0.0], goal_id=0,
                                            run=1, world=sent, world_rev=world.rev)))
            end = time.monotonic() + 60
            while srv.solves <= seq:
                assert time.monotonic() < end
                srv.serve_once(50)
            assert sock.poll(5000)
            sock.recv()
            w, d = srv.planner.world, srv.planner.world_device
            assert w.count == n and w.rev == world.rev
            np.testing.assert_allclose(w.position[:n], sent[:, COL_POS], rtol=0, atol=1e-15)
            np.testing.assert_allclose(w.quaternion[:n], sent[:, COL_QUAT], rtol=0, atol=1e-15)
            np.testing.assert_array_equal(w.size[:n], sent[:, COL_SIZE])
            np.testing.assert_array_equal(w.velocity[:n], sent[:, COL_VEL])
            np.testing.assert_array_equal(w.id[:n], sent[:, COL_ID])
            assert d.count.numpy()[0] == n and d.kind.shape == (W_MAX,)
            np.testing.assert_array_equal(d.kind.numpy(), w.kind)
            np.testing.assert_allclose(d.position.numpy(), w.position, atol=1e-15)
            np.testing.assert_allclose(d.quaternion.numpy(), w.quaternion, atol=1e-15)
            np.testing.assert_allclose(d.size.numpy(), w.size, atol=0)
            np.testing.assert_allclose(d.velocity.numpy(), w.velocity, atol=0)
        kept = srv.planner.world
        bad = random_world(rng, 3).wire_rows().copy()
        bad[1, COL_SIZE] = (3.0, 0.0, 0.0) if bad[1, 1] != BOX else (3.0, 0.1, 0.1)
        good = msgpack.unpackb(encode_state(StateMsg(seq=10, t_send_ns=0, q=READY_Q, dq=np.zeros(7),
                                                     goal_pos=[0.5, 0.0, 0.5], goal_quat=[0.0, 1.0, 0.0, 0.0],
                                                     goal_id=0, run=1)))
        sock.send(msgpack.packb({**good, "world": bad.astype("<f8").tobytes()}))
        end = time.monotonic() + 5
        while srv.rejects.total == 0 and time.monotonic() < end:
            srv.serve_once(50)
        assert srv.summary()["rejected_by_reason"] == {"bad_obstacle": 1} and srv.solves == 3
        assert srv.planner.world is kept and srv.summary()["world"]["count"] == 0
    finally:
        sock.close(0)
        srv.close()
        ctx.destroy(linger=0)


# -- MuJoCo: obstacles as mocap bodies ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plant():
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.arms.fr3 import FR3

    return MujocoPlant(FR3(), load_config().plant, 0.001, obstacle_slots=W_MAX)


def _body_pos(plant, name: str) -> np.ndarray:
    return plant.data.xpos[mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, name)].copy()


def test_a_moving_mocap_obstacle_follows_p_plus_v_t(plant, rng):
    """Each tick the obstacle's mocap body, and its geom after the step, are where the world says: p + v t."""
    world = random_world(rng, 3)
    world.clear()
    p0, v = np.array([0.3, -0.6, 0.2]), np.array([0.05, 0.4, -0.1])
    world.add(obstacle({"id": 9, "kind": "capsule", "position": p0.tolist(), "radius": 0.03, "half_length": 0.05,
                        "velocity": v.tolist()}), 0.0)
    plant.reset(np.array(READY_Q))
    geom = plant._slot_geoms[0, CAPSULE]
    for k in range(50):
        t = k * 1e-3
        world.advance(t)
        plant.set_world(world)
        np.testing.assert_allclose(plant.data.mocap_pos[0], p0 + v * t, rtol=0, atol=1e-15)
        plant.apply(np.zeros(7))
        np.testing.assert_allclose(plant.data.geom_xpos[geom], p0 + v * t, rtol=0, atol=1e-12)  # computed in step
    assert plant.model.geom_conaffinity[geom] == 1 and plant.model.geom_size[geom][:2].tolist() == [0.03, 0.05]
    assert plant.model.geom_conaffinity[plant._slot_geoms[0, SPHERE]] == 0  # the slot's other kinds are off
    assert np.all(plant.data.mocap_pos[1:, 2] <= -99.0)  # unused slots parked


def test_obstacle_on_the_arm_gives_contacts_and_one_away_none(plant):
    """A box whose far end overlaps link 4 (beyond the geom's compiled 1 cm bounds) touches the arm: arm-obstacle
    contacts counted apart from self-contacts; moved away, none. Without mj_setConst the grown box is missed."""
    plant.reset(np.array(READY_Q))
    link4 = _body_pos(plant, "panda_link4")
    world = World([obstacle({"id": 1, "kind": "box", "position": (link4 + [0.25, 0.0, 0.0]).tolist(),
                             "half_extents": [0.3, 0.05, 0.05]})])
    plant.set_world(world)
    mujoco.mj_forward(plant.model, plant.data)
    on_arm = plant.contact_counts()
    assert on_arm[0] == 0 and on_arm[1] > 0
    world.move(1, 0.0, position=[0.0, 0.8, 0.3])
    plant.set_world(world)
    mujoco.mj_forward(plant.model, plant.data)
    assert plant.contact_counts() == (0, 0)


def test_without_mj_setconst_a_grown_obstacle_is_missed(monkeypatch):
    """The check above fails with the plant's mj_setConst switched off: MuJoCo culls the grown geom."""
    from robot_side.plants import mujoco_plant
    from shared.arms.fr3 import FR3

    p = mujoco_plant.MujocoPlant(FR3(), load_config().plant, 0.001, obstacle_slots=4)
    p.reset(np.array(READY_Q))
    link4 = _body_pos(p, "panda_link4")
    world = World([obstacle({"id": 1, "kind": "box", "position": (link4 + [0.25, 0.0, 0.0]).tolist(),
                             "half_extents": [0.3, 0.05, 0.05]})])
    monkeypatch.setattr(mujoco_plant.mujoco, "mj_setConst", lambda m, d: None)
    p.set_world(world)
    mujoco.mj_forward(p.model, p.data)
    assert p.contact_counts() == (0, 0)


def test_mj_setconst_leaves_the_arm_as_compiled(plant):
    """Reconfiguring obstacle slots changes no model field of the arm (masses, inertias, joints, its geoms)."""
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.arms.fr3 import FR3

    fresh = MujocoPlant(FR3(), load_config().plant, 0.001, obstacle_slots=W_MAX).model
    g0 = plant.first_obstacle_geom
    world = World([obstacle({"id": i, "kind": KINDS[i % 3], "position": [0.1 * i, 0.5, 0.5],
                             **({"half_extents": [0.2, 0.1, 0.1]} if i % 3 == 1 else {"radius": 0.2}),
                             **({"half_length": 0.3} if i % 3 == 2 else {})}) for i in range(6)])
    plant.set_world(world)
    arm_bodies = plant.model.nbody - plant.obstacle_slots
    for name in ("body_mass", "body_inertia", "body_ipos", "body_subtreemass"):
        np.testing.assert_array_equal(getattr(plant.model, name)[:arm_bodies], getattr(fresh, name)[:arm_bodies],
                                      name)
    for name in ("dof_armature", "dof_damping", "dof_invweight0", "jnt_range", "actuator_ctrlrange", "qpos0"):
        np.testing.assert_array_equal(getattr(plant.model, name), getattr(fresh, name), name)
    for name in ("geom_size", "geom_rbound", "geom_aabb", "geom_conaffinity", "geom_contype"):
        np.testing.assert_array_equal(getattr(plant.model, name)[:g0], getattr(fresh, name)[:g0], name)


def test_obstacle_slots_leave_the_arms_motion_bit_identical(rng):
    """With 64 slots and an obstacle away from the arm, 500 steps under random torques give exactly the arm motion of
    the plant without slots."""
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.arms.fr3 import FR3

    model, cfg = FR3(), load_config()
    bare, slotted = MujocoPlant(model, cfg.plant), MujocoPlant(model, cfg.plant, obstacle_slots=W_MAX)
    bare.reset(np.array(READY_Q))
    slotted.reset(np.array(READY_Q))
    world = World([obstacle({"id": 1, "kind": "sphere", "position": [0.0, 0.9, 0.3], "radius": 0.05,
                             "velocity": [0.0, 0.1, 0.0]})])
    for k in range(500):
        tau = rng.normal(size=7) * 3.0
        world.advance(k * 1e-3)
        slotted.set_world(world)
        bare.apply(tau)
        slotted.apply(tau)
    np.testing.assert_array_equal(bare.data.qpos, slotted.data.qpos)
    np.testing.assert_array_equal(bare.data.qvel, slotted.data.qvel)


def _loop_run(world: World | None, ticks: int, slots: int = W_MAX, overrides: tuple[str, ...] = ()):
    """RobotLoop in lockstep over the in-process planner link (harness), MuJoCo plant with ``slots`` obstacle
    slots, holding the ready pose's goal: (loop, summary, planner)."""
    from harness.inprocess_link import InProcessLink
    from robot_side.loop import RobotLoop
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.arms.fr3 import FR3
    from solver_side.planner import Planner

    cfg = load_config(overrides=["robot.mode=\"lockstep\"", "mppi.samples=16", "mppi.steps=8", "mppi.coarse_steps=2",
                                 *overrides])
    model = FR3()
    plant = MujocoPlant(model, cfg.plant, cfg.robot.period_s, obstacle_slots=slots)
    planner = Planner(cfg, model.kinematic_chain(), "cpu")
    link = InProcessLink(cfg, planner)
    rot, pos = __import__("robot_side.tracking", fromlist=["FrameKinematics"]).FrameKinematics(model).pose(
        np.array(READY_Q))
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(9))
    loop = RobotLoop(cfg, model, plant, link, GoalSchedule([Goal(0.0, tuple(pos), tuple(quat))]), trace=True,
                     world=world)
    summary = loop.run(ticks * cfg.robot.period_s)
    link.close()
    return loop, summary, planner, plant


def test_the_loop_counts_arm_obstacle_contact_ticks_and_the_solver_sees_the_world():
    """A RobotLoop run with a sphere on link 4: every tick counts an arm-obstacle contact (none a self-contact);
    the planner's world is the robot's at the last state; the mocap body is at p + v t (the obstacle keeps its
    motion: plant.stop_obstacles_on_contact off, tests/test_obstacle_honesty.py has it on). Away: no contact tick.
    Without obstacle slots in the plant (the feature off) the same run counts none."""
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.arms.fr3 import FR3

    probe = MujocoPlant(FR3(), load_config().plant)
    probe.reset(np.array(READY_Q))
    link4 = _body_pos(probe, "panda_link4")
    near = obstacle({"id": 3, "kind": "sphere", "position": link4.tolist(), "radius": 0.08,
                     "velocity": [0.0, 0.0, 0.001]})
    loop, summary, planner, plant = _loop_run(World([near]), 40, overrides=("plant.stop_obstacles_on_contact=false",))
    assert summary["obstacle_contact_ticks"] == 40 and summary["max_obstacle_contacts"] > 0
    assert summary["contact_ticks"] == 0 and summary["world"] == {"count": 1, "rev": 1, "ids": [3],
                                                                  "stopped_at_bound": 0, "stopped_at_contact": 0}
    assert np.all(loop.trace["obstacle_contacts"] > 0) and np.all(loop.trace["world_rev"] == 1)
    t_last = 39e-3
    np.testing.assert_allclose(plant.data.mocap_pos[0], link4 + [0.0, 0.0, 0.001 * t_last], atol=1e-15)
    np.testing.assert_allclose(planner.world.position[0], link4 + [0.0, 0.0, 0.001 * t_last], atol=1e-15)
    assert planner.world.count == 1 and planner.world.kind[0] == SPHERE and planner.world.size[0][0] == 0.08

    far = obstacle({"id": 4, "kind": "sphere", "position": [0.0, 0.9, 0.3], "radius": 0.08})
    _, summary, planner, _ = _loop_run(World([far]), 40)
    assert summary["obstacle_contact_ticks"] == 0 and planner.world.count == 1

    _, summary, _, _ = _loop_run(World([near]), 40, slots=0)  # no mocap bodies: the obstacle is not simulated
    assert summary["obstacle_contact_ticks"] == 0 and summary["plant"]["world_overflow"] >= 1


# -- a real robot and solver, and simppi-world -------------------------------------------------------------------------


def test_live_world_over_a_real_robot_and_solver(tmp_path):
    """simppi-robot --scene with a live endpoint and a solver process: simppi-world adds, moves and removes
    obstacles while the arm runs; each is in the state of the tick its reply names; a bad one is refused (exit 1)
    and counted; the summary, the trace, the solver's summary and the recording (SceneUpdate) carry the world."""
    from tests.test_e2e import env

    scene = tmp_path / "scene.toml"
    scene.write_text('[[obstacle]]\nid = 1\nkind = "sphere"\nposition = [0.0, 0.8, 0.3]\nradius = 0.05\n')
    port, live = free_tcp_port(), free_tcp_port()
    solver = subprocess.Popen([sys.executable, "-m", "solver_side.cli", "--device", "cpu", "--endpoint",
                               f"tcp://127.0.0.1:{port}", "--json", str(tmp_path / "solver.json"),
                               "--set", "mppi.samples=32"],
                              env=env(), cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert "ready on" in solver.stdout.readline()
        robot = subprocess.Popen([sys.executable, "-m", "robot_side.cli", "--endpoint", f"tcp://127.0.0.1:{port}",
                                  "--mode", "lockstep", "--duration", "1.5", "--goal-endpoint",
                                  f"tcp://127.0.0.1:{live}", "--scene", str(scene), "--set", "mppi.samples=32",
                                  "--trace", str(tmp_path / "trace.npz"), "--json", str(tmp_path / "robot.json"),
                                  "--record", str(tmp_path / "run.mcap"), "--verbose"],
                                 env=env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

        def world_cli(*args) -> tuple[int, list[dict]]:
            p = subprocess.run([sys.executable, "-m", "robot_side.world_client", "--endpoint",
                                f"tcp://127.0.0.1:{live}", "--timeout", "60", *args], env=env(), cwd=ROOT,
                               capture_output=True, text=True, timeout=300)
            return p.returncode, [json.loads(line) for line in p.stdout.splitlines()]

        code, replies = world_cli("list")
        while code == 0 and replies[0]["tick"] < 20:
            code, replies = world_cli("list")
        assert code == 0 and [o["id"] for o in replies[0]["world"]["obstacles"]] == [1]
        code, (added,) = world_cli("add", "box", "2", "--position", "0.4", "0.5", "0.2", "--half-extents", "0.05",
                                   "0.05", "0.05", "--velocity", "0", "0.1", "0")
        assert code == 0 and added["ok"] and added["world"]["rev"] == 2
        code, (moved,) = world_cli("move", "1", "--position", "0.0", "0.7", "0.3")
        assert code == 0 and moved["ok"] and moved["world"]["rev"] == 3
        code, (bad,) = world_cli("add", "sphere", "3", "--position", "0", "0", "0", "--radius", "9")
        assert code == 1 and not bad["ok"] and bad["reason"] == "too_large" and "radius" in bad["detail"]
        code, (removed,) = world_cli("remove", "2")
        assert code == 0 and removed["ok"] and removed["world"]["count"] == 1
        out, _ = robot.communicate(timeout=600)
        assert robot.returncode == 0, out
        assert "arm-obstacle contact ticks 0" in out
    finally:
        solver.terminate()
        solver.communicate(timeout=60)
    trace = np.load(tmp_path / "trace.npz")
    rev = trace["world_rev"]
    for reply, r in ((added, 2), (moved, 3), (removed, 4)):
        assert rev[reply["tick"]] == r and rev[reply["tick"] - 1] == r - 1  # in the state of the reply's tick
    summary = json.loads((tmp_path / "robot.json").read_text())
    assert summary["world"] == {"count": 1, "rev": 4, "ids": [1], "stopped_at_bound": 0, "stopped_at_contact": 0}
    live_s = summary["live_goals"]
    assert live_s["accepted"]["obstacle_add"] == 1 and live_s["rejected_by_reason"] == {"too_large": 1}
    assert summary["obstacle_contact_ticks"] == 0 and summary["plant"]["obstacle_slots"] == W_MAX
    solver_s = json.loads((tmp_path / "solver.json").read_text())["solver"]
    assert solver_s["world"] == {"updates": solver_s["world"]["updates"], "count": 1, "rev": 4}
    assert solver_s["world"]["updates"] >= 4 and solver_s["rejected"] == 0
    from robot_side.recording import read_recording

    scenes = read_recording(tmp_path / "run.mcap")["world"]
    seen = [sorted(e["id"] for e in scene["entities"]) for _, scene in scenes]
    assert seen[0] == ["obstacle/1"] and ["obstacle/1", "obstacle/2"] in seen and seen[-1] == ["obstacle/1"]
    assert [d["id"] for _, scene in scenes for d in scene["deletions"]] == ["obstacle/2"]
