"""Every tick on file, in MCAP (https://mcap.dev), which Foxglove opens as it is.

The 1 kHz loop must not pay for the recording: :meth:`Recorder.push` copies one fixed-size row of float64 into a
ring buffer in shared memory (no allocation, no encoding, no lock), and a separate writer process turns the rows
into JSON messages and writes them with the ``mcap`` library (zstd-compressed chunks). Memory is bounded by the
ring; when the writer falls behind by a whole ring, rows are dropped and counted, never queued without bound.

Topics (JSON messages, JSON-schema'd):

- ``/simppi/tick``: one per tick, the fields of robot_side.tick_record's table (time, goal, q, dq, reference
  acceleration, torques, pose and goal, errors, manipulability, dt2 and horizon, round trip and solve time, ESS,
  flags, contacts, world revision, ...); its JSON schema is derived from the table and carries it (names, shapes,
  kinds, units, descriptions) under "x-simppi", and the writer decodes the ring's rows by that schema;
- ``/simppi/ee_pose`` and ``/simppi/goal_pose``: ``foxglove.PoseInFrame`` of the controlled frame (its quaternion
  computed by the writer from ``rot``, every ``pose_every`` ticks) and of the goal when it changes (Foxglove's 3D
  panel draws them);
- ``/simppi/world``: ``foxglove.SceneUpdate`` of the world's obstacles (spheres, boxes, and capsules as a
  cylinder and two spheres), entity id ``obstacle/<id>``, with its kind, size and velocity as metadata; written when
  the world changed or moves, at most every WORLD_EVERY_TICKS ticks (a change shows up to 20 ms late, the state
  the solver gets has it at once), and a deletion for each obstacle removed since the last one;
- ``/simppi/summary``: the run's summary (the loopback JSON's robot part), once at the end;
- with the arm named (``Recorder(arm=...)``; simppi-robot names it), the arm for Foxglove's 3D panel
  (robot_side.arm_scene): ``/robot_description`` (its URDF, once, ``std_msgs/msg/String``-shaped JSON), ``/tf``
  (``foxglove.FrameTransforms``: every link's transform, a tree rooted at ``world``) and ``/joint_states``
  (``foxglove.JointStates``), both every ``pose_every`` ticks, protobuf-encoded with foxglove-sdk's schemas,
  computed by the writer from the tick's q, dq and tau.

Every pose, obstacle and transform is in the frame ``world`` (schema 1-4 named it ``base``), the plant's world, at
whose origin the arm's root link sits.

:func:`read_recording` reads a file back into arrays by the file's own schema (tests, ``simppi-report``); it
reads recordings of schema 1-3 too (their fields under schema 4's names where renamed, LEGACY_NAMES).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from multiprocessing import shared_memory
from pathlib import Path

import numpy as np

from robot_side import tick_record
from robot_side.arm_scene import WORLD_FRAME
from robot_side.tick_record import Field, TickLayout
from shared.errors import SimppiError
from shared.geometry import quat_wxyz_from_rotation
from shared.world import COL_ID, COL_KIND, COL_POS, COL_QUAT, COL_SIZE, COL_VEL, KINDS, ROW, W_MAX, World

SCHEMA_VERSION = 5  # 2: the solver's ESS; 3: arm-obstacle contacts, the world revision, /simppi/world;
# 4: the tick's fields and units come from robot_side.tick_record (the schema carries the table under "x-simppi"),
# named as in the --trace (goal, pos_err, ori_err), with rot, tau_d, fresh; the end-effector quaternion is no longer
# a tick field (/simppi/ee_pose has it, computed by the writer from rot); 5: /robot_description, /tf, /joint_states
# (the arm for Foxglove's 3D panel), every frame named "world" (was "base"); the tick's fields are schema 4's
# The names of fields in recordings of schema 1-3 that schema 4 calls otherwise (read_recording renames them).
LEGACY_NAMES = {"goal_id": "goal", "pos_err_m": "pos_err", "ori_err_rad": "ori_err"}
_HEADER = 5  # int64: head (rows pushed), tail (rows written), closed flag, rows dropped, cut short (the writer's)
CUT_SHORT_EXIT = 3  # the writer's exit status when the file could not take more (a full disk): readable up to there
RESERVE_BYTES = 1 << 20  # kept beside the file while writing, given up when the disk is full, for the file's ending
# The world's ring after the ticks' ring: same header, then snapshots of (t_s, rev, count, W_MAX packed rows).
WORLD_WIDTH = 3 + W_MAX * ROW
WORLD_EVERY_TICKS = 20  # a snapshot at most this often (50 Hz at 1 kHz), when the world changed or moves
OBSTACLE_COLOR = {"r": 0.95, "g": 0.45, "b": 0.1, "a": 0.6}


class RecordingError(SimppiError):
    """A recording could not be written or read."""


class _CutShort(Exception):
    """The recording's file could not take more (the writer stops writing ticks)."""


