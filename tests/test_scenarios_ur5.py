"""The scenarios that apply on the UR5 (issue 14; harness/scenarios.py, ARM_SCENARIOS): ``--set model.robot="ur5"``
runs a scenario's UR5 variant. obstacle_box passes with the collision cost on and fails with it off, on its contact
and clearance lines; local_minimum (a goal-reaching scenario, not a constraint one) reaches its targets; the
scenarios without a UR5 variant refuse the UR5 before anything runs.

Shorter runs than ``simppi-scenario`` (the pass lines are the same; the full runs' numbers are in docs/scenarios.md,
"The UR5")."""

from __future__ import annotations

import numpy as np
import pytest

from harness.scenarios import (ARM_SCENARIOS, OBSTACLE_TERM_OFF, SCENARIOS, obstacle_clearance, run_scenario,
                               scenario_for, straight_line_clearance)
from shared.errors import ConfigError

UR5 = ['model.robot="ur5"']
CONTACT = "no contact between the arm and an obstacle"
CLEAR = "link spheres clear of every obstacle"
# obstacle_box: duration [s] of the run with the term on (the goal reached at 2.08 s on dev, seeds 0-2) and with it
# off (the first contact near 0.7 s)
UR5_BOX_ON_S, UR5_BOX_OFF_S = 3.0, 1.5


def _run(name: str, extra: list[str], duration_s: float) -> dict:
    return run_scenario(name, "lockstep", "cpu", [*UR5, *extra], comparison=False, duration_s=duration_s)


def test_ur5_obstacle_box_passes_and_fails_with_the_term_off():
    """The UR5's obstacle_box: with the collision cost on, no contact, the link spheres clear and the goal reached;
    with it off the wrist runs into the box (contacts counted by the plant) and the scenario fails on both lines."""
    on = _run("obstacle_box", [], UR5_BOX_ON_S)
    assert on["passed"], on["checks"]
    assert on["summary"]["obstacle_contact_ticks"] == 0 and on["summary"]["aborted"] is None
    off = _run("obstacle_box", [OBSTACLE_TERM_OFF], UR5_BOX_OFF_S)
    assert not off["passed"]
    for prefix in (CONTACT, CLEAR):
        check = [c for c in off["checks"] if c["name"].startswith(prefix)]
        assert len(check) == 1 and check[0]["passed"] is False, off["checks"]
    assert off["summary"]["obstacle_contact_ticks"] > 0


def test_ur5_local_minimum_reaches_its_targets():
    """The UR5's local_minimum (Fig. 12's four targets moved into its workspace): each converges (1 mm / 0.01 rad,
    staying) within its 6 s."""
    result = run_scenario("local_minimum", "lockstep", "cpu", UR5, comparison=False)
    assert result["passed"], result["checks"]
    goals = result["summary"]["goals"]
    assert len(goals) == 4 and all(g["converged"] for g in goals)
    assert result["summary"]["joint_limit_violations"] == 0



def test_scenarios_without_a_ur5_variant_refuse_it():
    """Every scenario without a UR5 variant is refused with model.robot = "ur5" before anything runs, naming
    model.robot and the scenarios the UR5 has; with a variant, the variant is what runs."""
    have = set(ARM_SCENARIOS["ur5"])
    assert have == {"obstacle_box", "local_minimum"}
    for name in sorted(set(SCENARIOS) - have):
        with pytest.raises(ConfigError) as err:
            run_scenario(name, "lockstep", "cpu", UR5)
        assert err.value.field == "model.robot" and "obstacle_box" in str(err.value)
    for name in have:
        assert scenario_for(name, "ur5") is ARM_SCENARIOS["ur5"][name] is not SCENARIOS[name]
        assert scenario_for(name, "fr3") is SCENARIOS[name]


def test_ur5_clearance_against_pinocchio(rng):
    """The scenarios' clearance on the UR5 (its plant spheres through the solver's chain) equals the smallest
    |c - p| - R - r over the spheres placed by Pinocchio's frame placements, for a sphere obstacle at fresh random q
    and positions, moving; the UR5 box scene's straight joint line from the start to the goal's pan-only pose runs
    into the box."""
    from shared.link_spheres import ARMS, load_link_spheres, plant_spheres_path, world_spheres
    from shared.ur5 import START_Q, UR5 as UR5Arm

    model = ARMS["ur5"].model()
    spheres = load_link_spheres("ur5", path=plant_spheres_path("ur5"), model=model)
    data = model.createData()
    lim = UR5Arm().limits
    for q in rng.uniform(lim.lower_rad, lim.upper_rad, (5, 6)):
        p, v, radius, t = rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.3, 0.3, 3), rng.uniform(0.02, 0.2), 1.3
        c, r = world_spheres(spheres, model, data, q)
        expected = float(np.min(np.linalg.norm(c - (p + v * t), axis=1) - radius - r))
        scene = [{"id": 3, "kind": "sphere", "radius": radius, "position": list(p), "velocity": list(v)}]
        assert obstacle_clearance(scene, np.array([t]), q[None], "ur5")[0, 0] == pytest.approx(expected, abs=1e-9)
    from harness.scenarios import UR5_BOX_SCENE, UR5_BOX_YAW

    q0 = np.asarray(START_Q)
    q1 = q0 + np.eye(6)[0] * UR5_BOX_YAW  # the shoulder pan alone reaches the goal
    assert obstacle_clearance(UR5_BOX_SCENE, np.zeros(2), np.stack([q0, q1]), "ur5").min() > 0.05
    assert straight_line_clearance(UR5_BOX_SCENE, q0, q1, robot="ur5") < -0.05


def test_ur5_box_scene_file_round_trip(tmp_path):
    """--mode realtime hands the UR5 box scene to simppi-robot as a TOML file: read back it is the lockstep world."""
    from harness.scenarios import UR5_BOX_SCENE, _scene_world, _write_scene
    from shared.world import load_scene

    _write_scene(UR5_BOX_SCENE, tmp_path / "scene.toml")
    assert load_scene(tmp_path / "scene.toml") == _scene_world(UR5_BOX_SCENE).obstacles()
