"""Recordings (--record): what is written reads back equal, drops are counted, a real run records every tick
(equal to its --trace), simppi-report turns it into plots and a summary, older recordings still read, and a signal
added to the tick table (robot_side.tick_record) reaches the trace, the recording and the report by itself."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from robot_side import tick_record
from robot_side.recording import (LEGACY_NAMES, SCHEMA_VERSION, WORLD_EVERY_TICKS, Recorder, RecordingError,
                                  read_recording, scene_update)
from robot_side.report import main as report_main
from robot_side.report import summarize
from robot_side.tick_record import Field, TickLayout

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"
LAYOUT = TickLayout(7)


def random_rows(rng, n, layout=LAYOUT):
    rows = rng.normal(size=(n, layout.width))
    col = layout.slices
    rows[:, col["t_s"]] = (np.arange(n) * 1e-3)[:, None]
    rows[:, col["goal"]] = (np.arange(n) // 50)[:, None]
    for f in layout.fields:
        if f.kind == "bool":
            rows[:, col[f.name]] = rng.integers(0, 2, (n, 1))
        elif f.kind == "int" and f.name != "goal":
            rows[:, col[f.name]] = rng.integers(0, 5, (n, 1))
    rows[rng.random(n) < 0.3, col["rtt_us"]] = np.nan  # ticks that received no command
    rows[rng.random(n) < 0.1, col["q"].start + 2] = np.inf  # a non-finite value inside a vector
    rows[:, col["goal_pos"]] = rng.normal(size=3)[None, :] * (1 + np.arange(n) // 400)[:, None]
    rows[:, col["goal_quat_wxyz"]] = [0.0, 1.0, 0.0, 0.0]
    return rows


def test_recording_round_trips_exactly(tmp_path, rng):
    """Every field of the table reads back equal (NaN and inf as NaN: JSON null), in its shape, with the table's
    units in the file's schema; the goal pose is written once per change."""
    rows = random_rows(rng, 1200)
    rec = Recorder(tmp_path / "run.mcap", metadata={"mode": "lockstep", "plant": "mujoco"}, layout=LAYOUT)
    for row in rows:
        rec.push(row)
    stats = rec.close({"robot": {"ticks": len(rows)}})
    assert (stats.pushed, stats.dropped) == (1200, 0)
    run = read_recording(tmp_path / "run.mcap")
    assert list(run["ticks"]) == [f.name for f in tick_record.FIELDS] and run["schema_version"] == SCHEMA_VERSION
    expected = np.where(np.isfinite(rows), rows, np.nan)
    for f in tick_record.FIELDS:
        got = run["ticks"][f.name]
        assert got.shape == (len(rows), *LAYOUT.shapes[f.name]), f.name
        np.testing.assert_array_equal(got.reshape(len(rows), -1), expected[:, LAYOUT.slices[f.name]], f.name)
        assert run["fields"][f.name] == {"shape": LAYOUT.shapes[f.name], "kind": f.kind, "unit": f.unit,
                                         "doc": f.doc}
    assert run["fields"]["q"]["shape"] == (7,) and run["fields"]["rot"]["shape"] == (3, 3)
    assert run["metadata"] == {"mode": "lockstep", "plant": "mujoco"}
    assert run["summary"]["robot"]["ticks"] == 1200
    assert run["summary"]["recording"] == {"rows_written": 1200, "rows_dropped": 0, "world_snapshots": 0,
                                           "world_snapshots_dropped": 0, "cut_short": None}
    assert len(run["goals"]) == 3  # goal_pos changes at rows 400 and 800


