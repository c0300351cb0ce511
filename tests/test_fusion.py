"""mppi.kernels.fusion: the fused solve (horizon + sampling in one kernel, rollout + eq. 18/24's reduction in one
kernel, the
update kernel writing the host's result, the network per predicted state) against the unfused one and against
the NumPy reference, for every method and both precisions."""

from __future__ import annotations

import numpy as np
import pytest

from shared.config import STORM_LIKE, load_config
from solver_side import reference as ref
from solver_side.planner import Planner
from tests.conftest import PRECISIONS, warp_devices, planner_guide, run_python_ok
from tests.test_kernels import check_solve, random_problem

DEVICES = warp_devices()

METHODS = {
    "single_instance": [],
    "conventional": ['mppi.method="conventional"'],
    "spline": ['mppi.method="spline"', 'horizon.mode="fixed"'],
    "storm_like": [*STORM_LIKE, "mppi.samples=50"],
    "informed": ['mppi.informed.mode="on"', "mppi.informed.guide_w=0.5"],
    "relative_temperature": ['mppi.temperature_mode="relative"', "mppi.steps=20", "mppi.coarse_steps=5"],
}


def planners(chain, device, overrides, precision, fusions):
    return {f: Planner(load_config(overrides=[*overrides, f'mppi.kernels.fusion="{f}"',
                                              f'mppi.kernels.precision="{precision}"']), chain, device)
            for f in fusions}


def outputs(planner, result):
    """Everything a solve leaves behind, as host arrays: the result's fields, du, costs, weights, warm start."""
    return {"result": np.array([*result.ddq, *result[1:]], dtype=float), "du": planner.last_samples(),
            **dict(zip(("costs", "compensated", "term_totals", "weights"), planner.last_costs(), strict=True)),
            "terms": planner.buffers.terms.numpy(), "step_time": planner.buffers.step_time.numpy(),
            "u_star": planner.last_u_star(), "warm_start": planner.warm_start}


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("method", list(METHODS))
def test_fused_solve_is_bit_equal_to_unfused_on_the_cpu(precision, method, chain, rng):
    """With one lane per CPU block, the fused kernels add every sum in the unfused order: a sequence of solves
    (each one's warm start and sampler counter carried to the next, a reset in the middle) leaves bit-equal
    results, samples, costs, per-step terms, weights and warm starts with fusion "on" and "off"."""
    plans = planners(chain, "cpu", METHODS[method], precision, ("off", "on"))
    assert plans["on"].fused and not plans["off"].fused and not plans["on"].per_state_net
    for i in range(4):
        if i == 2:
            for p in plans.values():
                p.reset()
        q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng, inside_limits=rng.random() < 0.7)
        out = {f: outputs(p, p.solve(q, dq, goal_pos, goal_rot)) for f, p in plans.items()}
        for key, value in out["off"].items():
            np.testing.assert_array_equal(out["on"][key], value, err_msg=f"{method} {precision} {key}")


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("fusion", ["off", "on", "full"])
def test_fused_and_unfused_solves_match_reference(device, precision, method, fusion, chain, rng):
    """Each fusion setting against the reference (test_kernels.check_solve: per-sample and per-term costs,
    weights, u*, e_cur, dt2, t_K, ESS); "auto", the default, is what test_kernels and test_methods_and_graph run."""
    # without the informed guide term: it pulls to the kernel's own IK target, the reference to its own (float64)
    # one, which float32 misses by more than the cost tolerances (tests/test_informed.py checks the term itself)
    overrides = [o for o in METHODS[method] if not o.startswith("mppi.informed.guide_w")]
    planner = planners(chain, device, overrides, precision, (fusion,))[fusion]
    cfg = planner.cfg
    for _ in range(3):
        q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng, inside_limits=rng.random() < 0.7)
        u = rng.normal(0.0, 1.0, planner.control_len)
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        du = planner.last_samples()
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net, guide=planner_guide(planner))
        check_solve(planner, cfg, result, expect, u, du)
        np.testing.assert_array_equal(result.ddq, planner.last_u_star()[:chain.dof])


def colliding_configurations(net, chain, rng, count):
    """Joint angles inside the limits deep in what the network calls colliding (p >= 0.9; its threshold is lower):
    from a start at the boundary the samples can leave it at once and the term act on few of them."""
    found = []
    while len(found) < count:
        q = rng.uniform(chain.lower_rad, chain.upper_rad, (4096, chain.dof))
        found.extend(q[net.probability(q) >= max(0.9, net.threshold)])
    return np.asarray(found[:count])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_network_per_state_matches_reference_where_it_collides(device, precision, chain, rng):
    """Fusion "full" evaluates the self-collision network on each predicted state in the rollout kernel (no
    preactivation kernel): from starts the network calls colliding, where eq. 34 is on for many samples and
    steps, the self-collision totals (and the rest) match the reference, which evaluates it the same way."""
    planner = planners(chain, device, [], precision, ("full",))["full"]
    assert planner.per_state_net
    cfg = planner.cfg
    term = ref.TERM_NAMES.index("self_collision")
    for q in colliding_configurations(planner.net, chain, rng, 3):
        dq = rng.normal(0.0, 0.3, chain.dof)
        _, _, goal_pos, goal_rot, u = random_problem(chain, rng)
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        du = planner.last_samples()
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net, guide=planner_guide(planner))
        assert np.count_nonzero(expect.term_costs[:, term]) > cfg.mppi.samples // 2  # the term really acts
        check_solve(planner, cfg, result, expect, u, du)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("method", ["single_instance", "conventional"])
