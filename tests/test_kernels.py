"""Every Warp kernel against its NumPy twin (solver_side.reference) on fresh random inputs, on every device, in
both precisions (mppi.kernels.precision).

The float32 and float64 kernels are one source (solver_side.kernels), so the float64 runs check the kernels' logic
at tight tolerances; the float32 runs check that float32 carries it, against the same float64 reference, with
the tolerances of :func:`check_solve` (measured; see its docstring).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from shared.config import load_config
from shared.geometry import rotation_from_quat_wxyz
from shared.arms.fr3 import READY_Q
from solver_side import reference as ref
from solver_side.planner import Planner
from tests.conftest import COST_RTOL, PRECISIONS, TERM_ATOL, U_ATOL, WEIGHT_ATOL, warp_devices, planner_guide

DEVICES = warp_devices()


def random_problem(chain, rng, inside_limits=True):
    """A random measured state, goal and warm start (the goal a random pose, reachable or not)."""
    lo, hi = chain.lower_rad, chain.upper_rad
    q = rng.uniform(lo, hi) if inside_limits else rng.uniform(lo - 0.3, hi + 0.3)
    dq = rng.normal(0.0, 0.8, chain.dof)
    goal_pos = rng.uniform([-0.7, -0.7, 0.0], [0.7, 0.7, 1.0])
    goal_rot = rotation_from_quat_wxyz(rng.normal(size=4))
    u = rng.normal(0.0, 1.0, chain.dof)
    return q, dq, goal_pos, goal_rot, u


CONFIGS = [
    [],  # the defaults
    ["horizon.mode=\"fixed\"", "horizon.fixed_dt2_s=0.02", "mppi.exploration=2.0", "mppi.temperature=0.3"],
    ["mppi.samples=37", "mppi.steps=20", "mppi.coarse_steps=5", "cost.damping.b3=10.0", "mppi.discount=0.9"],
    ["cost.limits.enabled=false", "cost.damping.enabled=false", "mppi.control_cost=[0.5,0.1,0.2,0.3,1,2,3]"],
    ["cost.tracking.enabled=false", "cost.self_collision.rho=7.0", "cost.manipulability.w=300.0",
     "cost.manipulability.reference=1.0", "cost.centering.w=3.0", "cost.fine_stride=1"],
    ["cost.fine_stride=7", "mppi.steps=30", "mppi.coarse_steps=5", "cost.manipulability.w=50.0",
     "cost.limits.margin_rad=0.3"],
    ["cost.self_collision.enabled=false", "cost.manipulability.enabled=false", "cost.centering.enabled=false"],
    ['mppi.temperature_mode="fixed"'],  # the paper's lambda = 1
    ['mppi.temperature_mode="relative"', "mppi.temperature_relative=0.05"],
    ['mppi.temperature_mode="relative"', "mppi.temperature_relative=2.0", "mppi.exploration=2.0"],
]


# float32 against the float64 reference (check_solve). Per sample, the largest error over its per-term totals
# relative to its S_n, without the manipulability term: per solve, the median over samples at most 4.0e-7 and the
# 95th percentile at most 5.9e-7 (float64: 5.3e-16 and 1.5e-15), over 300 solves of CONFIGS and METHOD_CONFIGS
# (`python scripts/precision_report.py --device cpu --solves 25 --seed 5` on dev). Beyond that, float32 is not
# noise but different:
# - a predicted state within float32 rounding of a cost's threshold (eq. 28's b1 / b2, eq. 32-33's limits,
#   eq. 34's logit) takes the other branch: a few samples per solve may differ by one step's jump (up to 1.2e-2
#   of S_n seen);
# - eq. 35's sqrt(det(J J^T)) is ill-conditioned near a singularity: over 20 000 uniform configurations the
#   float32 kernel is off by up to 2.0e-4 absolute (p99 5.6e-6; float64 2.0e-13), and a solve near a singular
#   start carries that in every sample. The manipulability term is held to an absolute bound instead.
# Near the goal S_n is small and float32's absolute floor shows: the pose of a predicted state carries ~1e-7 of
# rounding (FK of angles of a few rad), which eq. 28 weighs by w_pos (3 coordinates) and w_ori (9 entries) at each
# discounted step: the errors are held to rel * S_n + that floor (float32_cost_floor; ~5e-3 at the defaults,
# against S_n ~ 1e3 near the goal and 1e4-1e5 far from it).
F32_POSE_ROUNDING = 1e-7
F32_MEDIAN_REL = 1e-6  # median over a solve's samples
F32_BULK_REL = 2e-6  # ... and all but F32_OUTLIERS of them within this
F32_OUTLIERS = 0.05  # fraction of a solve's samples
F32_MANIPULABILITY_ABS = 5e-4  # |m_float32 - m| bound (2.5x the measured maximum)
# eq. 25 on the kernel's own S~ (the update kernel alone): the float32 sum of N weights, one of them near 1 (the
# relative lambda leaves many at 1e-8 to 1e-6, below half an ulp of 1: lost in the sum), is off by up to
# N * eps32 / 2 in all; the normalised weights with it. u* is then checked against those weights (eq. 25's
# sum w du / sum w, the same sum).
F32_WEIGHTS_ATOL_PER_SAMPLE = float(np.finfo(np.float32).eps)
F32_U_ATOL = 1e-5


def assert_float32_close(actual, expect, scale, atol, what):
    """The float32 criterion above for (N, T) per-term totals: each sample's largest error against
    rel * scale_n + atol (``scale`` (N,): each sample's S_n; ``atol``: float32_cost_floor)."""
    actual, expect = np.asarray(actual), np.asarray(expect)
    np.testing.assert_array_equal(np.isfinite(actual), np.isfinite(expect), err_msg=what)
    rows = np.isfinite(expect).all(axis=1)
    err, scale = np.abs(actual - expect)[rows].max(axis=1), np.abs(scale[rows])  # per sample
    median = np.median(err / (F32_MEDIAN_REL * scale + atol))
    bad = int((err > F32_BULK_REL * scale + atol).sum())
    assert median <= 1.0, f"{what}: median error {median:.2f} x (F32_MEDIAN_REL S_n + {atol:.1e})"
    assert bad <= F32_OUTLIERS * len(err), (
        f"{what}: {bad} of {len(err)} samples beyond {F32_BULK_REL} S_n + {atol:.1e} (max relative "
        f"{(err / scale).max():.2e})")


def float32_cost_floor(cfg) -> float:
    """F32_POSE_ROUNDING through eq. 28's weights, summed over the discounted steps."""
    t = cfg.cost.tracking
    discounted = float((cfg.mppi.discount ** np.arange(1, cfg.mppi.steps + 1)).sum())
    return F32_POSE_ROUNDING * (3 * t.w_pos + 9 * t.w_ori) * discounted


F32_ANGLE_ROUNDING = 2.4e-7  # half an ulp of float32 at 4 rad: a predicted joint angle's rounding


def float32_guide_atol(cfg, guide: np.ndarray) -> np.ndarray:
    """The guide term G = w_eff sum_k gamma^k |theta_k - q*|^2 (per sample) in float32: each angle's rounding d
    moves it by up to 2 w_eff sum_k gamma^k |theta_k - q*| d sqrt(dof) <= 2 d sqrt(dof D w_eff G) (Cauchy-Schwarz,
    D = sum_k gamma^k, w_eff <= mppi.informed.guide_w), plus 1e-6 G of the sum's own rounding."""
    d = float((cfg.mppi.discount ** np.arange(1, cfg.mppi.steps + 1)).sum())
    dof = len(cfg.mppi.sigma)
    return 2 * F32_ANGLE_ROUNDING * np.sqrt(dof * d * cfg.mppi.informed.guide_w * guide) + 1e-6 * guide


def float32_manipulability_atol(cfg) -> float:
    """F32_MANIPULABILITY_ABS through eq. 35's slope w_mani / reference, summed over the discounted, strided steps."""
    c = cfg.cost.manipulability
    steps = cfg.mppi.discount ** np.arange(1, cfg.mppi.steps + 1) * ref.strided_weights(cfg)
    return c.w / c.reference * F32_MANIPULABILITY_ABS * float(steps.sum())


F32_PAIR_ROUNDING = 1e-6  # [m] a sphere pair's distance in float32 (rest angles and FK of ~1 m; 4x its ~2.5e-7)


def float32_self_distance_atol(cfg, pairs: int, term: np.ndarray) -> np.ndarray:
    """The self-distance term T = sum_k gamma^k s_k sum_p w x_p^2 (x_p = (m - d_p) / e, per sample) in float32: a
    pair's rounding d moves its cost by 2 w x_p d / e <= 2 (d / e) sqrt(w c_p), over P pairs and the discounted,
    strided steps (D = sum_k gamma^k s_k) at most 2 (d / e) sqrt(w P D T) (Cauchy-Schwarz), plus 1e-6 T of the
    sum's own rounding. The hinge's 1 / e makes the term the most sensitive one to float32 (e = 5 mm)."""
    c = cfg.cost.self_distance
    d = float((cfg.mppi.discount ** np.arange(1, cfg.mppi.steps + 1) * ref.strided_weights(cfg)).sum())
    return 2 * F32_PAIR_ROUNDING / c.extra_margin_m * np.sqrt(c.weight * pairs * d * term) + 1e-6 * term


def temperature_rtol(compensated: np.ndarray) -> float:
    """float64 tolerance of eq. 25's lambda: with mppi.temperature_mode = "relative" it is kappa (mean S~ - min S~),
    a difference that loses the costs' relative rounding (COST_RTOL) times max |S~| / spread; 1e-9 at least."""
    finite = compensated[np.isfinite(compensated)]
    spread = finite.mean() - finite.min() if len(finite) else 0.0
    return max(1e-9, 10 * COST_RTOL * float(np.abs(finite).max()) / spread) if spread > 0 else 1e-9


def check_solve(planner, cfg, result, expect, u, du):
    """A solve against the reference: float64 to the tight tolerances below; float32 by assert_float32_close on
    the per-term totals (the manipulability term to float32_manipulability_atol), the reduction (eq. 18, eq. 24)
    on the kernel's own terms, eq. 25 (the update kernel) on the kernel's own S~, e_cur end to end, eq. 27 and
    the step times on the kernel's own e_cur and dt2."""
    costs, compensated, terms, weights = planner.last_costs()
    if planner.precision == "float64":
        np.testing.assert_allclose(costs, expect.costs, rtol=COST_RTOL)
        np.testing.assert_allclose(compensated, expect.compensated, rtol=COST_RTOL)
        # each term to COST_RTOL of its sample's S_n: a term's rounding follows the magnitudes it was summed
        # with (the guide term reaches 1e5 next to a manipulability term of 80, whose own relative error then
        # reaches 2e-10)
        scale = np.where(np.isfinite(expect.costs), np.abs(expect.costs), 1.0)[:, None]
        both = np.isfinite(expect.term_costs)
        np.testing.assert_array_equal(np.isfinite(terms), both)
        bound = np.broadcast_to(COST_RTOL * scale + TERM_ATOL, terms.shape)
        np.testing.assert_array_less(np.abs(terms - expect.term_costs)[both], bound[both])
        np.testing.assert_allclose(weights, expect.weights, atol=WEIGHT_ATOL)
        np.testing.assert_allclose(planner.last_u_star(), expect.u, atol=U_ATOL)
        assert result.e_cur == pytest.approx(expect.e_cur, rel=1e-9, abs=1e-12)
        assert result.dt2_s == pytest.approx(expect.dt2_s, rel=1e-9)
        assert result.horizon_s == pytest.approx(expect.horizon_s, rel=1e-9)
        assert result.ess == pytest.approx(expect.ess, rel=1e-9)
        assert result.temperature == pytest.approx(expect.temperature, rel=temperature_rtol(expect.compensated))
    else:
        assert planner.buffers.costs.dtype == wp.float32 and planner.buffers.terms.dtype == wp.float32
        mani, guide = ref.TERM_NAMES.index("manipulability"), ref.TERM_NAMES.index("guide")
        selfd = ref.TERM_NAMES.index("self_distance")
        others = [i for i in range(len(ref.TERM_NAMES)) if i not in (mani, guide, selfd)]
        scale = np.where(np.isfinite(expect.costs), expect.costs, 1.0)
        assert_float32_close(terms[:, others], expect.term_costs[:, others], scale, float32_cost_floor(cfg),
                             "per-term totals")
        finite = np.isfinite(expect.costs)
        np.testing.assert_array_less(np.abs(terms[finite, mani] - expect.term_costs[finite, mani]),
                                     float32_manipulability_atol(cfg) + 1e-6 * scale[finite])
        pairs = 0 if planner.self_spheres is None else len(planner.self_spheres.pairs)
        sd = expect.term_costs[finite, selfd]
        np.testing.assert_array_less(np.abs(terms[finite, selfd] - sd),
                                     float32_self_distance_atol(cfg, pairs, sd) + 1e-9, err_msg="self_distance")
        g = expect.term_costs[finite, guide]
        # the guide's fade w e^2 / (e^2 + f^2) carries e_cur's own float32 error (checked below) into every
        # sample: relative 2 f^2 / (e^2 + f^2) * |de| / e
        e, f = max(expect.e_cur, 1e-12), cfg.mppi.informed.guide_fade
        fade_rel = 2 * f * f / (e * e + f * f) * abs(result.e_cur - expect.e_cur) / e
        np.testing.assert_array_less(np.abs(terms[finite, guide] - g),
                                     float32_guide_atol(cfg, g) + 2 * fade_rel * g + 1e-12)
        np.testing.assert_allclose(costs[finite], terms[finite].sum(axis=1), rtol=2e-6)  # eq. 18
        np.testing.assert_allclose(compensated[finite] - costs[finite],  # eq. 24's control terms
                                   (expect.compensated - expect.costs)[finite], rtol=1e-5,
                                   atol=1e-6 * np.abs(expect.costs[finite]).max())
        u_own, w_own, _, _ = ref.update(compensated, u, du, cfg)
        np.testing.assert_allclose(weights, w_own, atol=F32_WEIGHTS_ATOL_PER_SAMPLE * len(weights))
        u_from_weights = np.clip(u + weights.astype(np.float64) @ du, -cfg.mppi.ddq_max, cfg.mppi.ddq_max)
        np.testing.assert_allclose(planner.last_u_star(), u_from_weights, atol=F32_U_ATOL)
        assert result.e_cur == pytest.approx(expect.e_cur, rel=2e-6, abs=1e-6)  # FK and eq. 26
        # eq. 27 from the kernel's own e_cur (end to end, the parabola's slope of up to 0.85 s per unit e_cur
        # would multiply e_cur's error); near eB2 it is 0.25 s minus almost 0.25 s: a few ulp of 0.25 s (3e-8)
        assert result.dt2_s == pytest.approx(ref.dynamic_dt2(result.e_cur, cfg), rel=1e-5, abs=2e-7)
        assert result.horizon_s == pytest.approx(ref.step_times(result.dt2_s, cfg)[-1], rel=2e-5, abs=2e-6)
    assert result.finite == expect.finite
    if result.finite:
        assert 1.0 - 1e-6 <= result.ess <= cfg.mppi.samples * (1 + 1e-6)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("overrides", CONFIGS)
def test_solve_matches_reference(device, precision, overrides, chain, rng):
    """Per-sample costs, per-term totals, weights and u* against the reference (check_solve), for random states
    and goals; the result's u* is the warm start of the next solve."""
    cfg = load_config(overrides=[*overrides, f'mppi.kernels.precision="{precision}"'])
    planner = Planner(cfg, chain, device)
    assert planner.precision == precision
    for _ in range(5):
        q, dq, goal_pos, goal_rot, u = random_problem(chain, rng, inside_limits=rng.random() < 0.7)
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        du = planner.last_samples()
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net, guide=planner_guide(planner))
        check_solve(planner, cfg, result, expect, u, du)
        np.testing.assert_array_equal(result.ddq, planner.last_u_star())
        np.testing.assert_array_equal(planner.warm_start, planner.last_u_star())


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("mode", ["dynamic", "fixed"])
def test_dynamic_horizon_matches_reference_across_e_cur(device, precision, mode, chain, rng):
    """e_cur (eq. 26), dt2 (eq. 27), t_K and the sampled sigma match the reference from far to at the goal."""
    cfg = load_config(overrides=[f'horizon.mode="{mode}"', f'mppi.kernels.precision="{precision}"'])
    planner = Planner(cfg, chain, device)
    seen_middle = False
    for scale in np.geomspace(1e-4, 1.0, 12):
        q, dq, _, _, u = random_problem(chain, rng)
        rot, pos = ref.forward_kinematics(chain, q)
        goal_pos = pos + rng.normal(0.0, scale, 3)
        goal_rot = rot @ rotation_from_quat_wxyz(np.concatenate([[1.0], rng.normal(0.0, scale, 3)]))
        planner.set_warm_start(u)
        result = planner.solve(q, dq, goal_pos, goal_rot)
        du = planner.last_samples()
        expect = ref.solve(chain, cfg, q, dq, goal_pos, goal_rot, u, du, planner.net, guide=planner_guide(planner))
        check_solve(planner, cfg, result, expect, u, du)
        seen_middle |= cfg.horizon.e_b2 < expect.e_cur <= cfg.horizon.e_b1
    assert seen_middle or mode == "fixed"


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_sampler_statistics(device, precision, chain, rng):
    """Sample 0 is zero; the random ones (after the informed rows, on by default: the braking one and one per
    landing fraction) have zero mean and the horizon's sigma per joint. The sampler alone: the stop bound's
    projection (tests/test_stop_bound.py) would move samples of a random state near a limit (sample 0 by 10 rad/s^2
    on CUDA once)."""
    cfg = load_config(overrides=["mppi.samples=4096", f'mppi.kernels.precision="{precision}"', "mppi.stop_bound=false"])
    planner = Planner(cfg, chain, device)
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    result = planner.solve(q, dq, goal_pos, goal_rot)
    du = planner.last_samples()
    np.testing.assert_array_equal(du[0], 0.0)
    sigma = ref.sample_sigma(result.horizon_s, cfg)
    first = 2 + len(cfg.mppi.informed.fractions) if cfg.mppi.informed.mode == "on" else 1
    rand = du[first:]
    n = rand.shape[0]
    assert np.all(np.abs(rand.mean(axis=0)) < 5 * sigma / math.sqrt(n))
    np.testing.assert_allclose(rand.std(axis=0), sigma, rtol=0.06)
    corr = np.corrcoef(rand.T)
    assert np.max(np.abs(corr - np.eye(chain.dof))) < 0.1


