"""Every tick on file, in MCAP (https://mcap.dev), which Foxglove opens as it is.

The 1 kHz loop must not pay for the recording: :meth:`Recorder.push` copies one fixed-size row of float64 into a
ring buffer in shared memory (no allocation, no encoding, no lock), and a separate writer process turns the rows
into JSON messages and writes them with the ``mcap`` library (zstd-compressed chunks). Memory is bounded by the
ring; when the writer falls behind by a whole ring, rows are dropped and counted, never queued without bound.

Topics (JSON messages, JSON-schema'd):

- ``/simppi/tick``: one per tick: time, goal id, q, dq, reference acceleration, torque, position and orientation
  errors, manipulability, dt2 and horizon of the command in force, robot round-trip time and solver solve time of
  the command received this tick, on-time/braking flags, contacts;
- ``/simppi/ee_pose`` and ``/simppi/goal_pose``: ``foxglove.PoseInFrame`` of the controlled frame and the goal
  (Foxglove's 3D panel draws them);
- ``/simppi/summary``: the run's summary (the loopback JSON's robot part), once at the end.

:func:`read_recording` reads a file back into arrays (tests, ``simppi-report``).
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

from shared.errors import SimppiError

SCHEMA_VERSION = 2  # 2: the solver's ESS per tick
DOF = 7
# Row layout: name -> width. The order is the ring's column order.
FIELDS: tuple[tuple[str, int], ...] = (
    ("t_s", 1), ("goal_id", 1), ("q", DOF), ("dq", DOF), ("ddq_ref", DOF), ("tau", DOF), ("pos", 3),
    ("quat_wxyz", 4), ("goal_pos", 3), ("goal_quat_wxyz", 4), ("pos_err_m", 1), ("ori_err_rad", 1),
    ("manipulability", 1), ("dt2_s", 1), ("horizon_s", 1), ("rtt_us", 1), ("solve_us", 1), ("ess", 1),
    ("on_time", 1), ("braking", 1), ("contacts", 1),
)
SLICES: dict[str, slice] = {}
_o = 0
for _name, _w in FIELDS:
    SLICES[_name] = slice(_o, _o + _w)
    _o += _w
WIDTH = _o
# The per-tick scalars after the vectors, consecutive in FIELDS: the loop writes them in one assignment.
TAIL_SCALARS = slice(SLICES["pos_err_m"].start, SLICES["contacts"].stop)
SCALARS = {name for name, w in FIELDS if w == 1}
INTS = {"goal_id", "contacts"}
OPTIONAL = {"ess"}  # absent from schema-1 recordings: read as NaN
BOOLS = {"on_time", "braking"}
_HEADER = 4  # int64: head (rows pushed), tail (rows written), closed flag, rows dropped


class RecordingError(SimppiError):
    """A recording could not be written or read."""


def _schema_tick() -> dict:
    props = {}
    for name, w in FIELDS:
        if name in BOOLS:
            props[name] = {"type": "boolean"}
        elif name in INTS:
            props[name] = {"type": "integer"}
        elif w == 1:
            props[name] = {"type": ["number", "null"]}
        else:
            props[name] = {"type": "array", "items": {"type": "number"}, "minItems": w, "maxItems": w}
    return {"title": "simppi.Tick", "type": "object", "properties": props}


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


def row_to_message(row: np.ndarray) -> dict:
    """One ring row as the /simppi/tick JSON message (non-finite numbers become null)."""
    out = {}
    for name, _ in FIELDS:
        v = row[SLICES[name]]
        if name in BOOLS:
            out[name] = bool(v[0] > 0.5)
        elif name in INTS:
            out[name] = int(v[0])
        elif name in SCALARS:
            out[name] = float(v[0]) if np.isfinite(v[0]) else None
        else:
            out[name] = [float(x) for x in v]
    return out


def _pose(t_ns: int, pos, quat_wxyz) -> dict:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return {"timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}, "frame_id": "base",
            "pose": {"position": {"x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2])},
                     "orientation": {"x": x, "y": y, "z": z, "w": w}}}


def _writer_main(path: str, shm_name: str, capacity: int, t0_ns: int, metadata: dict, pose_every: int,
                 parent_pid: int = 0) -> None:
    """The writer process: drain the ring into the MCAP file until the producer closes it.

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
    header = np.ndarray((_HEADER,), dtype=np.int64, buffer=shm.buf)
    rows = np.ndarray((capacity, WIDTH), dtype=np.float64, buffer=shm.buf, offset=_HEADER * 8)
    summary: dict | None = None
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"simppi recording v{SCHEMA_VERSION}")
        w.add_metadata("simppi", {k: str(v) for k, v in metadata.items()})
        tick_ch = w.register_channel("/simppi/tick", "json", w.register_schema(
            "simppi.Tick", "jsonschema", json.dumps(_schema_tick()).encode()))
        pose_schema = w.register_schema("foxglove.PoseInFrame", "jsonschema", json.dumps(_SCHEMA_POSE).encode())
        ee_ch = w.register_channel("/simppi/ee_pose", "json", pose_schema)
        goal_ch = w.register_channel("/simppi/goal_pose", "json", pose_schema)
        sum_ch = w.register_channel("/simppi/summary", "json", w.register_schema(
            "simppi.Summary", "jsonschema", json.dumps({"type": "object"}).encode()))
        tail = 0
        last_goal = None
        orphaned = False
        while True:
            head, closed = int(header[0]), int(header[2])
            while tail < head:
                row = rows[tail % capacity].copy()
                header[1] = tail + 1  # the slot may be reused from here on
                t_ns = t0_ns + int(round(row[0] * 1e9))
                w.add_message(tick_ch, log_time=t_ns, publish_time=t_ns, sequence=tail,
                              data=json.dumps(row_to_message(row)).encode())
                if tail % pose_every == 0:
                    w.add_message(ee_ch, log_time=t_ns, publish_time=t_ns, sequence=tail, data=json.dumps(
                        _pose(t_ns, row[SLICES["pos"]], row[SLICES["quat_wxyz"]])).encode())
                goal = tuple(row[SLICES["goal_pos"]]) + tuple(row[SLICES["goal_quat_wxyz"]])
                if goal != last_goal:
                    w.add_message(goal_ch, log_time=t_ns, publish_time=t_ns, sequence=tail, data=json.dumps(
                        _pose(t_ns, goal[:3], goal[3:])).encode())
                    last_goal = goal
                tail += 1
            if closed and tail >= int(header[0]):
                break
            if parent_pid and os.getppid() != parent_pid:  # orphaned: the producer died without closing
                orphaned = True
                if tail >= int(header[0]):
                    break
                continue
            time.sleep(0.002)
        summary_path = Path(path + ".summary.json")
        if summary_path.exists():
            summary = json.loads(summary_path.read_text())
            summary_path.unlink()
        if summary is None and orphaned:
            summary = {"aborted": "the robot process ended without closing the recording (killed?)"}
        if summary is not None:
            summary["recording"] = {"rows_written": tail, "rows_dropped": int(header[3])}
            t_end = t0_ns + int(round(rows[(tail - 1) % capacity][0] * 1e9)) if tail else t0_ns
            w.add_message(sum_ch, log_time=t_end, publish_time=t_end, sequence=0, data=json.dumps(summary).encode())
        w.finish()
    del header, rows
    shm.close()
    if orphaned:  # the producer would have unlinked it
        try:
            shared_memory.SharedMemory(name=shm_name).unlink()
        except (FileNotFoundError, OSError):
            pass


