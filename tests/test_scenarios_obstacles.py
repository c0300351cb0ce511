"""The obstacle scenarios (harness/scenes/fr3/obstacle_*.toml): each passes with the collision cost on, and fails with
it off (``cost.collision.enabled=false``), on a contact or clearance check, so each tests that term.

They run with the defaults (the goal-time joint target's "setting B"); shorter durations than ``simppi-scenario``
runs keep the CPU time down (the pass lines are the same; the numbers of the full runs are in docs/scenarios.md,
"Obstacles")."""

from __future__ import annotations

import numpy as np
import pytest

from harness.scenarios import OBSTACLE_TERM_OFF, SCENARIOS, obstacle_clearance, run_scenario, straight_line_clearance

# lockstep runs only: README's test command runs these two at a time (pyproject.toml, markers)
pytestmark = pytest.mark.lockstep

# name -> (duration [s] of the run with the term on, of the run with it off: long enough for the first contact,
# measured at 0.577 s (box, field), 2.950 s (crossing) and within the first 2 s (goal inside); the checks that must
# fail with the term off)
CONTACT = "no contact between the arm and an obstacle"
CLEAR = "link spheres clear of every obstacle"
OBSTACLE_RUNS = {
    "obstacle_box": (3.0, 1.5, (CONTACT, CLEAR)),
    "obstacle_crossing": (6.0, 4.0, (CONTACT, CLEAR)),
    "obstacle_goal_inside": (4.5, 2.0, (CONTACT, CLEAR)),
    "obstacle_field": (6.0, 1.5, (CONTACT, CLEAR)),
}


def _run(name: str, extra: list[str], duration_s: float) -> dict:
    return run_scenario(name, "lockstep", "cpu", list(extra), comparison=False, duration_s=duration_s)


@pytest.mark.parametrize("name", sorted(OBSTACLE_RUNS))
def test_obstacle_scenario_passes_and_fails_with_the_term_off(name):
    """With the collision cost on every pass line holds (no arm-obstacle contact, the link spheres clear, the
    scenario's goal line); with it off the arm touches the obstacle and the scenario fails on those two lines."""
    on_s, off_s, fails_on = OBSTACLE_RUNS[name]
    on = _run(name, [], on_s)
    assert on["passed"], on["checks"]
    assert on["summary"]["obstacle_contact_ticks"] == 0 and on["summary"]["aborted"] is None
    off = _run(name, [OBSTACLE_TERM_OFF], off_s)
    assert not off["passed"]
    for prefix in fails_on:
        check = [c for c in off["checks"] if c["name"].startswith(prefix)]
        assert len(check) == 1 and check[0]["passed"] is False, off["checks"]
    assert off["summary"]["obstacle_contact_ticks"] > 0


def test_clearance_against_pinocchio(rng):
    """The scenarios' clearance (the collision cost's link spheres and distances, through the solver's chain)
    equals the smallest |c - p| - R - r over the link spheres placed by Pinocchio's own frame placements, for a
    sphere obstacle at fresh random q and positions; a moving one is where p + v t puts it."""
    from shared.link_spheres import ARMS, load_link_spheres, plant_spheres_path, world_spheres
    from shared.arms.fr3 import FR3

    model = ARMS["fr3"].model()
    spheres = load_link_spheres("fr3", path=plant_spheres_path("fr3"), model=model)
    data = model.createData()
    lim = FR3().limits
    qs = rng.uniform(lim.lower_rad, lim.upper_rad, (5, 7))
    for q in qs:
        p, v, radius, t = rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.3, 0.3, 3), rng.uniform(0.02, 0.2), 1.7
        full = np.zeros(model.nq)
        full[:7] = q
        c, r = world_spheres(spheres, model, data, full)
        expected = float(np.min(np.linalg.norm(c - (p + v * t), axis=1) - radius - r))
        scene = [{"id": 3, "kind": "sphere", "radius": radius, "position": list(p), "velocity": list(v)}]
        got = obstacle_clearance(scene, np.array([t]), q[None])[0, 0]
        assert got == pytest.approx(expected, abs=1e-9)
    box = SCENARIOS["obstacle_box"].scene  # the straight line from q to itself is that pose's own clearance
    assert straight_line_clearance(box, qs[0], qs[0]) == pytest.approx(
        obstacle_clearance(box, np.zeros(1), qs[:1]).min(), abs=1e-12)


@pytest.mark.parametrize("name", sorted(OBSTACLE_RUNS))
def test_scene_file_round_trip(name, tmp_path):
    """--mode realtime hands the scene to simppi-robot as a TOML file (robot.scene): read back by the robot's own
    loader it is the world the lockstep run builds, obstacle for obstacle."""
    from harness.scenarios import write_scene
    from harness.scenarios.geometry import scene_world
    from shared.world import load_scene

    scene = SCENARIOS[name].scene
    write_scene(scene, tmp_path / "scene.toml")
    assert load_scene(tmp_path / "scene.toml") == scene_world(scene).obstacles()
    assert len(scene) == (16 if name == "obstacle_field" else 1)


def test_nearest_safe_distance():
    """The nearest-safe-pose search of obstacle_goal_inside: a goal clear of every obstacle is its own nearest safe
    pose (d_safe = 0); a goal inside a sphere is not, and the pose found keeps the orientation, lies d_safe from
    the goal and keeps the asked clearance; asking for the margin moves it no closer than asking for contact only."""
    from harness.scenarios import nearest_safe_distance
    from shared.arms.fr3 import READY_Q, FR3
    from solver_side import reference as ref

    sc = SCENARIOS["obstacle_goal_inside"]
    INSIDE_SCENE, INSIDE_GOAL, quat = sc.scene, sc.goals[0]["position"], sc.goals[0]["quaternion"]
    assert INSIDE_SCENE[0]["position"] == INSIDE_GOAL  # the sphere centred on the goal
    far = [dict(INSIDE_SCENE[0], position=[-0.5, -0.5, 1.5])]
    d_free, _ = nearest_safe_distance(far, INSIDE_GOAL, quat, READY_Q, restarts=0)
    assert d_free < 1e-3  # the IK residual: within 1 mm of the goal itself
    d0, _ = nearest_safe_distance(INSIDE_SCENE, INSIDE_GOAL, quat, READY_Q, restarts=0)
    d_margin, q = nearest_safe_distance(INSIDE_SCENE, INSIDE_GOAL, quat, READY_Q, restarts=0, clearance_m=0.05)
    assert INSIDE_SCENE[0]["radius"] < d0 <= d_margin < np.inf
    rot, tip = ref.forward_kinematics(FR3().kinematic_chain(), q)
    assert np.linalg.norm(tip - np.asarray(INSIDE_GOAL)) == pytest.approx(d_margin, abs=1e-12)
    assert np.linalg.norm(ref.rotation_vector(ref.quat_wxyz_matrix(np.asarray(quat)) @ rot.T)) < 0.01
    assert obstacle_clearance(INSIDE_SCENE, np.zeros(1), q[None]).min() >= 0.05
