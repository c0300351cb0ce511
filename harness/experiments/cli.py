"""Re-run the paper's experiments and write docs/results.md: our number beside the paper's, with a plot each.

    simppi-reproduce                 # every experiment, full size (long on a CPU)
    simppi-reproduce fig11 table3    # some of them; docs/results.md keeps the others' last results
    simppi-reproduce --quick         # small versions of all (what the tests run), into a temp dir
    simppi-reproduce goals --jobs 6 --device cuda   # the random goals, 6 runs at once, solver on a GPU

Experiments: table2 (planar arm: conventional vs single-instance sampling, eq. 41-42), fig9 (single-instance vs
spline sampling at a fixed horizon), fig10 (cubic-spline trajectory tracking), fig11 (dt2 = 0.02 s, dynamic,
0.25 s), fig13 (eB1 x eB2), table3 (STORM-like configurations vs ours with eq. 43), fig15 (nine targets switched
every 5 s, four infeasible), goals (scripts/bench_goals.py's random reachable 6-D goals, 50 per seed held 5 s each,
seeds 0-2 (--seeds), for every arm the processes run: the FR3 and the UR5; issue 12's and 14's targets). Each runs
the robot loop's own tick (harness.closed_loop: RobotLoop in lockstep, with its control law, safety envelope, joint
guard, torque-rate limit and watchdog, over an in-process link to the Planner; MuJoCo plant; one solve per tick), the
Planner on the Warp device that --device names (cpu, the default, or cuda: the first CUDA device), recorded in each
result's setup and machine lines. goals runs each (arm, seed) in its own fresh worker process, --jobs N at once
(default: the CPUs this process may use); a failed worker fails the experiment with its error. Each result is kept
as JSON in OUT/results_data/ and OUT/results.md is rendered from all that are there. OUT is docs/ for a full run; a
--quick run writes to a new temporary directory (printed) unless --out is given, so it never overwrites the full
results. Needs matplotlib and tqdm (dependencies of simppi).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from .goals import merge_goals
from .page import EXPERIMENTS, render, run_experiment
from .runner import Runner
from .sizes import FULL, QUICK

ROOT = Path(__file__).resolve().parents[2]  # the checkout: docs/ is the full results' home


def default_jobs() -> int:
    """--jobs' default: the CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no sched_getaffinity (macOS, Windows)
        return os.cpu_count() or 1


def _jobs(text: str) -> int:
    """--jobs' type: an integer >= 1 (argparse names the flag in its error)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of worker processes >= 1, got {text!r}")
    return value


def _seed(text: str) -> int:
    """--seeds' type: a whole number >= 0 (numpy's generators take no negative seed)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiments", nargs="*", metavar="EXPERIMENT",
                   help=f"which to run (default all): {', '.join(EXPERIMENTS)}")
    p.add_argument("--quick", action="store_true", help="small versions (seconds each; what the tests run)")
    p.add_argument("--out", help="where results.md, img/ and results_data/ go (default docs/; with --quick a new "
                   "temporary directory, so that a quick run never overwrites the full results)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--render-only", action="store_true", help="run nothing: rewrite results.md from the results "
                   "already in OUT/results_data")
    p.add_argument("--jobs", type=_jobs, default=default_jobs(), metavar="N", help="worker processes at once for "
                   "the goals experiment, one fresh process per (arm, seed) run (default: the CPUs this process "
                   f"may use, {default_jobs()} here)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="the Warp device of every run's "
                   "planner (server.device): cpu (default) or cuda (the first CUDA device); recorded in each "
                   "result's setup and machine lines")
    p.add_argument("--seeds", type=_seed, nargs="+", metavar="S", help="the goals experiment's seeds (default "
                   f"{' '.join(map(str, FULL['goals'].extra['seeds']))}; "
                   f"{' '.join(map(str, QUICK['goals'].extra['seeds']))} with --quick); only with goals named")
    p.add_argument("--merge-goals", nargs="+", metavar="DIR", help="run nothing: one goals result in OUT from the "
                   "goals results in DIR/results_data of several `goals --seeds` runs (same goals, hold, device, "
                   "defaults; each (arm, seed) once), then rewrite OUT/results.md")
    args = p.parse_args(argv)
    unknown = [e for e in args.experiments if e not in EXPERIMENTS]
    if unknown:
        print(f"error: unknown experiment {unknown[0]!r}: expected some of {', '.join(EXPERIMENTS)}",
              file=sys.stderr)
        return 2
    if args.seeds is not None and "goals" not in args.experiments:
        print("error: argument --seeds: only the goals experiment has seeds; name it (e.g. reproduce.py goals "
              "--seeds 0)", file=sys.stderr)
        return 2
    if args.seeds is not None and len(set(args.seeds)) != len(args.seeds):
        print(f"error: argument --seeds: each seed once, got {args.seeds}", file=sys.stderr)
        return 2
    try:
        import matplotlib  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError as exc:
        print(f"error: scripts/reproduce.py needs matplotlib and tqdm ({exc.name} is missing): "
              "pip install -e .", file=sys.stderr)
        return 2
    from tqdm import tqdm

    device = args.device
    if device == "cuda" and not args.render_only:
        from shared.errors import ConfigError
        from solver_side.device import resolve_device

        try:
            device = resolve_device("cuda")
        except ConfigError as exc:
            print(f"error: argument --device: cuda is not usable here: {exc}", file=sys.stderr)
            return 2
    if args.out is not None:
        out = Path(args.out)
    elif args.quick:
        import tempfile

        out = Path(tempfile.mkdtemp(prefix="simppi-reproduce-quick-"))
        print(f"--quick without --out: writing to {out} (docs/ keeps the full results)")
    else:
        out = ROOT / "docs"
    if args.merge_goals:
        try:
            merge_goals([Path(d) for d in args.merge_goals], out)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"merged {len(args.merge_goals)} goals results into {out / 'results_data' / 'goals.json'}")
    if args.render_only or args.merge_goals:
        (out / "results.md").write_text(render(out))
        print(f"wrote {out / 'results.md'}")
        return 0
    names = args.experiments or list(EXPERIMENTS)
    command = "python scripts/reproduce.py" + (" --quick" if args.quick else "") + \
        (f" --device {args.device}" if args.device != "cpu" else "") + \
        (" " + " ".join(args.experiments) if args.experiments else "") + \
        (" --seeds " + " ".join(map(str, args.seeds)) if args.seeds is not None else "")
    runner = Runner(not args.no_progress, device=device, jobs=args.jobs,
                    seeds=tuple(args.seeds) if args.seeds is not None else None)
    for name in tqdm(names, desc="experiments", unit="exp", disable=args.no_progress):
        res = run_experiment(name, args.quick, out, runner, command)
        print(f"{name}: {res['wall_s']:.1f} s", flush=True)
    (out / "results.md").write_text(render(out))
    print(f"wrote {out / 'results.md'}")
    return 0


def entry() -> None:
    """Console entry point ``simppi-reproduce``."""
    raise SystemExit(main())
