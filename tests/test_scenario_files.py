"""Scenes as data files (harness/scenes/ARM/NAME.toml, harness.scenarios.scene): every shipped scene loads, its goal
recipes make the poses they name, a bad scene is refused naming the file and the field, and a scene file outside
the package runs by its path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.scenarios import CHECKS, PLOTS, arm_scenes, load_scene_file, run_scenario, scenario_for, scene_arms
from harness.scenarios.geometry import rot_z, start_pose
from harness.scenarios.scene import SCENES_DIR
from shared.errors import ConfigError
from shared.geometry import rotation_from_quat_wxyz


def test_every_shipped_scene_loads():
    """Every file under harness/scenes loads, is named for its file, and uses only known check and plot kinds;
    the FR3 has the paper's four and four with obstacles, the UR5 six."""
    assert scene_arms() == ("fr3", "ur5")
    files = sorted(SCENES_DIR.glob("*/*.toml"))
    assert len(files) == 14
    for f in files:
        sc = load_scene_file(f, f.parent.name)
        assert sc.name == f.stem and sc.goals and sc.checks
        assert all(c["kind"] in CHECKS for c in sc.checks) and sc.plot["kind"] in PLOTS
    assert set(arm_scenes("fr3")) == {"joint_limit_yaw", "workspace_boundary", "self_collision", "local_minimum",
                                      "obstacle_box", "obstacle_crossing", "obstacle_goal_inside", "obstacle_field"}
    assert len(arm_scenes("ur5")) == 6


def test_goal_recipes_make_the_poses_they_name():
    """"start" is the arm's start pose; yaw_rad turns the orientation about the base's z axis, the position kept;
    turn_about_z_rad turns the whole pose, which is where joint 1 alone takes the start pose; through / at_s put
    the obstacle where velocity * at_s before the point."""
    from robot_side.tracking import FrameKinematics
    from shared.arms import arm_description

    rot0, pos0 = start_pose("fr3")
    yaw = scenario_for("joint_limit_yaw", "fr3")
    for g, spec in zip(yaw.goals, yaw.goal_specs, strict=True):
        assert g["position"] == [float(v) for v in pos0]
        np.testing.assert_allclose(rotation_from_quat_wxyz(g["quaternion"]), rot_z(spec["yaw_rad"]) @ rot0,
                                   atol=1e-12)
    assert yaw.goal_specs[-1]["yaw_rad"] == pytest.approx(5 * math.pi / 3, abs=1e-15)
    box = scenario_for("obstacle_box", "ur5")
    arm = arm_description("ur5")
    q = np.asarray(arm.start_q) + np.eye(arm.dof)[0] * box.goal_specs[0]["turn_about_z_rad"]
    rot, pos = FrameKinematics(arm.model()).pose(q)
    np.testing.assert_allclose(box.goals[0]["position"], pos, atol=1e-12)
    np.testing.assert_allclose(rotation_from_quat_wxyz(box.goals[0]["quaternion"]), rot, atol=1e-12)
    cross = scenario_for("obstacle_crossing", "fr3")
    spec, ob = cross.obstacle_specs[0], cross.scene[0]
    np.testing.assert_allclose(np.asarray(ob["position"]) + spec["at_s"] * np.asarray(ob["velocity"]),
                               spec["through"], atol=1e-15)
    assert "through" not in ob and "at_s" not in ob


MINIMAL = """name = "{name}"
figure = "not in the paper"
duration_s = 0.2
[[goal]]
t = 0.0
position = "start"
offset = [0.0, 0.0, -0.01]
orientation = "start"
[[check]]
kind = "joint_limits"
[[check]]
kind = "final_distance"
[plot]
kind = "errors"
title = "a test"
"""


