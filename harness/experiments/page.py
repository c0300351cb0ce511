"""The experiments by name, running one into OUT/results_data/, and OUT/results.md rendered from them.
"""

from __future__ import annotations

import datetime
import json
import time
from pathlib import Path
from typing import Callable

from robot_side.tracking import DWELL_S
from .fig10 import fig10
from .fig11 import fig11
from .fig13 import fig13
from .fig15 import fig15
from .fig9 import fig9
from .goals import goals
from .runner import Runner, defaults_snapshot, machine, stale_fields
from .sizes import FULL, QUICK, TITLES
from .table2 import table2
from .table3 import table3


EXPERIMENTS: dict[str, tuple[str, Callable]] = {  # name -> (its section's title, the function that runs it)
    name: (TITLES[name], run) for name, run in (("table2", table2), ("fig10", fig10), ("fig9", fig9), ("fig11", fig11),
                                                ("fig13", fig13), ("table3", table3), ("fig15", fig15),
                                                ("goals", goals))}
assert list(EXPERIMENTS) == list(TITLES), "every titled experiment has its function, in the page's order"


def experiment_arms(name: str) -> tuple[str, ...]:
    """The arms whose defaults an experiment runs under (a result is stale only where one of theirs changed):
    Table II the planar arm, the random goals every arm the processes run, the rest the FR3."""
    if name == "table2":
        return ("planar2",)
    if name == "goals":
        from .goals import goals_arms

        return tuple(goals_arms())
    return ("fr3",)


def render(out: Path) -> str:
    """docs/results.md from every result JSON under OUT/results_data."""
    lines = ["# Reproducing the paper's experiments", "",
             "Written by `scripts/reproduce.py` from the results in `results_data/`; each section says how it was "
             "run. Every number was measured by that command on the machine named; none is rounded up, and "
             "where our setup differs from the paper's, the section says so. The paper's numbers are from its "
             "text and tables (section IV); its own runs used a GPU solver (RTX 3080 simulation, RTX 2070 Super "
             "robot), ours the Warp device each section's machine line names (the CPU unless it names a GPU).", "",
             "Where our runs differ from the paper's, in short (each section gives the details):", "",
             "- Solve times are of the Warp device on the machine named (the CPU unless it names a GPU); only their "
             "ratios compare with the paper's. They also depend on what else ran on that machine at the time "
             "(several runs at once, or other work: BENCHMARKS.md has uncontended numbers); the closed-loop "
             "numbers do not (lockstep: one solve per simulated tick).",
             "- Table II: the paper gives no dimensions, rate, time step or sampling spread for the planar arm; ours "
             "are in the section. Fig. 15: the paper does not list its nine targets; ours are in the section.",
             "- Table III and Fig. 15: 'STORM-like' is STORM's sampling (conventional MPPI, N = 500, K = 30, "
             "dt = 0.02 s) and pose cost (eq. 43) run in our kernels with the rest of our cost, not STORM's code; "
             "cuRobo is not run.",
             "- Besides the paper's convergence criterion for Fig. 9 and 11 (e_cur < 1e-4), the tables give "
             "e_cur < 1e-3 (Fig. 13's criterion) and the "
             f"1 mm / 0.01 rad band used elsewhere in simppi, settled: a band time is the start of the final stay "
             f"in the band, given only where that stay lasted at least {DWELL_S:g} s to the run's (or the target's, "
             f"the goal's) end (docs/glossary.md, 'reached (settled)').", ""]
    for name, (title, _) in EXPERIMENTS.items():
        path = out / "results_data" / f"{name}.json"
        lines += [f"## {title}", ""]
        if not path.exists():
            lines += [f"Not run yet: `python scripts/reproduce.py {name}`.", ""]
            continue
        res = json.loads(path.read_text())
        changed = stale_fields(res.get("defaults"), experiment_arms(name))
        if changed is None or changed:
            what = ("the defaults it ran under were not recorded" if changed is None else
                    "defaults changed since: " + ", ".join(f"`{k}`" for k in changed[:8]) +
                    (f" and {len(changed) - 8} more" if len(changed) > 8 else ""))
            lines += [f"**Stale** ({what}). Rerun: `python scripts/reproduce.py {name}`.", ""]
        if res["quick"]:
            lines += ["**Quick run** (`--quick`: small sizes, short durations; the numbers say only that the "
                      "pipeline works).", ""]
        lines += [f"Command: `{res['command']}` ({res['date']}, {res['machine']}; {res['wall_s']:.0f} s wall).", ""]
        lines += [f"- {s}" for s in res["setup"]] + [""]
        lines += ["| " + " | ".join(res["columns"]) + " |", "|" + "---|" * len(res["columns"])]
        lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in res["rows"]]
        lines += [""]
        if res.get("summary"):
            lines += [res["summary"], ""]
        lines += [f"![{name}](img/results_{name}.png)", ""]
    return "\n".join(lines)


def run_experiment(name: str, quick: bool, out: Path, runner: Runner, command: str) -> dict:
    """Run one experiment at its quick or full size, its plot into OUT/img and its JSON into OUT/results_data."""
    title, fn = EXPERIMENTS[name]
    sizes = (QUICK if quick else FULL)[name]
    if name == "goals" and runner.seeds is not None:  # --seeds
        sizes = sizes._replace(extra={**sizes.extra, "seeds": tuple(runner.seeds)})
    t0 = time.perf_counter()
    runner.envelope = []
    res = fn(runner, sizes)
    res["setup"].append("Every run goes through the robot loop's own tick (harness.closed_loop: RobotLoop in lockstep, "
                        f"in-process link to the planner), the planner on the Warp device {runner.device} "
                        f"(server.device, --device). Ticks on which the robot's envelope acted, per run: "
                        + "; ".join(runner.envelope) + ".")
    plot = res.pop("plot")
    res.pop("traces", None)
    plot(str(out / "img" / f"results_{name}.png"))
    if quick:
        res["setup"].insert(0, f"Quick sizes: overrides {list(sizes.overrides) or 'none'} on the FR3 runs, "
                               f"duration {sizes.duration_s:g} s, {sizes.extra}.")
    res.update({"name": name, "title": title, "quick": quick, "wall_s": time.perf_counter() - t0,
                "defaults": defaults_snapshot(),
                "device": runner.device, "command": command, "machine": machine(runner.device),
                "date": datetime.date.today().isoformat()})
    (out / "results_data").mkdir(parents=True, exist_ok=True)
    (out / "results_data" / f"{name}.json").write_text(json.dumps(res, indent=1) + "\n")
    return res
