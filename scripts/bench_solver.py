#!/usr/bin/env python3
"""Solver benchmark: single-instance MPPI against the baselines, in one run on one device.

Each method runs in the same kernels with the same cost (paper section III-D), each at its configuration:

    ours          single-instance sampling, N = 128, K = 64, dynamic horizon, the full cost (Algorithm 2)
    conventional  Algorithm 1 (an offset per step and sample, shifted warm start), N = 128, K = 64: equal samples
    spline        a cubic through 2 knots per rollout (refs. [44], [45]), N = 128, K = 64, fixed horizon
    storm_like    Algorithm 1 at STORM's defaults: N = 500, K = 30, dt = 0.02 s, tracking cost eq. 43

For each: wall time of one solve (state in, the kernels, result out; one graph replay on CUDA) over ``--solves``
solves after ``--warmup``, p50 / p99 / max, and its ratio to ours; the stage breakdown of the paper's Table I
(device time per stage from CUDA events on a GPU, wall time per stage on the CPU); then a sweep over N and K with
the N at which one solve of ours crosses 1 ms. ``--precision float32 float64`` runs everything in both kernel
precisions (mppi.kernels.precision), side by side in one run. ``--fusion-ab off on full`` times ours with each of
those mppi.kernels.fusion settings ("off": one kernel per stage), interleaved solve by solve. ``--obstacles 0 4 16
64`` times ours with worlds of that many obstacles (the collision cost, kernels/collision.py; random obstacles
next to the arm, fixed seed), interleaved solve by solve, with each count's ratio to the first and each count's
stage breakdown; ``--collision-ab off on`` does that for each cost.collision.parallel setting ("off": the term
inside the cost kernels; "on": its own "collision" stage), all interleaved. ``--batched 1 2 4 8 16 32`` times the
batched solve of that many robots (solver_side/fleet.py: one launch per stage for all of them, each robot its own
state), next to that many single solves one after another. Prints tables; ``--json PATH`` writes everything.

With mppi.kernels.fusion on (the default), Table I has fewer stages: "horizon + sampling" is one kernel, "cost"
includes eq. 18 and eq. 24's per-sample reduction, "update" writes the result into the host's buffer (no "copy
out"), and on the CPU the state is staged where the kernels read it (no "copy in" either).

    python scripts/bench_solver.py --device cuda --precision float32 float64 --json bench.json
    python scripts/bench_solver.py --device cpu --solves 500 --no-sweep
    python scripts/bench_solver.py --device cuda --methods ours --no-sweep --fusion-ab off on full
    python scripts/bench_solver.py --device cuda --methods ours --no-sweep --obstacles 0 4 16 64
    python scripts/bench_solver.py --device cuda --methods ours --no-sweep --obstacles 0 4 16 64 --collision-ab off on
    python scripts/bench_solver.py --device cuda --methods ours --no-sweep --batched 1 2 4 8 16 32
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from shared.config import STORM_LIKE, load_config
from shared.geometry import rotation_from_quat_wxyz
from shared.goals import FIG11_POSITION, FIG11_QUATERNION
from shared.arms.fr3 import READY_Q, FR3
from shared.stats import LatencyStats
from solver_side.device import resolve_device
from solver_side.planner import Planner

METHODS = {
    "ours": [],
    "conventional": ['mppi.method="conventional"'],
    "spline": ['mppi.method="spline"', 'horizon.mode="fixed"'],
    "storm_like": list(STORM_LIKE),  # shared/presets/storm_like.toml
}
# The paper's numbers (ms per solve): section IV-B.1 (real FR3, RTX 2070 Super), IV-C (simulation, RTX 3080),
# IV-D.1 (STORM, simulation); Table I for the stages.
PAPER_MS = {"ours": "0.298 (robot, RTX 2070 S) / 0.255 (sim., RTX 3080)", "conventional": "-",
            "spline": "0.372 (sim., RTX 3080)", "storm_like": "4.62 (STORM default, sim.)"}
PAPER_STAGES_MS = {"sampling": 4.09e-3, "state update": 3.07e-3, "cost": 1.64e-1, "copies": 1.11e-1}
STAGE_GROUPS = {"copy in": "copies", "copy out": "copies", "horizon": "horizon (eq. 26-27)",
                "sampling": "sampling", "horizon + sampling": "horizon + sampling (eq. 26-27, one kernel)",
                "state update": "state update", "collision": "collision", "cost": "cost",
                "update": "update (eq. 25)"}


def machine(device: str) -> dict:
    import warp as wp

    info = {"host": platform.node(), "platform": platform.platform(), "python": platform.python_version(),
            "cpu": _cpu_name(), "device": device,
            "versions": {p: importlib.metadata.version(p) for p in ("warp-lang", "numpy", "pyzmq", "msgpack")}}
    if device.startswith("cuda"):
        d = wp.get_device(device)
        info["gpu"] = d.name
        info["cuda_driver"] = _nvidia_smi("driver_version")
        runtime = getattr(getattr(wp, "context", None), "runtime", None)  # not public API: absent in Warp 1.20
        version = getattr(runtime, "toolkit_version", None)
        info["cuda_toolkit_of_warp"] = ".".join(str(v) for v in version) if version else None
    return info


def _nvidia_smi(query: str) -> str | None:
    try:
        out = subprocess.run(["nvidia-smi", f"--query-gpu={query}", "--format=csv,noheader"], capture_output=True,
                             text=True, timeout=20)
        return out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else None
    except (OSError, subprocess.SubprocessError):
        return None


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


class Problem:
    """States near the ready pose (prepared up front) and the Fig. 11 goal."""

    def __init__(self) -> None:
        rng = np.random.default_rng(0)
        self.qs = np.asarray(READY_Q) + rng.normal(0.0, 0.05, (64, 7))
        self.dqs = rng.normal(0.0, 0.2, (64, 7))
        self.goal_pos = np.asarray(FIG11_POSITION)
        self.goal_rot = rotation_from_quat_wxyz(FIG11_QUATERNION)

    def stage(self, planner: Planner, i: int) -> None:
        planner.set_state(self.qs[i % 64], self.dqs[i % 64], self.goal_pos, self.goal_rot)


def make_planner(device: str, overrides: list[str], model: FR3, precision: str = "auto"
                 ) -> tuple[Planner, object]:
    cfg = load_config(overrides=[*overrides, f'mppi.kernels.precision="{precision}"'])
    return Planner(cfg, model.kinematic_chain(), device), cfg


def time_solves(planner: Planner, problem: Problem, solves: int, warmup: int) -> dict:
    """Wall time of Planner.solve per call [us]: set_state + optimize (+ sync) + action."""
    for i in range(warmup):
        planner.solve(problem.qs[i % 64], problem.dqs[i % 64], problem.goal_pos, problem.goal_rot)
    stats = LatencyStats()
    t_all = time.perf_counter()
    for i in range(solves):
        t0 = time.perf_counter_ns()
        planner.solve(problem.qs[i % 64], problem.dqs[i % 64], problem.goal_pos, problem.goal_rot)
        stats.record_us((time.perf_counter_ns() - t0) / 1e3)
    wall = time.perf_counter() - t_all
    replay = LatencyStats()  # optimize() alone: the graph replay (or the launches) and the wait, no host staging
    for i in range(min(solves, 2000)):
        problem.stage(planner, i)
        t0 = time.perf_counter_ns()
        planner.optimize()
        replay.record_us((time.perf_counter_ns() - t0) / 1e3)
    r = replay.summary()
    return {"solves": solves, **stats.summary_us(),
            "solves_per_s": round(solves / wall, 1), "optimize_p50_us": r["p50"], "optimize_p99_us": r["p99"]}


def time_interleaved(planners: dict[str, Planner], problem: Problem, solves: int, warmup: int) -> dict[str, dict]:
    """Wall time of Planner.solve [us] for several planners, alternating solve by solve (same states, same order),
    so that a shared machine's changing load falls on each alike."""
    for i in range(warmup):
        for planner in planners.values():
            planner.solve(problem.qs[i % 64], problem.dqs[i % 64], problem.goal_pos, problem.goal_rot)
    stats = {name: LatencyStats() for name in planners}
    for i in range(solves):
        order = list(planners.items()) if i % 2 == 0 else list(planners.items())[::-1]
        for name, planner in order:
            t0 = time.perf_counter_ns()
            planner.solve(problem.qs[i % 64], problem.dqs[i % 64], problem.goal_pos, problem.goal_rot)
            stats[name].record_us((time.perf_counter_ns() - t0) / 1e3)
    return {name: {"solves": solves, **st.summary_us()} for name, st in stats.items()}


