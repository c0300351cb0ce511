"""docs/scenarios.md's obstacle and UR5 sections, run and written from the runs (scripts/scenarios_report.py).

A *job* is one scenario run: a scene (harness/scenes/ARM/NAME.toml) with its own cost term on or off (the scene's
``term_off``). :func:`run_jobs` runs jobs (several at once in worker processes with ``jobs`` > 1) and stores each
result as ``KEY.json`` (the runner's result, plus ``robot``, ``term``, ``overrides`` and ``wall_s``);
:func:`obstacles_section` and :func:`ur5_section` write the Markdown from such results: the scenes from their
files (world, goal, pass lines), the runs from the stored numbers and check lines. Nothing in a section states a
finding that is not computed from the results.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable, NamedTuple

from harness.scenarios.scene import Scenario, arm_scenes

OBSTACLE_NAMES = ("obstacle_box", "obstacle_crossing", "obstacle_goal_inside", "obstacle_field")
UR5_NAMES = ("self_collision", "obstacle_box", "obstacle_crossing", "obstacle_field", "obstacle_goal_inside",
             "local_minimum")
CONTACT_KINDS = {"no_obstacle_contact": "obstacle", "no_self_contact": "self"}
DISTANCE_KINDS = ("clearance", "link_distance")


class Job(NamedTuple):
    robot: str  # model.robot
    name: str  # the scene's name
    term: str  # "on", "off" (the scene's term_off applied) or "-" (a scene without term_off)

    @property
    def key(self) -> str:
        return f"{self.robot}_{self.name}" + (f"_{self.term}" if self.term != "-" else "")

    def overrides(self) -> list[str]:
        sc = arm_scenes(self.robot)[self.name]
        arm = [f'model.robot="{self.robot}"'] if self.robot != "fr3" else []
        return [*arm, *(sc.term_off if self.term == "off" else [])]


def jobs_for(part: str) -> list[Job]:
    """The runs of section ``part`` ("obstacles": the FR3's four obstacle scenes; "ur5": the UR5's scenes), each
    scene with its own term on and, where it has one, off."""
    robot, names = {"obstacles": ("fr3", OBSTACLE_NAMES), "ur5": ("ur5", UR5_NAMES)}[part]
    out = []
    for name in names:
        sc = arm_scenes(robot)[name]
        out += [Job(robot, name, "on"), Job(robot, name, "off")] if sc.term_off else [Job(robot, name, "-")]
    return out


def run_job(job: Job, device: str, duration_s: float | None = None) -> dict:
    """One job through harness.scenarios.run_scenario (lockstep), with its wall time."""
    from harness.scenarios.runner import run_scenario

    t0 = time.perf_counter()
    result = run_scenario(job.name, "lockstep", device, job.overrides(), duration_s=duration_s)
    return {**result, "robot": job.robot, "term": job.term, "overrides": job.overrides(),
            "wall_s": time.perf_counter() - t0, "measured": machine()}


def machine() -> str:
    """Today's date, this host and its processor, and Python's version: where and when a run was made."""
    import platform
    from datetime import date

    return (f"{date.today().isoformat()}, {platform.node()} ({platform.processor() or platform.machine()}), "
            f"Python {platform.python_version()}")


def run_jobs(jobs: list[Job], device: str, folder: Path, workers: int = 1, duration_s: float | None = None,
             say: Callable[[str], None] = print) -> dict[str, dict]:
    """Run ``jobs`` (``workers`` at once, each in its own process when > 1) and store each as folder/KEY.json;
    returns the results by key."""
    folder.mkdir(parents=True, exist_ok=True)
    out: dict[str, dict] = {}

    def store(job: Job, result: dict) -> None:
        result = {**result, "at_once": workers}
        (folder / f"{job.key}.json").write_text(json.dumps(result, indent=2) + "\n")
        out[job.key] = result
        say(f"[{len(out)}/{len(jobs)}] {job.key}: {'PASS' if result['passed'] else 'FAIL'} "
            f"({result['wall_s']:.1f} s) -> {folder / (job.key + '.json')}")

    if workers <= 1:
        for job in jobs:
            store(job, run_job(job, device, duration_s))
        return out
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(run_job, job, device, duration_s): job for job in jobs}
        for f in as_completed(futures):
            store(futures[f], f.result())
    return out


def load_results(folder: Path, jobs: list[Job]) -> dict[str, dict]:
    """The stored results of ``jobs`` in ``folder`` (KEY.json each); a FileNotFoundError naming the missing ones."""
    missing = [j.key for j in jobs if not (folder / f"{j.key}.json").exists()]
    if missing:
        raise FileNotFoundError(f"{folder}: no results for {', '.join(missing)} (run without --from to make them)")
    return {j.key: json.loads((folder / f"{j.key}.json").read_text()) for j in jobs}


# -- the scenes, from their files ----------------------------------------------------------------------------------

def _xyz(v) -> str:
    return "(" + ", ".join(f"{x:.3f}".rstrip("0").rstrip(".") if x != 0 else "0" for x in v) + ")"


def _mm(v: float) -> str:
    return f"{v * 1e3:g} mm"


def describe_obstacle(spec: dict, resolved: dict) -> str:
    """One [[obstacle]] in words: kind, size, where, how it moves."""
    kind = spec["kind"]
    if kind == "sphere":
        size = f"radius {_mm(spec['radius'])}"
    elif kind == "box":
        size = "half extents " + " x ".join(_mm(h) for h in spec["half_extents"])
    else:
        size = f"radius {_mm(spec['radius'])}, half length {_mm(spec['half_length'])}"
    vel = spec.get("velocity", [0.0, 0.0, 0.0])
    if any(vel):
        where = (f"moving {_xyz(vel)} m/s, through {_xyz(spec['through'])} at t = {spec['at_s']:g} s"
                 if "through" in spec else f"moving {_xyz(vel)} m/s from {_xyz(resolved['position'])}")
    else:
        where = f"at {_xyz(resolved['position'])}"
    return f"a {kind} (id {spec['id']}), {size}, {where}"


def describe_world(sc: Scenario, most: int = 3) -> str:
    """The scene's obstacles: each in words, or for more than ``most`` their count by kind."""
    if not sc.obstacle_specs:
        return "no obstacles"
    if len(sc.obstacle_specs) > most:
        kinds = [o["kind"] for o in sc.obstacle_specs]
        plural = {"sphere": "spheres", "box": "boxes", "capsule": "capsules"}
        counts = ", ".join(f"{kinds.count(k)} {plural[k] if kinds.count(k) > 1 else k}"
                           for k in ("sphere", "box", "capsule") if k in kinds)
        return f"{len(kinds)} obstacles ({counts}; `{Path(sc.path).parent.name}/{Path(sc.path).name}`)"
    return "; ".join(describe_obstacle(s, r) for s, r in zip(sc.obstacle_specs, sc.scene, strict=True))