def test_a_full_ring_drops_and_counts_instead_of_growing(tmp_path, rng):
    rows = random_rows(rng, 5000)
    rec = Recorder(tmp_path / "run.mcap", capacity=64, layout=LAYOUT)
    for row in rows:  # far faster than the writer process can encode
        rec.push(row)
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
    rec = Recorder(tmp_path / "run.mcap", layout=LAYOUT)
    row = LAYOUT.blank()
    for k in range(100):
        if k == 50:
            world.remove(2)
        world.advance(k * 1e-3)
        row[LAYOUT.columns["t_s"]] = k * 1e-3
        rec.push(row)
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
    rec = Recorder(tmp_path / "run.mcap", layout=LAYOUT)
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
    assert set(ticks) == set(tr.files) == {f.name for f in tick_record.FIELDS}  # one table, both sinks
    for name in tr.files:  # the same row went to both
        np.testing.assert_array_equal(ticks[name], tr[name], name)
    poses = pose_messages(record, "/simppi/ee_pose")
    assert len(poses) == 40  # every pose_every = 10 ticks, its quaternion made by the writer from rot
    for i, (t_ns, pose) in enumerate(poses):
        o, p = pose["orientation"], pose["position"]
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, [o["w"], o["x"], o["y"], o["z"]])
        np.testing.assert_allclose(m.reshape(3, 3), tr["rot"][10 * i], atol=1e-12)
        np.testing.assert_array_equal([p["x"], p["y"], p["z"]], tr["pos"][10 * i])
        assert t_ns - poses[0][0] == round(tr["t_s"][10 * i] * 1e9)
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with record.open("rb") as f:  # the arm for Foxglove's 3D panel (tests/test_recording_arm.py has the rest)
        states = [m for *_, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/joint_states"])]
    assert len(states) == 40
    np.testing.assert_array_equal([[j.position for j in s.joints] for s in states], tr["q"][::10])
    np.testing.assert_array_equal([g["position"][c] for _, g in run["goals"] for c in "xyz"],
                                  np.concatenate([tr["goal_pos"][0], tr["goal_pos"][200]]))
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
    assert f"per-tick signals (recording schema {SCHEMA_VERSION})" in text
    for f in tick_record.FIELDS:  # every field, with the unit of the table (through the file's schema)
        assert f"\n  {f.name}{f' [{f.unit}]' if f.unit else ''} " in text, f.name


def pose_messages(path: Path, topic: str) -> list:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return [(m.log_time, json.loads(m.data)["pose"]) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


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


def test_a_schema_3_recording_still_reads_and_reports(tmp_path):
    """A recording written before the tick table (schema 3: tests/data/recording_v3.mcap, a 60-tick lockstep run
    of the loopback simulation, with its --trace) reads back under schema 4's names, with the table's units, and
    simppi-report summarises it."""
    run = read_recording(DATA / "recording_v3.mcap")
    tr = np.load(DATA / "recording_v3_trace.npz")
    assert run["schema_version"] == 3 and len(run["ticks"]["t_s"]) == len(tr["t_s"]) == 60
    for old, new in LEGACY_NAMES.items():  # renamed
        assert old not in run["ticks"]
        np.testing.assert_array_equal(run["ticks"][new], tr[new], new)
    for name in ("t_s", "q", "dq", "ddq_ref", "tau", "pos", "manipulability", "dt2_s", "horizon_s", "ess",
                 "contacts", "obstacle_contacts", "world_rev"):
        np.testing.assert_array_equal(run["ticks"][name], tr[name], name)
    assert run["ticks"]["quat_wxyz"].shape == (60, 4) and "rot" not in run["ticks"]  # as schema 3 had them
    assert run["fields"]["pos_err"]["unit"] == "m" and run["fields"]["q"] == {
        "shape": (7,), "kind": "float", "unit": "rad", "doc": tick_record.FIELDS[2].doc}
    assert run["fields"]["on_time"]["kind"] == "bool" and run["fields"]["goal"]["kind"] == "int"
    s = summarize(run)
    assert s["ticks"] == 60 and s["goals"][0]["goal_id"] == 0 and s["signals"]["quat_wxyz"]["shape"] == [4]
    assert report_main([str(DATA / "recording_v3.mcap"), "--out", str(tmp_path / "r")]) == 0
    assert "per-tick signals (recording schema 3)" in (tmp_path / "r" / "summary.txt").read_text()


def test_a_signal_added_to_the_table_reaches_the_trace_the_recording_and_the_report(tmp_path, monkeypatch):
    """Adding a signal is a Field line (here patched into a copy of the table) and its line in RobotLoop._fill
    (here a subclass): the trace, the recording (read back by read_recording) and the report's data carry it in
    its shape ("dof": the 2 joints of the planar arm) with its unit, no other code touched."""
    import dataclasses

    from harness.inprocess_link import InProcessLink
    from robot_side.loop import RobotLoop
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.goals import Goal, GoalSchedule
    from shared.arms.planar import TABLE2_GOAL, PlanarArm
    from shared.config import planar_config
    from solver_side.planner import Planner

    monkeypatch.setattr(tick_record, "FIELDS", tick_record.FIELDS + (
        Field("tau_norm", 1, "N m", "Euclidean norm of the applied torque"),
        Field("dq_sq", "dof", "rad^2/s^2", "joint velocities squared")))

    class Loop(RobotLoop):
        def _fill(self, t_s, q, dq, tau, *rest) -> None:
            super()._fill(t_s, q, dq, tau, *rest)
            self._row[self._col["tau_norm"]] = np.linalg.norm(tau)
            self._arrays["dq_sq"][:] = dq * dq

    arm = PlanarArm()
    cfg = planar_config(["mppi.samples=32", "mppi.steps=10"])
    cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, mode="lockstep"))
    link = InProcessLink(cfg, Planner(cfg, arm.kinematic_chain(), "cpu"))
    rec = Recorder(tmp_path / "run.mcap", metadata={"mode": "lockstep", "plant": "planar"})
    loop = Loop(cfg, arm, MujocoPlant(arm, cfg.plant, cfg.robot.period_s), link,
                GoalSchedule([Goal(0.0, tuple(TABLE2_GOAL), (1.0, 0.0, 0.0, 0.0))]), trace=True, recorder=rec)
    try:
        loop.run(0.3)
    finally:
        link.close()
        rec.close(loop.summary())
    tr = loop.trace
    assert tr["q"].shape == (30, 2) and tr["dq_sq"].shape == (30, 2) and tr["tau_norm"].shape == (30,)
    np.testing.assert_array_equal(tr["dq_sq"], tr["dq"] ** 2)
    np.testing.assert_allclose(tr["tau_norm"], np.linalg.norm(tr["tau"], axis=1), rtol=1e-14)
    assert np.ptp(tr["dq_sq"]) > 0  # the arm moved
    run = read_recording(tmp_path / "run.mcap")
    for name in ("tau_norm", "dq_sq", "q"):
        np.testing.assert_array_equal(run["ticks"][name], tr[name], name)
    assert run["fields"]["dq_sq"] == {"shape": (2,), "kind": "float", "unit": "rad^2/s^2",
                                      "doc": "joint velocities squared"}
    sig = summarize(run)["signals"]
    assert sig["tau_norm"]["unit"] == "N m" and sig["tau_norm"]["max"] == float(tr["tau_norm"].max())
    assert sig["dq_sq"]["shape"] == [2] and sig["dq_sq"]["last"] == tr["dq_sq"][-1].tolist()
    out = tmp_path / "report"
    assert report_main([str(tmp_path / "run.mcap"), "--out", str(out), "--field", "tau_norm", "--field",
                        "dq_sq"]) == 0
    assert (out / "field_tau_norm.png").is_file() and (out / "field_dq_sq.png").is_file()
    assert "\n  tau_norm [N m] 1: " in (out / "summary.txt").read_text()


