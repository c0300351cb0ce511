"""The obstacle collision cost on the UR5 (issue 15 for the second arm): the kernels' term against the NumPy twin on
fresh random states and worlds, a solve that an obstacle next to the arm changes (and the term's accounting with
it), and the UR5's MuJoCo plant with the world's obstacles as mocap bodies, contacts counted."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from shared.config import load_config
from shared.goals import Goal, GoalSchedule
from shared.arms.ur5 import START_Q, UR5
from shared.world import ROW, W_MAX, World, obstacle
from solver_side import reference as ref
from solver_side.planner import Planner
from tests.conftest import PRECISIONS
from tests.test_collision_cost import (COLLISION, check_collision_term, check_rest_of_solve, predicted_collision, row,
                                       solve_with_world, world_near_arm)

UR5_CFG = ['model.robot="ur5"']


@pytest.fixture(scope="module")
def chain():
    return UR5().kinematic_chain()


@pytest.mark.parametrize("precision", PRECISIONS)
def test_ur5_collision_term_matches_reference(precision, chain, rng):
    """On fresh random UR5 states and worlds of 1 to 12 obstacles next to its spheres (moving, every kind), the
    kernels' collision totals per sample match the NumPy twin's, and (float64) the whole solve does. The
    manipulability term (eq. 35) is off here: on random UR5 states it differed from the twin by up to 2.4e-9 of
    its value (SIMPPI_TEST_SEED=1664788961, dev), above the whole-solve check's 1e-10; that is not this term's."""
    cfg = load_config(overrides=[*UR5_CFG, f'mppi.kernels.precision="{precision}"', "mppi.samples=64",
                                 "cost.manipulability.enabled=false"])
    planner = Planner(cfg, chain, "cpu")
    assert planner.spheres is not None and planner.buffers.collision.on == 1
    active = 0
    for _ in range(3):
        q = rng.uniform(chain.lower_rad, chain.upper_rad)
        rows = world_near_arm(chain, planner.joint_spheres, q, rng, int(rng.integers(1, 13)))
        solved = solve_with_world(planner, chain, cfg, rng, rows, q)
        check_collision_term(planner, chain, cfg, solved)
        active += np.count_nonzero(solved.expect.term_costs[:, COLLISION])
        if precision == "float64":
            check_rest_of_solve(planner, solved)
    assert active > cfg.mppi.samples


def _start_and_goal(chain):
    """The UR5's start pose (tool down at (0.487, 0.109, 0.432)) and a goal 0.3 m along -y, the orientation kept."""
    q = np.asarray(START_Q, dtype=float)
    rot, pos = ref.forward_kinematics(chain, q)
    return q, rot, pos, pos + np.array([0.0, -0.3, 0.0])


def test_ur5_solve_with_an_obstacle_next_to_the_arm_differs(chain):
    """From the start pose towards a goal 0.3 m along -y, a 6 cm sphere 0.15 m along -y of the flange: the solve
    differs from the same solve (same seed, same samples) without it, its collision term's accounting is non-zero
    (best sample and weighted), and the u* it gives predicts a lower collision cost than the same solve with the term
    off. With cost.collision off the obstacle changes nothing (so this check fails with the term switched off)."""
    q, rot, pos, goal = _start_and_goal(chain)
    dq = np.zeros(chain.dof)
    rows = np.array([row(1, 0, pos + np.array([0.0, -0.15, 0.0]), (0.06, 0, 0))])
    empty = np.zeros((0, ROW))

    def solve(on: str, world: np.ndarray):
        p = Planner(load_config(overrides=[*UR5_CFG, f"cost.collision.enabled={on}", "mppi.seed=3"]), chain, "cpu")
        p.set_world(world, 1)
        return p, p.solve(q, dq, goal, rot)

    with_obstacle, res = solve("true", rows)
    without, res_free = solve("true", empty)
    assert not np.array_equal(res.ddq, res_free.ddq)
    terms = with_obstacle.term_breakdown()
    assert terms["best"]["collision"] > 0.0 and terms["weighted"]["collision"] > 0.0
    assert without.term_breakdown()["weighted"]["collision"] == 0.0
    off, res_off = solve("false", rows)
    _, res_off_free = solve("false", empty)
    np.testing.assert_array_equal(res_off.ddq, res_off_free.ddq)
    assert off.term_breakdown()["weighted"]["collision"] == 0.0
    spheres = with_obstacle.joint_spheres
    steered = predicted_collision(chain, with_obstacle.cfg, spheres, with_obstacle.world, q, dq, res.ddq, res.dt2_s)
    blind = predicted_collision(chain, with_obstacle.cfg, spheres, with_obstacle.world, q, dq, res_off.ddq,
                                res_off.dt2_s)
    assert 0.0 <= steered < blind


# -- the UR5 plant with the world's obstacles -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def plant():
    from robot_side.plants.mujoco_plant import MujocoPlant

    return MujocoPlant(UR5(), load_config(overrides=UR5_CFG).plant, 0.001, obstacle_slots=W_MAX)


