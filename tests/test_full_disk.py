"""A full disk loses only what did not fit: each output is written on its own, the solver serves on when its dump
fails, a recording cut short stays readable with a summary that says so, and the exit status says data was lost.

The robot gets a real small disk (a tmpfs in a user and mount namespace of its own: ENOSPC, no root needed). The
solver's full disk is RLIMIT_FSIZE, set once it is ready: a write past the limit fails with EFBIG as one past a
full disk fails with ENOSPC (Python ignores the SIGXFSZ that comes with it). It cannot serve for the robot, whose
recording ring is a shared-memory file that the limit would refuse too."""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys

import numpy as np
import pytest

from robot_side.recording import Recorder, read_recording
from robot_side.report import main as report_main
from robot_side.tick_record import TickLayout
from shared.cli import EXIT_DATA_LOST
from tests.conftest import free_tcp_port
from tests.test_e2e import ROOT, env
from tests.test_faults import start_solver


def limited(max_bytes: int):
    """preexec_fn: no file of this process or its children may grow past ``max_bytes``."""
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (max_bytes, max_bytes))
    return apply


def test_a_failed_write_is_taken_back_to_the_last_whole_record(tmp_path):
    """_Sink: a write that fails part-way leaves the file as it was after the last whole write, and refuses more."""
    path = tmp_path / "f"
    limit = 1000
    proc = subprocess.run([sys.executable, "-c", f"""
from robot_side.recording import _Sink, _CutShort
f = open({str(path)!r}, "wb", buffering=0)
s = _Sink(f)
s.write(b"a" * 600)
try:
    s.write(b"b" * 600)
    print("no error")
except _CutShort:
    print("cut", s.good, type(s.error).__name__)
try:
    s.write(b"c")
except _CutShort:
    print("refused")
"""], preexec_fn=limited(limit), capture_output=True, text=True, timeout=60)
    assert proc.stdout.split("\n")[:2] == ["cut 600 OSError", "refused"], proc.stdout + proc.stderr
    assert path.read_bytes() == b"a" * 600


