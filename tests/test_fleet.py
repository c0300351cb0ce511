"""The batched solve of many robots (solver_side/fleet.py): each robot's answer equals its own single-robot solve
bit for bit (CPU, float64), matches the NumPy reference, and is neither changed nor delayed by the robots beside
it (a robot left out of a solve keeps everything; a robot with a bad state changes nobody else's answer)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.config import load_config
from shared.errors import ConfigError
from shared.geometry import rotation_from_quat_wxyz
from shared.world import ROW
from solver_side import reference as ref
from solver_side.fleet import MAX_ROBOTS, FleetPlanner
from solver_side.planner import Planner
from tests.conftest import planner_guide, warp_devices
from tests.test_kernels import check_solve
from tests.test_world import random_world

DEVICES = warp_devices()
NO_WORLD = np.zeros((0, ROW))
# the solver's defaults (the collision term inline on the CPU), the collision stage of CUDA's defaults, the fused
# network per state, and graphs on
VARIANTS = [[], ['cost.collision.parallel="on"'], ['mppi.kernels.fusion="full"', 'mppi.kernels.graph="on"']]


def random_state(chain, rng):
    q = rng.uniform(chain.lower_rad, chain.upper_rad)
    dq = rng.normal(0.0, 0.5, chain.dof)
    return q, dq


def random_goal(rng):
    return rng.uniform([-0.6, -0.6, 0.1], [0.6, 0.6, 0.9]), rotation_from_quat_wxyz(rng.normal(size=4))


def assert_same_answer(a, b) -> None:
    """Two PlanResults bit for bit."""
    np.testing.assert_array_equal(a.ddq, b.ddq)
    assert a._replace(ddq=None) == b._replace(ddq=None)


def assert_same_planner(a: Planner, b: Planner) -> None:
    """Everything a solve leaves behind, bit for bit: warm start, u*, samples, costs, weights, the sampler's state,
    the goal-time target."""
    np.testing.assert_array_equal(a.warm_start, b.warm_start)
    np.testing.assert_array_equal(a.last_u_star(), b.last_u_star())
    np.testing.assert_array_equal(a.last_samples(), b.last_samples())
    for x, y in zip(a.last_costs(), b.last_costs(), strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.buffers.seed.numpy(), b.buffers.seed.numpy())
    np.testing.assert_array_equal(a.buffers.guide.numpy(), b.buffers.guide.numpy())


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("overrides", VARIANTS)
def test_batched_solve_equals_single_solves_bit_for_bit(device, overrides, chain, rng):
    """Three robots, each its own goals (changing, one moving), worlds (obstacles or none) and resets, a random
    subset of them in each batched solve; every answer and everything each robot's solve leaves behind equal
    those of three single-robot planners fed the same states (float64; on CUDA to float32 tolerance is the issue's
    target, checked here bit for bit as well: the batched kernels add no operation)."""
    cfg = load_config(overrides=[*overrides, 'mppi.kernels.precision="float64"'])
    robots = 3
    fleet = FleetPlanner(cfg, chain, robots, device)
    singles = [Planner(cfg, chain, device) for _ in range(robots)]
    goals = {r: random_goal(rng) for r in range(robots)}
    served = np.zeros(robots, dtype=int)
    for tick in range(12):
        batch = [r for r in range(robots) if rng.random() < 0.7] or [int(rng.integers(robots))]
        for r in batch:
            if rng.random() < 0.25:
                goals[r] = random_goal(rng)
            if tick == 6 and r == batch[0]:
                fleet.reset(r)
                singles[r].reset()
            q, dq = random_state(chain, rng)
            goal_vel = rng.normal(0.0, 0.1, 6) if r == 1 and tick % 2 else None
            world = random_world(rng, int(rng.integers(1, 5))).wire_rows() if rng.random() < 0.5 else NO_WORLD
            for set_world, set_state in ((lambda *a, r=r: fleet.set_world(r, *a), lambda *a, r=r: fleet.set_state(
                    r, *a)), (singles[r].set_world, singles[r].set_state)):
                set_world(world, tick)
                set_state(q, dq, *goals[r], goal_vel)
        fleet.optimize(batch)
        for r in batch:
            singles[r].optimize()
            assert_same_answer(fleet.action(r), singles[r].action())
            assert_same_planner(fleet.planners[r], singles[r])
            served[r] += 1
    assert fleet.solves == 12 and served.sum() > 12  # several robots per batch
    if fleet.uses_graph:
        assert fleet._graph is not None


@pytest.mark.parametrize("device", DEVICES)
def test_batched_solve_matches_reference(device, chain, rng):
    """Each robot's batched solve against the NumPy reference (reference.solve, with its own world and q*):
    the per-sample costs, per-term totals, weights, u*, e_cur, dt2, ESS (test_kernels.check_solve)."""
    cfg = load_config(overrides=['cost.collision.parallel="on"', 'mppi.kernels.precision="float64"'])
    fleet = FleetPlanner(cfg, chain, 2, device)
    for _ in range(3):
        states = {}
        for r in range(2):
            q, dq = random_state(chain, rng)
            fleet.set_world(r, random_world(rng, 3).wire_rows() if r == 0 else NO_WORLD)
            u = rng.normal(0.0, 1.0, chain.dof)
            fleet.planners[r].set_warm_start(u)
            states[r] = (q, dq, *random_goal(rng), u)
            fleet.set_state(r, *states[r][:4])
        fleet.optimize([0, 1])
        for r, (q, dq, goal_pos, goal_rot, u) in states.items():
            p = fleet.planners[r]
            expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, p.last_samples(), p.net,
                               guide=planner_guide(p), world=p.world, spheres=p.joint_spheres)
            check_solve(p, cfg, fleet.action(r), expect, u, p.last_samples())
    assert fleet.planners[0].world.count == 3 and fleet.planners[1].world.count == 0


def test_robot_left_out_keeps_everything(chain, rng):
    """A robot not named in a batched solve (its state did not arrive) is not solved: its warm start, samples,
    costs, sampler counter and result stay exactly as its last solve left them, while the others are solved."""
    cfg = load_config(overrides=['mppi.kernels.precision="float64"'])
    fleet = FleetPlanner(cfg, chain, 3, "cpu")
    for r in range(3):
        fleet.set_state(r, *random_state(chain, rng), *random_goal(rng))
    fleet.optimize([0, 1, 2])
    kept = fleet.planners[2]
    before = (kept.warm_start, kept.last_samples(), kept.last_costs(), kept.buffers.seed.numpy().copy(),
              fleet.action(2))
    others = [fleet.action(r) for r in (0, 1)]
    for _ in range(3):
        for r in (0, 1):
            fleet.set_state(r, *random_state(chain, rng), *random_goal(rng))
        fleet.set_state(2, *random_state(chain, rng), *random_goal(rng))  # staged, but not in the batch
        fleet.optimize([0, 1])
    np.testing.assert_array_equal(kept.warm_start, before[0])
    np.testing.assert_array_equal(kept.last_samples(), before[1])
    for x, y in zip(kept.last_costs(), before[2], strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(kept.buffers.seed.numpy(), before[3])
    assert_same_answer(fleet.action(2), before[4])
    assert all(not np.array_equal(fleet.action(r).ddq, o.ddq) for r, o in zip((0, 1), others, strict=True))


def test_bad_state_of_one_robot_changes_no_other_answer(chain, rng):
    """A robot far outside its joint limits, at absurd speed, with a goal out of reach (no finite sample) in the
    same batch as another: the other's answer is the one it gets solved alone, bit for bit."""
    cfg = load_config(overrides=['mppi.kernels.precision="float64"'])
    alone, shared = FleetPlanner(cfg, chain, 2, "cpu"), FleetPlanner(cfg, chain, 2, "cpu")
    bad_q = chain.upper_rad + 50.0
    bad = (bad_q, np.full(chain.dof, 1e6), np.array([50.0, -50.0, 50.0]), np.eye(3))
    for _ in range(3):
        good = (*random_state(chain, rng), *random_goal(rng))
        alone.set_state(0, *good)
        alone.optimize([0])
        shared.set_state(0, *good)
        shared.set_state(1, *bad)
        shared.set_world(1, random_world(rng, 4).wire_rows())
        shared.optimize([0, 1])
        assert_same_answer(shared.action(0), alone.action(0))
        assert_same_planner(shared.planners[0], alone.planners[0])
    assert not shared.action(1).finite or shared.action(1).min_cost > 1e6  # the bad robot did get solved