class _Sink:
    """The writer's file, written a whole batch of records at a time (the mcap Writer writes whole records per
    call): a write that fails (ENOSPC, EFBIG) is taken back (the file truncated to the end of the last whole write),
    so the file always ends on a record boundary and stays readable up to there."""

    def __init__(self, raw) -> None:
        self.raw = raw
        self.good = 0
        self.error: OSError | None = None

    def write(self, data) -> int:
        if self.error is not None:
            raise _CutShort
        view = memoryview(data).cast("B")
        done = 0
        try:
            while done < len(view):
                n = self.raw.write(view[done:])
                if not n:
                    raise OSError(28, "No space left on device (a write wrote nothing)")
                done += n
        except OSError as exc:
            self.error = exc
            self.raw.truncate(self.good)
            self.raw.seek(self.good)
            raise _CutShort from exc
        self.good += done
        return done

    def tell(self) -> int:
        return self.good

    def flush(self) -> None:
        pass


def _ending_summary(path: str, orphaned: bool, tail: int, header, w_header, world_tail: int) -> dict | None:
    """The summary to store at the file's end: the robot's (from PATH.summary.json, which it writes before
    closing), or a note that it died, with the recording's own counts."""
    summary = None
    summary_path = Path(path + ".summary.json")
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        summary_path.unlink()
    if summary is None and orphaned:
        summary = {"aborted": "the robot process ended without closing the recording (killed?)"}
    if summary is not None:
        summary["recording"] = {"rows_written": tail, "rows_dropped": int(header[3]), "world_snapshots": world_tail,
                                "world_snapshots_dropped": int(w_header[3]), "cut_short": None}
    return summary