@pytest.mark.parametrize("device", DEVICES)
def test_each_solve_draws_new_samples_and_a_seed_replays(device, chain, rng):
    """Consecutive solves use different offsets; the same seed reproduces the same sequence."""
    cfg = load_config(overrides=["mppi.seed=7"])
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    a, b = Planner(cfg, chain, device), Planner(cfg, chain, device)
    a.solve(q, dq, goal_pos, goal_rot)
    first = a.last_samples()
    a.solve(q, dq, goal_pos, goal_rot)
    assert not np.allclose(first, a.last_samples())
    b.solve(q, dq, goal_pos, goal_rot)
    np.testing.assert_array_equal(first, b.last_samples())


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_no_finite_sample_keeps_the_warm_start(device, precision, chain):
    """With a non-finite cost everywhere (a NaN state), u* is the warm start and the result says so."""
    cfg = load_config(overrides=[f'mppi.kernels.precision="{precision}"'])
    planner = Planner(cfg, chain, device)
    u = np.full(chain.dof, 0.5)
    planner.set_warm_start(u)
    q = np.full(chain.dof, np.nan)
    result = planner.solve(q, np.zeros(chain.dof), np.zeros(3), np.eye(3))
    assert not result.finite
    np.testing.assert_array_equal(result.ddq, u)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_update_clamps_to_ddq_max(device, precision, chain, rng):
    """u* never leaves [-ddq_max, ddq_max] (ddq_max as the kernels' scalar type holds it: 0.2 in float32 is
    0.2000000030). The stop bound off: it keeps every sample inside +-ddq_max already (tests/test_stop_bound.py), so
    the clamp would have nothing to clamp."""
    cfg = load_config(overrides=["mppi.ddq_max=0.2", f'mppi.kernels.precision="{precision}"', "mppi.stop_bound=false"])
    planner = Planner(cfg, chain, device)
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    planner.set_warm_start(np.full(chain.dof, 5.0))
    result = planner.solve(q, dq, goal_pos, goal_rot)
    bound = float(np.float32(0.2)) if precision == "float32" else 0.2
    assert np.all(np.abs(result.ddq) <= bound) and np.any(np.abs(result.ddq) == bound)