def test_report_names_the_valid_fields_for_an_unknown_one(tmp_path):
    """--field with a name the recording does not have: one error listing its fields, and no output folder."""
    from shared.errors import ConfigError

    with pytest.raises(ConfigError, match="invalid --field = 'nope': expected a field of this recording: t_s, goal"):
        report_main([str(DATA / "recording_v3.mcap"), "--out", str(tmp_path / "r"), "--field", "nope"])
    assert not (tmp_path / "r").exists()


def test_the_report_draws_the_extreme_values_the_wire_accepts(tmp_path):
    """A hostile solver's +-1e308 (finite, so the wire takes them) in every recorded signal: the report writes
    every plot, keeps the true ranges in its summary and says which signals its plots clip."""
    pytest.importorskip("matplotlib")
    rec = Recorder(tmp_path / "huge.mcap", layout=LAYOUT)
    row = np.zeros(LAYOUT.width)
    for k in range(300):
        row[:] = (1e308 if k % 2 else -1e308) if k > 100 else float(k)
        row[LAYOUT.columns["t_s"]] = k * 1e-3
        rec.push(row)
    rec.close({"robot": {"ticks": 300}})
    assert report_main([str(tmp_path / "huge.mcap"), "--out", str(tmp_path / "r"), "--field", "ddq_ref"]) == 0
    for name in ("errors", "horizon", "latency", "misses", "field_ddq_ref"):
        assert (tmp_path / "r" / f"{name}.png").stat().st_size > 0, name
    text = (tmp_path / "r" / "summary.txt").read_text()
    assert "ddq_ref [rad/s^2] 7: -1e+308 .. 1e+308" in text and "the plots draw values beyond" in text


