"""Running closed loops for the experiments (Runner: a progress bar per run, worker processes for the goals
experiment) and the small helpers their tables share (times to the band, formatting, the machine line).
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing.connection
import os
import platform
import sys
import time
import traceback
from pathlib import Path
from typing import Callable

import numpy as np

from harness.closed_loop import Trace, first_time_below_for_good, run_closed_loop
from robot_side.tracking import ORI_BAND_RAD, POS_BAND_M, final_entry, settled
from shared.config import MOVED_KEYS, load_config
from shared.config import planar_config


def envelope_line(label: str, trace) -> str:
    """What the robot's safety envelope did in one run (its summary's counts), for the setup line."""
    r = trace.summary["robot"]
    sf = r["safety"]
    return (f"{label}: joint guard {sf['guard_ticks']}, torque-rate limit {sf['rate_limited']}, torque clamp "
            f"{sf['torque_clamps']}, acceleration clamp {sf['accel_clamps']}, brakes {r['brake_events']}")


class Runner:
    """Runs closed loops with a progress bar per run, the planner on ``device`` (a resolved Warp device: "cpu" or
    "cuda:N"); ``jobs`` worker processes at most for the experiments that run in parallel (goals)."""

    def __init__(self, progress: bool, device: str = "cpu", jobs: int = 1,
                 seeds: tuple[int, ...] | None = None) -> None:
        self.progress = progress
        self.device = device
        self.jobs = jobs
        self.seeds = seeds  # the goals experiment's seeds (--seeds); None: its size's
        self.envelope: list[str] = []  # per run: what the robot's safety envelope did (reported in the setup)

    def on_device(self, cfg):
        """``cfg`` with server.device = this runner's device (what the planner of every run is built on)."""
        return dataclasses.replace(cfg, server=dataclasses.replace(cfg.server, device=self.device))

    def run(self, label: str, cfg, model, goal_at, duration_s: float, start_q=None, send_velocity: bool = True,
            plant=None) -> Trace:
        from tqdm import tqdm

        cfg = self.on_device(cfg)
        n = int(round(duration_s / cfg.robot.period_s))
        with tqdm(total=n, desc=f"  {label}", unit="tick", leave=False, disable=not self.progress,
                  mininterval=1.0) as bar:
            trace = run_closed_loop(cfg, model, goal_at, duration_s, start_q, device=cfg.server.device,
                                    on_tick=lambda k: bar.update(1) if k % 50 == 49 else None,
                                    send_velocity=send_velocity, plant=plant)
        self.envelope.append(envelope_line(label, trace))
        return trace

    def parallel(self, fn: Callable, calls: list[tuple[str, tuple]]) -> list:
        """``fn(*args)`` for each ``(label, args)`` of ``calls``, each in a fresh (spawned) worker process, at most
        ``jobs`` at once; the results in the order of ``calls``. The first failure (an exception in ``fn``, or a
        worker that dies without an answer) stops the workers still running and raises RuntimeError naming the
        call, its error and the workers stopped. ``fn`` must be importable (a module-level function) and its
        result picklable."""
        ctx = multiprocessing.get_context("spawn")
        results: dict[int, object] = {}
        running: dict[int, tuple] = {}  # call index -> (process, the parent's end of its pipe)
        todo = list(range(len(calls)))
        t0 = time.perf_counter()
        failure = None
        try:
            while (todo or running) and failure is None:
                while todo and len(running) < self.jobs:
                    i = todo.pop(0)
                    receive, send = ctx.Pipe(duplex=False)
                    proc = ctx.Process(target=_worker, args=(send, fn, calls[i][1]), daemon=True,
                                       name=f"reproduce {calls[i][0]}")
                    proc.start()
                    send.close()  # the worker holds the only sending end: EOF here when it ends
                    running[i] = (proc, receive)
                ready = multiprocessing.connection.wait([conn for _, conn in running.values()])
                for i in [i for i, (_, conn) in running.items() if conn in ready]:
                    proc, conn = running.pop(i)
                    try:
                        answer = conn.recv()
                    except EOFError:
                        answer = None
                    proc.join()
                    conn.close()
                    if answer is None:
                        answer = ("died", f"died without an answer (exit code {proc.exitcode})")
                    if answer[0] == "ok":
                        results[i] = answer[1]
                        if self.progress:
                            print(f"  {calls[i][0]}: done ({len(results)} of {len(calls)}, "
                                  f"{time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
                    elif failure is None:
                        failure = (f"worker {calls[i][0]!r} " + (f"failed: {answer[1]}\n{answer[2]}"
                                                                 if answer[0] == "error" else answer[1]))
        finally:  # after a failure (or an interrupt): stop the workers still running
            stopped = []
            for i, (proc, conn) in running.items():
                proc.terminate()
                proc.join()
                conn.close()
                stopped.append(f"{calls[i][0]!r} (exit code {proc.exitcode})")
        if failure is not None:
            raise RuntimeError(failure + (f"\nstopped the workers still running: {', '.join(stopped)}"
                                          if stopped else ""))
        return [results[i] for i in range(len(calls))]


def _worker(conn, fn: Callable, args: tuple) -> None:
    """A worker process's body (Runner.parallel): ``fn(*args)``, its result or its error sent back on ``conn``."""
    try:
        answer = ("ok", fn(*args))
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent, which fails the experiment
        answer = ("error", f"{type(exc).__name__}: {exc}", traceback.format_exc())
    conn.send(answer)
    conn.close()


def fr3(*overrides: str):
    return load_config(overrides=list(overrides))


def defaults_snapshot() -> dict[str, str]:
    """Every default value (the FR3's, the planar arm's and the UR5's configuration), flattened to
    "arm:section.field" -> repr. A result records it; the page marks a result stale where a value it ran under
    differs today (a field added since is not counted: a new option keeps the old behaviour by default)."""
    out: dict[str, str] = {}

    def walk(prefix: str, value) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else k, v)
        else:
            out[prefix] = repr(value)

    for arm, cfg in (("fr3", load_config()), ("planar2", planar_config()),
                     ("ur5", load_config(overrides=['model.robot="ur5"']))):
        for key, value in dataclasses.asdict(cfg).items():
            walk(f"{arm}:{key}", value)
    return out