@dataclass
class RecorderStats:
    pushed: int
    dropped: int


class Recorder:
    """Producer side: ``push`` one row per tick; ``close(summary)`` flushes and waits for the writer.

    Args:
        path: the .mcap file to write (its folder is created).
        capacity: ring rows (bounded memory: capacity x WIDTH x 8 bytes); 16384 = 16 s of ticks.
        metadata: strings stored in the file's "simppi" metadata record (mode, plant, config...).
        pose_every: write the end-effector pose every this many ticks (the 3D view needs less than 1 kHz).
    """

    def __init__(self, path: str | Path, capacity: int = 16384, metadata: dict | None = None,
                 pose_every: int = 10) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.open("wb").close()
        except OSError as exc:
            raise RecordingError(f"cannot write the recording {self.path}: {exc}") from exc
        self.capacity = int(capacity)
        self._shm = shared_memory.SharedMemory(create=True, size=(_HEADER + self.capacity * WIDTH) * 8)
        self._header = np.ndarray((_HEADER,), dtype=np.int64, buffer=self._shm.buf)
        self._header[:] = 0
        self._rows = np.ndarray((self.capacity, WIDTH), dtype=np.float64, buffer=self._shm.buf, offset=_HEADER * 8)
        self.row = np.zeros(WIDTH)  # the caller fills this, then calls push()
        self._head = 0
        self._dropped = 0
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
                                           str(max(1, int(pose_every))),
                                           json.dumps({k: str(v) for k, v in (metadata or {}).items()}),
                                           str(os.getpid())], cwd=root, stdin=subprocess.DEVNULL)
        finally:
            for sig, handler in saved:
                signal.signal(sig, handler)

    def view(self, name: str) -> np.ndarray:
        """The slice of :attr:`row` for field ``name`` (write into it)."""
        return self.row[SLICES[name]]

    def push(self) -> None:
        """Copy :attr:`row` into the ring (or count it dropped if the writer is a whole ring behind)."""
        if self._head - int(self._header[1]) >= self.capacity:
            self._dropped += 1
            self._header[3] = self._dropped
            return
        self._rows[self._head % self.capacity] = self.row
        self._head += 1
        self._header[0] = self._head

    def stats(self) -> RecorderStats:
        return RecorderStats(self._head, self._dropped)

    def close(self, summary: dict | None = None, timeout_s: float = 120.0) -> RecorderStats:
        """Mark the ring closed, let the writer drain it and finish the file; ``summary`` is stored too."""
        if self._proc is None:
            return self.stats()
        if summary is not None:
            Path(str(self.path) + ".summary.json").write_text(json.dumps(summary, default=_jsonable))
        self._header[2] = 1
        try:
            code = self._proc.wait(timeout_s)
            alive = False
        except subprocess.TimeoutExpired:
            self._proc.kill()
            code, alive = None, True
        self._proc = None
        del self._header, self._rows
        self._shm.close()
        self._shm.unlink()
        if alive or code != 0:
            raise RecordingError(f"the recording writer for {self.path} failed (exit code {code})")
        return RecorderStats(self._head, self._dropped)