def test_fine_step_is_per_robot(chain, rng):
    """mppi.slow_step_factor's fine step set for one robot changes its solve only (as a single planner's
    set_fine_step does), without a new capture."""
    cfg = load_config(overrides=['mppi.kernels.precision="float64"'])
    fleet = FleetPlanner(cfg, chain, 2, "cpu")
    single = [Planner(cfg, chain, "cpu") for _ in range(2)]
    fleet.set_fine_step(1, 2 * cfg.mppi.dt1_s)
    single[1].set_fine_step(2 * cfg.mppi.dt1_s)
    assert fleet.fine_step_s(0) == cfg.mppi.dt1_s and fleet.fine_step_s(1) == 2 * cfg.mppi.dt1_s
    goal = random_goal(rng)
    for _ in range(2):
        state = (*random_state(chain, rng), *goal)
        for r in range(2):
            fleet.set_state(r, *state)
        fleet.optimize([0, 1])
        for r in range(2):
            assert_same_answer(fleet.action(r), single[r].solve(*state))
    assert fleet.action(0).horizon_s < fleet.action(1).horizon_s


def test_batched_settings_name_the_field(chain):
    cfg = load_config()
    for robots in (0, MAX_ROBOTS + 1, 2.0, True):
        with pytest.raises(ConfigError, match="server.robots"):
            FleetPlanner(cfg, chain, robots, "cpu")
    with pytest.raises(ConfigError, match="mppi.method.*single_instance"):
        FleetPlanner(load_config(overrides=['mppi.method="spline"']), chain, 2, "cpu")
    with pytest.raises(ConfigError, match="mppi.kernels.fusion"):
        FleetPlanner(load_config(overrides=['mppi.kernels.fusion="off"']), chain, 2, "cpu")
    fleet = FleetPlanner(cfg, chain, 2, "cpu")
    with pytest.raises(IndexError, match="robot 2"):
        fleet.optimize([2])
    with pytest.raises(ValueError, match="twice"):
        fleet.optimize([1, 1])
