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
    assert data["summary"]["self_brakes"] == 0 and data["summary"]["self_brake_ticks"] == 0  # the FR3 has the brake
    assert data["summary"]["min_self_clearance_m"] > 0 and "self-distance: goals closer than" in proc.stdout
    assert all(g["min_self_clearance_m"] >= data["summary"]["min_self_clearance_m"] - 1e-6 for g in data["goals"])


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


@pytest.fixture(scope="module")
def ur5():
    """The UR5 (its model, configuration and the robot's self-distance check)."""
    from shared.arms import build_arm
    from shared.config import load_config

    cfg = load_config(overrides=['model.robot="ur5"'])
    model = build_arm(cfg.model)
    return SimpleNamespace(cfg=cfg, model=model, guard=bench_goals.self_guard_of(cfg, model))


def test_goals_are_clear_of_the_robots_self_margin(ur5):
    """With the robot's self-distance check, every goal's q is at least the margin clear by its spheres; without
    it the UR5's seed 0 has goals inside (forearm against ee_link); the goals kept are the others' draws, in order."""
    margin = bench_goals.goal_self_clearance(ur5.cfg)
    assert margin == pytest.approx(ur5.cfg.safety.self_margin_m + ur5.cfg.cost.self_distance.extra_margin_m)
    plain = bench_goals.make_goals(ur5.model, 40, seed=0)
    kept = bench_goals.make_goals(ur5.model, 40, seed=0, self_guard=ur5.guard, self_clearance_m=margin)
    inside = [g for g in plain if ur5.guard.clearance(g.q) < margin]
    assert len(inside) >= 2 and all(ur5.guard.clearance(g.q) >= margin for g in kept)
    left = [g for g in plain if ur5.guard.clearance(g.q) >= margin]
    assert all(np.array_equal(a.q, b.q) for a, b in zip(left, kept, strict=False))


def test_score_and_summary_carry_the_self_brakes(ur5):
    """Per goal the smallest clearance at the predicted rest over its ticks (the robot's check, while braking
    without the command); per run the robot's self brakes and ticks, and its smallest clearance; pooled, the
    counts summed and the smallest taken."""
    goals = bench_goals.make_goals(ur5.model, 2, seed=0)
    near = bench_goals.make_goals(ur5.model, 40, seed=0)[39].q  # about 6 mm clear of itself
    n = 200
    q = np.concatenate([np.tile(goals[0].q, (n, 1)), np.tile(near, (n, 1))])
    dq = np.zeros_like(q)
    dq[n + 50, 3] = 0.5  # one tick moving toward itself, under a command folding it further
    ddq = np.zeros_like(q)
    ddq[n + 50, 3] = 5.0
    braking = np.zeros(2 * n, dtype=bool)
    trace = SimpleNamespace(q=q, dq=dq, ddq=ddq, braking=braking, pos_err=np.ones(2 * n), ori_err=np.ones(2 * n),
                            contacts=np.zeros(2 * n))
    r = bench_goals.score(trace, ur5.model, goals, hold_s=0.2, period_s=0.001, self_guard=ur5.guard)
    assert r[0].min_self_clearance_m == pytest.approx(ur5.guard.clearance(goals[0].q))
    folding = ur5.guard.at_rest(near, dq[n + 50], ddq[n + 50], 0.001)
    assert folding < ur5.guard.clearance(near) and r[1].min_self_clearance_m == pytest.approx(folding)
    braking[n + 50] = True  # braking: the check takes no command
    again = bench_goals.score(trace, ur5.model, goals, hold_s=0.2, period_s=0.001, self_guard=ur5.guard)
    assert again[1].min_self_clearance_m == pytest.approx(ur5.guard.at_rest(near, dq[n + 50], None, 0.001))
    s = bench_goals.summarise(r, None)
    assert s["min_self_clearance_m"] == pytest.approx(folding) and "self_brakes" not in s
    robot = {"self_brakes": 3, "self_brake_ticks": 40, "min_self_clearance_m": 0.0093}
    s = bench_goals.summarise(r, None, robot=robot)
    assert (s["self_brakes"], s["self_brake_ticks"], s["min_self_clearance_m"]) == (3, 40, 0.0093)
    s = bench_goals.summarise(r, None, robot=[robot, {"self_brakes": 0, "self_brake_ticks": 0,
                                                      "min_self_clearance_m": 0.02}])
    assert (s["self_brakes"], s["self_brake_ticks"], s["min_self_clearance_m"]) == (3, 40, 0.0093)