def test_a_recording_cut_anywhere_reads_up_to_its_last_whole_record(tmp_path):
    """A recording's file cut at any byte (a writer killed mid-write, a disk that filled before the ending could be
    written) reads back the ticks of its whole records, in order, and no more; the intact file reads them all."""
    layout = TickLayout(7)  # the loop's own table
    rec = Recorder(tmp_path / "whole.mcap", capacity=4096, layout=layout)
    n = 3000
    row = np.zeros(layout.width)
    for k in range(n):
        row[layout.columns["t_s"]] = k * 1e-3
        row[layout.columns["q"]] = k
        rec.push(row)
    rec.close({"robot": {"ticks": n}})
    data = (tmp_path / "whole.mcap").read_bytes()
    whole = read_recording(tmp_path / "whole.mcap")
    assert len(whole["ticks"]["t_s"]) == n and whole["summary"]["robot"]["ticks"] == n

    def ticks_in(length: int) -> np.ndarray:
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[:length])
        t = read_recording(cut)["ticks"]["t_s"]
        assert np.array_equal(t, np.arange(len(t)) * 1e-3), length  # in order, from the first, none invented
        return t

    # the shortest prefix that holds every tick (the writer's other channels and the file's ending may lie after
    # the ticks' last record, in an order that depends on the writer process's timing): bisection
    lo, hi = 0, len(data)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if len(ticks_in(mid)) == n else (mid, hi)
    assert len(ticks_in(hi - 1)) < n
    counts = [len(ticks_in(int(hi * frac))) for frac in (0.3, 0.6, 0.9)] + [len(ticks_in(hi - 1))]
    assert counts == sorted(counts) and counts[0] > 0 and counts[-1] < n, counts
    assert all(len(ticks_in(length)) == n for length in (hi, (hi + len(data)) // 2))


def _small_disk_works() -> str:
    """'' if this machine can give a process a small disk of its own (a tmpfs in a user and mount namespace, no
    root needed), else why not."""
    try:
        probe = subprocess.run(["unshare", "-Urm", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                               capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return str(exc)
    return "" if probe.returncode == 0 else probe.stderr.strip() or f"exit {probe.returncode}"


@pytest.mark.lockstep
@pytest.mark.parametrize("disk_kib", [1536, 3072])
def test_the_robot_on_a_full_disk_loses_only_what_did_not_fit(tmp_path, disk_kib):
    """The robot writes its outputs to a disk of its own that fills up during the run (a tmpfs of disk_kib KiB):
    the recording is cut short but readable, and its summary (in the file) says so; --json (small) is written
    whole and lists what was lost; --trace is written whole or not at all; the exit status is 4 (data lost) and
    stderr names every output lost. (What the disk held is copied out when the robot has exited.)"""
    why = _small_disk_works()
    if why:
        pytest.skip(f"no small disk of its own for a process here (unshare -Urm + tmpfs: {why})")
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    disk, out = tmp_path / "disk", tmp_path / "out"
    disk.mkdir()
    out.mkdir()
    robot_cmd = [sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode", "lockstep", "--duration",
                 "4", "--json", f"{disk}/robot.json", "--trace", f"{disk}/trace.npz", "--record", f"{disk}/run.mcap"]
    script = (f'mount -t tmpfs -o size={disk_kib}k tmpfs "{disk}" || exit 90; "$@"; rc=$?; '
              f'cp -a "{disk}/." "{out}/"; exit $rc')
    solver = start_solver(endpoint, tmp_path / "solver.json")
    try:
        robot = subprocess.run(["unshare", "-Urm", "sh", "-c", script, "sh", *robot_cmd], env=env(), cwd=ROOT,
                               capture_output=True, text=True, timeout=600)
    finally:
        solver.finish(signal.SIGTERM)
    err = robot.stderr
    assert robot.returncode == EXIT_DATA_LOST, err[-3000:]
    assert "--record" in err and "cut short" in err and "data lost" in err
    summary = json.loads((out / "robot.json").read_text())
    ticks = summary["robot"]["ticks"]
    assert ticks == 4000 and summary["robot"]["brake_events"] == 0
    assert len(summary["outputs_lost"]) == 1 and summary["outputs_lost"][0].startswith("--record")
    rec = read_recording(out / "run.mcap")
    t = rec["ticks"]["t_s"]
    assert 0 < len(t) < ticks and np.all(np.diff(t) > 0)
    assert rec["summary"]["recording"]["cut_short"] and rec["summary"]["robot"]["ticks"] == ticks
    assert report_main([str(out / "run.mcap"), "--out", str(tmp_path / "report")]) == 0
    assert f"cut short ([Errno 28] No space left on device): {len(t)} ticks readable" in (
        tmp_path / "report" / "summary.txt").read_text()
    trace = out / "trace.npz"
    if "--trace" in err:  # too big for what was left: not there at all (no partial file, no temporary left)
        assert not trace.exists()
    else:
        assert len(np.load(trace)["t_s"]) == ticks
    assert not list(out.glob(".*.tmp")) and not list(out.glob("*.reserve"))


def test_the_solver_serves_on_when_its_dump_fails_and_says_data_was_lost(tmp_path):
    """The solver's --dump hits the limit mid-run: the robot is served to the end (no brake), the solver's --json
    is written whole with how many dump lines made it and why the rest did not, and it exits 4."""
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    solver = subprocess.Popen(
        [sys.executable, "-m", "solver_side.cli", "--device", "cpu", "--endpoint", endpoint, "--json",
         str(tmp_path / "solver.json"), "--dump", str(tmp_path / "dump.jsonl")], env=env(), cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = solver.stdout.readline()
        assert "ready on" in line, line + solver.stderr.read()
        # the limit from here on: the kernels are built (a cold kernel cache writes files larger than it)
        resource.prlimit(solver.pid, resource.RLIMIT_FSIZE, (48 * 1024, 48 * 1024))
        robot = subprocess.run(
            [sys.executable, "-m", "robot_side.cli", "--endpoint", endpoint, "--mode", "lockstep", "--duration", "2",
             "--json", str(tmp_path / "robot.json")], env=env(), cwd=ROOT, capture_output=True, text=True,
            timeout=600)
    finally:
        solver.send_signal(signal.SIGTERM)
        out, err = solver.communicate(timeout=120)
    assert robot.returncode == 0, robot.stderr[-3000:]
    r = json.loads((tmp_path / "robot.json").read_text())["robot"]
    assert r["brake_events"] == 0 and r["ticks"] == 2000
    s = json.loads((tmp_path / "solver.json").read_text())["solver"]
    assert s["solves"] >= 2000 and s["dump_error"] and 0 < s["dump_lines"] < s["solves"]
    lines = (tmp_path / "dump.jsonl").read_text().splitlines()
    assert len(lines) >= s["dump_lines"]
    for text in lines[:s["dump_lines"]]:
        json.loads(text)
    assert solver.returncode == EXIT_DATA_LOST and "data lost: --dump" in err, err[-3000:]