def test_fusion_launches_fewer_kernels_and_copies(device, method, chain):
    """The stages of one solve: "off" has a kernel per stage and a copy each way; fused, horizon + sampling is one
    stage, there is no copy out (the update kernel writes the host's buffer), and on the CPU no copy in."""
    plans = planners(chain, device, METHODS[method], "float64", ("off", "auto"))
    extra = [] if method == "single_instance" else ["state update"]
    assert [s.name for s in plans["off"].stages()] == ["copy in", "horizon", "sampling", *extra, "cost",
                                                          "update", "copy out"]
    copy_in = [] if device == "cpu" else ["copy in"]
    assert [s.name for s in plans["auto"].stages()] == [*copy_in, "horizon + sampling", *extra, "cost",
                                                           "update"]
    assert not plans["auto"].per_state_net  # "auto" is "on": the preactivation kernel stays (faster on an H100)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("method", ["single_instance", "conventional"])
def test_fused_graph_replay_equals_fused_plain_launches(device, precision, method, chain, rng):
    """The fused solve as one replayed graph and as plain launches: bit-equal results, the host's result buffer
    (written by the update kernel, not copied) refreshed by every replay."""
    plans = {g: Planner(load_config(overrides=[*METHODS[method], 'mppi.kernels.fusion="full"',
                                               f'mppi.kernels.graph="{g}"', f'mppi.kernels.precision="{precision}"']),
                        chain, device)
             for g in ("off", "on")}
    seen = []
    for _ in range(4):
        q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
        out = {g: p.solve(q, dq, goal_pos, goal_rot) for g, p in plans.items()}
        np.testing.assert_array_equal(out["on"].ddq, out["off"].ddq)
        assert out["on"][1:] == out["off"][1:]
        seen.append(out["on"].e_cur)
    assert plans["on"].graphs.get(False) is not None and len(set(seen)) == len(seen)


def test_bad_fusion_names_the_field():
    from shared.errors import ConfigError

    with pytest.raises(ConfigError, match="mppi.kernels.fusion"):
        load_config(overrides=['mppi.kernels.fusion="yes"'])


def test_fused_and_unfused_reductions_with_several_lanes_per_block():
    """Warp's CPU blocks on (as CUDA runs them): every fused kernel's lanes split its loops and tile reductions
    (horizon + sampling over several blocks of 256 lanes, the rollout's steps over its lanes, eq. 25 over 32: every
    sample drawn anew each solve), for fusion
    "full" (the network per state), "on" and "off", single-instance and conventional, float64 and float32, against the
    reference. In a subprocess: the option changes how every kernel is compiled."""
    code = (
        "import warp as wp; wp.config.enable_cpu_blocks = True\n"
        "import numpy as np\n"
        "from shared.config import load_config\n"
        "from shared.arms.fr3 import FR3\n"
        "from tests.test_methods_and_graph import check_against_reference\n"
        "from solver_side.planner import Planner\n"
        "chain = FR3().kinematic_chain()\n"
        "runs = [('single_instance', 'full', 'float64'), ('single_instance', 'on', 'float64'),\n"
        "        ('single_instance', 'off', 'float64'), ('conventional', 'on', 'float64'),\n"
        "        ('single_instance', 'full', 'float32')]\n"
        "for method, fusion, precision in runs:\n"
        "    cfg = load_config(overrides=[f'mppi.method=\"{method}\"', f'mppi.kernels.fusion=\"{fusion}\"',\n"
        "                                 f'mppi.kernels.precision=\"{precision}\"', 'mppi.kernels.block_dim=32',\n"
        "                                 'mppi.kernels.rollout_block_dim=32',\n"
        "                                 'mppi.samples=100', 'mppi.steps=40', 'mppi.coarse_steps=8'])\n"
        "    planner = Planner(cfg, chain, 'cpu')\n"
        "    assert planner.buffers.rollout_lanes == 64\n"
        "    check_against_reference(planner, cfg, chain, np.random.default_rng(11), 2)\n"
        "    first = planner.last_samples()\n"
        "    check_against_reference(planner, cfg, chain, np.random.default_rng(12), 1)\n"
        "    assert np.all(planner.last_samples()[1:] != 0) and np.all(planner.last_samples()[1:] != first[1:])\n"
        "print('ok')\n")
    run_python_ok(code)
