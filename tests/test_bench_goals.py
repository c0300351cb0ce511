"""scripts/bench_goals.py: its goals meet their definition, its scoring counts what it says, and a tiny run writes
its JSON (no timing asserted)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from harness import random_goals as bench_goals
from robot_side.tracking import FrameKinematics
from shared.self_collision import CollisionChecker

ROOT = Path(__file__).resolve().parents[1]


def test_goals_are_reachable_collision_free_well_conditioned_and_clear_of_the_base(model):
    """Each goal is the flange pose of its q, q inside the limits, exact distance > 0, m >= 0.05, off the base;
    the same seed gives the same goals."""
    goals = bench_goals.make_goals(model, 6, seed=3)
    kin, checker = FrameKinematics(model), CollisionChecker(model)
    for g in goals:
        assert np.all(g.q >= model.limits.lower_rad) and np.all(g.q <= model.limits.upper_rad)
        rot, pos, mani = kin.pose_and_manipulability(g.q)
        np.testing.assert_allclose(pos, g.position, atol=1e-12)
        np.testing.assert_allclose(rot, g.rotation, atol=1e-12)
        assert mani >= 0.05 and checker.distance(g.q) > 0.0
        assert math.hypot(pos[0], pos[1]) >= 0.2 and pos[2] >= 0.1
    again = bench_goals.make_goals(model, 6, seed=3)
    assert all(np.array_equal(a.q, b.q) for a, b in zip(goals, again, strict=True))
    assert not np.array_equal(bench_goals.make_goals(model, 1, seed=4)[0].q, goals[0].q)


def test_score_counts_band_entry_limits_and_contacts(model):
    """A hand-made trace: goal 0 enters the band for good at tick 300 (after leaving it once), goal 1 never does
    and has a joint 0.02 rad past its upper limit for 5 ticks and 7 contact ticks, goal 2 is in the band for the
    last 0.2 s of its hold only: in the band, not settled (0.5 s dwell), not reached."""
    n = 1000
    pos_err = np.full(3 * n, 0.01)
    ori_err = np.full(3 * n, 0.001)
    pos_err[100:200] = 0.0005  # in the band, then out again
    pos_err[300:n] = 0.0005  # in for good from tick 300
    ori_err[1500:2 * n] = 0.001  # goal 1: orientation in, position never
    pos_err[3 * n - 200:] = 0.0005  # goal 2: in the band for its last 200 ticks
    q = np.tile(np.asarray(model.limits.lower_rad + model.limits.upper_rad) / 2, (3 * n, 1))
    q[1200:1205, 3] = model.limits.upper_rad[3] + 0.02
    contacts = np.zeros(3 * n)
    contacts[1600:1607] = 2
    trace = SimpleNamespace(q=q, pos_err=pos_err, ori_err=ori_err, contacts=contacts)
    goals = [None, None, None]
    r = bench_goals.score(trace, model, goals, hold_s=1.0, period_s=0.001)
    assert r[0].reached and r[0].time_to_band_s == 0.3 and r[0].limit_ticks == 0 and r[0].contact_ticks == 0
    assert r[0].settled_for_s == pytest.approx(0.699)  # the stay's first tick to the hold's last
    assert not r[1].reached and r[1].time_to_band_s is None and r[1].settled_for_s is None
    assert not r[2].reached and r[2].time_to_band_s is None and r[2].settled_for_s == pytest.approx(0.199)
    assert r[1].limit_ticks == 5 and abs(r[1].max_joint_excess_rad - 0.02) < 1e-12 and r[1].contact_ticks == 7
    s = bench_goals.summarise(r, np.array([1.0, 1.2, 3.0, 5.0]))
    assert s["reached"] == 1 and s["fraction_reached"] == 1 / 3 and s["time_to_band_s"]["median"] == 0.3
    assert s["dwell_s"] == 0.5
    assert s["joint_limit_violation_ticks"] == 5 and s["self_contact_ticks"] == 7
    assert s["ess"]["below_1_5"] == 0.5


def test_a_tiny_run_writes_its_json(tmp_path):
    """Two goals held 0.05 s each through the closed loop: one result per goal, ESS per tick in [1, N]."""
    out = tmp_path / "goals.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_goals.py"), "--goals", "2", "--hold",
                           "0.05", "--seed", "5", "--quiet", "--json", str(out), "--set", "mppi.samples=16"],
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = json.loads(out.read_text())
    assert data["summary"]["goals"] == 2 and len(data["goals"]) == 2 and data["seed"] == 5
    assert data["config"]["mppi"]["samples"] == 16
    assert 1.0 <= data["summary"]["ess"]["p5"] <= data["summary"]["ess"]["p50"] <= 16
    assert "bench_goals: " in proc.stdout and "reached" in proc.stdout


def test_the_realtime_driver_runs_both_processes_and_reports_the_round_trip(tmp_path):
    """--driver realtime: the goals go to a real simppi-robot as a --goals file, the solver is a real process on
    localhost; the score comes from the robot's trace (one result per goal, every tick of the hold there) and the
    summary carries the robot's round trip by hop, whose parts fit inside it."""
    out = tmp_path / "goals_rt.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_goals.py"), "--goals", "2", "--hold",
                           "0.3", "--seed", "5", "--quiet", "--driver", "realtime", "--json", str(out),
                           "--set", "mppi.samples=16"],
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = json.loads(out.read_text())
    s = data["summary"]
    assert s["goals"] == 2 and data["driver"] == "realtime"
    rt = s["realtime"]
    assert rt["ticks"] >= 600 and rt["solver_device"] == "cpu" and rt["robot_exit_code"] == 0
    hops = rt["rtt_hops_us"]
    assert hops["in_solver"]["count"] == rt["rtt_us"]["count"] > 0  # every round trip split, one host
    assert hops["in_solver"]["p50"] <= rt["rtt_us"]["p50"] and hops["to_solver"]["max"] <= rt["rtt_us"]["max"]
    assert "realtime: solver on cpu" in proc.stdout


def test_a_lockstep_run_reports_no_realtime_block(tmp_path):
    """The realtime figures (RTT, misses) belong to --driver realtime only: the in-process lockstep run, whose
    trace also carries its loop's summary, prints and writes none."""
    out = tmp_path / "goals.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_goals.py"), "--goals", "1", "--hold",
                           "0.05", "--seed", "5", "--quiet", "--json", str(out), "--set", "mppi.samples=16"],
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "realtime" not in json.loads(out.read_text())["summary"] and "realtime:" not in proc.stdout