@pytest.mark.parametrize("device", DEVICES)
def test_reset_zeroes_the_warm_start_and_rewinds_the_samples(device, chain, rng):
    """reset() forgets u*_prev and makes the next solve draw the same samples as a fresh planner's first."""
    planner = Planner(load_config(), chain, device)
    q, dq, goal_pos, goal_rot, _ = random_problem(chain, rng)
    planner.solve(q, dq, goal_pos, goal_rot)
    first = planner.last_samples()
    planner.solve(q, dq, goal_pos, goal_rot)
    planner.set_warm_start(np.ones(chain.dof))
    planner.reset()
    np.testing.assert_array_equal(planner.warm_start, 0.0)
    planner.solve(q, dq, goal_pos, goal_rot)
    np.testing.assert_array_equal(planner.last_samples(), first)


def test_precision_picks_one_kernel_set_of_one_source(chain):
    """mppi.kernels.precision builds the same kernel source as two Warp modules; "auto" is float64 on the CPU and
    float32 on CUDA; every device array of a planner has its precision's type, and the host side gets float64."""
    from solver_side.kernels import kernel_set
    from solver_side.device import resolve_precision

    assert (resolve_precision("auto", "cpu"), resolve_precision("auto", "cuda:0")) == ("float64", "float32")
    assert resolve_precision("float32", "cpu") == "float32"
    k32, k64 = kernel_set("float32"), kernel_set("float64")
    assert k32.rollout.__file__ == k64.rollout.__file__  # one source
    assert k32.rollout.rollout_kernel.module is not k64.rollout.rollout_kernel.module
    assert (k32.dtypes.scalar, k64.dtypes.scalar) == (wp.float32, wp.float64)
    assert kernel_set("float32").rollout is k32.rollout  # built once
    with pytest.raises(ValueError, match="float16"):
        kernel_set("float16")
    for precision, dtype in (("auto", wp.float64), ("float64", wp.float64), ("float32", wp.float32)):
        planner = Planner(load_config(overrides=[f'mppi.kernels.precision="{precision}"']), chain, "cpu")
        arrays = [v for o in (planner.buffers, planner.goal_ik) for v in vars(o).values()
                  if isinstance(v, wp.array) and v.dtype != wp.int32]
        assert len(arrays) > 10 and all(a.dtype == dtype for a in arrays), precision
        assert planner.solve(READY_Q, np.zeros(7), np.array([0.5, 0.0, 0.5]), np.eye(3)).ddq.dtype == np.float64
        assert planner.last_samples().dtype == np.float64


