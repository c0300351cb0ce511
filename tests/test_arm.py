"""The robot-model interface: every registered arm is an Arm whose backends agree on its joints; Config follows it."""

from __future__ import annotations

import numpy as np
import pytest

from shared.arms import Arm, ArmDescription, arm_description, arms, build_arm
from shared.config import Config, ModelConfig, load_config
from shared.errors import ConfigError, ModelError
from shared.config import planar_config

ARM_NAMES = tuple(arms)


@pytest.mark.parametrize("name", ARM_NAMES)
def test_each_arm_is_an_arm_with_one_joint_count(name):
    """The built arm satisfies Arm; its joints are Pinocchio's, MuJoCo's motors' and the chain's, in order."""
    desc = arms[name]
    arm = desc.model()
    assert isinstance(arm, Arm)
    assert arm.dof == desc.dof == len(arm.joints) == ModelConfig(robot=name).dof
    assert arm.joints == desc.joints and arm.frame == desc.frame
    pm = arm.pinocchio_model()
    assert pm.nq == pm.nv == arm.dof
    assert tuple(pm.names[1:]) == arm.joints  # names[0] is "universe"
    mj = arm.mujoco_model()
    assert mj.nu == mj.nq == arm.dof
    assert tuple(mj.joint(i).name for i in range(mj.njnt)) == arm.joints
    assert tuple(mj.actuator(i).trnid[0] for i in range(mj.nu)) == tuple(range(arm.dof))
    assert arm.kinematic_chain().dof == arm.dof
    for lim in arm.limits:
        assert lim.shape == (arm.dof,)


@pytest.mark.parametrize("name", ARM_NAMES)
def test_start_pose_is_inside_every_limit_set(name):
    """The description's start pose is a valid robot.start_q for each of its limit sets."""
    desc = arms[name]
    for limit_set in desc.limit_sets:
        lim = desc.limits(limit_set)
        assert np.all(lim.lower_rad <= desc.start_q) and np.all(np.array(desc.start_q) <= lim.upper_rad)


@pytest.mark.parametrize("name", ARM_NAMES)
def test_ignored_pairs_are_excluded_in_mujoco(name):
    """Every ignored link pair is one of the MuJoCo model's contact exclusions, and nothing else is."""
    arm = arms[name].model()
    mj = arm.mujoco_model()
    pairs = arm.ignored_collision_pairs()
    excluded = {frozenset((mj.body(int(s >> 16)).name, mj.body(int(s & 0xFFFF)).name)) for s in mj.exclude_signature}
    assert excluded == {frozenset(p) for p in pairs}


def test_fr3_ignores_the_srdf_pairs():
    """The FR3's ignored pairs are panda.srdf's (not empty: its MuJoCo model excludes them)."""
    from shared.arms.fr3 import disabled_collision_pairs

    pairs = arms["fr3"].model().ignored_collision_pairs()
    assert pairs == disabled_collision_pairs() and len(pairs) > 0


def test_model_config_defaults_come_from_the_arm():
    """An empty frame or limit set is the arm's default; the FR3's are the flange and "fr3"."""
    assert ModelConfig() == ModelConfig(robot="fr3", frame="panda_link8", limits="fr3")
    planar = ModelConfig(robot="planar2")
    assert (planar.frame, planar.limits) == (arms["planar2"].frame, arms["planar2"].limit_sets[0])
    assert planar_config().model.dof == 2


@pytest.mark.parametrize("override, field, valid", [
    ('model.robot="ur9"', "model.robot", "fr3"),
    ("model.robot=7", "model.robot", "planar2"),
    ('model.limits="planar2"', "model.limits", "fr3_wide"),
    ("model.frame=3", "model.frame", "fr3"),
])
def test_bad_model_config_names_field_and_valid_values(override, field, valid):
    """A robot, limit set or frame of the wrong kind is refused naming the field and what is valid."""
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert err.value.field == field and valid in str(err.value)


def test_limit_set_of_another_arm_is_refused():
    """The FR3's limit set is not the planar arm's."""
    with pytest.raises(ConfigError) as err:
        planar_config(['model.limits="fr3"'])
    assert err.value.field == "model.limits" and "planar2" in str(err.value)


def test_start_q_is_checked_against_the_arms_limits():
    """robot.start_q outside the chosen arm's limits is refused (planar elbow limit 2.8 rad)."""
    with pytest.raises(ConfigError) as err:
        planar_config(["robot.start_q=[0.0, 2.9]"])
    assert err.value.field == "robot.start_q" and "joint 2" in str(err.value)
    assert planar_config(["robot.start_q=[0.0, 2.7]"]).robot.start_q == (0.0, 2.7)


def test_build_arm_follows_the_config():
    """build_arm gives the configured arm, frame and limit set."""
    cfg = load_config(overrides=['model.frame="panda_hand_tcp"', 'model.limits="fr3_wide"'])
    arm = build_arm(cfg.model)
    assert (arm.frame, arm.limit_set) == ("panda_hand_tcp", "fr3_wide")
    assert build_arm(planar_config().model).dof == 2
    assert isinstance(cfg, Config)


def test_registry_refuses_unknown_names_and_limit_sets():
    """arm_description and ArmDescription.limits name what is valid."""
    with pytest.raises(ModelError, match="fr3"):
        arm_description("ur9")
    with pytest.raises(ModelError, match="fr3_wide"):
        arms["fr3"].limits("planar2")


def test_description_checks_its_start_pose_length():
    """A start pose with the wrong number of joints is a ModelError at definition."""
    fr3 = arms["fr3"]
    with pytest.raises(ModelError, match="start_q"):
        ArmDescription(name="x", joints=fr3.joints, frame=fr3.frame, start_q=(0.0,), limit_sets=fr3.limit_sets,
                       fixed_joints=(), joint_limits=fr3.joint_limits, build=fr3.build)


@pytest.mark.parametrize("name", ARM_NAMES)
def test_model_robot_alone_gives_a_valid_config_for_the_arm(name):
    """load_config with only model.robot = name is valid: every per-joint vector has the arm's dof, the start pose
    is the description's."""
    cfg = load_config(overrides=[f'model.robot="{name}"'])
    dof = arms[name].dof
    assert cfg.model.dof == dof and cfg.robot.start_q == tuple(arms[name].start_q)
    assert len(cfg.mppi.sigma) == len(cfg.mppi.sigma_long) == len(cfg.mppi.control_cost) == dof


def test_file_and_overrides_win_over_the_arm_defaults(tmp_path):
    """An arm default is only a default: a TOML file's value and an override's both replace it."""
    path = tmp_path / "c.toml"
    path.write_text('[model]\nrobot = "ur5"\n[mppi]\nsigma = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\n')
    cfg = load_config(path, ["mppi.control_cost=[0.02, 0.02, 0.02, 0.02, 0.02, 0.02]"])
    assert cfg.mppi.sigma == (1.0,) * 6 and cfg.mppi.control_cost == (0.02,) * 6
    assert cfg.mppi.sigma_long == (0.2, 0.2, 0.2, 0.4, 0.4, 0.4)  # the arm's, not set by the file


def test_without_arm_defaults_the_fr3_vectors_are_refused(monkeypatch):
    """The arm defaults are what makes model.robot alone work: with them switched off, the FR3's 7-joint vectors
    are refused for the UR5."""
    import dataclasses

    monkeypatch.setitem(arms, "ur5", dataclasses.replace(arms["ur5"], config_defaults=(), config_values=()))
    with pytest.raises(ConfigError) as err:
        load_config(overrides=['model.robot="ur5"'])
    assert "ur5" in str(err.value)
