"""The robot's self-distance brake (robot_side/self_guard.py; issue 24): the clearance against an independent NumPy
computation over Pinocchio's placement of the spheres, the rest configuration against its formula, the pairs left
out, and MuJoCo's self-colliding configurations inside the margin."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from harness.hostile_solver import self_colliding_q
from robot_side.self_guard import SelfClearance
from shared.arms import build_arm, process_arms
from shared.config import load_config
from shared.link_spheres import base_spheres_path, load_link_spheres, plant_spheres_path, world_spheres

ARMS = process_arms()  # every shipped arm the two processes run


def _cfg(arm: str, *overrides: str):
    return load_config(overrides=[f'model.robot="{arm}"', *overrides])


@pytest.fixture(scope="module", params=ARMS)
def arm_guard(request):
    cfg = _cfg(request.param)
    model = build_arm(cfg.model)
    return request.param, cfg, model, SelfClearance.from_config(cfg, model)


def _numpy_spheres(arm: str, model, q: np.ndarray) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Every sphere (base file, then plant file) placed by Pinocchio's frame placements: links, centres, radii."""
    pm = model.pinocchio_model()
    data = pm.createData()
    names, centres, radii = [], [], []
    for path in (base_spheres_path(arm), plant_spheres_path(arm)):
        spheres = load_link_spheres(arm, path=path, model=pm)
        c, r = world_spheres(spheres, pm, data, q)
        names += spheres.flat()[0]
        centres.append(c)
        radii.append(r)
    return names, np.concatenate(centres), np.concatenate(radii)


def test_clearance_is_the_smallest_pair_distance_numpy_computes(arm_guard, rng):
    """On random configurations: the spheres sit where Pinocchio's frame placements put them, and the guard's
    clearance equals the minimum of |c_a - c_b| - r_a - r_b over its pairs, from the full NumPy distance matrix of
    those spheres (to 1e-12 m), and names that pair."""
    arm, _, model, guard = arm_guard
    for _ in range(50):
        q = rng.uniform(guard.lower, guard.upper)
        names, c, r = _numpy_spheres(arm, model, q)
        assert tuple(names) == guard.link
        np.testing.assert_allclose(guard.spheres_at(q), c, rtol=0, atol=1e-12)  # the compiled chain = Pinocchio
        full = np.linalg.norm(c[:, None] - c[None], axis=2) - r[:, None] - r[None]
        a, b = guard.pairs[:, 0], guard.pairs[:, 1]
        expected = full[a, b].min()
        got = guard.clearance(q)
        assert abs(got - expected) < 1e-12, (got, expected)
        assert abs(full[a[guard.nearest], b[guard.nearest]] - expected) < 1e-12


def test_rest_configuration_is_the_braking_bound(arm_guard, rng):
    """at_rest places the spheres at q + dq T + u T^2 / 2 + v (T_lag + 1 / k_d) + v |v| / (2 a) (v = dq + u T, u
    clamped to ddq_max), clipped to the limits, and its clearance is the one at that configuration."""
    _, cfg, _, guard = arm_guard
    s = cfg.safety
    for _ in range(50):
        q = rng.uniform(guard.lower, guard.upper)
        dq = rng.uniform(-2.0, 2.0, len(q))
        u = rng.uniform(-50.0, 50.0, len(q))
        t = 1e-3
        uc = np.clip(u, -s.ddq_max, s.ddq_max)
        v = dq + uc * t
        rest = q + dq * t + 0.5 * uc * t * t + v * (s.guard_lag_s + 1.0 / cfg.brake.kd) + v * np.abs(v) / (
            2.0 * s.guard_decel)
        rest = np.clip(rest, guard.lower, guard.upper)
        d = guard.at_rest(q, dq, u, t)
        np.testing.assert_allclose(guard.rest_q, rest, rtol=0, atol=1e-12)
        assert d == guard.clearance(rest)


def test_the_brakes_stop_is_inside_the_bound():
    """The brake's acceleration -min(k_d |v|, a) stops a joint within v T_lag + v / k_d + v^2 / (2 a) of where it is
    (integrated at 1 ms from speeds up to 3 rad/s, with the lag as constant speed)."""
    cfg = load_config()
    kd, a, lag, dt = cfg.brake.kd, cfg.safety.guard_decel, cfg.safety.guard_lag_s, 1e-3
    for v0 in np.linspace(0.01, 3.0, 60):
        x, v = v0 * lag, v0
        while v > 1e-9:
            v -= min(kd * v, a) * dt
            x += max(v, 0.0) * dt
        assert x <= v0 * lag + v0 / kd + v0 * v0 / (2 * a), v0


