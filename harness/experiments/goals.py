"""Random reachable 6-D goals for every arm the processes run (harness.random_goals), several seeds, each
(arm, seed) in its own worker process; merging the results of several runs.
"""

from __future__ import annotations

import ast
import json
import math
import time
from pathlib import Path

import numpy as np

from robot_side.tracking import DWELL_S
from shared.config import load_config
from .plots import pyplot, save_figure
from .runner import Runner, envelope_line, fmt, solve_ms
from .sizes import TITLES, Sizes


# issue 12 (the FR3) and issue 14 (the UR5): the random-goal targets; fraction: of all goals over the seeds, reached
# within the hold; median_s: the median time to the band over the reached goals (None: no such target)
GOALS_TARGETS = {"fr3": {"issue": 12, "fraction": 0.98, "median_s": 2.5},
                 "ur5": {"issue": 14, "fraction": 0.95, "median_s": None}}


def goals_arms() -> list[str]:
    """The arms the goals experiment runs: every shipped arm the solver and robot processes run
    (shared.arms.process_arms)."""
    from shared.arms import process_arms

    return list(process_arms())


def goals_run(arm: str, seed: int, count: int, hold_s: float, device: str, overrides: tuple[str, ...]) -> dict:
    """One (arm, seed) run of scripts/bench_goals.py through its own functions (make_goals, drive with the
    robot_loop driver, score, summarise): ``count`` goals of ``seed`` held ``hold_s`` each, the arm's defaults
    and ``overrides``, the planner on ``device``. Runs in a worker process (Runner.parallel)."""
    import solver_side  # noqa: F401  (quiet warp)
    from harness.random_goals import drive, make_goals, score, self_guard_of, summarise

    from shared.arms import build_arm

    cfg = load_config(overrides=[f'model.robot="{arm}"', f'server.device="{device}"', *overrides])
    model = build_arm(cfg.model)
    guard = self_guard_of(cfg, model)
    goals = make_goals(model, count, seed)  # drawn as before (bench_goals --self-clearance 0): no sphere check
    t0 = time.perf_counter()
    trace = drive("robot_loop", cfg, model, goals, hold_s, np.asarray(cfg.robot.start_q), progress=False)
    wall = time.perf_counter() - t0
    results = score(trace, model, goals, hold_s, cfg.robot.period_s, self_guard=guard)
    return {"arm": arm, "seed": seed, "hold_s": hold_s, "wall_s": wall, "device": device,
            "summary": summarise(results, trace.ess, robot=trace.summary["robot"]), "solve_ms": solve_ms(trace),
            "envelope": envelope_line(f"{arm} seed {seed}", trace),
            "ess": np.asarray(trace.ess, dtype=np.float32),  # for the pooled row; not kept in the JSON
            "goals": [{"position": g.position.tolist(), "q": g.q.tolist(), **res._asdict()}
                      for g, res in zip(goals, results, strict=True)]}


def goals_pooled(runs: list[dict]) -> dict:
    """bench_goals.summarise over the goals (and the ESS of every solve) of several runs of one arm."""
    from harness.random_goals import GoalResult, summarise

    results = [GoalResult(**{k: g[k] for k in GoalResult._fields if k in g}) for run in runs for g in run["goals"]]
    every = all("ess" in run for run in runs)  # runs read back from a result JSON have no per-solve ESS
    # the runs' self-distance brakes (each run's summary; runs from before they were kept have none)
    robot = [run["summary"] for run in runs] if all("self_brakes" in run["summary"] for run in runs) else None
    return summarise(results, np.concatenate([run["ess"] for run in runs]) if every else None, robot=robot)