def _finish_cut_short(sink: _Sink, summary_channel: int, summary: dict, t_ns: int) -> bool:
    """End a file cut short so that any MCAP reader opens it: the summary (its schema and channel again, then the
    message, outside chunks), DataEnd, and a footer without a summary section. False if even that did not fit."""
    from mcap.records import Channel, DataEnd, Footer, Message, Schema
    from mcap.data_stream import RecordBuilder
    from mcap.writer import MCAP0_MAGIC

    b = RecordBuilder()
    Schema(id=summary_channel, data=json.dumps({"type": "object"}).encode(), encoding="jsonschema",
           name="simppi.Summary").write(b)
    Channel(id=summary_channel, topic="/simppi/summary", message_encoding="json", metadata={},
            schema_id=summary_channel).write(b)
    Message(channel_id=summary_channel, log_time=t_ns, publish_time=t_ns, sequence=0,
            data=json.dumps(summary).encode()).write(b)
    DataEnd(0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    sink.error = None
    try:
        sink.write(b.end() + MCAP0_MAGIC)
        return True
    except _CutShort:
        return False


_SCHEMA_POSE = {
    "title": "foxglove.PoseInFrame", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {
            "position": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
            "orientation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}}},
    },
}


_SCHEMA_SCENE = {"title": "foxglove.SceneUpdate", "type": "object", "properties": {
    "deletions": {"type": "array", "items": {"type": "object", "properties": {
        "timestamp": {"type": "object"}, "type": {"type": "integer"}, "id": {"type": "string"}}}},
    "entities": {"type": "array", "items": {"type": "object", "properties": {
        "timestamp": {"type": "object"}, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": {"type": "object"}, "frame_locked": {"type": "boolean"}, "metadata": {"type": "array"},
        "arrows": {"type": "array"}, "cubes": {"type": "array"}, "spheres": {"type": "array"},
        "cylinders": {"type": "array"}, "lines": {"type": "array"}, "triangles": {"type": "array"},
        "texts": {"type": "array"}, "models": {"type": "array"}}}}}}


# /robot_description: the shape of ROS's std_msgs/msg/String, which Foxglove's 3D panel loads a URDF from
_SCHEMA_STRING = {"title": "std_msgs/msg/String", "type": "object", "properties": {"data": {"type": "string"}}}


class _ArmChannels:
    """The writer's side of the arm for Foxglove's 3D panel (robot_side.arm_scene): /robot_description once, then
    /tf and /joint_states from a row's q, dq and tau."""

    def __init__(self, writer, arm: dict, t0_ns: int, layout: TickLayout) -> None:
        from robot_side.arm_scene import ArmScene, foxglove_schema

        if arm.get("arm_file"):  # a user's arm: this process registers it from the same file
            from shared.arms import register_arm_file

            register_arm_file(arm["arm_file"])
        self.scene = ArmScene(arm["robot"], arm.get("limits", ""))
        if len(self.scene.joints) != layout.dof:
            raise RecordingError(f"the arm {arm['robot']} has {len(self.scene.joints)} joints, the ticks "
                                 f"{layout.dof}")
        self.writer, col = writer, layout.slices
        self.q, self.dq, self.tau = col["q"], col["dq"], col["tau"]
        desc = writer.register_channel("/robot_description", "json", writer.register_schema(
            "std_msgs/msg/String", "jsonschema", json.dumps(_SCHEMA_STRING).encode()))
        self.tf = writer.register_channel("/tf", "protobuf", writer.register_schema(
            *foxglove_schema("FrameTransforms")))
        self.js = writer.register_channel("/joint_states", "protobuf", writer.register_schema(
            *foxglove_schema("JointStates")))
        writer.add_message(desc, log_time=t0_ns, publish_time=t0_ns, sequence=0,
                           data=json.dumps({"data": self.scene.urdf}).encode())

    def write(self, t_ns: int, seq: int, row: np.ndarray) -> None:
        q = row[self.q]
        self.writer.add_message(self.tf, log_time=t_ns, publish_time=t_ns, sequence=seq,
                                data=self.scene.frame_transforms(t_ns, q))
        self.writer.add_message(self.js, log_time=t_ns, publish_time=t_ns, sequence=seq,
                                data=self.scene.joint_states(t_ns, q, row[self.dq], row[self.tau]))


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _rotate(q_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion (w, x, y, z)."""
    w, u = q_wxyz[0], q_wxyz[1:]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def scene_update(t_ns: int, rows: np.ndarray, previous_ids: set[int]) -> tuple[dict, set[int]]:
    """The foxglove.SceneUpdate of the obstacles in packed ``rows`` (shared.world) at ``t_ns``, with a deletion for
    each id of ``previous_ids`` no longer present; returns (message, the ids now present)."""
    entities, ids = [], set()
    for r in rows:
        oid, kind = int(r[COL_ID]), KINDS[int(r[COL_KIND])]
        ids.add(oid)
        pos, quat, size, vel = r[COL_POS], r[COL_QUAT], r[COL_SIZE], r[COL_VEL]

        def pose(p, q=quat):
            return {"position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
                    "orientation": {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}}

        ent = {"timestamp": _stamp(t_ns), "frame_id": WORLD_FRAME, "id": f"obstacle/{oid}", "lifetime": _stamp(0),
               "frame_locked": False,
               "metadata": [{"key": "kind", "value": kind}, {"key": "size_m", "value": json.dumps(size.tolist())},
                            {"key": "velocity_m_s", "value": json.dumps(vel.tolist())}],
               "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [], "texts": [],
               "models": []}
        if kind == "sphere":
            d = 2.0 * float(size[0])
            ent["spheres"].append({"pose": pose(pos), "size": {"x": d, "y": d, "z": d}, "color": OBSTACLE_COLOR})
        elif kind == "box":
            ent["cubes"].append({"pose": pose(pos), "size": {k: 2.0 * float(v) for k, v in zip("xyz", size,
                                                                                               strict=True)},
                                 "color": OBSTACLE_COLOR})
        else:  # a capsule: the cylinder of its segment and a sphere at each end
            radius, half = float(size[0]), float(size[1])
            ent["cylinders"].append({"pose": pose(pos), "size": {"x": 2 * radius, "y": 2 * radius, "z": 2 * half},
                                     "bottom_scale": 1.0, "top_scale": 1.0, "color": OBSTACLE_COLOR})
            axis = _rotate(quat, np.array([0.0, 0.0, half]))
            for end in (pos + axis, pos - axis):
                ent["spheres"].append({"pose": pose(end), "size": {"x": 2 * radius, "y": 2 * radius,
                                                                   "z": 2 * radius}, "color": OBSTACLE_COLOR})
        entities.append(ent)
    deletions = [{"timestamp": _stamp(t_ns), "type": 0, "id": f"obstacle/{oid}"} for oid in sorted(previous_ids - ids)]
    return {"deletions": deletions, "entities": entities}, ids


def _pose(t_ns: int, pos, quat_wxyz) -> dict:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return {"timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}, "frame_id": WORLD_FRAME,
            "pose": {"position": {"x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2])},
                     "orientation": {"x": x, "y": y, "z": z, "w": w}}}


class _WorldDrain:
    """The writer's side of the world ring: each snapshot becomes one /simppi/world SceneUpdate."""

    def __init__(self, writer, channel: int, header: np.ndarray, rows: np.ndarray, t0_ns: int) -> None:
        self.writer, self.channel, self.header, self.rows, self.t0_ns = writer, channel, header, rows, t0_ns
        self.tail = 0
        self.ids: set[int] = set()

    def drain(self) -> None:
        capacity = len(self.rows)
        while capacity and self.tail < int(self.header[0]):
            snap = self.rows[self.tail % capacity].copy()
            self.header[1] = self.tail + 1  # the slot may be reused from here on
            t_ns = self.t0_ns + int(round(snap[0] * 1e9))
            msg, self.ids = scene_update(t_ns, snap[3:].reshape(W_MAX, ROW)[:int(snap[2])], self.ids)
            self.writer.add_message(self.channel, log_time=t_ns, publish_time=t_ns, sequence=self.tail,
                                    data=json.dumps(msg).encode())
            self.tail += 1


def _writer_main(path: str, shm_name: str, capacity: int, t0_ns: int, metadata: dict, pose_every: int,
                 parent_pid: int, world_capacity: int, schema: str, arm: dict | None = None) -> None:
    """The writer process: drain the ring into the MCAP file until the producer closes it.

    ``schema`` is the /simppi/tick JSON schema (TickLayout.schema): it is stored in the file as it is, and the rows
    are decoded by the layout built from it (TickLayout.from_schema), so the file describes exactly what it holds.
    ``arm`` ({"robot", "limits"} and, for a user's arm, "arm_file", or None): the arm whose /robot_description, /tf
    and /joint_states it writes (_ArmChannels).

    It ignores SIGINT and SIGTERM (a Ctrl-C reaches the whole process group): only its parent ends it, by closing
    the ring. If the parent dies without closing it (SIGKILL), the writer notices (its parent id changes), writes
    what the ring holds, finishes a readable file with a summary saying so, removes the shared memory and exits.

    It runs at the lowest CPU priority (nice 19): on a small machine it must not take time from the loop or the
    solver; the ring absorbs the delay (rows are dropped, and counted, only when it falls a whole ring behind)."""
    import os

    from mcap.writer import CompressionType, Writer

    try:
        os.nice(19)
    except OSError:
        pass

    shm = shared_memory.SharedMemory(name=shm_name)
    try:  # the producer owns (and unlinks) the segment; Python < 3.13 would also track it here
        from multiprocessing import resource_tracker

        resource_tracker.unregister(shm._name, "shared_memory")
    except (ImportError, AttributeError, KeyError):
        pass
    layout = TickLayout.from_schema(json.loads(schema))
    encode, col = layout.encoder(), layout.slices
    t_col = layout.columns["t_s"]
    ee = "pos" in col and layout.shapes.get("rot") == (3, 3)  # the poses for Foxglove's 3D panel, when recorded
    goal_cols = (col["goal_pos"], col["goal_quat_wxyz"]) if {"goal_pos", "goal_quat_wxyz"} <= col.keys() else None
    quat = np.zeros(4)
    header = np.ndarray((_HEADER,), dtype=np.int64, buffer=shm.buf)
    rows = np.ndarray((capacity, layout.width), dtype=np.float64, buffer=shm.buf, offset=_HEADER * 8)
    w_offset = (_HEADER + capacity * layout.width) * 8
    w_header = np.ndarray((_HEADER,), dtype=np.int64, buffer=shm.buf, offset=w_offset)
    w_rows = np.ndarray((world_capacity, WORLD_WIDTH), dtype=np.float64, buffer=shm.buf, offset=w_offset + _HEADER * 8)
    summary: dict | None = None
    reserve = Path(path + ".reserve")
    try:  # room for the file's ending should the disk fill up (given up only then)
        with open(reserve, "wb") as r:
            os.posix_fallocate(r.fileno(), 0, RESERVE_BYTES)
    except (OSError, AttributeError):
        reserve.unlink(missing_ok=True)
    tail = 0
    orphaned = cut_short = False
    world = None
    with open(path, "wb", buffering=0) as f:
        sink = _Sink(f)
        try:
            w = Writer(sink, compression=CompressionType.ZSTD)
            w.start(profile="", library=f"simppi recording v{SCHEMA_VERSION}")
            w.add_metadata("simppi", {k: str(v) for k, v in metadata.items()})
            tick_ch = w.register_channel("/simppi/tick", "json", w.register_schema(
                "simppi.Tick", "jsonschema", schema.encode()))
            pose_schema = w.register_schema("foxglove.PoseInFrame", "jsonschema", json.dumps(_SCHEMA_POSE).encode())
            ee_ch = w.register_channel("/simppi/ee_pose", "json", pose_schema)
            goal_ch = w.register_channel("/simppi/goal_pose", "json", pose_schema)
            sum_schema = w.register_schema("simppi.Summary", "jsonschema", json.dumps({"type": "object"}).encode())
            sum_ch = w.register_channel("/simppi/summary", "json", sum_schema)
            world_ch = w.register_channel("/simppi/world", "json", w.register_schema(
                "foxglove.SceneUpdate", "jsonschema", json.dumps(_SCHEMA_SCENE).encode()))
            world = _WorldDrain(w, world_ch, w_header, w_rows, t0_ns)
            arm_channels = _ArmChannels(w, arm, t0_ns, layout) if arm else None
            last_goal = None
            while True:
                head, closed = int(header[0]), int(header[2])
                while tail < head:
                    row = rows[tail % capacity].copy()
                    header[1] = tail + 1  # the slot may be reused from here on
                    t_ns = t0_ns + int(round(row[t_col] * 1e9))
                    w.add_message(tick_ch, log_time=t_ns, publish_time=t_ns, sequence=tail,
                                  data=json.dumps(encode(row)).encode())
                    if ee and tail % pose_every == 0:
                        quat_wxyz_from_rotation(row[col["rot"]], quat)
                        w.add_message(ee_ch, log_time=t_ns, publish_time=t_ns, sequence=tail, data=json.dumps(
                            _pose(t_ns, row[col["pos"]], quat)).encode())
                    if arm_channels is not None and tail % pose_every == 0:
                        arm_channels.write(t_ns, tail, row)
                    goal = tuple(row[goal_cols[0]]) + tuple(row[goal_cols[1]]) if goal_cols else None
                    if goal != last_goal:
                        w.add_message(goal_ch, log_time=t_ns, publish_time=t_ns, sequence=tail, data=json.dumps(
                            _pose(t_ns, goal[:3], goal[3:])).encode())
                        last_goal = goal
                    tail += 1
                world.drain()
                if closed and tail >= int(header[0]):
                    world.drain()
                    break
                if parent_pid and os.getppid() != parent_pid:  # orphaned: the producer died without closing
                    orphaned = True
                    if tail >= int(header[0]):
                        break
                    continue
                time.sleep(0.002)
            summary = _ending_summary(path, orphaned, tail, header, w_header, world.tail)
            if summary is not None:
                t_end = t0_ns + int(round(rows[(tail - 1) % capacity][t_col] * 1e9)) if tail else t0_ns
                w.add_message(sum_ch, log_time=t_end, publish_time=t_end, sequence=0,
                              data=json.dumps(summary).encode())
            w.finish()
        except _CutShort:  # the disk is full: stop, give up the reserve, end the file readably and say so
            cut_short = True
            header[4] = 1
            reserve.unlink(missing_ok=True)
            print(f"simppi recording: {path} cut short after {sink.good} bytes ({sink.error}); it is readable up "
                  "to there", file=sys.stderr, flush=True)
            while not int(header[2]) and not (parent_pid and os.getppid() != parent_pid):
                header[1] = int(header[0])  # rows from here on are dropped: keep the producer from waiting
                time.sleep(0.01)
            summary = _ending_summary(path, orphaned, tail, header, w_header, world.tail if world else 0) or {}
            cut = summary.setdefault("recording", {})
            cut["cut_short"] = f"{sink.error}"
            # the rows handed to the file's writer before the cut; those of its last chunk never reached the file
            # (read_recording counts the rows that did)
            cut["rows_encoded_before_cut"], cut["rows_written"] = tail, None
            _finish_cut_short(sink, 1 << 15, summary, t0_ns)
    reserve.unlink(missing_ok=True)
    del header, rows, w_header, w_rows, world
    shm.close()
    if orphaned:  # the producer would have unlinked it
        try:
            shared_memory.SharedMemory(name=shm_name).unlink()
        except (FileNotFoundError, OSError):
            pass
    if cut_short:
        sys.exit(CUT_SHORT_EXIT)


@dataclass
class RecorderStats:
    pushed: int
    dropped: int


class Recorder:
    """Producer side: :meth:`open` with the tick layout (RobotLoop does), ``push`` one row per tick,
    ``close(summary)`` flushes and waits for the writer.

    Args:
        path: the .mcap file to write (its folder is created, the file checked writable here).
        capacity: ring rows (bounded memory: capacity x layout.width x 8 bytes); 16384 = 16 s of ticks.
        metadata: strings stored in the file's "simppi" metadata record (mode, plant, config...).
        pose_every: write the end-effector pose every this many ticks (the 3D view needs less than 1 kHz).
        world_capacity: world snapshots the ring holds (each 3 + W_MAX x 15 float64, 7.7 KB; 256: 2 MB).
        layout: the rows' robot_side.tick_record.TickLayout; given here, the recorder opens at once.
        arm: the arm's name in shared.arms (``model.robot``): the writer adds /robot_description, /tf and
            /joint_states (every ``pose_every`` ticks) for Foxglove's 3D panel; None: none of them.
        limits: the arm's limit set (``model.limits``; "" = its default), for the URDF's limits.
        arm_file: the arm file of a user's arm (``model.arm``), which the writer process registers too.
    """

    def __init__(self, path: str | Path, capacity: int = 16384, metadata: dict | None = None,
                 pose_every: int = 10, world_capacity: int = 256, layout: TickLayout | None = None,
                 arm: str | None = None, limits: str = "", arm_file: str = "") -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.open("wb").close()
        except OSError as exc:
            raise RecordingError(f"cannot write the recording {self.path}: {exc}") from exc
        self.capacity = int(capacity)
        self.world_capacity = int(world_capacity)
        self.metadata = {k: str(v) for k, v in (metadata or {}).items()}
        self.pose_every = max(1, int(pose_every))
        self.arm = {"robot": arm, "limits": limits, **({"arm_file": arm_file} if arm_file else {})} if arm else None
        self.layout: TickLayout | None = None
        self._proc: subprocess.Popen | None = None
        self._head = 0
        self._dropped = 0
        if layout is not None:
            self.open(layout)

    def open(self, layout: TickLayout) -> None:
        """Allocate the ring for rows of ``layout`` and start the writer process with the layout's schema."""
        if self.layout is not None:
            if layout != self.layout:
                raise RecordingError(f"the recording {self.path} is open for another tick layout")
            return
        if "t_s" not in layout.columns or layout.shapes["t_s"]:
            raise RecordingError(f"the recording {self.path} needs a scalar t_s field in the tick layout (each "
                                 "message's time)")
        if self.arm is not None:  # the writer's /tf and /joint_states take the arm's joints from the row
            from shared.arms import arm_description

            dof = arm_description(self.arm["robot"]).dof
            if dof != layout.dof:
                raise RecordingError(f"the recording {self.path} is for the arm {self.arm['robot']} ({dof} joints), "
                                     f"the tick layout has {layout.dof}")
        self.layout = layout
        width = layout.width
        self._shm = shared_memory.SharedMemory(create=True, size=(2 * _HEADER + self.capacity * width
                                                                  + self.world_capacity * WORLD_WIDTH) * 8)
        self._header = np.ndarray((_HEADER,), dtype=np.int64, buffer=self._shm.buf)
        self._header[:] = 0
        self._rows = np.ndarray((self.capacity, width), dtype=np.float64, buffer=self._shm.buf, offset=_HEADER * 8)
        w_offset = (_HEADER + self.capacity * width) * 8
        self._w_header = np.ndarray((_HEADER,), dtype=np.int64, buffer=self._shm.buf, offset=w_offset)
        self._w_header[:] = 0
        self._w_rows = np.ndarray((self.world_capacity, WORLD_WIDTH), dtype=np.float64, buffer=self._shm.buf,
                                  offset=w_offset + _HEADER * 8)
        self._w_head = 0
        self._w_dropped = 0
        self._w_last_k: int | None = None  # tick of the last snapshot
        self._w_last_rev = -1
        root = str(Path(__file__).resolve().parents[1])
        import os
        import signal
        import threading

        # The writer must not die of a Ctrl-C meant for the robot (the whole process group gets it): it starts
        # with SIGINT and SIGTERM ignored (inherited through exec; it also ignores them itself), and ends only
        # when this process closes the ring or dies.
        main = threading.current_thread() is threading.main_thread()
        saved = [(sig, signal.signal(sig, signal.SIG_IGN)) for sig in (signal.SIGINT, signal.SIGTERM)] if main else []
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "robot_side.recording", str(self.path),
                                           self._shm.name, str(self.capacity), str(time.time_ns()),
                                           str(self.pose_every), json.dumps(self.metadata), str(os.getpid()),
                                           str(self.world_capacity), json.dumps(layout.schema(SCHEMA_VERSION)),
                                           json.dumps(self.arm)],
                                          cwd=root, stdin=subprocess.DEVNULL)
        finally:
            for sig, handler in saved:
                signal.signal(sig, handler)

    def push(self, row: np.ndarray) -> None:
        """Copy ``row`` (one tick, ``layout.width`` float64) into the ring, or count it dropped if the writer is a
        whole ring behind."""
        if self._head - int(self._header[1]) >= self.capacity:
            self._dropped += 1
            self._header[3] = self._dropped
            return
        self._rows[self._head % self.capacity] = row
        self._head += 1
        self._header[0] = self._head

    def world_tick(self, k: int, t_s: float, world: World) -> None:
        """Snapshot the world into its ring when due: at the first tick, then when it changed (a new revision) or
        moves, at most every WORLD_EVERY_TICKS ticks. A full ring drops the snapshot (counted)."""
        last = self._w_last_k
        if last is not None and (k - last < WORLD_EVERY_TICKS or (world.rev == self._w_last_rev
                                                                   and not world.moving)):
            return
        self._w_last_k, self._w_last_rev = k, world.rev
        if self._w_head - int(self._w_header[1]) >= self.world_capacity:
            self._w_dropped += 1
            self._w_header[3] = self._w_dropped
            return
        snap = self._w_rows[self._w_head % self.world_capacity]
        n = world.count
        snap[0], snap[1], snap[2] = t_s, world.rev, n
        snap[3:3 + n * ROW] = world.rows[:n].reshape(-1)
        self._w_head += 1
        self._w_header[0] = self._w_head

    def stats(self) -> RecorderStats:
        return RecorderStats(self._head, self._dropped)

    def close(self, summary: dict | None = None, timeout_s: float = 120.0) -> RecorderStats:
        """Mark the ring closed, let the writer drain it and finish the file; ``summary`` is stored too."""
        if self._proc is None:
            return self.stats()
        unsaved = None
        if summary is not None:
            try:  # for the writer to store at the file's end
                Path(str(self.path) + ".summary.json").write_text(json.dumps(summary, default=_jsonable))
            except OSError as exc:  # a full disk: the file still ends readably, without the summary
                unsaved = exc
        self._header[2] = 1
        try:
            code = self._proc.wait(timeout_s)
            alive = False
        except subprocess.TimeoutExpired:
            self._proc.kill()
            code, alive = None, True
        self._proc = None
        del self._header, self._rows, self._w_header, self._w_rows
        self._shm.close()
        self._shm.unlink()
        if code == CUT_SHORT_EXIT:
            raise RecordingError(f"the recording {self.path} was cut short: the file could not take more (a full "
                                 "disk?); it is readable up to where it stopped, and its summary says so")
        if alive or code != 0:
            raise RecordingError(f"the recording writer for {self.path} failed (exit code {code})")
        if unsaved is not None:
            raise RecordingError(f"the recording {self.path} is complete but its summary could not be saved: "
                                 f"{unsaved}")
        return RecorderStats(self._head, self._dropped)