def describe_goal(spec: dict, resolved: dict) -> str:
    """One [[goal]] in words: where (and how it was made from the start pose), its orientation, from when."""
    pos = _xyz(resolved["position"])
    if spec.get("position") == "start":
        pos += " (the start pose's" + (f" + {_xyz(spec['offset'])}" if "offset" in spec else "")
        pos += (f", turned {math.degrees(spec['turn_about_z_rad']):.0f} deg about the base's z axis"
                if "turn_about_z_rad" in spec else "") + ")"
    elif "offset" in spec:
        pos += f" ({_xyz(spec['position'])} + {_xyz(spec['offset'])})"
    if "orientation" in spec:
        ori = {"start": "the start's orientation", "down": "the flange down"}[spec["orientation"]]
    else:
        ori = "quaternion (w, x, y, z) " + _xyz(spec["quaternion"])
    if "yaw_rad" in spec:
        ori += f", turned {spec['yaw_rad']:.3f} rad about z"
    return f"{pos}, {ori}, from t = {resolved['t']:g} s"


def scene_table(scenes: list[Scenario]) -> list[str]:
    lines = ["| scenario | world | goal | own pass lines | simulated |", "|---|---|---|---|---|"]
    for sc in scenes:
        goals = "; ".join(describe_goal(s, r) for s, r in zip(sc.goal_specs, sc.goals, strict=True))
        lines.append(f"| `{sc.name}` | {describe_world(sc)} | {goals} | {sc.criteria} | {sc.duration_s:g} s |")
    return lines


# -- the runs, from their results ----------------------------------------------------------------------------------

def _mark(c: dict) -> str:
    return "reported" if c["passed"] is None else ("pass" if c["passed"] else "FAIL")