def goals_summary(pooled: dict[str, dict], hold_s: float) -> str:
    """Issue 12's target for the FR3 and issue 14's for the UR5 against each arm's goals over all its seeds
    (``pooled``: arm -> bench_goals.summarise of them): met or missed, by how much."""
    out = []
    for arm, s in pooled.items():
        target = GOALS_TARGETS.get(arm)
        if target is None:
            out.append(f"{arm}: no target")
            continue
        checks = []
        need = math.ceil(target["fraction"] * s["goals"] - 1e-9)
        short = need - s["reached"]
        checks.append((short <= 0, f"{s['reached']}/{s['goals']} reached within the {hold_s:g} s hold "
                                   f"({100 * s['fraction_reached']:.4g} %, target >= {100 * target['fraction']:g} %"
                                   + (")" if short <= 0 else f": {short} more goals needed, "
                                      f"{100 * (target['fraction'] - s['fraction_reached']):.3g} points short)")))
        if target["median_s"] is not None:
            med = s["time_to_band_s"]["median"]
            if med is None:
                checks.append((False, f"median time to band: none (no goal reached; target <= "
                                      f"{target['median_s']:g} s)"))
            else:
                checks.append((med <= target["median_s"], f"median time to band {med:.4g} s (target <= "
                               f"{target['median_s']:g} s" + ("" if med <= target["median_s"] else
                                                               f": {med - target['median_s']:.3g} s over") + ")"))
        v, c = s["joint_limit_violation_ticks"], s["self_contact_ticks"]
        checks.append((v == 0, f"{v} joint-limit violation ticks (target 0)"))
        checks.append((c == 0, f"{c} self-contact ticks (target 0)"))
        if "self_brakes" in s:  # the robot's self-distance brake a last resort (none from an honest solver)
            b = s["self_brakes"]
            checks.append((b == 0, f"{b} self-distance brakes ({s['self_brake_ticks']} ticks; target 0)"))
        missed = [text for ok, text in checks if not ok]
        verdict = "met" if not missed else f"missed ({len(missed)} of {len(checks)} checks)"
        out.append(f"{arm.upper()} against simppi's target: {verdict}; "
                   + "; ".join(("" if ok else "MISSED: ") + text for ok, text in checks))
    note = "" if hold_s == 5.0 else f" (the targets are for goals held 5 s; these were held {hold_s:g} s)"
    return "Random-goal targets, over all seeds of each arm" + note + ": " + ". ".join(out) + "."


def goals(r: Runner, sz: Sizes) -> dict:
    """scripts/bench_goals.py's random reachable 6-D goals for every arm the processes run, several seeds, each
    (arm, seed) in its own worker process; issue 12's (FR3) and issue 14's (UR5) targets."""
    count, seeds, hold = sz.extra["goals"], sz.extra["seeds"], sz.duration_s
    names = goals_arms()
    calls = [(f"goals {arm} seed {seed}", (arm, seed, count, hold, r.device, tuple(sz.overrides)))
             for arm in names for seed in seeds]
    runs = r.parallel(goals_run, calls)
    r.envelope += [run["envelope"] for run in runs]
    walls = ", ".join(f"{run['arm']} seed {run['seed']} {run['wall_s']:.0f} s" for run in runs)
    res = goals_result(runs, count, hold, list(sz.overrides),
                       f"Each (arm, seed) ran in its own fresh worker process, {min(r.jobs, len(calls))} at once "
                       f"(--jobs {r.jobs}); wall per run: {walls}.")
    res["plot"] = lambda f: _plot_goals(f, runs, hold)
    return res


GOALS_COLUMNS = ["arm", "seed", "goals M", "reached", "time to band, median [s]", "time to band, p90 [s]",
                 "final pos. error, median [mm]", "final pos. error, worst [mm]", "final ori. error, median [rad]",
                 "final ori. error, worst [rad]", "joint-limit violation ticks", "self-contact ticks", "self brakes",
                 "self-brake ticks", "min. predicted self clearance [mm]", "ESS p5", "ESS p50", "mean solve [ms]"]