def obstacle_world(count: int, seed: int = 0) -> tuple[np.ndarray, dict]:
    """``count`` random obstacles next to the arm at the ready pose (the benchmark's states are within a few cm of
    it): kinds in turn (sphere, box, capsule), sizes 3-10 cm, random orientations, speeds up to 0.1 m/s, each centre
    beyond a random link sphere (of the solver's file) with a gap of 0 to 15 cm between their surfaces, bounding
    sphere to sphere. Returns the packed rows and what they are (how many pairs lie within the margin at the ready
    pose)."""
    from shared.world import ROW, check_rows
    from solver_side import reference as ref
    from solver_side.arm_inputs import arm_spheres

    cfg = load_config()
    chain = FR3().kinematic_chain()
    spheres = arm_spheres(cfg)
    centres = ref.arm_sphere_centres(chain, spheres, np.asarray(READY_Q))
    rng = np.random.default_rng(seed)
    rows = np.zeros((count, ROW))
    for i in range(count):
        kind = i % 3
        size = [[rng.uniform(0.03, 0.1), 0, 0], list(rng.uniform(0.03, 0.1, 3)),
                [rng.uniform(0.03, 0.06), rng.uniform(0.03, 0.1), 0]][kind]
        bound = [size[0], float(np.linalg.norm(size)), size[0] + size[1]][kind]
        s = int(rng.integers(len(spheres.radius)))
        d = rng.normal(size=3)
        q = rng.normal(size=4)
        v = rng.normal(size=3)
        rows[i, :2] = i + 1, kind
        rows[i, 2:5] = centres[s] + (spheres.radius[s] + bound + rng.uniform(0.0, 0.15)) * d / np.linalg.norm(d)
        rows[i, 5:9] = q / np.linalg.norm(q)
        rows[i, 9:12] = size
        rows[i, 12:15] = rng.uniform(0.0, 0.1) * v / np.linalg.norm(v)
    problem = check_rows(rows)
    if problem is not None:
        raise RuntimeError(f"benchmark world: {problem}")
    within = 0
    for r in rows:
        d = ref.obstacle_distance(centres, spheres.radius, int(r[1]), r[2:5], r[5:9], r[9:12])
        within += int(np.count_nonzero(d < cfg.cost.collision.margin_m))
    return rows, {"obstacles": count, "pairs_within_margin_at_ready": within,
                  "arm_spheres": len(spheres.radius), "seed": seed}