def contact_cell(result: dict) -> str:
    """Contact ticks (most at once): arm-obstacle for a scene with obstacles, link-link for self_collision."""
    kinds = {c.get("kind") for c in result["checks"]}
    s = result["summary"]
    if "no_obstacle_contact" in kinds:
        n, most, what = s["obstacle_contact_ticks"], s["max_obstacle_contacts"], ""
    elif "no_self_contact" in kinds:
        n, most, what = s["contact_ticks"], s["max_contacts"], " self-contacts"
    else:
        return "-"
    return f"**0**{what}" if n == 0 else f"{n} ({most}){what}"


def distance_cell(result: dict) -> str:
    """The smallest clearance (link spheres to obstacles) or exact link distance, and when, as its check says."""
    found = [c for c in result["checks"] if c.get("kind") in DISTANCE_KINDS]
    return "<br>".join(f"{c['detail']} ({_mark(c)})" for c in found) or "-"


def own_lines_cell(result: dict) -> str:
    """The scenario's other check lines (its goal line and what it reports), as the runner printed them."""
    lines = [f"{c['name']}: {_mark(c)}, {c['detail']}" for c in result["checks"]
             if c.get("kind") not in CONTACT_KINDS and c.get("kind") not in DISTANCE_KINDS]
    if "comparison" in result:
        comp = result["comparison"]
        lines += [f"with {comp['label']} (reported): {c['name']}: {_mark(c)}, {c['detail']}" for c in comp["checks"]]
    return "<br>".join(lines) or "-"


def result_cell(result: dict) -> str:
    word = "**PASS**" if result["passed"] else "FAIL"
    return word + (f" (aborted: {result['summary']['aborted']})" if result["summary"].get("aborted") else "")


def runs_table(results: dict[str, dict], term_label: str) -> list[str]:
    lines = [f"| scenario | {term_label} | result | contact ticks (most at once) | smallest clearance / link distance "
             "| own lines | wall time |", "|---|---|---|---|---|---|---|"]
    last = None
    for r in results.values():
        sim = r["summary"]["duration_s"]
        full = arm_scenes(r["robot"])[r["scenario"]].duration_s
        name = (f"`{r['scenario']}` ({sim:g} s" + (f", shortened from {full:g} s" if sim < full else "") + ")"
                if r["scenario"] != last else "")
        last = r["scenario"]
        lines.append(f"| {name} | {r['term']} | {result_cell(r)} | {contact_cell(r)} | {distance_cell(r)} | "
                     f"{own_lines_cell(r)} | {r['wall_s']:.1f} s |")
    return lines


def _runs(keys: list[str]) -> str:
    return ", ".join(keys)


def findings(results: dict[str, dict]) -> list[str]:
    """Sentences computed from the results: how many passed with the term on and failed with it off, and the
    robot's envelope counts over all runs."""
    on = {k: r for k, r in results.items() if r["term"] in ("on", "-")}
    off = {k: r for k, r in results.items() if r["term"] == "off"}
    label = {k: f"`{r['scenario']}` ({r['term']})" for k, r in results.items()}
    out = [f"With the own term on, {sum(r['passed'] for r in on.values())} of {len(on)} runs pass"
           + (f" (failed: {_runs([label[k] for k, r in on.items() if not r['passed']])})"
              if not all(r["passed"] for r in on.values()) else "")
           + (f"; with it off, {sum(not r['passed'] for r in off.values())} of {len(off)} fail"
              + (f" (passed: {_runs([label[k] for k, r in off.items() if r['passed']])})"
                 if any(r["passed"] for r in off.values()) else "") if off else "") + "."]
    counts = [("joint-limit violations (ticks)", lambda s: s["joint_limit_violations"]),
              ("ticks with self-contact", lambda s: s["contact_ticks"]),
              ("brake events", lambda s: s["robot"]["brake_events"]),
              ("contact brakes", lambda s: s["robot"].get("contact_brakes", 0)),
              ("self-collision brakes", lambda s: s["robot"].get("self_brakes", 0))]
    for what, get in counts:
        hits = [f"{label[k]}: {get(r['summary'])}" for k, r in results.items() if get(r["summary"])]
        out.append(f"{what[0].upper()}{what[1:]}: {'none in any run' if not hits else _runs(hits)}.")
    return out