def goals_result(runs: list[dict], count: int, hold: float, overrides: list[str], how: str) -> dict:
    """The goals experiment's result (rows per (arm, seed) and per arm over its seeds, the targets' verdicts, the
    setup) from its runs (goals_run's dicts; a run without "ess", read back from a result JSON, gives its arm's
    pooled row no ESS). ``how``: the setup's line on how the runs were made."""
    names = list(dict.fromkeys(run["arm"] for run in runs))
    seeds = sorted({run["seed"] for run in runs})

    def row(arm, seed, s, solve):
        t, pos, ori, ess = s["time_to_band_s"], s["final_pos_err_m"], s["final_ori_err_rad"], s.get("ess", {})
        return [arm, seed, s["goals"], s["reached"], fmt(t["median"]), fmt(t["p90"]), fmt(pos["median"] * 1e3),
                fmt(pos["max"] * 1e3), fmt(ori["median"]), fmt(ori["max"]), s["joint_limit_violation_ticks"],
                s["self_contact_ticks"], fmt(s.get("self_brakes")), fmt(s.get("self_brake_ticks")),
                fmt(None if s.get("min_self_clearance_m") is None else s["min_self_clearance_m"] * 1e3),
                fmt(ess.get("p5")), fmt(ess.get("p50")), fmt(solve)]

    rows, pooled = [], {}
    for arm in names:
        mine = sorted((run for run in runs if run["arm"] == arm), key=lambda run: run["seed"])
        rows += [row(arm, run["seed"], run["summary"], run["solve_ms"]) for run in mine]
        pooled[arm] = goals_pooled(mine)
        if len(mine) > 1:
            rows.append(row(arm, "all", pooled[arm], float(np.mean([run["solve_ms"] for run in mine]))))
    kept = [{k: v for k, v in run.items() if k not in ("ess", "envelope")} for run in runs]
    return {
        "columns": list(GOALS_COLUMNS),
        "dwell_s": DWELL_S,  # reached: in the band for at least this long to the hold's end (None in older results)
        "rows": rows, "runs": kept, "pooled": pooled, "overrides": list(overrides),
        "summary": goals_summary(pooled, hold),
        "setup": [f"scripts/bench_goals.py's benchmark through its own functions (make_goals, drive with the "
                  f"robot_loop driver, score, summarise), for every arm the solver and robot processes run "
                  f"({', '.join(names)}: `model.robot`), seeds {', '.join(map(str, seeds))}: M = {count} goals per "
                  f"seed, each held {hold:g} s in turn from wherever the arm was when the previous one ended, the "
                  f"first from the arm's start pose (robot.start_q); each arm's defaults"
                  + (f" and {overrides}" if overrides else "") + ".",
                  "A goal is the controlled frame's pose at a random q drawn uniformly inside the arm's joint limits, "
                  "kept if free of self-collision by the exact check, well-conditioned (manipulability >= 0.05) and "
                  "clear of the base (>= 0.2 m from its z axis, >= 0.1 m above the floor); any orientation. Reached "
                  f"(settled): inside the 1 mm / 0.01 rad band at the end of its hold and without a break for at "
                  f"least {DWELL_S:g} s before; time to band (the start of that stay) over the reached goals; final "
                  "errors at the end of each hold; joint-limit violation ticks: some joint "
                  "beyond its limit; self-contact ticks: MuJoCo contacts between links that should not touch; self "
                  "brakes, self-brake ticks: the robot's self-distance brake (robot_side/self_guard.py) fired, and "
                  "the ticks it held the arm; min. predicted self clearance: the smallest clearance between the "
                  "arm's link spheres where it would come to rest if it braked (the brake's check; it brakes below "
                  "safety.self_margin_m); ESS: "
                  "(sum w)^2 / sum w^2 of eq. 25's weights, per solve. Rows 'all': every seed of the arm together "
                  "(what the targets are judged on).",
                  how],
    }


