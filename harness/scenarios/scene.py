"""Scenes: a scenario as a data file (harness/scenes/ARM/NAME.toml, docs/scenarios.md "Adding a scenario").

A scene file holds everything a scenario is: its name and figure, its simulated time, the configuration overrides
it runs with (and those that switch its own cost term off), an optional start configuration, its goals, its
obstacles, its pass lines (``[[check]]``: a check kind of harness.scenarios.checks and its parameters) and its plot
(``[plot]``: a plot kind of harness.scenarios.plots). Goals are poses, written out or made from the start pose by
a named recipe (``position = "start"``, ``offset``, ``orientation = "start" | "down"``, ``yaw_rad``,
``turn_about_z_rad``); an obstacle is a scene file's ``[[obstacle]]`` (shared.world.obstacle's fields, docs/world.md)
or one that passes ``through`` a point at ``at_s`` with its ``velocity``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from harness.scenarios.checks import CHECKS, check_params
from harness.scenarios.geometry import rot_z, start_pose
from harness.scenarios.plots import PLOTS, plot_params
from shared.errors import ConfigError
from shared.geometry import quat_wxyz_from_rotation

SCENES_DIR = Path(__file__).resolve().parents[1] / "scenes"
DOWN = (0.0, 1.0, 0.0, 0.0)  # (w, x, y, z): the flange pointing down
ORIENTATIONS = ("start", "down")
SCENE_KEYS = {"name", "figure", "duration_s", "criteria", "overrides", "term_off", "start_q", "comparison", "goal",
              "obstacle", "check", "plot"}
GOAL_KEYS = {"t", "position", "offset", "orientation", "quaternion", "yaw_rad", "turn_about_z_rad"}


@dataclass(frozen=True)
class Scenario:
    """One scene, read (:func:`load_scene_file`) for arm ``robot``; ``goals`` are the TOML [[goal]] tables the run
    hands the robot (t, position, quaternion), ``scene`` the obstacles (shared.world.obstacle's fields) in the
    robot's world from t = 0 (None: no world)."""

    name: str
    figure: str
    robot: str
    duration_s: float
    goals: list[dict]
    checks: list[dict]  # each {"kind": ..., parameters...}
    plot: dict  # {"kind": ..., "title": ..., parameters...}
    criteria: str = ""  # the pass criteria in words (docs/scenarios.md)
    overrides: list[str] = field(default_factory=list)
    term_off: list[str] = field(default_factory=list)  # the overrides that switch the scenario's own term off
    scene: list[dict] | None = None
    comparison: tuple[str, list[str]] | None = None  # (label, extra overrides) for a reported second run
    start_q: tuple[float, ...] | None = None  # None: the arm's own start configuration
    goal_specs: list[dict] = field(default_factory=list)  # the [[goal]] tables as written
    obstacle_specs: list[dict] = field(default_factory=list)  # the [[obstacle]] tables as written
    path: str = ""


def _err(path: str, where: str, value: Any, valid: str) -> ConfigError:
    return ConfigError(f"{path}: {where}", value, valid)


def _vector(path: str, where: str, value: Any, n: int) -> list[float]:
    if (not isinstance(value, list) or len(value) != n
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise _err(path, where, value, f"a list of {n} numbers")
    return [float(v) for v in value]


def _number(path: str, where: str, value: Any) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise _err(path, where, value, "a finite number")
    return float(value)


def resolve_goal(spec: dict, robot: str, start_q, path: str, i: int) -> dict:
    """A [[goal]] table as the robot's goal file has it: (t, position, quaternion). Position: a list or "start"
    (the start pose's), plus ``offset``; orientation: ``quaternion`` (w, x, y, z) or ``orientation`` "start" /
    "down", then turned by ``yaw_rad`` about the base's z axis; ``turn_about_z_rad`` turns the whole pose (what the
    first joint alone does to the start pose)."""
    where = f"goal[{i}]"
    extra = set(spec) - GOAL_KEYS
    if extra:
        raise _err(path, f"{where}.{sorted(extra)[0]}", spec[sorted(extra)[0]], f"one of {sorted(GOAL_KEYS)}")
    if "t" not in spec:
        raise _err(path, f"{where}.t", None, "the goal's start time [s], a number >= 0")
    t = _number(path, f"{where}.t", spec["t"])
    rot0, pos0 = start_pose(robot, start_q)
    pos = spec.get("position")
    if pos == "start":
        pos = [float(v) for v in pos0]
    elif pos is None:
        raise _err(path, f"{where}.position", None, 'a list of 3 numbers [m] or "start"')
    else:
        pos = _vector(path, f"{where}.position", pos, 3)
    if "offset" in spec:
        off = _vector(path, f"{where}.offset", spec["offset"], 3)
        pos = [float(p + o) for p, o in zip(pos, off, strict=True)]
    if ("quaternion" in spec) == ("orientation" in spec):
        raise _err(path, where, sorted(set(spec) & {"quaternion", "orientation"}),
                   'exactly one of quaternion = [w, x, y, z] and orientation = "start" or "down"')
    rot = None
    if "quaternion" in spec:
        quat = _vector(path, f"{where}.quaternion", spec["quaternion"], 4)
    elif spec["orientation"] == "down":
        quat = list(DOWN)
    elif spec["orientation"] == "start":
        rot = rot0
    else:
        raise _err(path, f"{where}.orientation", spec["orientation"], f"one of {list(ORIENTATIONS)}")
    if "yaw_rad" in spec:
        turn = rot_z(_number(path, f"{where}.yaw_rad", spec["yaw_rad"]))
        rot = turn @ (rot if rot is not None else _rot_of(quat))
    if "turn_about_z_rad" in spec:
        turn = rot_z(_number(path, f"{where}.turn_about_z_rad", spec["turn_about_z_rad"]))
        pos = [float(v) for v in turn @ np.asarray(pos)]
        rot = turn @ (rot if rot is not None else _rot_of(quat))
    if rot is not None:
        quat = [float(v) for v in quat_wxyz_from_rotation(rot)]
    return {"t": t, "position": pos, "quaternion": quat}


def _rot_of(quat) -> np.ndarray:
    from shared.geometry import rotation_from_quat_wxyz

    return rotation_from_quat_wxyz(quat)


def resolve_obstacle(spec: dict, path: str, i: int) -> dict:
    """An [[obstacle]] table as shared.world.obstacle reads it; ``through`` (3) and ``at_s``: the obstacle passes
    through that point at that time, so its position at t = 0 is through - velocity * at_s."""
    out = {k: v for k, v in spec.items() if k not in ("through", "at_s")}
    if ("through" in spec) != ("at_s" in spec):
        raise _err(path, f"obstacle[{i}]", sorted(set(spec) & {"through", "at_s"}), "both through and at_s, or "
                   "neither")
    if "through" in spec:
        if "position" in spec:
            raise _err(path, f"obstacle[{i}].position", spec["position"], "absent when through and at_s are given")
        through = _vector(path, f"obstacle[{i}].through", spec["through"], 3)
        at_s = _number(path, f"obstacle[{i}].at_s", spec["at_s"])
        vel = _vector(path, f"obstacle[{i}].velocity", spec.get("velocity", [0.0, 0.0, 0.0]), 3)
        out["position"] = [c - v * at_s for c, v in zip(through, vel, strict=True)]
    from shared.world import WorldReject, obstacle

    try:
        obstacle(out, f"obstacle[{i}].")
    except WorldReject as exc:
        raise _err(path, exc.field, out, exc.detail) from exc
    return out


def _words(text: str) -> str:
    """A scene's criteria with {band} and {dwell_s} as the robot's own (robot_side.tracking)."""
    from robot_side.tracking import DWELL_S, ORI_BAND_RAD, POS_BAND_M

    return text.format(band=f"{POS_BAND_M * 1e3:g} mm / {ORI_BAND_RAD:g} rad", dwell_s=f"{DWELL_S:g} s")


def load_scene_file(path: str | Path, robot: str) -> Scenario:
    """The scene in TOML file ``path`` for arm ``robot``; a ConfigError naming the file, the field and what is
    valid for anything it cannot use (unknown check or plot kinds included)."""
    p = str(path)
    try:
        raw = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError("scene file", p, f"a readable TOML scene file ({exc})") from exc
    extra = set(raw) - SCENE_KEYS
    if extra:
        raise _err(p, sorted(extra)[0], raw[sorted(extra)[0]], f"one of {sorted(SCENE_KEYS)}")
    for key in ("name", "figure", "duration_s", "goal", "check", "plot"):
        if key not in raw:
            raise _err(p, key, None, "present (docs/scenarios.md, adding a scenario)")
    duration = _number(p, "duration_s", raw["duration_s"])
    if duration <= 0:
        raise _err(p, "duration_s", duration, "a number of seconds > 0")
    start_q = None
    if "start_q" in raw:
        from shared.arms import arm_description

        start_q = tuple(_vector(p, "start_q", raw["start_q"], arm_description(robot).dof))
    goal_specs = list(raw["goal"])
    goals = [resolve_goal(g, robot, start_q, p, i) for i, g in enumerate(goal_specs)]
    obstacle_specs = list(raw.get("obstacle", []))
    scene = [resolve_obstacle(o, p, i) for i, o in enumerate(obstacle_specs)] if obstacle_specs else None
    checks = list(raw["check"])
    for i, c in enumerate(checks):
        if c.get("kind") not in CHECKS:
            raise _err(p, f"check[{i}].kind", c.get("kind"), f"one of {sorted(CHECKS)}")
        check_params(c, f"{p}: check[{i}]")
    plot = dict(raw["plot"])
    if plot.get("kind") not in PLOTS:
        raise _err(p, "plot.kind", plot.get("kind"), f"one of {sorted(PLOTS)}")
    plot_params(plot, f"{p}: plot")
    comparison = None
    if "comparison" in raw:
        comparison = (str(raw["comparison"]["label"]), [str(s) for s in raw["comparison"]["overrides"]])
    return Scenario(name=str(raw["name"]), figure=str(raw["figure"]), robot=robot, duration_s=duration, goals=goals,
                    checks=checks, plot=plot, criteria=_words(str(raw.get("criteria", ""))),
                    overrides=[str(s) for s in raw.get("overrides", [])],
                    term_off=[str(s) for s in raw.get("term_off", [])], scene=scene, comparison=comparison,
                    start_q=start_q, goal_specs=goal_specs, obstacle_specs=obstacle_specs, path=p)


@lru_cache(maxsize=None)
def arm_scenes(robot: str) -> dict[str, Scenario]:
    """Every shipped scene of arm ``robot`` (harness/scenes/ROBOT/*.toml) by name."""
    folder = SCENES_DIR / robot
    out = {}
    for f in sorted(folder.glob("*.toml")) if folder.is_dir() else []:
        sc = load_scene_file(f, robot)
        if sc.name != f.stem:
            raise _err(str(f), "name", sc.name, f"the file's own name, {f.stem!r}")
        out[sc.name] = sc
    return out


def scene_arms() -> tuple[str, ...]:
    """The arms with shipped scenes (folders of harness/scenes)."""
    return tuple(sorted(d.name for d in SCENES_DIR.iterdir() if d.is_dir()))


def all_names() -> list[str]:
    return sorted({n for arm in scene_arms() for n in arm_scenes(arm)})


def scenario_for(name: str, robot: str) -> Scenario:
    """Scenario ``name`` as it runs on arm ``robot`` (``model.robot``): its scene file for that arm
    (harness/scenes/ROBOT/NAME.toml), or a scene file's path (NAME ending in .toml); a ConfigError naming what is
    valid otherwise."""
    if name.endswith(".toml"):
        return load_scene_file(name, robot)
    names = all_names()
    if name not in names:
        raise ConfigError("scenario", name, f"one of {names} or a scene file (.toml)")
    variants = arm_scenes(robot)
    if name not in variants:
        built = [a for a in scene_arms() if name in arm_scenes(a)]
        arms = " or ".join(f'"{a}"' for a in built)
        raise ConfigError("model.robot", robot, f"{arms} for scenario {name!r} (built for the "
                          f"{', '.join(a.upper() for a in built)}); on {robot!r} the scenarios are "
                          f"{sorted(variants) or 'none'}")
    return variants[name]
