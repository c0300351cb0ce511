"""Recordings (--record): what is written reads back equal, drops are counted, a real run records every tick
(equal to its --trace), and simppi-report turns it into plots and a summary."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from robot_side.recording import (FIELDS, SLICES, WIDTH, WORLD_EVERY_TICKS, Recorder, RecordingError, read_recording,
                                  scene_update)
from robot_side.report import main as report_main

ROOT = Path(__file__).resolve().parents[1]


def random_rows(rng, n):
    rows = rng.normal(size=(n, WIDTH))
    rows[:, SLICES["t_s"]] = (np.arange(n) * 1e-3)[:, None]
    rows[:, SLICES["goal_id"]] = (np.arange(n) // 50)[:, None]
    for name in ("on_time", "braking"):
        rows[:, SLICES[name]] = rng.integers(0, 2, (n, 1))
    for name in ("contacts", "obstacle_contacts", "world_rev", "world_count"):
        rows[:, SLICES[name]] = rng.integers(0, 5, (n, 1))
    rows[rng.random(n) < 0.3, SLICES["rtt_us"]] = np.nan  # ticks that received no command
    return rows


def test_recording_round_trips_exactly(tmp_path, rng):
    rows = random_rows(rng, 1200)
    rec = Recorder(tmp_path / "run.mcap", metadata={"mode": "lockstep", "plant": "mujoco"})
    for row in rows:
        rec.row[:] = row
        rec.push()
    stats = rec.close({"robot": {"ticks": len(rows)}})
    assert (stats.pushed, stats.dropped) == (1200, 0)
    run = read_recording(tmp_path / "run.mcap")
    for name, _ in FIELDS:
        np.testing.assert_array_equal(run["ticks"][name].reshape(len(rows), -1), rows[:, SLICES[name]], name)
    assert run["metadata"] == {"mode": "lockstep", "plant": "mujoco"}
    assert run["summary"]["robot"]["ticks"] == 1200
    assert run["summary"]["recording"] == {"rows_written": 1200, "rows_dropped": 0, "world_snapshots": 0,
                                           "world_snapshots_dropped": 0}
    assert len(run["goals"]) == len(np.unique(rows[:, SLICES["goal_pos"]], axis=0))


def test_a_full_ring_drops_and_counts_instead_of_growing(tmp_path, rng):
    rows = random_rows(rng, 5000)
    rec = Recorder(tmp_path / "run.mcap", capacity=64)
    for row in rows:  # far faster than the writer process can encode
        rec.row[:] = row
        rec.push()
    stats = rec.close({})
    assert stats.pushed + stats.dropped == 5000 and stats.dropped > 0
    run = read_recording(tmp_path / "run.mcap")
    assert len(run["ticks"]["t_s"]) == stats.pushed
    assert run["summary"]["recording"]["rows_written"] == stats.pushed
    assert run["summary"]["recording"]["rows_dropped"] == stats.dropped


def test_the_world_is_recorded_as_foxglove_scene_updates(tmp_path):
    """World snapshots become foxglove.SceneUpdate messages: one entity per obstacle at p + v t of the snapshot's
    time (sphere: diameter; box: full size; capsule: a cylinder and a sphere at each end of its segment), taken when
    the world changed or moves, at most every WORLD_EVERY_TICKS ticks, and a deletion for a removed obstacle."""
    from shared.world import World, obstacle

    world = World([obstacle({"id": 1, "kind": "sphere", "position": [0.5, 0.0, 0.3], "radius": 0.05,
                             "velocity": [0.0, 0.2, 0.0]}),
                   obstacle({"id": 2, "kind": "box", "position": [0.4, 0.3, 0.2], "half_extents": [0.1, 0.05, 0.2]}),
                   obstacle({"id": 3, "kind": "capsule", "position": [0.5, -0.3, 0.4], "radius": 0.04,
                             "half_length": 0.1, "quaternion": [0.7071067811865476, 0.7071067811865476, 0, 0]})])
    rec = Recorder(tmp_path / "run.mcap")
    for k in range(100):
        if k == 50:
            world.remove(2)
        world.advance(k * 1e-3)
        rec.row[SLICES["t_s"]] = k * 1e-3
        rec.push()
        rec.world_tick(k, k * 1e-3, world)
    rec.close({})
    run = read_recording(tmp_path / "run.mcap")
    times = [t for t, _ in run["world"]]
    assert len(times) == 100 // WORLD_EVERY_TICKS and run["summary"]["recording"]["world_snapshots"] == 5
    t0 = run["world"][0][0]
    for t_ns, scene in run["world"]:
        t = (t_ns - t0) / 1e9
        ents = {e["id"]: e for e in scene["entities"]}
        sphere = ents["obstacle/1"]["spheres"][0]
        assert sphere["size"] == {"x": 0.1, "y": 0.1, "z": 0.1}
        np.testing.assert_allclose([sphere["pose"]["position"][c] for c in "xyz"], [0.5, 0.2 * t, 0.3], atol=1e-9)
        capsule = ents["obstacle/3"]
        assert capsule["cylinders"][0]["size"] == pytest.approx({"x": 0.08, "y": 0.08, "z": 0.2})
        ends = sorted(tuple(round(s["pose"]["position"][c], 9) for c in "xyz") for s in capsule["spheres"])
        assert ends == [(0.5, -0.4, 0.4), (0.5, -0.2, 0.4)]  # its z axis turned onto -y/+y by the quaternion
        assert {m["key"]: m["value"] for m in capsule["metadata"]}["kind"] == "capsule"
        if t < 0.05:
            assert ents["obstacle/2"]["cubes"][0]["size"] == pytest.approx({"x": 0.2, "y": 0.1, "z": 0.4})
        else:
            assert "obstacle/2" not in ents
    deletions = [d["id"] for _, scene in run["world"] for d in scene["deletions"]]
    assert deletions == ["obstacle/2"]


def test_a_still_world_is_snapshotted_only_when_it_changes(tmp_path):
    """A world at rest costs one snapshot at the start and one after each change, none in between."""
    from shared.world import World, obstacle

    world = World([obstacle({"id": 1, "kind": "sphere", "position": [0.5, 0.0, 0.3], "radius": 0.05})])
    rec = Recorder(tmp_path / "run.mcap")
    for k in range(200):
        if k == 120:
            world.move(1, k * 1e-3, position=[0.4, 0.0, 0.3])
        world.advance(k * 1e-3)
        rec.world_tick(k, k * 1e-3, world)
    rec.close({})
    run = read_recording(tmp_path / "run.mcap")
    assert len(run["world"]) == 2
    moved = run["world"][1][1]["entities"][0]["spheres"][0]["pose"]["position"]
    assert moved == {"x": 0.4, "y": 0.0, "z": 0.3}
    assert scene_update(0, world.wire_rows(), {1, 7})[0]["deletions"][0]["id"] == "obstacle/7"


def test_unreadable_recordings_name_the_file(tmp_path):
    with pytest.raises(RecordingError, match="no recording"):
        read_recording(tmp_path / "missing.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="bad.mcap"):
        read_recording(bad)


def test_a_lockstep_run_records_every_tick_and_reports(tmp_path):
    record, trace, out = tmp_path / "run.mcap", tmp_path / "trace.npz", tmp_path / "summary.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "loopback_sim.py"), "--device", "cpu",
                           "--mode", "lockstep", "--duration", "0.4", "--goals", str(goals_file(tmp_path)),
                           "--record", str(record), "--trace", str(trace), "--json", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    run = read_recording(record)
    tr = np.load(trace)
    ticks = run["ticks"]
    assert len(ticks["t_s"]) == len(tr["t_s"]) == 400
    for name in ("t_s", "q", "dq", "ddq_ref", "tau", "pos", "pos_err", "ori_err", "manipulability", "dt2_s",
                 "horizon_s", "ess"):
        key = {"pos_err": "pos_err_m", "ori_err": "ori_err_rad"}.get(name, name)
        np.testing.assert_array_equal(ticks[key], tr[name], name)
    np.testing.assert_array_equal(ticks["goal_id"], tr["goal"])
    for q, rot in zip(ticks["quat_wxyz"][::37], tr["rot"][::37], strict=True):  # the frame's quaternion
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q)
        np.testing.assert_allclose(m.reshape(3, 3), rot, atol=1e-12)
    assert np.isfinite(ticks["solve_us"][1:]).all() and np.isfinite(ticks["rtt_us"][1:]).sum() == 399
    assert run["summary"]["robot"]["ticks"] == 400
    assert json.loads(out.read_text())["robot"]["ticks"] == 400

    report_dir = tmp_path / "report"
    assert report_main([str(record), "--out", str(report_dir)]) == 0
    names = sorted(p.name for p in report_dir.iterdir())
    assert names == ["errors.png", "ess.png", "horizon.png", "latency.png", "misses.png", "summary.txt"]
    assert np.all(tr["ess"][1:] >= 1.0) and np.all(tr["ess"][1:] <= 128)  # the solver's ESS, per command in use
    text = (report_dir / "summary.txt").read_text()
    assert "400 ticks" in text and "mode lockstep" in text and "goal 1 at 0.200 s" in text
    assert "deadline misses: 0 of 400 ticks" in text
    assert "effective sample size (eq. 25): p5" in text


def goals_file(tmp_path: Path) -> Path:
    path = tmp_path / "goals.toml"
    path.write_text("[[goal]]\nt = 0.0\nposition = [0.65, 0.1, 0.65]\nquaternion = [0.0, 1.0, 0.0, 0.0]\n"
                    "[[goal]]\nt = 0.2\nposition = [0.5, 0.0, 0.5]\nquaternion = [0.0, 1.0, 0.0, 0.0]\n")
    return path


def test_view_without_a_display_fails_before_anything_moves(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.run([sys.executable, "-m", "robot_side.cli", "--view", "--duration", "0.1", "--endpoint",
                           "tcp://127.0.0.1:9"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--view needs a display" in proc.stderr