@pytest.mark.parametrize("args, field", [
    (("1x", 1, "", ""), "tick field name"),
    (("a", 0, "", ""), "tick field a.width"),
    (("a", (3, "joints"), "", ""), "tick field a.width"),
    (("a", 2, "", "", "int"), "tick field a.width"),
    (("a", 1, "", "", "complex"), "tick field a.kind"),
])
def test_a_bad_field_is_refused_by_name(args, field):
    """A field with a bad name, width or kind is refused, naming the field and what is valid."""
    from shared.errors import ConfigError

    with pytest.raises(ConfigError) as info:
        Field(*args)
    assert info.value.field == field and info.value.valid
    with pytest.raises(ConfigError, match="each name once"):
        TickLayout(7, (Field("a", 1, "", ""), Field("a", 2, "", "")))


def test_the_layout_resolves_dof_and_its_schema_round_trips(rng):
    """"dof" widths follow the arm; the schema rebuilds an equal layout; unpack returns each field in its shape
    (int and bool as int32, as the trace had them)."""
    for dof in (2, 7):
        layout = TickLayout(dof)
        assert layout.shapes["q"] == (dof,) and layout.shapes["rot"] == (3, 3) and layout.shapes["t_s"] == ()
        assert layout.width == sum(int(np.prod(s)) if s else 1 for s in layout.shapes.values())
        assert TickLayout.from_schema(json.loads(json.dumps(layout.schema(SCHEMA_VERSION)))) == layout
    rows = random_rows(rng, 5)
    cols = LAYOUT.unpack(rows)
    np.testing.assert_array_equal(cols["rot"][3], rows[3, LAYOUT.slices["rot"]].reshape(3, 3))
    assert cols["braking"].dtype == np.int32 and cols["q"].dtype == np.float64
    msg = LAYOUT.encoder()(rows[1])
    assert msg["rot"] == rows[1, LAYOUT.slices["rot"]].reshape(3, 3).tolist() and isinstance(msg["on_time"], bool)


def test_without_a_sink_the_row_is_not_written():
    """Sinks are chosen at setup: with neither --trace nor --record nor --view the tick's row stays blank (its
    writer is a no-op), with --trace only the trace sink runs."""
    from robot_side.link import SolverLink
    from robot_side.loop import RobotLoop
    from robot_side.plants.mujoco_plant import MujocoPlant
    from shared.config import load_config
    from shared.goals import GoalSchedule, fig11_goal
    from shared.arms.fr3 import READY_Q, FR3

    cfg, model = load_config(), FR3()
    link = SolverLink("tcp://127.0.0.1:9", cfg.server.max_message_bytes)  # never used
    try:
        loops = [RobotLoop(cfg, model, MujocoPlant(model, cfg.plant, cfg.robot.period_s), link,
                           GoalSchedule([fig11_goal()]), trace=trace) for trace in (False, True)]
        bare, traced = loops
        assert bare._sinks == [] and traced._sinks == [traced._to_trace]
        traced._allocate_trace(1)
        for loop in loops:
            loop._track(0, 0.0, np.asarray(READY_Q), np.zeros(7), np.ones(7), 0, True)
        np.testing.assert_array_equal(bare._row, bare.layout.blank())
        assert traced._row[traced._col["on_time"]] == 1.0
        np.testing.assert_array_equal(traced._trace_rows[0], traced._row)
        np.testing.assert_array_equal(traced._arrays["tau"], np.ones(7))
    finally:
        link.close()