def time_obstacles(device: str, model: FR3, problem: Problem, precisions: list[str], args) -> dict:
    """``--obstacles`` (and ``--collision-ab``): ours with each world, every (setting, count) planner interleaved
    solve by solve; each count's ratio to the setting's first count and, with several settings, to the first
    setting at the same count; then each planner's stage breakdown with its world. Returns the JSON's
    "obstacles" ({precision: {count: ...}}, the first setting) and, with several settings, "collision_ab"
    ({precision: {setting: {count: ...}}})."""
    counts = list(dict.fromkeys(args.obstacles))
    modes = list(dict.fromkeys(args.collision_ab)) or [None]  # None: the configuration's own setting
    print(f"\n== ours, obstacles {' / '.join(map(str, counts))} (collision cost)"
          + (f", cost.collision.parallel {' / '.join(modes)}" if modes[0] else "")
          + f", interleaved solve by solve ({args.solves} solves each after {args.warmup}) ==")
    worlds = {n: obstacle_world(n) for n in counts}
    result = {"obstacles": {}, **({"collision_ab": {}} if modes[0] else {})}
    for precision in precisions:
        planners = {}
        for mode in modes:
            extra = [f'cost.collision.parallel="{mode}"'] if mode else []
            for n in counts:
                planners[mode, n] = make_planner(device, [*METHODS["ours"], *args.overrides, *extra], model,
                                                 precision)[0]
                planners[mode, n].set_world(worlds[n][0], 1)
        res = time_interleaved(planners, problem, args.solves, args.warmup)
        by_mode = {}
        for (mode, n), r in res.items():
            base, first = res[mode, counts[0]], res[modes[0], n]
            path = "parallel" if planners[mode, n].collision_parallel else "inline"
            r.update(worlds[n][1], collision_path=path, ratio_p50=round(r["p50_us"] / base["p50_us"], 3),
                     ratio_p99=round(r["p99_us"] / base["p99_us"], 3),
                     stages=stage_breakdown(planners[mode, n], problem, args.stage_solves))
            label = f"{mode or 'config'}={path}"
            versus = ""
            if mode is not None and mode != modes[0]:
                r["ratio_p50_to_first_setting"] = round(r["p50_us"] / first["p50_us"], 3)
                versus = f", x {r['ratio_p50_to_first_setting']:.3f} of {modes[0]}"
            print(f"ours {precision:<8} {label:<13} {n:>3} obstacles ({r['pairs_within_margin_at_ready']:>3} pairs "
                  f"within the margin at the ready pose)  p50 {r['p50_us']:>9.1f}  p99 {r['p99_us']:>9.1f}  max "
                  f"{r['max_us']:>9.1f} us  (p50 x {r['ratio_p50']:.3f}, p99 x {r['ratio_p99']:.3f} of "
                  f"{counts[0]}{versus})", flush=True)
            by_mode.setdefault(mode, {})[str(n)] = r
        del planners
        print("   stages, mean us per solve, plain launches (" + ("device time from CUDA events" if device != "cpu"
                                                                  else "wall time per stage") + "):")
        for mode, rows in by_mode.items():
            for n, r in rows.items():
                line = ", ".join(f"{k} {v:.1f}" for k, v in r["stages"].items())
                print(f"   {precision:<8} {mode or 'config':<6} {n:>3} obstacles: {line}")
        result["obstacles"][precision] = by_mode[modes[0]]
        if modes[0]:
            result["collision_ab"][precision] = by_mode
    return result