def _how(results: dict[str, dict], command: str) -> list[str]:
    r0 = next(iter(results.values()))
    devices = sorted({r["summary"]["solver"]["device"] for r in results.values()})
    where = " and ".join(sorted({r.get("measured", "(not recorded)") for r in results.values()}))
    return [f"Measured on {where}. Each run: `{command}` (lockstep, solver on {', '.join(devices)}, the defaults of "
            f"`model.robot = \"{r0['robot']}\"`); wall time: the run's own (`run_scenario` in its "
            f"process), {' or '.join(str(n) for n in sorted({r.get('at_once', 1) for r in results.values()}))} "
            "run(s) at once (`--jobs`)."]


OBSTACLES_INTRO = (
    "Four scenes of `harness/scenes/fr3/` put obstacles in the robot's world at t = 0 (their `[[obstacle]]` tables; "
    "in the MuJoCo plant they are mocap bodies, so a contact with the arm is physical and counted as "
    "`obstacle_contact_ticks`) and run through the robot loop's own tick in lockstep like the four above: "
    "`simppi-scenario NAME` (`--duration S` for a shorter run), each with the collision cost on and off "
    "(`--set cost.collision.enabled=false`). Their checks share three lines: **no arm-obstacle contact** at any tick; "
    "**the link spheres clear**: the smallest signed distance between the collision cost's own link spheres and any "
    "obstacle (where p + v t puts it), at every tick, is >= 0 (the spheres cover the plant's shapes and are fatter "
    "than the arm, so this is stricter than no contact; docs/collision.md); and the scenario's own goal line. "
    "`tests/test_scenarios_obstacles.py` checks both ways with shorter runs.")

UR5_INTRO = (
    "`simppi-scenario NAME --set 'model.robot=\"ur5\"'` runs NAME's UR5 scene (`harness/scenes/ur5/NAME.toml`): the "
    "same check kinds, on poses in the UR5's workspace, from its start pose (`shared.arms.ur5.START_Q`), with the "
    "UR5's MuJoCo plant, its link spheres (`shared/data/ur5_link_spheres_plant.json`, docs/link_spheres.md), its exact "
    "collision shapes (`shared.self_collision.CollisionChecker` on the UR5: the convex hulls MuJoCo collides) and "
    "`model.robot = \"ur5\"`'s own defaults, eq. 34's term on with the UR5's network "
    "(`shared/data/ur5_self_collision.npz`, docs/self_collision.md). Each constraint scene runs with its own term on "
    "and off (its `term_off`: `cost.self_collision.enabled=false` for `self_collision`, "
    "`cost.collision.enabled=false` for the obstacle ones); `tests/test_scenarios_ur5.py` checks both ways with "
    "shorter runs. `joint_limit_yaw` and `workspace_boundary` have no UR5 scene and refuse the UR5 before anything "
    "runs: the yaw that drives the FR3's joint 7 to its limit is wrist 3's on the UR5, whose range (+-2 pi) it does "
    "not reach from the start, so the scenario would test nothing; and eq. 35's term is set for the FR3 (the "
    "manipulability of the UR5 runs below is in their summaries), so a UR5 variant needs it tuned first.")


def _manipulability(results: dict[str, dict]) -> str:
    worst = min(results.values(), key=lambda r: r["summary"]["min_manipulability"])
    return (f"Smallest manipulability over these runs: {worst['summary']['min_manipulability']:.2e} "
            f"(`{worst['scenario']}`, {worst['term']}); `workspace_boundary`'s FR3 pass line is >= 0.02.")


def obstacles_section(results: dict[str, dict], generated_by: str) -> str:
    scenes = [arm_scenes("fr3")[n] for n in OBSTACLE_NAMES]
    lines = ["## Obstacles (not in the paper)", "", OBSTACLES_INTRO, "", *scene_table(scenes), "", generated_by, "",
             *_how(results, "simppi-scenario NAME --device DEVICE [--set cost.collision.enabled=false]"), "",
             *runs_table(results, "cost.collision"), "", " ".join(findings(results)), ""]
    return "\n".join(lines)


def ur5_section(results: dict[str, dict], generated_by: str) -> str:
    scenes = [arm_scenes("ur5")[n] for n in UR5_NAMES]
    lines = ["## The UR5 (`--set model.robot=\"ur5\"`)", "", UR5_INTRO, "", *scene_table(scenes), "", generated_by,
             "", *_how(results, "simppi-scenario NAME --device DEVICE --set 'model.robot=\"ur5\"' [--set OVERRIDE]"),
             "", *runs_table(results, "own term"), "", " ".join([*findings(results), _manipulability(results)]), ""]
    return "\n".join(lines)
