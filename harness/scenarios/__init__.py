"""``simppi-scenario``: the paper's constraint experiments (section IV-B.2, Fig. 6-8, and Fig. 12) and four with
obstacles, as closed-loop runs with pass/fail lines. Each scenario is a data file, a scene
(harness/scenes/ARM/NAME.toml: start, goals, obstacles, pass lines, plot; docs/scenarios.md, "Adding a
scenario"); ``simppi-scenario FILE.toml`` runs one that is not shipped.

Each scenario runs the robot loop's own tick (robot_side.loop.RobotLoop: control law, safety envelope, joint guard,
torque-rate limit, watchdog) on its goals, records its per-tick trace, checks its pass lines, and optionally plots
the run. In lockstep (the default) the planner runs in the same process behind an in-process link
(harness.closed_loop, no sockets); ``--mode realtime`` runs the solver and the robot as two processes over ZeroMQ
(harness.loopback), since a realtime robot needs the solver beside it, not inside its tick.

* ``joint_limit_yaw`` (Fig. 6): from the ready pose, the flange's yaw is commanded 5/3 pi further in five steps of
  pi/3 (every 3 s), position held. Pass: no joint ever outside its limit; no joint closer to its limit than twice
  the robot's joint-guard margin (the guard alone stops joints at its margin, so this line is eq. 31-33's work:
  with ``cost.limits.enabled=false`` it fails); final yaw error <= 0.05 rad. The ticks on which the guard held a
  joint back are reported.
* ``workspace_boundary`` (Fig. 7): a target 0.3 m beyond the reachable workspace for 6 s, then one near the start.
  Pass: manipulability >= 0.02 at every tick; back within 1 mm / 0.01 rad.
* ``self_collision`` (Fig. 8): a goal pose only self-colliding configurations reach. Pass: MuJoCo reports no
  contact between the robot's links at any tick; the final distance to the goal is reported. The robot's
  self-distance brake and the solver's self-distance term are off here (``safety.self_brake=false``,
  ``cost.self_distance.enabled=false``): the scenario tests eq. 34's term alone.
* ``local_minimum`` (Fig. 12): four positions, 6 s each, with the dynamic horizon. Pass: all four converge. The
  same goals are also run with a fixed dt2 = 0.02 s and reported.

The obstacle scenarios (not in the paper; the scene's obstacles are in the robot's world from t = 0, mocap bodies in
the plant). Each passes only with no arm-obstacle contact at any tick (``obstacle_contact_ticks``) and the collision
cost's link spheres clear of every obstacle (clearance >= 0), and fails with ``cost.collision.enabled=false``
(tests/test_scenarios_obstacles.py):

* ``obstacle_box``: a box between the ready pose and the Fig. 11 goal. Pass: the goal reached.
* ``obstacle_crossing``: a sphere crosses the forearm at 0.3 m/s while the arm holds the Fig. 11 goal. Pass: back
  within 1 mm / 0.01 rad over the last 1 s.
* ``obstacle_goal_inside``: the goal inside a sphere. Pass: at rest, and at the nearest safe pose (final position
  error within one search step of d_safe, geometry.nearest_safe_distance).
* ``obstacle_field``: 16 static obstacles. Pass: the Fig. 11 goal reached.

On the UR5 (``--set model.robot="ur5"``) six of them run, adapted to its workspace (harness/scenes/ur5):
``self_collision`` (the tool driven down beside the base, which folds the wrist into the upper arm; pass: no
self-contact and the exact link distance > 0 at every tick; fails with ``cost.self_collision.enabled=false``), the
four obstacle scenarios (``obstacle_box``: a box on the arc the flange swings along when the shoulder pan alone turns
the start pose 60 degrees; ``obstacle_crossing``: a sphere sweeps the forearm while the arm holds its start pose;
``obstacle_field``: 16 obstacles on obstacle_box's way; ``obstacle_goal_inside``: the goal 0.3 m below the start
inside a sphere; each fails with ``cost.collision.enabled=false``) and ``local_minimum`` (Fig. 12's four targets
moved lower, 4 s each). ``joint_limit_yaw`` and ``workspace_boundary`` have no UR5 scene and refuse the UR5 before
anything runs; docs/scenarios.md ("The UR5") says why.
"""

from __future__ import annotations

from harness.scenarios.checks import CHECKS, Check
from harness.scenarios.geometry import (nearest_safe_distance, obstacle_clearance, position_guard_ticks,
                                        straight_line_clearance)
from harness.scenarios.plots import PLOTS
from harness.scenarios.runner import entry, format_result, main, run_scenario, write_goals, write_scene
from harness.scenarios.scene import Scenario, arm_scenes, load_scene_file, scenario_for, scene_arms

# The obstacle scenarios fail with the collision cost off (tests/test_scenarios_obstacles.py).
OBSTACLE_TERM_OFF = "cost.collision.enabled=false"

__all__ = ["CHECKS", "PLOTS", "Check", "OBSTACLE_TERM_OFF", "Scenario", "arm_scenes", "entry", "format_result",
           "load_scene_file", "main", "nearest_safe_distance", "obstacle_clearance", "own_term_off",
           "position_guard_ticks", "run_scenario", "scenario_for", "scene_arms", "straight_line_clearance",
           "write_goals", "write_scene"]


def own_term_off(name: str, robot: str = "fr3") -> list[str]:
    """The overrides that switch scenario ``name``'s own cost term off (its scene's ``term_off``): with them the
    scenario fails (tests/test_scenarios.py; numbers in docs/scenarios.md)."""
    return list(scenario_for(name, robot).term_off)


def __getattr__(name: str):
    # SCENARIOS: the FR3's scenes by name; ARM_SCENARIOS: every other arm's; OWN_TERM_OFF: each FR3 constraint
    # scenario without obstacles -> the override that switches its own cost term off (the first of its term_off)
    if name == "SCENARIOS":
        return arm_scenes("fr3")
    if name == "ARM_SCENARIOS":
        return {arm: arm_scenes(arm) for arm in scene_arms() if arm != "fr3"}
    if name == "OWN_TERM_OFF":
        return {n: sc.term_off[0] for n, sc in arm_scenes("fr3").items() if sc.term_off and sc.scene is None}
    raise AttributeError(f"module 'harness.scenarios' has no attribute {name!r}")