def test_the_goals_table_carries_the_self_brakes():
    """The goals experiment's rows (per run and pooled) have the self brakes, their ticks and the smallest
    predicted clearance [mm]; the targets' verdict counts a self brake as a miss."""
    from harness.experiments import goals as goals_experiment

    def run(seed, brakes, ticks, clearance):
        goal = {"reached": True, "time_to_band_s": 1.0, "final_pos_err_m": 1e-4, "final_ori_err_rad": 1e-3,
                "max_joint_excess_rad": 0.0, "limit_ticks": 0, "contact_ticks": 0, "settled_for_s": 1.0,
                "min_self_clearance_m": clearance}
        results = [bench_goals.GoalResult(**goal)]
        robot = {"self_brakes": brakes, "self_brake_ticks": ticks, "min_self_clearance_m": clearance}
        return {"arm": "ur5", "seed": seed, "hold_s": 5.0, "wall_s": 1.0, "device": "cpu", "solve_ms": 1.0,
                "summary": bench_goals.summarise(results, None, robot=robot), "goals": [goal]}

    res = goals_experiment.goals_result([run(0, 2, 31, 0.0097), run(1, 0, 0, 0.021)], 1, 5.0, [], "test")
    col = res["columns"].index
    rows = {row[1]: row for row in res["rows"]}
    assert [rows[0][col(c)] for c in ("self brakes", "self-brake ticks", "min. predicted self clearance [mm]")] \
        == ["2", "31", "9.7"]
    assert [rows["all"][col(c)] for c in ("self brakes", "self-brake ticks")] == ["2", "31"]
    assert rows["all"][col("min. predicted self clearance [mm]")] == "9.7"
    assert "MISSED: 2 self-distance brakes (31 ticks; target 0)" in res["summary"]


def test_the_shipped_arms_draw_their_goals_as_before():
    """--min-manipulability and --limit-margin 'auto' are exactly 0.05 and 0 for the FR3 and the UR5: their goals
    are the ones drawn with the old fixed defaults."""
    from shared.arms import build_arm
    from shared.config import load_config

    for robot in ("fr3", "ur5"):
        cfg = load_config(overrides=[f'model.robot="{robot}"'])
        model = build_arm(cfg.model)
        assert bench_goals.goal_min_manipulability(cfg) == 0.05
        assert not np.any(bench_goals.goal_limit_margins(cfg, model))
        auto = bench_goals.make_goals(model, 8, seed=1, min_manipulability=bench_goals.goal_min_manipulability(cfg),
                                      limit_margin_rad=bench_goals.goal_limit_margins(cfg, model))
        fixed = bench_goals.make_goals(model, 8, seed=1)
        assert all(np.array_equal(a.q, b.q) for a, b in zip(auto, fixed, strict=True))


def test_a_six_joint_arm_of_short_ranges_keeps_its_goals_off_eq32s_margin():
    """The Z1 (6 joints, each under a turn; docs/arm_files/z1.toml): 'auto' keeps every goal's q at least
    cost.limits.margin_rad inside every limit, on eq. 35's scale of the arm; without the margin the same seed draws
    goals inside it (one the limit cost holds the arm off, docs/arms.md)."""
    from shared.arms import SHIPPED, arms, build_arm
    from shared.config import load_config

    try:
        cfg = load_config(overrides=[f'model.arm="{ROOT / "docs" / "arm_files" / "z1.toml"}"',
                                     "cost.manipulability.reference=0.006"])
        model = build_arm(cfg.model)
        margin = bench_goals.goal_limit_margins(cfg, model)
        assert np.all(margin == cfg.cost.limits.margin_rad) and cfg.cost.limits.margin_rad > 0
        lo, hi = model.limits.lower_rad, model.limits.upper_rad
        mani = bench_goals.goal_min_manipulability(cfg)
        assert mani == pytest.approx(0.01)
        kept = bench_goals.make_goals(model, 40, seed=0, min_manipulability=mani, limit_margin_rad=margin)
        assert all(np.all(g.q - lo >= margin) and np.all(hi - g.q >= margin) and g.manipulability >= mani
                   for g in kept)
        plain = bench_goals.make_goals(model, 40, seed=0, min_manipulability=mani)
        assert any(np.any(g.q - lo < margin) or np.any(hi - g.q < margin) for g in plain)
    finally:
        for name in [n for n in arms if n not in SHIPPED]:
            del arms[name]