def time_batched(device: str, model: FR3, problem: Problem, precisions: list[str], args) -> dict:
    """``--batched``: for each M, the wall time of one batched solve of M robots (FleetPlanner: every robot's
    set_state, one optimize for all, every robot's action), each robot on its own state of the problem's; and of M
    single solves one after another (one Planner, the same states), interleaved batch by batch. Returns
    {precision: {M: ...}}."""
    from solver_side.fleet import FleetPlanner

    counts = list(dict.fromkeys(args.batched))
    print(f"\n== ours, batched solves of M = {' / '.join(map(str, counts))} robots ({args.solves} batches each after "
          f"{args.warmup}; wall time per batch, states in and results out included), next to M single solves one "
          "after another ==")
    chain = model.kinematic_chain()
    out = {}
    for precision in precisions:
        cfg = load_config(overrides=[*METHODS["ours"], *args.overrides, f'mppi.kernels.precision="{precision}"'])
        single = Planner(cfg, chain, device)
        rows = {}
        for m in counts:
            fleet = FleetPlanner(cfg, chain, m, device, net=single.net, spheres=single.joint_spheres)
            stats = time_fleet(fleet, single, problem, args.solves, args.warmup)
            b, q = stats["batched"].summary(), stats["sequential"].summary()
            rows[str(m)] = r = {"robots": m, "batches": args.solves, **stats["batched"].summary_us(),
                                "per_robot_p50_us": round(b["p50"] / m, 1),
                                "sequential_p50_us": q["p50"], "sequential_p99_us": q["p99"],
                                "ratio_p50_to_sequential": round(b["p50"] / q["p50"], 3),
                                "graph": fleet.uses_graph, "stages": [st.name for st in fleet.stages()]}
            print(f"ours {precision:<8} M {m:>3}: batched p50 {r['p50_us']:>10.1f}  p99 {r['p99_us']:>10.1f}  max "
                  f"{r['max_us']:>10.1f} us ({r['per_robot_p50_us']:.1f} us a robot); {m} single solves p50 "
                  f"{r['sequential_p50_us']:>10.1f}  p99 {r['sequential_p99_us']:>10.1f} us (batched x "
                  f"{r['ratio_p50_to_sequential']:.3f})", flush=True)
            del fleet
        out[precision] = rows
    return out


