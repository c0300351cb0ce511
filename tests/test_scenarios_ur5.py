"""The scenarios that apply on the UR5 (harness/scenes/ur5/*.toml, ARM_SCENARIOS): ``--set model.robot="ur5"``
runs a scenario's UR5 variant. Each constraint scenario passes with its own cost term on and fails with it off:
the four obstacle scenarios on their contact and clearance lines (``cost.collision.enabled=false``), self_collision
on its self-contact and exact link distance lines (``cost.self_collision.enabled=false``); local_minimum (a
goal-reaching scenario, not a constraint one) reaches its targets; the scenarios without a UR5 variant refuse the
UR5 before anything runs.

Shorter runs than ``simppi-scenario`` (the pass lines are the same; the full runs' numbers are in docs/scenarios.md,
"The UR5")."""

from __future__ import annotations

import numpy as np
import pytest

from harness.scenarios import (ARM_SCENARIOS, OBSTACLE_TERM_OFF, OWN_TERM_OFF, SCENARIOS, obstacle_clearance,
                               run_scenario, scenario_for, straight_line_clearance)
from shared.errors import ConfigError

# lockstep runs only: README's test command runs these two at a time (pyproject.toml, markers)
pytestmark = pytest.mark.lockstep

UR5 = ['model.robot="ur5"']
CONTACT = "no contact between the arm and an obstacle"
CLEAR = "link spheres clear of every obstacle"
# name -> (duration [s] of the run with the term on, of the run with it off), from the full runs on dev (seed 0):
# box and field reach the goal at 2.08 s, their first contact with the term off at 0.671 s; the crossing is back
# within 1 mm / 0.01 rad from 2.78 s (so the last 1 s of 4.5 s is after it), its first contact at 1.372 s; goal
# inside is at rest from 3.47 s, its first contact at 0.896 s.
UR5_OBSTACLE_RUNS = {
    "obstacle_box": (3.0, 1.5),
    "obstacle_crossing": (4.5, 2.0),
    "obstacle_goal_inside": (4.5, 2.0),
    "obstacle_field": (3.0, 1.5),
}
# self_collision: the closest exact link distance at 3.09 s and at rest from 3.38 s with the term on; the first
# self-contact at 1.872 s with it off
UR5_SELF_ON_S, UR5_SELF_OFF_S = 4.0, 2.5


def _run(name: str, extra: list[str], duration_s: float) -> dict:
    return run_scenario(name, "lockstep", "cpu", [*UR5, *extra], comparison=False, duration_s=duration_s)


def _failed(result: dict, prefix: str) -> bool:
    check = [c for c in result["checks"] if c["name"].startswith(prefix)]
    assert len(check) == 1, result["checks"]
    return check[0]["passed"] is False


@pytest.mark.parametrize("name", sorted(UR5_OBSTACLE_RUNS))
def test_ur5_obstacle_scenario_passes_and_fails_with_the_term_off(name):
    """The UR5's obstacle scenarios: with the collision cost on, no contact, the link spheres clear and the
    scenario's own line (goal reached, back at the goal, at the nearest safe pose); with it off the arm runs into
    the obstacle (contacts counted by the plant) and the scenario fails on both lines."""
    on_s, off_s = UR5_OBSTACLE_RUNS[name]
    on = _run(name, [], on_s)
    assert on["passed"], on["checks"]
    assert on["summary"]["obstacle_contact_ticks"] == 0 and on["summary"]["aborted"] is None
    off = _run(name, [OBSTACLE_TERM_OFF], off_s)
    assert not off["passed"]
    assert _failed(off, CONTACT) and _failed(off, CLEAR), off["checks"]
    assert off["summary"]["obstacle_contact_ticks"] > 0


def test_ur5_self_collision_passes_and_fails_with_the_term_off():
    """The UR5's self_collision (the tool driven down beside the base): with eq. 34's term on (the UR5's network),
    no self-contact in the plant and the exact link distance > 0 at every tick; with it off the wrist runs into the
    upper arm and both lines fail."""
    assert OWN_TERM_OFF["self_collision"] == "cost.self_collision.enabled=false"
    on = _run("self_collision", [], UR5_SELF_ON_S)
    assert on["passed"], on["checks"]
    assert on["summary"]["contact_ticks"] == 0 and on["summary"]["aborted"] is None
    off = _run("self_collision", [OWN_TERM_OFF["self_collision"]], UR5_SELF_OFF_S)
    assert not off["passed"]
    assert _failed(off, "no contact between robot links") and _failed(off, "closest exact link distance > 0")
    assert off["summary"]["contact_ticks"] > 0


def test_ur5_local_minimum_reaches_its_targets():
    """The UR5's local_minimum (Fig. 12's four targets moved into its workspace): each converges (1 mm / 0.01 rad,
    staying) within its 4 s."""
    result = run_scenario("local_minimum", "lockstep", "cpu", UR5, comparison=False)
    assert result["passed"], result["checks"]
    goals = result["summary"]["goals"]
    assert len(goals) == 4 and all(g["converged"] for g in goals)
    assert result["summary"]["joint_limit_violations"] == 0



