"""The one scenario runner: a scene (harness.scenarios.scene) through the closed-loop driver (lockstep:
harness.closed_loop, the planner in process; realtime: harness.loopback, two processes over ZeroMQ), its checks
(harness.scenarios.checks) on the run's summary and trace, its plot; and ``simppi-scenario``'s command line."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from harness.loopback import LoopbackOptions, format_summary, run_loopback
import harness.scenarios.checks as ck
import harness.scenarios.plots as plots
from harness.scenarios.geometry import scene_world
from harness.scenarios.scene import Scenario, all_names, scenario_for
from shared.arms import build_arm
from shared.config import load_config
from shared.goals import Goal, GoalSchedule


def write_goals(goals: list[dict], path: Path) -> None:
    """The goals as the robot's goal file (``robot.goals``: [[goal]] tables)."""
    lines = []
    for g in goals:
        lines += ["[[goal]]", f"t = {g['t']!r}", f"position = {g['position']!r}", f"quaternion = {g['quaternion']!r}",
                  ""]
    path.write_text("\n".join(lines))


def write_scene(scene: list[dict], path: Path) -> None:
    """The obstacles as the robot's scene file (``robot.scene``: [[obstacle]] tables)."""
    lines = []
    for ob in scene:
        lines.append("[[obstacle]]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in ob.items()]
        lines.append("")
    path.write_text("\n".join(lines))


def _start_overrides(sc: Scenario) -> list[str]:
    return [f"robot.start_q={json.dumps(list(sc.start_q))}"] if sc.start_q is not None else []


def _run(sc: Scenario, mode: str, device: str, overrides: list[str], tmp: Path, tag: str) -> tuple[dict, dict]:
    trace_path = tmp / f"{sc.name}_{tag}.npz"
    overrides = [*sc.overrides, *_start_overrides(sc), *overrides]
    if mode == "lockstep":
        return _run_in_process(sc, device, overrides, trace_path)
    goals = tmp / f"{sc.name}_{tag}_goals.toml"
    write_goals(sc.goals, goals)
    scene = []
    if sc.scene is not None:
        scene_path = tmp / f"{sc.name}_{tag}_scene.toml"
        write_scene(sc.scene, scene_path)
        scene = [f"robot.scene={json.dumps(str(scene_path))}"]
    summary = run_loopback(LoopbackOptions(mode=mode, duration_s=sc.duration_s, goals_file=str(goals), device=device,
                                           overrides=[*overrides, *scene], trace=str(trace_path), quiet=True))
    with np.load(trace_path) as f:
        trace = {k: f[k] for k in f.files}
    return summary, trace


def _run_in_process(sc: Scenario, device: str, overrides: list[str], trace_path: Path) -> tuple[dict, dict]:
    """The scenario through RobotLoop's tick over the in-process link (lockstep); the trace is saved as the robot
    saves it (``simppi-robot --trace``)."""
    from harness.closed_loop import run_in_process
    from solver_side.device import resolve_device

    cfg = load_config(overrides=overrides)
    model = build_arm(cfg.model)
    schedule = GoalSchedule([Goal(g["t"], g["position"], g["quaternion"]) for g in sc.goals])
    world = scene_world(sc.scene) if sc.scene is not None else None
    run = run_in_process(cfg, model, schedule, sc.duration_s, device=resolve_device(device), world=world)
    np.savez(trace_path, **run.loop.trace)
    return run.summary, dict(run.loop.trace)


def _checked(sc: Scenario, summary: dict, trace: dict, overrides: list[str]) -> tuple[ck.Run, list[ck.Check]]:
    run = ck.Run(summary, trace, load_config(overrides=[*sc.overrides, *_start_overrides(sc), *overrides]), sc)
    return run, ck.run_checks(run)


def run_scenario(name: str, mode: str = "lockstep", device: str = "auto", overrides: list[str] | None = None,
                 plot: str | None = None, keep_trace: str | None = None, comparison: bool = True,
                 duration_s: float | None = None) -> dict:
    """Run one scenario; returns {"scenario", "figure", "mode", "summary", "checks", "passed", ["comparison"]}.
    ``name``: a shipped scene (harness/scenes/ARM/NAME.toml, for the arm ``model.robot`` of the overrides) or a
    scene file's path. ``duration_s``: a shorter (or longer) run than the scene's own."""
    overrides = list(overrides or [])
    sc = scenario_for(name, load_config(overrides=overrides).model.robot)
    if duration_s is not None:
        sc = dataclasses.replace(sc, duration_s=float(duration_s))
    with tempfile.TemporaryDirectory(prefix="simppi-scenario-") as tmp_name:
        tmp = Path(tmp_name)
        summary, trace = _run(sc, mode, device, overrides, tmp, "main")
        run, checks = _checked(sc, summary, trace, overrides)
        result = {"scenario": sc.name, "figure": sc.figure, "mode": mode, "summary": summary,
                  "checks": [c._asdict() for c in checks],
                  "passed": all(c.passed for c in checks if c.passed is not None) and summary["aborted"] is None}
        other = None
        if sc.comparison and comparison:
            label, extra = sc.comparison
            other_summary, other_trace = _run(sc, mode, device, [*overrides, *extra], tmp, "comparison")
            _, other_checks = _checked(sc, other_summary, other_trace, [*overrides, *extra])
            result["comparison"] = {"label": label, "overrides": extra, "summary": other_summary,
                                    "checks": [c._asdict() for c in other_checks]}
            other = (label, other_trace)
        if keep_trace:
            Path(keep_trace).mkdir(parents=True, exist_ok=True)
            for f in tmp.glob("*.npz"):
                shutil.copy(f, Path(keep_trace) / f.name)
        if plot:
            plots.draw(run, plot, other)
    return result


def format_result(result: dict) -> str:
    lines = [f"== scenario {result['scenario']} ({result['figure']}), {result['mode']} ==",
             format_summary(result["summary"]),
             "(the table reports every goal; the check lines below are the scenario's own criteria, and not "
             "every scenario's goal is meant to be reached: an unreachable target, a goal inside an obstacle, a "
             "pose only self-collision reaches, a yaw step held 3 s)"]
    for c in result["checks"]:
        mark = "INFO" if c["passed"] is None else ("PASS" if c["passed"] else "FAIL")
        lines.append(f"{mark} {c['name']}: {c['detail']}")
    if "comparison" in result:
        comp = result["comparison"]
        lines.append(f"-- also run with {comp['label']} (reported, not a pass criterion):")
        for c in comp["checks"]:
            lines.append(f"   {'reached' if c['passed'] else 'NOT reached' if c['passed'] is not None else ''} "
                         f"{c['name']}: {c['detail']}")
    lines.append(f"RESULT {result['scenario']}: {'PASS' if result['passed'] else 'FAIL'}")
    return "\n".join(lines)


class _NameOrFile(argparse.Action):
    def __call__(self, parser, namespace, value, option_string=None):
        if not value.endswith(".toml") and value not in all_names():
            parser.error(f"argument name: invalid choice: {value!r} (choose from {', '.join(all_names())}, or a "
                         "scene file NAME.toml)")
        setattr(namespace, self.dest, value)


def main(argv: list[str] | None = None) -> int:
    doc = sys.modules["harness.scenarios"].__doc__  # the package's docstring (it is imported: runner is its module)

    p = argparse.ArgumentParser(prog="simppi-scenario", description=doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", action=_NameOrFile, help=f"which scenario ({', '.join(all_names())}) or a scene file "
                   "(.toml, docs/scenarios.md: adding a scenario)")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep", help="robot clock (default "
                   "lockstep)")
    p.add_argument("--device", default="auto", help="solver device (default auto)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="configuration override for both sides (repeatable)")
    p.add_argument("--arm", metavar="FILE", help="an arm file (TOML, docs/arms.md; e.g. the arm.toml simppi-arm "
                   "wrote): the arm the scenario runs on (model.arm; default model.robot's, the FR3); a scene file "
                   "then gives the scene for that arm (docs/arm_files/scenes/)")
    p.add_argument("--json", metavar="PATH", help="write the summary, the checks and the pass/fail result")
    p.add_argument("--plot", metavar="PATH", help="write a PNG plot of the run (needs matplotlib)")
    p.add_argument("--keep-trace", metavar="DIR", help="keep the robot's per-tick traces (.npz) in DIR")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default the scenario's own)")
    p.add_argument("--no-comparison", action="store_true", help="skip the reported second run (local_minimum)")
    args = p.parse_args(argv)
    if args.arm:  # as an override, so that a realtime run's two processes read the same file
        args.overrides.append(f"model.arm={json.dumps(str(Path(args.arm).expanduser().resolve()))}")
    if args.plot:
        plots.pyplot()  # fail before running when matplotlib is missing
    if args.duration is not None and not args.duration > 0:
        p.error(f"--duration {args.duration}: expected a number of seconds > 0")
    result = run_scenario(args.name, args.mode, args.device, args.overrides, args.plot, args.keep_trace,
                          not args.no_comparison, args.duration)
    print(format_result(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0 if result["passed"] else 1


def entry() -> None:
    from shared.cli import run_main

    sys.exit(run_main(main))