def time_fleet(fleet, single: Planner, problem: Problem, solves: int, warmup: int) -> dict[str, LatencyStats]:
    """Wall time of a batched solve of all the fleet's robots (each on its own state: set_state, one optimize,
    action) and of as many single solves one after another, alternating batch by batch."""
    robots = list(range(fleet.robots))

    def batch(i: int) -> None:
        for r in robots:
            j = (i + 7 * r) % 64
            fleet.set_state(r, problem.qs[j], problem.dqs[j], problem.goal_pos, problem.goal_rot)
        fleet.optimize(robots)
        for r in robots:
            fleet.action(r)

    def one_by_one(i: int) -> None:
        for r in robots:
            j = (i + 7 * r) % 64
            single.solve(problem.qs[j], problem.dqs[j], problem.goal_pos, problem.goal_rot)

    for i in range(warmup):
        batch(i)
        one_by_one(i)
    stats = {"batched": LatencyStats(), "sequential": LatencyStats()}
    order = (("batched", batch), ("sequential", one_by_one))
    for i in range(solves):
        for name, fn in (order if i % 2 == 0 else order[::-1]):
            t0 = time.perf_counter_ns()
            fn(i)
            stats[name].record_us((time.perf_counter_ns() - t0) / 1e3)
    return stats


def stage_breakdown(planner: Planner, problem: Problem, solves: int) -> dict[str, float]:
    """Mean time per solve of each stage [us] over ``solves`` plain-launch solves (no graph).

    The stages are the planner's own (Planner.stages), plus its trajectory stage (Planner.trajectory_stage) where
    the solve does not run it: for single-instance sampling "state update (eq. 16 alone)", timed on its own, since
    the solve evaluates eq. 16 inside cost.
    CUDA: device time of every kernel and copy from CUDA events (wp.timing_begin), grouped by the stage that
    declares the kernel. CPU: wall time of each stage (CPU launches return when done).
    """
    import warp as wp

    stages = planner.stages()
    alone = planner.trajectory_stage()
    timed = stages + ([] if alone.name in [s.name for s in stages] else [alone])
    totals: dict[str, float] = {}
    if planner.device == "cpu":
        for i in range(solves):
            problem.stage(planner, i)
            for stage in timed:
                t0 = time.perf_counter_ns()
                stage.issue()
                totals[stage.name] = totals.get(stage.name, 0.0) + (time.perf_counter_ns() - t0) / 1e3
    else:
        names = kernel_stage_names(timed)
        copy_stages = [s.name for s in stages if s.name.startswith("copy")]  # one copy each, in order
        wp.synchronize_device(planner.device)
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_MEMCPY)
        for i in range(solves):
            problem.stage(planner, i)
            for stage in timed:
                stage.issue()
            wp.synchronize_device(planner.device)
        results = wp.timing_end()
        copies = 0
        for r in results:
            if r.filter == wp.TIMING_MEMCPY:
                name = copy_stages[copies % len(copy_stages)] if copy_stages else "other: copy"
                copies += 1
            else:
                name = next((stage for key, stage in names.items() if key in r.name), "other: " + r.name)
            totals[name] = totals.get(name, 0.0) + r.elapsed * 1e3
    return {k: v / solves for k, v in totals.items()}