def _jsonable(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(type(obj).__name__)


def _legacy_layout(schema: dict) -> tuple[TickLayout, dict[str, str]]:
    """The layout of a schema 1-3 /simppi/tick schema (no "x-simppi" table: the JSON types and item counts tell the
    fields), under schema 4's names, units and descriptions where schema 4 has the field; and {new name: the key
    in its messages}."""
    known = {f.name: f for f in tick_record.FIELDS}
    fields, keys = [], {}
    for key, prop in schema["properties"].items():
        name = LEGACY_NAMES.get(key, key)
        kind = {"boolean": "bool", "integer": "int"}.get(prop.get("type") if isinstance(prop.get("type"), str)
                                                          else "", "float")
        width = int(prop["maxItems"]) if prop.get("type") == "array" else 1
        ref = known.get(name)
        unit, doc = (ref.unit, ref.doc) if ref is not None else LEGACY_FIELDS.get(name, ("", ""))
        fields.append(Field(name, width, unit, doc, kind))
        keys[name] = key
    dof = int(schema["properties"]["q"]["maxItems"])
    return TickLayout(dof, fields), keys


LEGACY_FIELDS = {"quat_wxyz": ("", "orientation of the controlled frame, unit quaternion (w, x, y, z)")}


def read_recording(path: str | Path) -> dict:
    """A recording as {"ticks": {field: float64 array (n, *shape)}, "fields": {field: {"shape", "kind", "unit",
    "doc"}}, "schema_version": int, "goals": [(t_ns, pose)], "summary": dict | None, "metadata": dict,
    "world": [(t_ns, foxglove.SceneUpdate dict)]}.

    The fields are those of the file's own /simppi/tick schema (schema 4: the table it was written with; schema
    1-3: read from their JSON types, renamed to schema 4's names by LEGACY_NAMES)."""
    import struct

    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader

    TOPICS = ["/simppi/tick", "/simppi/goal_pose", "/simppi/summary", "/simppi/world"]

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"no recording at {path}")
    layout, keys, cols = None, {}, {}
    goals, summary, metadata, world, version = [], None, {}, [], None

    def use(schema_data: bytes) -> None:
        nonlocal layout, keys, cols
        schema = json.loads(schema_data)
        if "x-simppi" in schema:
            layout = TickLayout.from_schema(schema)
            keys = {name: name for name in layout.shapes}
        else:
            layout, keys = _legacy_layout(schema)
        cols = {name: [] for name in layout.shapes}

    def messages(f):
        """The file's messages in order: indexed, or for a file without its index (cut short, or a writer
        killed mid-write) read straight through, up to its last whole record."""
        try:
            yield from make_reader(f).iter_messages(topics=TOPICS)
            return
        except (McapError, ValueError, KeyError, struct.error):
            pass
        layout_reset()
        f.seek(0)
        try:
            for schema, channel, message in NonSeekingReader(f).iter_messages(topics=TOPICS, log_time_order=False):
                yield schema, channel, message
        except (McapError, ValueError, KeyError, struct.error):  # the last record is not whole: stop there
            return

    def layout_reset() -> None:
        nonlocal layout, goals, summary, world
        layout, goals, summary, world = None, [], None, []

    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            library = reader.get_header().library
            if library.startswith("simppi recording v"):
                version = int(library.rsplit("v", 1)[1])
            try:
                for record in reader.iter_metadata():
                    if record.name == "simppi":
                        metadata = dict(record.metadata)
            except (McapError, ValueError, KeyError, struct.error):  # no index: read straight through
                f.seek(0)
                try:
                    for record in NonSeekingReader(f).iter_metadata():
                        if record.name == "simppi":
                            metadata = dict(record.metadata)
                except (McapError, ValueError, KeyError, struct.error):
                    pass
            f.seek(0)
            for schema, channel, message in messages(f):
                data = json.loads(message.data)
                if channel.topic == "/simppi/tick":
                    if layout is None:
                        use(schema.data)
                    for name, values in cols.items():
                        v = data.get(keys[name])
                        values.append(np.nan if v is None else v)
                elif channel.topic == "/simppi/goal_pose":
                    goals.append((message.log_time, data["pose"]))
                elif channel.topic == "/simppi/world":
                    world.append((message.log_time, data))
                else:
                    summary = data
            if layout is None:  # no tick at all: the schema from the file's summary section, if it has one
                f.seek(0)
                try:
                    found_in = make_reader(f).get_summary() or _NoSummary
                except (McapError, ValueError, KeyError, struct.error):  # cut short before any tick
                    found_in = _NoSummary
                found = [sc for sc in found_in.schemas.values() if sc.name == "simppi.Tick"]
                if found:
                    use(found[0].data)
    except (OSError, ValueError, KeyError, TypeError, SimppiError, McapError) as exc:
        raise RecordingError(f"{path} is not a readable simppi recording: {exc}") from exc
    ticks = {}
    for name, values in cols.items():
        ticks[name] = np.asarray(values, dtype=np.float64).reshape(len(values), *layout.shapes[name])
    fields = ({f.name: {"shape": layout.shapes[f.name], "kind": f.kind, "unit": f.unit, "doc": f.doc}
               for f in layout.fields} if layout is not None else {})
    return {"ticks": ticks, "fields": fields, "schema_version": version, "goals": goals, "summary": summary,
            "metadata": metadata, "world": world}


class _NoSummary:
    schemas: dict = {}


if __name__ == "__main__":  # the writer process (started by Recorder)
    import signal as _signal

    _signal.signal(_signal.SIGINT, _signal.SIG_IGN)
    _signal.signal(_signal.SIGTERM, _signal.SIG_IGN)
    _path, _shm_name, _capacity, _t0, _pose_every, _meta, _parent, _world_capacity, _schema, _arm = sys.argv[1:11]
    _writer_main(_path, _shm_name, int(_capacity), int(_t0), json.loads(_meta), int(_pose_every), int(_parent),
                 int(_world_capacity), _schema, json.loads(_arm))