@pytest.mark.parametrize("change, field", [
    (("duration_s = 0.2", "duration_s = -1"), "duration_s"),
    (('kind = "joint_limits"', 'kind = "no_such_check"'), "check[0].kind"),
    (('kind = "final_distance"', 'kind = "final_distance"\nfrom_goal = 1'), "check[1].from_goal"),
    (('orientation = "start"', 'orientation = "sideways"'), "goal[0].orientation"),
    (('offset = [0.0, 0.0, -0.01]', 'offset = [0.0, -0.01]'), "goal[0].offset"),
    (("t = 0.0", "t = 0.0\nspeed = 1"), "goal[0].speed"),
    (('kind = "errors"', 'kind = "pie"'), "plot.kind"),
    (('figure = "not in the paper"', 'figure = "x"\nwind = 3'), "wind"),
])
def test_a_bad_scene_is_refused_naming_the_field(tmp_path, change, field):
    """A scene file the runner cannot use is refused before anything runs: a ConfigError naming the file, the field
    and what is valid."""
    path = tmp_path / "bad.toml"
    path.write_text(MINIMAL.format(name="bad").replace(*change))
    with pytest.raises(ConfigError) as err:
        load_scene_file(path, "fr3")
    assert err.value.field == f"{path}: {field}", err.value
    good = tmp_path / "good.toml"
    good.write_text(MINIMAL.format(name="good"))
    assert load_scene_file(good, "fr3").name == "good"  # unchanged it loads: the change is what is refused


def test_an_obstacle_needs_through_and_at_s_together(tmp_path):
    path = tmp_path / "half.toml"
    path.write_text(MINIMAL.format(name="half") + '[[obstacle]]\nid = 1\nkind = "sphere"\nradius = 0.05\n'
                    "through = [0.5, 0.0, 0.5]\n")
    with pytest.raises(ConfigError) as err:
        load_scene_file(path, "fr3")
    assert "obstacle[0]" in err.value.field and "at_s" in err.value.valid


@pytest.mark.lockstep
def test_a_scene_file_runs_by_its_path(tmp_path):
    """A scene outside the package is a file: ``simppi-scenario PATH.toml`` runs it (0.2 s of lockstep here), its
    checks as the file lists them, its goal where its recipe puts it."""
    path = tmp_path / "nudge.toml"
    path.write_text(MINIMAL.format(name="nudge"))
    result = run_scenario(str(path), "lockstep", "cpu", [], plot=str(tmp_path / "nudge.png"))
    assert result["scenario"] == "nudge" and result["summary"]["robot"]["ticks"] == 200
    assert [c["name"] for c in result["checks"]] == ["no joint outside its limit", "final distance to the goal"]
    goal = result["summary"]["goals"][0]
    np.testing.assert_allclose(goal["position"], start_pose("fr3")[1] + [0.0, 0.0, -0.01], atol=1e-12)
    assert (tmp_path / "nudge.png").stat().st_size > 0


def test_the_scenes_of_the_arms_simppi_does_not_ship_load_for_their_arm_files():
    """docs/arm_files/scenes/ARM_obstacle_box.toml loads for docs/arm_files/ARM.toml's arm: its goal is that arm's
    start pose turned about the base (joint 1 alone), its box on that arc, half way, at the frame's height."""
    from pathlib import Path

    from shared.arms import SHIPPED, arms
    from shared.config import load_config

    docs = Path(__file__).resolve().parents[1] / "docs" / "arm_files"
    try:
        for name, turn in (("z1", -math.pi / 2), ("xarm7", -math.pi / 3)):
            cfg = load_config(overrides=[f'model.arm="{docs / (name + ".toml")}"'])
            sc = load_scene_file(docs / "scenes" / f"{name}_obstacle_box.toml", cfg.model.robot)
            assert sc.name == f"{name}_obstacle_box" and len(sc.goals) == 1 and len(sc.scene) == 1
            rot0, pos0 = start_pose(cfg.model.robot, None)
            np.testing.assert_allclose(sc.goals[0]["position"], rot_z(turn) @ pos0, atol=1e-12)
            np.testing.assert_allclose(sc.scene[0]["position"], rot_z(turn / 2) @ pos0, atol=1e-4)
    finally:
        for n in [n for n in arms if n not in SHIPPED]:
            del arms[n]
