"""The obstacle scenarios (issue 15; harness/scenarios.py): each passes with the collision cost on, and fails with
it off (``cost.collision.enabled=false``), on a contact or clearance check, so each tests that term.

They run with the goal-time joint target's settings (scripts/goal_ik.toml, "setting B") as overrides, until those
are the defaults; shorter durations than ``simppi-scenario`` runs keep the CPU time down (the pass lines are the
same; the numbers of the full runs are in docs/scenarios.md, "Obstacles")."""

from __future__ import annotations

import numpy as np
import pytest

from harness.scenarios import OBSTACLE_TERM_OFF, SCENARIOS, obstacle_clearance, run_scenario, straight_line_clearance

SETTING_B = ['mppi.goal_ik="on"', 'mppi.informed="on"', "mppi.informed_guide_w=100.0",
             "mppi.informed_guide_fade=0.05", 'mppi.temperature_mode="relative"', "mppi.temperature_relative=0.3",
             "horizon.dt2_max_s=0.1", "cost.tracking.w_ori=50.0"]

# name -> (duration [s] of the test's run, the checks that must fail with the term off)
OBSTACLE_RUNS = {
    "obstacle_box": (3.0, ("no contact between the arm and an obstacle",)),
    "obstacle_crossing": (6.0, ("no contact between the arm and an obstacle",)),
    "obstacle_goal_inside": (6.0, ("no contact between the arm and an obstacle",)),
    "obstacle_field": (6.0, ("no contact between the arm and an obstacle",)),
}


def _run(name: str, extra: list[str]) -> dict:
    duration, _ = OBSTACLE_RUNS[name]
    return run_scenario(name, "lockstep", "cpu", [*SETTING_B, *extra], comparison=False, duration_s=duration)


@pytest.mark.parametrize("name", sorted(OBSTACLE_RUNS))
def test_obstacle_scenario_passes_and_fails_with_the_term_off(name):
    """With the collision cost on every pass line holds (no arm-obstacle contact, the link spheres clear, the
    scenario's goal line); with it off the same run touches the obstacle and fails."""
    on = _run(name, [])
    assert on["passed"], on["checks"]
    assert on["summary"]["obstacle_contact_ticks"] == 0 and on["summary"]["aborted"] is None
    off = _run(name, [OBSTACLE_TERM_OFF])
    assert not off["passed"]
    for prefix in OBSTACLE_RUNS[name][1]:
        check = [c for c in off["checks"] if c["name"].startswith(prefix)]
        assert len(check) == 1 and check[0]["passed"] is False, off["checks"]
    assert off["summary"]["obstacle_contact_ticks"] > 0


def test_clearance_against_pinocchio(rng):
    """The scenarios' clearance (the collision cost's link spheres and distances, through the solver's chain)
    equals the smallest |c - p| - R - r over the link spheres placed by Pinocchio's own frame placements, for a
    sphere obstacle at fresh random q and positions; a moving one is where p + v t puts it."""
    from shared.link_spheres import ARMS, load_link_spheres, plant_spheres_path, world_spheres
    from shared.robot_model import RobotModel

    model = ARMS["fr3"].model()
    spheres = load_link_spheres("fr3", path=plant_spheres_path("fr3"), model=model)
    data = model.createData()
    lim = RobotModel().limits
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
    from harness.scenarios import _scene_world, _write_scene
    from shared.world import load_scene

    scene = SCENARIOS[name].scene
    _write_scene(scene, tmp_path / "scene.toml")
    assert load_scene(tmp_path / "scene.toml") == _scene_world(scene).obstacles()
    assert len(scene) == (16 if name == "obstacle_field" else 1)
