"""The goal-time joint target q* (mppi.goal_ik.mode, solver_side/kernels/goal_ik.py) against its NumPy twin
(reference.goal_ik) on fresh random inputs, its life cycle in the planner (solved once per goal, kept until the goal
changes), its use by the informed landings and the guide term (its own accounting slot, its fade), and a closed
loop on a goal that the same settings without it do not reach."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shared.config import PAPER_SETTINGS, load_config
from shared.errors import ConfigError
from shared.geometry import rotation_from_quat_wxyz
from shared.self_collision import SelfCollisionNet
from solver_side import reference as ref
from solver_side.planner import Planner
from tests.conftest import PRECISIONS, warp_devices
from tests.test_kernels import check_solve

ON = ['mppi.goal_ik.mode="on"']
GUIDED = [*ON, 'mppi.informed.mode="on"', "mppi.informed.guide_w=7.0", "mppi.informed.guide_fade=0.05"]


NET = SelfCollisionNet.load()


def reachable_goal(chain, rng):
    """The flange pose of a random configuration 0.2 rad inside the limits (so inside the IK's 0.1 rad margin) that
    the self-collision network calls free: (position, rotation, that q)."""
    while True:
        q_goal = rng.uniform(chain.lower_rad + 0.2, chain.upper_rad - 0.2)
        if not NET.colliding(q_goal):
            rot, pos = ref.forward_kinematics(chain, q_goal)
            return pos, rot, q_goal


def solved(planner, q, goal_pos, goal_rot):
    planner.set_state(q, np.zeros(len(q)), goal_pos, goal_rot)
    planner.solve_goal_ik()
    return planner.goal_target()


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("device", warp_devices())
def test_kernel_matches_reference(device, precision, chain, rng):
    """Every restart's final q and errors, the scores, the choice and q* against reference.goal_ik: float64 to
    rounding; float32 by what the choice means (q* converged, within the tolerances, free by the network, the
    same restart where the two scores are not within float32 rounding of each other)."""
    cfg = load_config(overrides=[*ON, f'mppi.kernels.precision="{precision}"', "mppi.goal_ik.restarts=64"])
    planner = Planner(cfg, chain, device)
    for _ in range(4):
        goal_pos, goal_rot, _ = reachable_goal(chain, rng)
        q0 = rng.uniform(chain.lower_rad, chain.upper_rad)
        got = solved(planner, q0, goal_pos, goal_rot)
        q_all, err, scores = planner.goal_ik_restarts()
        expect = ref.goal_ik(chain, cfg, q0, goal_pos, goal_rot, planner.net)
        assert expect.converged and expect.candidates > 0  # 64 restarts find a pose reachable inside the margin
        if precision == "float64":
            converged = (expect.pos_err < 1e-2) & (expect.rot_err < 1e-2)  # contracting: rounding stays small
            np.testing.assert_allclose(q_all[converged], expect.q[converged], atol=1e-9)
            np.testing.assert_allclose(err[converged, 0], expect.pos_err[converged], atol=1e-10)
            np.testing.assert_allclose(err[converged, 1], expect.rot_err[converged], atol=1e-10)
            np.testing.assert_allclose(scores, expect.scores, rtol=1e-9)
            assert got.converged == expect.converged
            if got.best == expect.best:
                np.testing.assert_allclose(got.q, expect.target, atol=1e-12)
            else:  # two restarts reached the same solution: their scores tie to rounding, either is the choice
                assert scores[got.best] == pytest.approx(float(expect.scores[expect.best]), rel=1e-9)
                np.testing.assert_allclose(got.q, expect.q[got.best], atol=1e-9)
            assert got.candidates == expect.candidates and got.path_hits == expect.path_hits
            assert got.score == pytest.approx(float(expect.scores[expect.best]), rel=1e-9)
        else:
            assert got.converged
            rot, pos = ref.forward_kinematics(chain, got.q)
            assert np.linalg.norm(pos - goal_pos) < cfg.mppi.goal_ik.tol_m + 1e-5
            assert np.linalg.norm(ref.rotation_vector(goal_rot @ rot.T)) < cfg.mppi.goal_ik.tol_rad + 1e-4
            assert not planner.net.colliding(got.q)
            if np.sort(expect.scores)[1] - expect.scores[expect.best] > 1e-3:  # a clear winner in float64
                assert got.best == expect.best
        rounding = 1e-9 if precision == "float64" else 1e-6  # the clamp in the kernel's precision
        lo = chain.lower_rad + cfg.mppi.goal_ik.limit_margin_rad - rounding
        hi = chain.upper_rad - cfg.mppi.goal_ik.limit_margin_rad + rounding
        assert ((q_all >= lo) & (q_all <= hi)).all()  # every iterate is projected into the limits less the margin


def test_unreachable_goal_falls_back_to_the_smallest_error(chain, rng):
    cfg = load_config(overrides=[*ON, "mppi.goal_ik.restarts=16", "mppi.goal_ik.iterations=40"])
    planner = Planner(cfg, chain, "cpu")
    q0 = rng.uniform(chain.lower_rad, chain.upper_rad)
    goal_pos, goal_rot = np.array([1.5, 0.0, 0.5]), np.eye(3)  # beyond the arm's reach
    got = solved(planner, q0, goal_pos, goal_rot)
    expect = ref.goal_ik(chain, cfg, q0, goal_pos, goal_rot, planner.net)
    assert not got.converged and not expect.converged and got.candidates == 0
    assert got.best == expect.best == int(np.argmin(expect.pos_err + expect.rot_err))
    np.testing.assert_allclose(got.q, expect.target, atol=1e-9)


def test_score_prefers_near_limit_free_well_conditioned_targets(chain, rng):
    """The score as documented: each weight raises exactly its own part (checked on the reference's candidates)."""
    base = [*ON, "mppi.goal_ik.restarts=64"]
    net = NET
    for _ in range(10):  # a goal with at least two converged, collision-free candidates (nearly every draw)
        goal_pos, goal_rot, _ = reachable_goal(chain, rng)
        q0 = rng.uniform(chain.lower_rad, chain.upper_rad)
        plain = ref.goal_ik(chain, load_config(overrides=[*base, "mppi.goal_ik.w_margin=0.0",
                                                          "mppi.goal_ik.w_mani=0.0", "mppi.goal_ik.w_path=0.0"]),
                            q0, goal_pos, goal_rot, net)
        cand = plain.scores < 1e29
        if cand.sum() >= 2:
            break
    assert cand.sum() >= 2
    distance = (((plain.q - q0) / chain.dq_max_rad_s) ** 2).sum(axis=1)
    np.testing.assert_allclose(plain.scores[cand], distance[cand], rtol=1e-12)
    assert plain.best == int(np.flatnonzero(cand)[np.argmin(distance[cand])])
    margin = ref.goal_ik(chain, load_config(overrides=[*base, "mppi.goal_ik.w_margin=2.0", "mppi.goal_ik.w_mani=0.0",
                                                       "mppi.goal_ik.w_path=0.0"]), q0, goal_pos, goal_rot, net)
    m = np.minimum(plain.q - chain.lower_rad, chain.upper_rad - plain.q)
    short = np.maximum(0.0, 1.0 - m / 0.3)
    np.testing.assert_allclose(margin.scores[cand], distance[cand] + 2.0 * (short ** 2).sum(axis=1)[cand],
                               rtol=1e-12)


def test_target_is_kept_for_a_goal_and_solved_again_on_a_change(chain, rng):
    """While the goal stays, q* stays (the arm's motion does not move it); a goal change re-solves it from the
    state of that solve; a change below mppi.goal_ik.replan_m / _rad does not; reset forgets it."""
    cfg = load_config(overrides=GUIDED)
    planner = Planner(cfg, chain, "cpu")
    goal_pos, goal_rot, _ = reachable_goal(chain, rng)
    q0 = rng.uniform(chain.lower_rad, chain.upper_rad)
    planner.solve(q0, np.zeros(chain.dof), goal_pos, goal_rot)
    first = planner.goal_target()
    assert first.solves == 1
    np.testing.assert_allclose(first.q, ref.goal_ik(chain, cfg, q0, goal_pos, goal_rot, planner.net).target,
                               atol=1e-9)
    for _ in range(3):  # the arm elsewhere, the same goal
        planner.solve(q0 + rng.normal(0.0, 0.3, chain.dof), rng.normal(0.0, 0.5, chain.dof), goal_pos, goal_rot)
        now = planner.goal_target()
        assert now.solves == 1
        np.testing.assert_array_equal(now.q, first.q)
    small = goal_pos + np.array([0.0005, 0.0, 0.0])  # below mppi.goal_ik.replan_m = 1 mm
    planner.solve(q0, np.zeros(chain.dof), small, goal_rot)
    assert planner.goal_target().solves == 1
    new_pos, new_rot, _ = reachable_goal(chain, rng)
    q1 = rng.uniform(chain.lower_rad, chain.upper_rad)
    planner.solve(q1, np.zeros(chain.dof), new_pos, new_rot)
    second = planner.goal_target()
    assert second.solves == 2
    np.testing.assert_allclose(second.q, ref.goal_ik(chain, cfg, q1, new_pos, new_rot, planner.net).target,
                               atol=1e-9)
    turned = rotation_from_quat_wxyz(np.array([1.0, 0.02, 0.0, 0.0])) @ new_rot  # 0.04 rad > 0.01 rad
    planner.solve(q1, np.zeros(chain.dof), new_pos, turned)
    assert planner.goal_target().solves == 3
    planner.reset()
    planner.solve(q1, np.zeros(chain.dof), new_pos, turned)
    assert planner.goal_target().solves == 4


@pytest.mark.parametrize("fade", [0.0, 0.05])
@pytest.mark.parametrize("device", warp_devices())
def test_solve_with_the_target_matches_reference(device, fade, chain, rng):
    """The whole solve with goal_ik on (informed landings on q*, the guide toward q* with its fade) against
    reference.solve given q*; the guide's total sits in its own slot and is w(e_cur) sum_k gamma^k |theta_k - q*|^2."""
    cfg = load_config(overrides=[*GUIDED, f"mppi.informed.guide_fade={fade}", "mppi.goal_ik.restarts=32",
                                 "mppi.goal_ik.iterations=60", "mppi.ddq_max=1000.0", "safety.ddq_max=1000.0",
                                 'mppi.kernels.precision="float64"'])
    planner = Planner(cfg, chain, device)
    guide = ref.TERM_NAMES.index("guide")
    for _ in range(3):
        goal_pos, goal_rot, _ = reachable_goal(chain, rng)
        q = rng.uniform(chain.lower_rad, chain.upper_rad)
        dq = rng.normal(0.0, 0.5, chain.dof)
        u = rng.normal(0.0, 1.0, chain.dof)
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        target = planner.goal_target().q
        np.testing.assert_allclose(target, ref.goal_ik(chain, cfg, q, goal_pos, goal_rot, planner.net).target,
                                   atol=1e-9)  # solved at this (the goal's first) state
        du = planner.last_samples()
        landing = ref.informed_accelerations(chain, cfg, q, dq, goal_pos, goal_rot, result.horizon_s, target=target)
        # then projected onto the stop bound (mppi.stop_bound, on by default: within +-10 rad/s^2 whatever ddq_max)
        landing = ref.project_first_step(planner.stop_bound, q, dq, u, landing - u[None, :]) + u[None, :]
        np.testing.assert_allclose(du[1:5] + u, landing, rtol=1e-9, atol=1e-9)
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net, guide=target)
        check_solve(planner, cfg, result, expect, u, du)
        theta, _ = ref.rollout(q, dq, u[None, :] + du, ref.step_times(result.dt2_s, cfg))
        discount = cfg.mppi.discount ** np.arange(1, cfg.mppi.steps + 1)
        e = result.e_cur
        w = 7.0 * (e * e / (e * e + fade * fade) if fade > 0 else 1.0)
        terms = planner.last_costs()[2]
        np.testing.assert_allclose(terms[:, guide], w * ((theta - target) ** 2).sum(axis=-1) @ discount,
                                   rtol=1e-9)
        breakdown = planner.term_breakdown()
        assert breakdown["best"]["guide"] == pytest.approx(terms[breakdown["best_sample"], guide])
        if fade > 0:
            assert w < 7.0


def test_off_leaves_no_guide_and_no_target(chain, rng):
    # a guide weight without informed samples or goal_ik (both on by default)
    cfg = load_config(overrides=["mppi.informed.guide_w=7.0", 'mppi.goal_ik.mode="off"', 'mppi.informed.mode="off"'])
    planner = Planner(cfg, chain, "cpu")
    goal_pos, goal_rot, _ = reachable_goal(chain, rng)
    planner.solve(rng.uniform(chain.lower_rad, chain.upper_rad), np.zeros(chain.dof), goal_pos, goal_rot)
    assert planner.goal_target() is None and planner.goal_ik_solves == 0
    assert (planner.last_costs()[2][:, ref.TERM_NAMES.index("guide")] == 0.0).all()


@pytest.mark.parametrize("override, field", [
    ('mppi.goal_ik.mode="yes"', "mppi.goal_ik.mode"),
    ("mppi.goal_ik.restarts=0", "mppi.goal_ik.restarts"),
    ("mppi.goal_ik.iterations=0", "mppi.goal_ik.iterations"),
    ("mppi.goal_ik.tol_m=0.0", "mppi.goal_ik.tol_m"),
    ("mppi.goal_ik.max_step_rad=-1.0", "mppi.goal_ik.max_step_rad"),
    ("mppi.goal_ik.path_points=0", "mppi.goal_ik.path_points"),
    ("mppi.informed.guide_fade=-0.1", "mppi.informed.guide_fade"),
])
def test_bad_settings_are_rejected(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config(overrides=[override])


def test_goal_ik_needs_single_instance():
    with pytest.raises(ConfigError, match=r"mppi\.goal_ik"):
        load_config(overrides=[*ON, 'mppi.method="conventional"'])


# The settings measured with the goal-time target (BENCHMARKS.md, "Random reachable 6-D goals"): the informed
# landings and the faded guide on q*, the short horizon, the relative temperature, w_ori = 50; now the defaults.
PROPOSED = Path(__file__).resolve().parents[1] / "scripts" / "goal_ik.toml"


def test_the_measured_settings_are_the_defaults():
    """scripts/goal_ik.toml (setting B, with which the benchmark was run) resolves to the default configuration."""
    assert load_config(PROPOSED) == load_config()


# A hard goal of the benchmark (scripts/bench_goals.py --seed 2, goal 4: the flange pose of GOAL_Q, 0.69 m from
# the arm's pose at START_Q, 1.9 rad turned), rounded to 4 decimals.
GOAL_Q = (-0.297, -0.6479, -2.6164, -1.9161, -0.7519, 2.624, -2.975)
START_Q = (0.128, 1.247, 1.095, -1.3337, 1.2029, 2.3267, 2.6123)


@pytest.mark.lockstep
def test_closed_loop_reaches_a_goal_the_others_do_not(model):
    """Through the robot loop's own tick (lockstep, MuJoCo), 3 s from rest at START_Q toward the flange pose of
    GOAL_Q: with q* (the defaults) the arm is in the 1 mm / 0.01 rad band, without self-contact; the same settings
    with mppi.goal_ik.mode off, and the paper's settings (PAPER_SETTINGS), end more than 0.1 m away."""
    from harness.closed_loop import run_closed_loop
    from robot_side.tracking import ORI_BAND_RAD, POS_BAND_M
    from shared.goals import Goal, GoalSchedule
    from shared.geometry import quat_wxyz_from_rotation

    rot, pos = ref.forward_kinematics(model.kinematic_chain(), np.array(GOAL_Q))
    schedule = GoalSchedule([Goal(0.0, tuple(float(v) for v in pos),
                                  tuple(float(v) for v in quat_wxyz_from_rotation(rot)))])
    final = {}
    for name, cfg in (("on", load_config()), ("off", load_config(overrides=['mppi.goal_ik.mode="off"'])),
                      ("paper", load_config(overrides=PAPER_SETTINGS))):
        trace = run_closed_loop(cfg, model, schedule, 3.0, np.array(START_Q))
        final[name] = (float(trace.pos_err[-1]), float(trace.ori_err[-1]), int((trace.contacts > 0).sum()))
    assert final["on"][0] < POS_BAND_M and final["on"][1] < ORI_BAND_RAD and final["on"][2] == 0, final
    assert final["off"][0] > 0.1 and final["paper"][0] > 0.1, final