def _body_pos(plant, name: str) -> np.ndarray:
    return plant.data.xpos[mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, name)].copy()


def test_ur5_plant_builds_obstacle_slots_after_its_own_geoms(plant):
    """The plant builder takes the UR5's model: six joints, its 8 collision geoms first, then 64 mocap slots of
    three geoms each, every slot parked and off."""
    m = plant.model
    assert plant.dof == 6 and m.nq == 6 and plant.first_obstacle_geom == 8 == UR5().mujoco_model().ngeom
    assert m.nmocap == W_MAX and m.ngeom == 8 + 3 * W_MAX
    assert np.all(m.geom_conaffinity[plant.first_obstacle_geom:] == 0)
    assert np.all(m.geom_contype[:plant.first_obstacle_geom] == 1)


def test_ur5_obstacle_on_the_forearm_gives_contacts_and_one_away_none(plant):
    """A box reaching over the UR5's forearm (beyond the geom's compiled 1 cm bounds) touches the arm: arm-obstacle
    contacts, no self-contact; moved away, none."""
    plant.reset(np.asarray(START_Q))
    forearm = _body_pos(plant, "forearm_link")
    wrist1 = _body_pos(plant, "wrist_1_link")
    middle = 0.5 * (forearm + wrist1)  # the forearm runs from the elbow to wrist 1
    world = World([obstacle({"id": 1, "kind": "box", "position": (middle + [0.0, 0.0, 0.25]).tolist(),
                             "half_extents": [0.05, 0.05, 0.22]})])
    plant.set_world(world)
    mujoco.mj_forward(plant.model, plant.data)
    on_arm = plant.contact_counts()
    assert on_arm[0] == 0 and on_arm[1] > 0
    geoms = plant.data.contact.geom[:plant.data.ncon]
    arm_bodies = {mujoco.mj_id2name(plant.model, mujoco.mjtObj.mjOBJ_BODY, int(plant.model.geom_bodyid[g]))
                  for g in geoms.ravel() if g < plant.first_obstacle_geom}
    assert "forearm_link" in arm_bodies
    world.move(1, 0.0, position=[-0.6, -0.6, 0.3])
    plant.set_world(world)
    mujoco.mj_forward(plant.model, plant.data)
    assert plant.contact_counts() == (0, 0)


def _ur5_loop(world: World | None, ticks: int, slots: int = W_MAX):
    """RobotLoop in lockstep over the in-process planner link, the UR5's MuJoCo plant with ``slots`` obstacle
    slots, holding the start pose's goal: (summary, planner)."""
    from harness.inprocess_link import InProcessLink
    from robot_side.loop import RobotLoop
    from robot_side.plants.mujoco_plant import MujocoPlant

    cfg = load_config(overrides=[*UR5_CFG, 'robot.mode="lockstep"', "mppi.samples=16", "mppi.steps=8",
                                 "mppi.coarse_steps=2"])
    arm = UR5()
    plant = MujocoPlant(arm, cfg.plant, cfg.robot.period_s, obstacle_slots=slots)
    planner = Planner(cfg, arm.kinematic_chain(), "cpu")
    link = InProcessLink(cfg, planner)
    rot, pos = ref.forward_kinematics(arm.kinematic_chain(), np.asarray(START_Q))
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).reshape(9))
    loop = RobotLoop(cfg, arm, plant, link, GoalSchedule([Goal(0.0, tuple(pos), tuple(quat))]), trace=True,
                     world=world)
    summary = loop.run(ticks * cfg.robot.period_s)
    link.close()
    return summary, planner


def test_ur5_loop_counts_arm_obstacle_contact_ticks():
    """A RobotLoop run of the UR5 with a sphere on its forearm: every tick counts an arm-obstacle contact (none a
    self-contact) and the planner holds the world; away from the arm, no contact tick; without obstacle slots in the
    plant the same run counts none."""
    from robot_side.plants.mujoco_plant import MujocoPlant

    probe = MujocoPlant(UR5(), load_config(overrides=UR5_CFG).plant)
    probe.reset(np.asarray(START_Q))
    forearm = 0.5 * (_body_pos(probe, "forearm_link") + _body_pos(probe, "wrist_1_link"))
    near = obstacle({"id": 3, "kind": "sphere", "position": forearm.tolist(), "radius": 0.08})
    summary, planner = _ur5_loop(World([near]), 40)
    assert summary["obstacle_contact_ticks"] == 40 and summary["contact_ticks"] == 0
    assert planner.world.count == 1 and planner.term_breakdown()["weighted"]["collision"] > 0.0
    far = obstacle({"id": 4, "kind": "sphere", "position": [-0.6, -0.6, 0.3], "radius": 0.08})
    summary, _ = _ur5_loop(World([far]), 40)
    assert summary["obstacle_contact_ticks"] == 0
    summary, _ = _ur5_loop(World([near]), 40, slots=0)
    assert summary["obstacle_contact_ticks"] == 0 and summary["plant"]["world_overflow"] >= 1