def _jsonable(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(type(obj).__name__)


def read_recording(path: str | Path) -> dict:
    """A recording as {"ticks": {field: array (n, ...)}, "goals": [(t_s, pose)], "summary": dict | None,
    "metadata": dict}."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"no recording at {path}")
    cols: dict[str, list] = {name: [] for name, _ in FIELDS}
    goals, summary, metadata = [], None, {}
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            for record in reader.iter_metadata():
                if record.name == "simppi":
                    metadata = dict(record.metadata)
            f.seek(0)
            reader = make_reader(f)
            for _, channel, message in reader.iter_messages(topics=["/simppi/tick", "/simppi/goal_pose",
                                                                     "/simppi/summary"]):
                data = json.loads(message.data)
                if channel.topic == "/simppi/tick":
                    for name in cols:
                        v = data.get(name) if name in OPTIONAL else data[name]
                        cols[name].append(np.nan if v is None else v)
                elif channel.topic == "/simppi/goal_pose":
                    goals.append((message.log_time, data["pose"]))
                else:
                    summary = data
    except (OSError, ValueError, KeyError, McapError) as exc:
        raise RecordingError(f"{path} is not a readable simppi recording: {exc}") from exc
    ticks = {}
    for name, w in FIELDS:
        a = np.asarray(cols[name], dtype=np.float64)
        ticks[name] = a.reshape(len(a), w) if w > 1 else a
    return {"ticks": ticks, "goals": goals, "summary": summary, "metadata": metadata}


if __name__ == "__main__":  # the writer process (started by Recorder)
    import signal as _signal

    _signal.signal(_signal.SIGINT, _signal.SIG_IGN)
    _signal.signal(_signal.SIGTERM, _signal.SIG_IGN)
    _path, _shm_name, _capacity, _t0, _pose_every, _meta = sys.argv[1:7]
    _writer_main(_path, _shm_name, int(_capacity), int(_t0), json.loads(_meta), int(_pose_every),
                 int(sys.argv[7]) if len(sys.argv) > 7 else 0)
