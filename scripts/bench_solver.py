#!/usr/bin/env python3
"""Solver benchmark: wall time of one single-instance MPPI solve (copy in, kernels, copy out) on one device.

Prints the machine, the package versions, the command, and a table of p50 / p99 / max per configuration;
``--json PATH`` writes the same. Results go into BENCHMARKS.md.

    python scripts/bench_solver.py --device cpu                       # N = 128, K = 64, 5000 solves
    python scripts/bench_solver.py --device cuda --samples 128 1024 8192 --steps 32 64 256
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shared.config import load_config  # noqa: E402
from shared.geometry import rotation_from_quat_wxyz  # noqa: E402
from shared.goals import FIG11_POSITION, FIG11_QUATERNION  # noqa: E402
from shared.robot_model import READY_Q, RobotModel  # noqa: E402
from shared.stats import LatencyStats  # noqa: E402
from solver_side.planner import Planner, resolve_device  # noqa: E402


def machine(device: str) -> dict:
    import warp as wp

    info = {"host": platform.node(), "platform": platform.platform(), "python": platform.python_version(),
            "cpu": _cpu_name(), "device": device,
            "versions": {p: importlib.metadata.version(p) for p in ("warp-lang", "numpy", "pyzmq", "msgpack")}}
    if device.startswith("cuda"):
        d = wp.get_device(device)
        info["gpu"] = d.name
        info["cuda_driver"] = wp.context.runtime.driver_version if hasattr(wp.context, "runtime") else None
    return info


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def bench(device: str, samples: int, steps: int, solves: int, warmup: int, overrides: list[str]) -> dict:
    cfg = load_config(overrides=[*overrides, f"mppi.samples={samples}", f"mppi.steps={steps}",
                                 f"mppi.coarse_steps={min(10, steps)}"])
    model = RobotModel()
    planner = Planner(cfg, model.kinematic_chain(), device)
    rng = np.random.default_rng(0)
    qs = np.asarray(READY_Q) + rng.normal(0.0, 0.05, (64, 7))  # states near the ready pose, prepared up front
    dqs = rng.normal(0.0, 0.2, (64, 7))
    goal_pos, goal_rot = np.asarray(FIG11_POSITION), rotation_from_quat_wxyz(FIG11_QUATERNION)
    for i in range(warmup):
        planner.solve(qs[i % 64], dqs[i % 64], goal_pos, goal_rot)
    stats = LatencyStats()
    t_all = time.perf_counter()
    for i in range(solves):
        t0 = time.perf_counter_ns()
        planner.solve(qs[i % 64], dqs[i % 64], goal_pos, goal_rot)
        stats.record_us((time.perf_counter_ns() - t0) / 1e3)
    wall = time.perf_counter() - t_all
    s = stats.summary()
    return {"device": device, "samples": samples, "steps": steps, "solves": solves, "p50_us": s["p50"],
            "p99_us": s["p99"], "max_us": s["max"], "mean_us": s["mean"], "solves_per_s": round(solves / wall, 1)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N (default auto)")
    p.add_argument("--samples", type=int, nargs="+", default=[128], help="N values (default 128)")
    p.add_argument("--steps", type=int, nargs="+", default=[64], help="K values (default 64)")
    p.add_argument("--solves", type=int, default=5000, help="timed solves per configuration (default 5000)")
    p.add_argument("--warmup", type=int, default=200, help="untimed solves first (default 200)")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="configuration override")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    args = p.parse_args(argv)
    device = resolve_device(args.device)
    info = machine(device)
    info["command"] = "python " + " ".join(shlex.quote(a) for a in [Path(sys.argv[0]).as_posix(), *sys.argv[1:]])
    print(f"machine : {info['cpu']} | {info.get('gpu', 'no GPU used')} | {info['platform']}")
    print(f"versions: python {info['python']}, " + ", ".join(f"{k} {v}" for k, v in info["versions"].items()))
    print(f"command : {info['command']}")
    rows = []
    header = f"{'device':<8} {'N':>6} {'K':>5} {'solves':>7} {'p50 [us]':>10} {'p99 [us]':>10} {'max [us]':>10} " \
             f"{'mean [us]':>10} {'solves/s':>10}"
    print(header)
    print("-" * len(header))
    for n in args.samples:
        for k in args.steps:
            r = bench(device, n, k, args.solves, args.warmup, args.overrides)
            rows.append(r)
            print(f"{r['device']:<8} {n:>6} {k:>5} {r['solves']:>7} {r['p50_us']:>10.0f} {r['p99_us']:>10.0f} "
                  f"{r['max_us']:>10.0f} {r['mean_us']:>10.0f} {r['solves_per_s']:>10.1f}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": info, "results": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