def test_scenarios_without_a_ur5_variant_refuse_it():
    """Every scenario without a UR5 variant is refused with model.robot = "ur5" before anything runs, naming
    model.robot and the scenarios the UR5 has; with a variant, the variant is what runs."""
    have = set(ARM_SCENARIOS["ur5"])
    assert have == {"obstacle_box", "obstacle_crossing", "obstacle_field", "obstacle_goal_inside", "self_collision",
                    "local_minimum"}
    assert set(SCENARIOS) - have == {"joint_limit_yaw", "workspace_boundary"}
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
    from shared.arms.ur5 import START_Q, UR5 as UR5Arm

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
    box = scenario_for("obstacle_box", "ur5")
    UR5_BOX_SCENE, UR5_BOX_YAW = box.scene, box.goal_specs[0]["turn_about_z_rad"]
    q0 = np.asarray(START_Q)
    q1 = q0 + np.eye(6)[0] * UR5_BOX_YAW  # the shoulder pan alone reaches the goal
    assert obstacle_clearance(UR5_BOX_SCENE, np.zeros(2), np.stack([q0, q1]), "ur5").min() > 0.05
    assert straight_line_clearance(UR5_BOX_SCENE, q0, q1, robot="ur5") < -0.05


@pytest.mark.parametrize("name", sorted(UR5_OBSTACLE_RUNS))
def test_ur5_scene_file_round_trip(name, tmp_path):
    """--mode realtime hands each UR5 scene to simppi-robot as a TOML file: read back it is the lockstep world."""
    from harness.scenarios import write_scene
    from harness.scenarios.geometry import scene_world
    from shared.world import load_scene

    scene = ARM_SCENARIOS["ur5"][name].scene
    write_scene(scene, tmp_path / "scene.toml")
    assert load_scene(tmp_path / "scene.toml") == scene_world(scene).obstacles()
    assert len(scene) == (16 if name == "obstacle_field" else 1)


def test_ur5_scenes_leave_start_and_goal_clear():
    """The UR5 scenes' obstacles are where the scenarios say: the field's 16 leave the start pose and the goal's
    pan-only pose clear of the link spheres (the goal outside the collision cost's margin), the crossing sphere
    starts clear of the start pose and, where it would be at its crossing time, overlaps the held start pose."""
    cross = scenario_for("obstacle_crossing", "ur5")
    UR5_BOX_YAW = scenario_for("obstacle_box", "ur5").goal_specs[0]["turn_about_z_rad"]
    UR5_CROSS_AT_S, UR5_CROSS_SCENE = cross.obstacle_specs[0]["at_s"], cross.scene
    UR5_FIELD_SCENE = scenario_for("obstacle_field", "ur5").scene
    from shared.config import load_config
    from shared.arms.ur5 import START_Q

    margin = load_config(overrides=UR5).cost.collision.margin_m
    q0 = np.asarray(START_Q)
    q1 = q0 + np.eye(6)[0] * UR5_BOX_YAW
    assert obstacle_clearance(UR5_FIELD_SCENE, np.zeros(1), q0[None], "ur5").min() > 0.05
    assert obstacle_clearance(UR5_FIELD_SCENE, np.zeros(1), q1[None], "ur5").min() > margin
    cross = obstacle_clearance(UR5_CROSS_SCENE, np.array([0.0, UR5_CROSS_AT_S]), np.stack([q0, q0]), "ur5")[:, 0]
    assert cross[0] > 0.3 and cross[1] < -0.02


def test_ur5_nearest_safe_distance_uses_the_ur5():
    """obstacle_goal_inside's nearest-safe-pose search on the UR5 searches with the UR5's chain and network: the
    pose found is a UR5 configuration (6 joints) that the UR5's forward kinematics puts d_safe from the goal with the
    goal's orientation, its link spheres the asked clearance from the sphere and the UR5's network calling it free;
    a goal clear of every obstacle is its own nearest safe pose."""
    from harness.scenarios import nearest_safe_distance
    from harness.scenarios.geometry import arm_chain
    from shared.self_collision import SelfCollisionNet, weights_path
    from shared.arms.ur5 import START_Q
    from solver_side import reference as ref

    sc = scenario_for("obstacle_goal_inside", "ur5")
    UR5_INSIDE_SCENE, UR5_INSIDE_GOAL, quat = sc.scene, sc.goals[0]["position"], sc.goals[0]["quaternion"]
    far = [dict(UR5_INSIDE_SCENE[0], position=[-0.5, -0.5, 1.5])]
    d_free, _ = nearest_safe_distance(far, UR5_INSIDE_GOAL, quat, START_Q, restarts=0, robot="ur5")
    assert d_free < 1e-3
    d, q = nearest_safe_distance(UR5_INSIDE_SCENE, UR5_INSIDE_GOAL, quat, START_Q, restarts=0, clearance_m=0.05,
                                 robot="ur5")
    assert q.shape == (6,) and UR5_INSIDE_SCENE[0]["radius"] < d < np.inf
    rot, tip = ref.forward_kinematics(arm_chain("ur5"), q)
    assert np.linalg.norm(tip - np.asarray(UR5_INSIDE_GOAL)) == pytest.approx(d, abs=1e-12)
    assert np.linalg.norm(ref.rotation_vector(ref.quat_wxyz_matrix(np.asarray(quat)) @ rot.T)) < 0.01
    assert obstacle_clearance(UR5_INSIDE_SCENE, np.zeros(1), q[None], "ur5").min() >= 0.05
    assert not SelfCollisionNet.load(weights_path("ur5")).colliding(q[None])[0]