def kernel_stage_names(stages) -> dict[str, str]:
    """Kernel name -> the stage that declares it (the CUDA event names carry the kernel's name), longest name first
    (so that "rollout_reduce_kernel" is not taken for "reduce_kernel")."""
    names = {kernel: stage.name for stage in stages for kernel in stage.kernels}
    return dict(sorted(names.items(), key=lambda item: -len(item[0])))


def print_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> None:
    head = " ".join(f"{title:>{width}}" if i else f"{title:<{width}}" for i, (_, title, width) in
                    enumerate((c[0], c[1], int(c[2])) for c in columns))
    print(head)
    print("-" * len(head))
    for r in rows:
        cells = []
        for i, (key, _, width) in enumerate(columns):
            v = r.get(key, "")
            text = f"{v:.1f}" if isinstance(v, float) else str(v)
            cells.append(f"{text:>{width}}" if i else f"{text:<{width}}")
        print(" ".join(cells), flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N (default auto)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS), help="methods to run")
    p.add_argument("--solves", type=int, default=5000, help="timed solves per method (default 5000)")
    p.add_argument("--warmup", type=int, default=200, help="untimed solves first (default 200)")
    p.add_argument("--stage-solves", type=int, default=500, help="solves for the stage breakdown (default 500)")
    p.add_argument("--sweep-samples", type=int, nargs="+", default=[128, 256, 512, 1024, 2048, 4096, 8192])
    p.add_argument("--sweep-steps", type=int, nargs="+", default=[32, 64, 128, 256])
    p.add_argument("--sweep-solves", type=int, default=1000, help="timed solves per sweep point (default 1000)")
    p.add_argument("--no-sweep", action="store_true", help="skip the N x K sweep")
    p.add_argument("--precision", nargs="+", default=["auto"], choices=["auto", "float32", "float64"],
                   help="kernel precision(s), each run in turn and shown side by side (default auto: float32 on "
                        "CUDA, float64 on the CPU)")
    p.add_argument("--fusion-ab", nargs="+", default=[], choices=["auto", "off", "on", "full"], metavar="FUSION",
                   help="also time ours with each of these mppi.kernels.fusion settings (at least two), interleaved "
                        "solve by "
                        "solve (e.g. off on full)")
    p.add_argument("--obstacles", nargs="+", type=int, default=[], metavar="COUNT",
                   help="also time ours with worlds of these many obstacles (0..64; random, next to the arm, fixed "
                        "seed), interleaved solve by solve, e.g. 0 4 16 64")
    p.add_argument("--collision-ab", nargs="+", default=[], choices=["auto", "off", "on"], metavar="PARALLEL",
                   help="with --obstacles: time each count with each of these cost.collision.parallel settings (at "
                        "least two), all interleaved solve by solve (e.g. off on)")
    p.add_argument("--batched", nargs="+", type=int, default=[], metavar="M",
                   help="also time the batched solve of M robots (1..64) for each M, e.g. 1 2 4 8 16 32, next to M "
                        "single solves one after another")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   help="configuration override applied to every method, e.g. mppi.kernels.graph=\"off\"")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    args = p.parse_args(argv)
    for name in ("solves", "warmup", "stage_solves", "sweep_solves"):
        if getattr(args, name) < (1 if name != "warmup" else 0):
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if len(set(args.fusion_ab)) == 1:
        p.error("--fusion-ab needs at least two different settings, e.g. off on full")
    from shared.world import W_MAX

    if any(not 0 <= n <= W_MAX for n in args.obstacles) or len(set(args.obstacles)) == 1:
        p.error(f"--obstacles needs at least two different counts in [0, {W_MAX}], e.g. 0 4 16 64")
    if any(not 1 <= m <= 64 for m in args.batched):
        p.error("--batched takes robot counts in 1..64, e.g. 1 2 4 8 16 32")
    if args.collision_ab and (len(set(args.collision_ab)) == 1 or not args.obstacles):
        p.error("--collision-ab needs --obstacles and at least two different settings, e.g. off on")
    device = resolve_device(args.device)
    info = machine(device)
    info["command"] = "python " + " ".join(shlex.quote(a) for a in [Path(sys.argv[0]).as_posix(), *sys.argv[1:]])
    print(f"machine : {info['cpu']} | {info.get('gpu', 'no GPU used')} | driver {info.get('cuda_driver')} | "
          f"{info['platform']}")
    print(f"versions: python {info['python']}, " + ", ".join(f"{k} {v}" for k, v in info["versions"].items()))
    print(f"command : {info['command']}\n")
    model = FR3()
    problem = Problem()
    from solver_side.device import resolve_precision

    precisions = list(dict.fromkeys(resolve_precision(x, device) for x in args.precision))
    out = {"machine": info, "precisions": precisions, "methods": [], "stages": {x: {} for x in precisions},
           "sweep": [], "crossing_1ms": {x: {} for x in precisions}}

    print(f"== one solve per method ({args.solves} solves after {args.warmup}; wall time per solve; opt. = "
          "optimize() alone, without staging the state and reading the result) ==")
    for name in args.methods:
        for precision in precisions:
            planner, cfg = make_planner(device, [*METHODS[name], *args.overrides], model, precision)
            r = time_solves(planner, problem, args.solves, args.warmup)
            r.update(method=name, precision=planner.precision, samples=cfg.mppi.samples, steps=cfg.mppi.steps,
                     sampled=planner.control_len, graph=planner.uses_graph, fusion=cfg.mppi.kernels.fusion,
                     stages=[stage.name for stage in planner.stages()], paper_ms=PAPER_MS[name])
            out["methods"].append(r)
            out["stages"][precision][name] = stage_breakdown(planner, problem, args.stage_solves)
            del planner
    for r in out["methods"]:
        ours = next((o for o in out["methods"] if o["method"] == "ours" and o["precision"] == r["precision"]), None)
        r["ratio_p50"] = round(r["p50_us"] / ours["p50_us"], 2) if ours else None
        r["ratio_mean"] = round(r["mean_us"] / ours["mean_us"], 2) if ours else None
    print_table(out["methods"], [("method", "method", "13"), ("precision", "precision", "9"), ("samples", "N", "5"),
                                 ("steps", "K", "4"), ("sampled", "M/rollout", "9"), ("p50_us", "p50 [us]", "9"),
                                 ("p99_us", "p99 [us]", "9"), ("max_us", "max [us]", "9"),
                                 ("mean_us", "mean [us]", "9"), ("optimize_p50_us", "opt. p50", "9"),
                                 ("ratio_p50", "x ours p50", "10"),
                                 ("ratio_mean", "x ours mean", "11"), ("paper_ms", "paper [ms]", "48")])

    if len(precisions) > 1 and "ours" in args.methods:
        print(f"\n== ours, the precisions interleaved solve by solve ({args.solves} solves each after "
              f"{args.warmup}) ==")
        planners = {x: make_planner(device, [*METHODS["ours"], *args.overrides], model, x)[0] for x in precisions}
        out["interleaved"] = time_interleaved(planners, problem, args.solves, args.warmup)
        del planners
        base = out["interleaved"][precisions[-1]]
        for x, r in out["interleaved"].items():
            print(f"ours {x:<8} p50 {r['p50_us']:>9.1f}  p99 {r['p99_us']:>9.1f}  max {r['max_us']:>9.1f}  mean "
                  f"{r['mean_us']:>9.1f} us  (p50 x {r['p50_us'] / base['p50_us']:.2f} of {precisions[-1]})")

    if args.fusion_ab and "ours" in args.methods:
        fusions = list(dict.fromkeys(args.fusion_ab))
        print(f"\n== ours, mppi.kernels.fusion {' / '.join(fusions)}, interleaved solve by solve "
              f"({args.solves} solves each "
              f"after {args.warmup}) ==")
        out["fusion_ab"] = {}
        for precision in precisions:
            planners = {f: make_planner(device, [*METHODS["ours"], *args.overrides, f'mppi.kernels.fusion="{f}"'],
                                        model,
                                        precision)[0] for f in fusions}
            res = time_interleaved(planners, problem, args.solves, args.warmup)
            del planners
            out["fusion_ab"][precision] = res
            base = res[fusions[0]]
            for f, r in res.items():
                print(f"ours {precision:<8} fusion {f:<5} p50 {r['p50_us']:>9.1f}  p99 {r['p99_us']:>9.1f}  max "
                      f"{r['max_us']:>9.1f}  mean {r['mean_us']:>9.1f} us  (p50 x {r['p50_us'] / base['p50_us']:.3f}"
                      f", mean x {r['mean_us'] / base['mean_us']:.3f} of {fusions[0]})")

    if args.obstacles and "ours" in args.methods:
        out.update(time_obstacles(device, model, problem, precisions, args))

    if args.batched:
        out["batched"] = time_batched(device, model, problem, precisions, args)

    print("\n== stage breakdown (paper Table I), mean us per solve, plain launches ==")
    print("   (" + ("device time from CUDA events" if device != "cpu" else "wall time per stage") + "; with "
          "mppi.kernels.fusion on, 'horizon + sampling' is one kernel, 'cost' includes eq. 18/24's per-sample "
          "reduction, "
          "'update' writes the host's result (no copy out), and on the CPU there is no copy in)")
    for name in args.methods:
        for precision in precisions:
            stages = out["stages"][precision][name]
            grouped: dict[str, float] = {}
            for stage, us in stages.items():
                key = STAGE_GROUPS.get(stage, stage)
                grouped[key] = grouped.get(key, 0.0) + us
            out["stages"][precision][name] = {"raw": stages, "grouped": grouped}
            line = ", ".join(f"{k} {v:.1f}" for k, v in grouped.items())
            print(f"{name:<13} {precision:<8} {line}")
    print("paper (Table I, ours): " + ", ".join(f"{k} {v * 1e3:.2f}" for k, v in PAPER_STAGES_MS.items()))

    if not args.no_sweep:
        print(f"\n== sweep, ours: N x K ({args.sweep_solves} solves each) ==")
        for k in args.sweep_steps:
            crossed = {x: None for x in precisions}
            for n in args.sweep_samples:
                cells = []
                for precision in precisions:
                    planner, _ = make_planner(device, [f"mppi.samples={n}", f"mppi.steps={k}",
                                                       f"mppi.coarse_steps={min(10, k)}", *args.overrides], model,
                                              precision)
                    r = time_solves(planner, problem, args.sweep_solves, min(args.warmup, 50))
                    r.update(samples=n, steps=k, precision=precision)
                    out["sweep"].append(r)
                    cells.append(f"{precision} p50 {r['p50_us']:>9.1f}  p99 {r['p99_us']:>9.1f}  max "
                                 f"{r['max_us']:>9.1f} us")
                    if crossed[precision] is None and r["p50_us"] > 1000.0:
                        crossed[precision] = n
                    del planner
                print(f"K {k:>4}  N {n:>5}  " + "  |  ".join(cells), flush=True)
            for precision in precisions:
                out["crossing_1ms"][precision][str(k)] = crossed[precision]
                print(f"K {k:>4} {precision}: p50 first above 1 ms at N = "
                      f"{crossed[precision] if crossed[precision] else 'none up to ' + str(n)}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