def test_pairs_leave_out_one_body_adjacent_links_and_the_srdf(arm_guard):
    """No pair on one link, one joint or adjacent joints, none the arm's SRDF disables; the pairs that fold back
    onto the base or the upper arm are in."""
    arm, _, model, guard = arm_guard
    pm = model.pinocchio_model()
    parents = list(pm.parents)
    ignored = {frozenset(p) for p in model.ignored_collision_pairs()}
    links = {guard.pair_names(i) for i in range(len(guard.pairs))}
    for a, b in guard.pairs:
        ja, jb = guard.joint[a], guard.joint[b]
        assert guard.link[a] != guard.link[b] and ja != jb and parents[ja] != jb and parents[jb] != ja
        assert frozenset((guard.link[a], guard.link[b])) not in ignored
    if arm == "fr3":
        assert ("panda_link0", "panda_link7") in links and ("panda_link2", "panda_hand") in links
        assert not {("panda_link6", "panda_link7"), ("panda_link7", "panda_hand"), ("panda_link0", "panda_link1"),
                    ("panda_link5", "panda_link7")} & links
    else:
        assert ("base_link", "forearm_link") in links and ("upper_arm_link", "wrist_1_link") in links
        assert not {("base_link", "shoulder_link"), ("wrist_2_link", "ee_link"), ("forearm_link", "wrist_3_link")} \
            & links


def test_pairs_never_clear_of_the_margin_are_left_out(caplog):
    """Without the SRDF's list, the FR3's link 1 and link 3 (their spheres overlap at every configuration, about
    7-9 cm) are left out by the sampling, and said so; a pair that can meet stays in."""

    class NoSrdf:
        def __init__(self, arm):
            self._arm = arm

        def __getattr__(self, name):
            return getattr(self._arm, name)

        def ignored_collision_pairs(self):
            return ()

    cfg = _cfg("fr3")
    with caplog.at_level(logging.INFO, logger="robot_side.self_guard"):
        guard = SelfClearance.from_config(cfg, NoSrdf(build_arm(cfg.model)))
    links = {guard.pair_names(i) for i in range(len(guard.pairs))}
    assert ("panda_link1", "panda_link3") not in links and ("panda_link0", "panda_link7") in links
    assert "('panda_link1', 'panda_link3')" in caplog.text


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_configuration_mujoco_finds_self_colliding_is_inside_the_margin(arm_guard, seed):
    """harness.hostile_solver.self_colliding_q (MuJoCo reports two links in contact there): the clearance at that
    configuration is below safety.self_margin_m (the spheres cover what the plant collides, so it is < 0)."""
    arm, cfg, _, guard = arm_guard
    q = self_colliding_q(arm, seed)
    assert guard.clearance(q) < 0.0 < cfg.safety.self_margin_m


def test_the_start_configuration_is_clear(arm_guard):
    """robot.start_q is farther than the margin from any self-contact (a run starts without braking)."""
    _, cfg, _, guard = arm_guard
    assert guard.clearance(np.asarray(cfg.robot.start_q, dtype=np.float64)) > cfg.safety.self_margin_m


def test_no_guard_when_switched_off_or_without_spheres(caplog):
    """safety.self_brake = false: no guard; an arm without link spheres (planar2): none, said in the log."""
    cfg = _cfg("fr3", "safety.self_brake=false")
    assert SelfClearance.from_config(cfg, build_arm(cfg.model)) is None
    cfg = load_config(overrides=['model.robot="planar2"'])
    with caplog.at_level(logging.INFO, logger="robot_side.self_guard"):
        assert SelfClearance.from_config(cfg, build_arm(cfg.model)) is None
    assert "planar2" in caplog.text and "self-distance brake off" in caplog.text


def test_every_check_is_compiled_before_the_loop_starts():
    """In a fresh process, building the guard compiles (or loads) the checks the loop calls after each torque, so
    the first tick does not (on a cold numba cache that first call stalled the tick 832 ms, H200 host)."""
    import subprocess
    import sys

    from tests.test_e2e import ROOT, env

    code = ("from robot_side import self_guard as g; from shared.arms import build_arm; "
            "from shared.config import load_config; cfg = load_config(); "
            "g.SelfClearance.from_config(cfg, build_arm(cfg.model)); "
            "print(len(g.rest_clearance.signatures), len(g.pair_clearance.signatures))")
    out = subprocess.run([sys.executable, "-c", code], env=env(), cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-2:] == ["1", "1"], out.stdout