def merge_goals(dirs: list[Path], out: Path) -> dict:
    """One goals result in OUT/results_data (and its plot in OUT/img) from the goals results of several
    ``reproduce.py goals --seeds ...`` runs (DIR/results_data/goals.json each): their runs together, the rows, the
    pooled rows and the verdicts recomputed from the per-goal results. Refused (ValueError, naming what differs)
    unless every part is a run of the same size (full or --quick), goal count, hold, device, overrides and
    defaults, with no (arm, seed) twice. The pooled rows' ESS needs every solve's value, which a result JSON does
    not keep: it is left out."""
    parts = []
    for d in dirs:
        path = Path(d) / "results_data" / "goals.json"
        if not path.exists():
            raise ValueError(f"--merge-goals: {path} does not exist (run reproduce.py goals --out {d} first)")
        parts.append((path, json.loads(path.read_text())))
    first_path, first = parts[0]

    def same(key, what):
        for path, res in parts[1:]:
            if res.get(key) != first.get(key):
                raise ValueError(f"--merge-goals: {path} and {first_path} differ in {what}: "
                                 f"{res.get(key)!r} against {first.get(key)!r}")

    same("quick", "their size (a --quick run merges only with --quick runs)")
    same("defaults", "the defaults they ran under")
    same("dwell_s", "what 'reached' means (the dwell in the band; None: a result from before the dwell)")
    runs = [run for _, res in parts for run in res["runs"]]
    for key, what in (("hold_s", "the hold"), ("device", "the solver's device")):
        values = {run[key] for run in runs}
        if len(values) > 1:
            raise ValueError(f"--merge-goals: the runs differ in {what}: {sorted(values)}")
    counts = {len(run["goals"]) for run in runs}
    if len(counts) > 1:
        raise ValueError(f"--merge-goals: the runs differ in their goal count M: {sorted(counts)}")
    seen = set()
    for run in runs:
        if (run["arm"], run["seed"]) in seen:
            raise ValueError(f"--merge-goals: {run['arm']} seed {run['seed']} is in more than one part")
        seen.add((run["arm"], run["seed"]))

    def line(res, start):  # the part's setup line that starts with (or, for the goals line, holds) ``start``
        return next((text for text in res["setup"] if text.startswith(start) or start in text), "")

    def overrides(res) -> list[str]:  # the --set overrides the part ran with
        if "overrides" in res:
            return list(res["overrides"])
        # a result written before the field: its goals line names them after "each arm's defaults and "
        tail = line(res, "each arm's defaults").split("each arm's defaults", 1)[-1]
        return ast.literal_eval(tail[len(" and "):].rstrip(".")) if tail.startswith(" and ") else []

    for path, res in parts[1:]:
        if overrides(res) != overrides(first):
            raise ValueError(f"--merge-goals: {path} and {first_path} ran with different overrides: "
                             f"{overrides(res)!r} against {overrides(first)!r}")
    how = ("Merged (`reproduce.py --merge-goals`) from " + "; ".join(
        f"`{res['command']}` ({res['date']}, {res['machine']}; {res['wall_s']:.0f} s wall; "
        f"{line(res, 'Each (arm, seed) ran')})"
        for _, res in parts) + " The rows 'all' give no ESS: a result file keeps each run's ESS quantiles, not "
           "every solve's value; each seed's row has its own.")
    hold = runs[0]["hold_s"]
    res = goals_result(runs, len(runs[0]["goals"]), hold, overrides(first), how)
    if first.get("quick"):
        res["setup"].insert(0, line(first, "Quick sizes:"))
    envelope = [line(r, "Every run goes through") for _, r in parts]
    envelope = [e for e in envelope if "per run: " in e]
    if len(envelope) == len(parts):  # run_experiment's line on the robot loop and its envelope, the parts' together
        res["setup"].append(envelope[0].split("per run: ", 1)[0] + "per run: "
                            + "; ".join(e.split("per run: ", 1)[1].rstrip(".") for e in envelope) + ".")
    res.update({"name": "goals", "title": TITLES["goals"], "quick": bool(first.get("quick")),
                "wall_s": sum(r["wall_s"] for _, r in parts), "defaults": first["defaults"],
                "device": first["device"], "command": " + ".join(r["command"] for _, r in parts),
                "machine": first["machine"] if all(r["machine"] == first["machine"] for _, r in parts)
                else "; ".join(dict.fromkeys(r["machine"] for _, r in parts)),
                "date": max(r["date"] for _, r in parts)})
    _plot_goals(str(out / "img" / "results_goals.png"), runs, hold)
    (out / "results_data").mkdir(parents=True, exist_ok=True)
    (out / "results_data" / "goals.json").write_text(json.dumps(res, indent=1) + "\n")
    return res


def _plot_goals(path: str, runs: list[dict], hold_s: float) -> None:
    """Per arm, each seed's time to band of every goal, sorted; a goal not reached marked with a cross at the hold."""
    plt = pyplot()
    names = list(dict.fromkeys(run["arm"] for run in runs))
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4), squeeze=False, sharey=True)
    for ax, arm in zip(axes[0], names, strict=True):
        for run in (run for run in runs if run["arm"] == arm):
            times = sorted(g["time_to_band_s"] for g in run["goals"] if g["reached"])
            misses = sum(not g["reached"] for g in run["goals"])
            (line,) = ax.plot(range(1, len(times) + 1), times, ".-", label=f"seed {run['seed']}"
                              + (f" ({misses} not reached)" if misses else ""))
            if misses:
                ax.plot(range(len(times) + 1, len(times) + misses + 1), [hold_s] * misses, "x", ms=9, mew=2,
                        color=line.get_color())
        median = GOALS_TARGETS.get(arm, {}).get("median_s")
        if median is not None:
            ax.axhline(median, color="k", ls="--", lw=0.8, label=f"target median {median:g} s")
        ax.axhline(hold_s, color="tab:red", ls=":", lw=0.8, label=f"hold {hold_s:g} s (x: not reached)")
        ax.set_title(arm)
        ax.set_xlabel("goal, sorted by time to band")
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("time to the 1 mm / 0.01 rad band [s]")
    axes[0][0].set_ylim(bottom=0.0)
    save_figure(fig, path, "Random reachable 6-D goals: time to band per goal")