def stale_fields(recorded, arms: tuple[str, ...] | None = None) -> list[str] | None:
    """The default values that changed since a result was measured ([] if none; None if it recorded none), of the
    ``arms`` it ran ("fr3", "planar2", "ur5"; None: every arm's). A key recorded under its old name ([mppi]'s flat
    keys before its sub-tables, shared.config.mppi.MOVED_KEYS) is compared under its new one."""
    if not isinstance(recorded, dict):
        return None
    now = defaults_snapshot()
    return [k for k, v in ((current_key(k), v) for k, v in recorded.items())
            if k in now and now[k] != v and (arms is None or k.partition(":")[0] in arms)]


def current_key(key: str) -> str:
    """A recorded "arm:section.field" key as it is named today ("fr3:mppi.goal_ik_restarts" ->
    "fr3:mppi.goal_ik.restarts")."""
    arm, sep, dotted = key.rpartition(":")
    section, _, name = dotted.partition(".")
    if section == "mppi" and name in MOVED_KEYS:
        return f"{arm}{sep}mppi.{MOVED_KEYS[name]}"
    return key


def constant(pos, rot) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    pos, rot = np.asarray(pos, dtype=np.float64), np.asarray(rot, dtype=np.float64)
    return lambda t: (pos, rot)


def band_time(tr: Trace, start: int = 0, end: int | None = None) -> float | None:
    """Time (from tick ``start``) to the 1 mm / 0.01 rad band, settled: the start of the final stay in it, None
    unless that stay lasted DWELL_S up to tick ``end`` - 1 (robot_side.tracking.settled, docs/glossary.md)."""
    sl = slice(start, end)
    t_s = tr.t_s[sl]
    entered = final_entry(t_s, (tr.pos_err[sl] < POS_BAND_M) & (tr.ori_err[sl] < ORI_BAND_RAD))
    return entered - float(tr.t_s[start]) if settled(entered, float(t_s[-1])) else None


def e_cur_time(tr: Trace, threshold: float) -> float | None:
    return first_time_below_for_good(tr.t_s, tr.e_cur, threshold)


def fmt(x, digits: int = 4) -> str:
    """A measured number as printed in the tables ("-" for none)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.{digits}g}"


def downsample(tr: Trace, every_s: float = 0.01) -> dict:
    """A trace thinned for plotting and JSON."""
    step = max(1, int(round(every_s / (tr.t_s[1] - tr.t_s[0]))) if len(tr.t_s) > 1 else 1)
    return {"t_s": tr.t_s[::step].tolist(), "pos_err": tr.pos_err[::step].tolist(),
            "ori_err": tr.ori_err[::step].tolist(), "e_cur": tr.e_cur[::step].tolist(),
            "dt2_s": tr.dt2_s[::step].tolist(), "pos": tr.pos[::step].tolist(),
            "goal_pos": tr.goal_pos[::step].tolist()}


def solve_ms(tr: Trace) -> float:
    return float(np.mean(tr.solve_us) / 1e3)


def gpu_name(device: str) -> str:
    """The name Warp gives the CUDA device ``device`` (e.g. "cuda:0")."""
    import warp as wp

    import solver_side  # noqa: F401  (quiet warp)

    wp.init()
    return wp.get_device(device).name


def machine(device: str = "cpu") -> str:
    """The machine line of a result: the CPU, and the solver's device (the GPU's name when it is one)."""
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    solver = "Warp CPU solver" if device == "cpu" else f"Warp CUDA solver on {gpu_name(device)} ({device})"
    return f"{os.cpu_count()}-core {model}, {solver} (Python {platform.python_version()})"
