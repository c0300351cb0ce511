"""Live goals (robot.goal_endpoint, simppi-goal): validated requests, the schedule's live goals, and over real
sockets with both sides as subprocesses: a new goal is in effect within 2 ticks, a bad one changes nothing."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest

from robot_side.goal_client import GoalClient, spline_points
from shared.errors import SimppiError
from shared.goal_protocol import GoalReject, encode_request, parse_request
from shared.goals import Goal, GoalSchedule
from tests.conftest import free_tcp_port
from tests.test_e2e import ROOT, env

GOOD = {"v": 1, "type": "goal", "position": [0.5, 0.1, 0.4], "quaternion": [0.0, 1.0, 0.0, 0.0]}


@pytest.mark.parametrize("change, reason", [
    ({"position": [0.5, 0.1]}, "bad_shape"),
    ({"position": [0.5, float("nan"), 0.4]}, "non_finite"),
    ({"quaternion": [0.0, 2.0, 0.0, 0.0]}, "not_unit"),
    ({"quaternion": [0.0, 1.0, 0.0, float("inf")]}, "non_finite"),
    ({"position": [3.0, 0.0, 0.0]}, "out_of_reach"),
    ({"position": ["a", 0.0, 0.0]}, "bad_type"),
    ({"type": "teleport"}, "bad_type"),
    ({"v": 7}, "bad_version"),
])
def test_bad_requests_are_refused_with_their_reason(change, reason):
    with pytest.raises(GoalReject) as info:
        parse_request(msgpack.packb({**GOOD, **change}))
    assert info.value.reason == reason
    for garbage, why in ((b"\xc1", "malformed"), (msgpack.packb([1, 2]), "malformed"), (b"x" * 5000, "oversized")):
        with pytest.raises(GoalReject) as info:
            parse_request(garbage)
        assert info.value.reason == why


def test_good_requests_decode_normalised():
    kind, pos, quat = parse_request(encode_request("track", [0.5, 0.1, 0.4], [0.0, 1.0005, 0.0, 0.0]))[:3]
    assert kind == "track" and pos == (0.5, 0.1, 0.4)
    assert math.isclose(sum(q * q for q in quat), 1.0) and quat[1] > 0.999
    assert parse_request(encode_request("query")).kind == "query"


def test_live_goals_take_over_the_schedule():
    s = GoalSchedule([Goal(0.0, (0.5, 0, 0.5), (0, 1, 0, 0)), Goal(2.0, (0.4, 0, 0.5), (0, 1, 0, 0))])
    i = s.add_live(Goal(1.0, (0.3, 0.1, 0.4), (0, 1, 0, 0)))
    assert i == 2 and len(s) == 2 and s.index_at(1.5) == 2 and s.index_at(5.0) == 2  # the 2 s goal is gone
    assert list(s.kept()) == [0, 2]
    np.testing.assert_array_equal(s.positions[2], [0.3, 0.1, 0.4])
    s.move(2, Goal(1.2, (0.35, 0.1, 0.4), (0, 1, 0, 0)))
    assert len(s) == 2 and s.goal(2).t_s == 1.0 and s.positions[2][0] == 0.35
    assert s.add_live(Goal(1.0, (0.2, 0.1, 0.4), (0, 1, 0, 0))) == 3  # a new goal, a new id; the newest is in force
    assert s.index_at(1.0) == 3


def test_live_goal_history_is_bounded_and_each_goal_costs_the_same():
    """60k live goals: the table, the kept goals and the tracker's records stay bounded (the last 8 live goals),
    ids keep counting, and an evicted goal is refused by name."""
    from robot_side.tracking import ConvergenceTracker

    s = GoalSchedule([Goal(0.0, (0.5, 0, 0.5), (0, 1, 0, 0))], history=8)
    tracker = ConvergenceTracker(protected=s.n_fixed, max_others=s.history)
    for k in range(60_000):
        i = s.add_live(Goal(k * 1e-3, (0.3, 0.1, 0.4 + k * 1e-7), (0, 1, 0, 0)))
        tracker.update(k * 1e-3, i, 0.1, 0.1)
    assert i == 60_000 and s.live_count == 60_000 and len(s.kept()) == 9 and s.positions.data.shape == (9, 3)
    assert len(tracker.records) <= s.history + 1
    assert s.positions[i][2] == pytest.approx(0.4 + 59_999e-7)
    with pytest.raises(IndexError, match="not kept"):
        s.positions[i - 8]
    results = tracker.results(s.kept())
    assert [r["id"] for r in results] == [0, *range(i - 7, i + 1)]


def test_spline_points_end_at_the_target_along_the_short_way():
    pts = list(spline_points([0, 0, 0], [1, 0, 0, 0], [0.1, 0.2, 0.3], [0, 0, 0, 1], 1.0, 50))
    assert len(pts) == 50 and math.isclose(pts[-1][0], 1.0)
    np.testing.assert_allclose(pts[-1][1], [0.1, 0.2, 0.3])
    assert abs(abs(pts[-1][2][3]) - 1.0) < 1e-12
    ts = [p[0] for p in pts]
    assert ts == sorted(ts)


def test_goal_changed_mid_motion_is_in_effect_within_2_ticks(tmp_path):
    port, goal_port = free_tcp_port(), free_tcp_port()
    solver = subprocess.Popen([sys.executable, "-m", "solver_side.cli", "--device", "cpu", "--endpoint",
                               f"tcp://127.0.0.1:{port}"], env=env(), cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert "ready on" in solver.stdout.readline()
        robot = subprocess.Popen([sys.executable, "-m", "robot_side.cli", "--endpoint", f"tcp://127.0.0.1:{port}",
                                  "--mode", "lockstep", "--duration", "3", "--goal-endpoint",
                                  f"tcp://127.0.0.1:{goal_port}", "--trace", str(tmp_path / "trace.npz"),
                                  "--json", str(tmp_path / "robot.json")],
                                 env=env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        client = GoalClient(f"tcp://127.0.0.1:{goal_port}", timeout_s=60.0)
        first = client.request("query")
        while first["tick"] < 50:  # let the arm start moving towards the start goal
            time.sleep(0.05)
            first = client.request("query")
        assert first["ok"] and first["goal_id"] == 0
        before = client.request("query")
        moved = client.request("goal", [0.45, -0.1, 0.5], [0.0, 1.0, 0.0, 0.0])
        assert moved["ok"] and moved["goal_id"] == 1
        assert moved["tick"] - before["tick"] <= 2
        bad = [client.request("goal", [0.5, float("nan"), 0.5], [0, 1, 0, 0]),
               client.request("goal", [0.5, 0.0, 0.5], [0, 3, 0, 0])]
        assert [b["ok"] for b in bad] == [False, False]
        assert [b["reason"] for b in bad] == ["non_finite", "not_unit"]
        assert all(b["goal_id"] == 1 and b["goal"]["position"] == [0.45, -0.1, 0.5] for b in bad)
        for _, pos, quat in spline_points([0.45, -0.1, 0.5], [0, 1, 0, 0], [0.45, 0.0, 0.5], [0, 1, 0, 0], 0.1, 50):
            last = client.request("track", pos, quat)
        assert last["ok"] and last["goal_id"] == 1 and last["goal"]["position"] == pytest.approx([0.45, 0.0, 0.5])
        client.close()
        out, _ = robot.communicate(timeout=300)
        assert robot.returncode == 0, out
    finally:
        solver.terminate()
        solver.communicate(timeout=60)
    trace = np.load(tmp_path / "trace.npz")
    goal = trace["goal"]
    assert goal[moved["tick"]] == 1 and goal[moved["tick"] - 1] == 0  # the very tick the reply named
    assert (goal[moved["tick"]:] == 1).all()
    summary = json.loads((tmp_path / "robot.json").read_text())
    live = summary["live_goals"]
    assert live["accepted"]["goal"] == 1 and live["accepted"]["track"] == 5
    assert live["rejected_by_reason"] == {"non_finite": 1, "not_unit": 1}
    assert summary["goals"][1]["position"] == pytest.approx([0.45, 0.0, 0.5])


def test_client_without_a_robot_times_out_clearly():
    client = GoalClient(f"tcp://127.0.0.1:{free_tcp_port()}", timeout_s=0.2)
    with pytest.raises(SimppiError, match="no answer"):
        client.request("query")
    client.close()