def test_kernel_sources_name_no_fixed_precision():
    """Outside dtypes.py no kernel module names a fixed-precision Warp type or imports a sibling absolutely, so
    the float32 set really is float32 throughout (a wp.float64 left in would compute in float64 there)."""
    import re
    from pathlib import Path

    import solver_side.kernels as kernels

    fixed = re.compile(r"wp\.(float16|float32|float64|vec[2-4][hfd]|mat[2-4]{2}[hfd]|quat[hfd]|transform[hfd])\b"
                       r"|np\.float(32|64)\b|from solver_side\.kernels[. ]")
    sources = sorted(Path(kernels.__file__).parent.glob("*.py"))
    assert len(sources) >= 10
    for path in sources:
        if path.name in ("dtypes.py", "__init__.py"):
            continue
        code = "\n".join(line.split("#")[0] for line in path.read_text().splitlines())  # code, not comments
        code = re.sub(r'"""(.|\n)*?"""', "", code)  # nor docstrings
        for name in ("astype(np.float64)",):  # the host helpers' float64 results (the edge)
            code = code.replace(name, "")
        assert not fixed.search(code), f"{path.name}: {fixed.search(code).group(0)}"


def test_warp_rollout_positions_match_numerical_integration(chain, rng):
    """Eq. 16's closed form equals stepping eq. 11 with the same steps (independent of both implementations)."""
    cfg = load_config()
    q0, dq0 = rng.normal(size=7), rng.normal(size=7)
    a = rng.normal(size=(3, 7))
    t = ref.step_times(0.1, cfg)
    theta, dtheta = ref.rollout(q0, dq0, a, t)
    dts = np.diff(np.concatenate([[0.0], t]))
    q, dq = np.tile(q0, (3, 1)), np.tile(dq0, (3, 1))
    for k, dt in enumerate(dts):
        q = q + dt * dq + 0.5 * dt * dt * a  # eq. 11, exact for constant acceleration
        dq = dq + dt * a
        np.testing.assert_allclose(theta[:, k], q, atol=1e-12)
        np.testing.assert_allclose(dtheta[:, k], dq, atol=1e-12)
    wp.synchronize()


def test_strided_weights_cover_every_step():
    """The expensive terms' weights sum to K whatever the stride, and stride 1 weights every step once."""
    for stride, steps, coarse in ((1, 64, 10), (6, 64, 10), (7, 30, 5), (100, 64, 10), (4, 10, 10)):
        cfg = load_config(overrides=[f"cost.fine_stride={stride}", f"mppi.steps={steps}",
                                     f"mppi.coarse_steps={coarse}"])
        w = ref.strided_weights(cfg)
        assert w.sum() == steps and w.shape == (steps,)
        assert np.all(w[steps - coarse:] == 1)
    np.testing.assert_array_equal(ref.strided_weights(load_config(overrides=["cost.fine_stride=1"])), 1.0)
