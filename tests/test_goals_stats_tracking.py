"""Goal files, latency statistics and convergence bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from robot_side.tracking import ConvergenceTracker, FrameKinematics, final_entry, pose_errors
from shared.errors import ConfigError
from shared.geometry import rotation_angle, rotation_from_quat_wxyz
from shared.goals import Goal, GoalSchedule, load_goals
from shared.stats import EffectiveSampleStats, LatencyStats, LogHistogram, RunLength


def test_goal_file_round_trip(tmp_path):
    """A TOML goal file gives the goals in order, quaternions normalised."""
    f = tmp_path / "g.toml"
    f.write_text("[[goal]]\nt = 0.0\nposition = [0.65, 0.1, 0.65]\nquaternion = [0.0, 1.0, 0.0, 0.0]\n"
                 "[[goal]]\nt = 6\nposition = [0.45, 0.3, 0.65]\nquaternion = [0.0, 2.0e-4, 0.0, 0.99999]\n")
    goals = load_goals(f)
    assert [g.t_s for g in goals] == [0.0, 6.0] and goals[1].position == (0.45, 0.3, 0.65)
    assert np.linalg.norm(goals[1].quaternion) == pytest.approx(1.0)


@pytest.mark.parametrize("text, field", [
    ("[[goal]]\nt = 0.5\nposition = [0, 0, 0.5]\nquaternion = [1, 0, 0, 0]\n", "goal[0].t"),
    ("[[goal]]\nt = 0\nposition = [0, 0]\nquaternion = [1, 0, 0, 0]\n", "goal[0].position"),
    ("[[goal]]\nt = 0\nposition = [0, 0, 0.5]\nquaternion = [1, 1, 0, 0]\n", "goal[0].quaternion"),
    ("[[goal]]\nt = 0\nposition = [0, 0, 0.5]\n", "goal[0]"),
    ("[[goal]]\nt = 0\nposition = [0, 0, 0.5]\nquaternion = [1, 0, 0, 0]\n"
     "[[goal]]\nt = 0\nposition = [0, 0, 0.5]\nquaternion = [1, 0, 0, 0]\n", "goal[1].t"),
    ("x = 1\n", "--goals"),
])
def test_bad_goal_files_name_the_field(tmp_path, text, field):
    """Each malformed goal file fails with a ConfigError naming the entry and field."""
    f = tmp_path / "g.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_goals(f)
    assert err.value.field == field


def test_schedule_picks_the_active_goal():
    """The goal active at t is the last one whose start time is <= t."""
    s = GoalSchedule([Goal(0.0, (0, 0, 0.5), (1, 0, 0, 0)), Goal(1.0, (0, 0, 0.6), (1, 0, 0, 0))])
    assert [s.index_at(t) for t in (0.0, 0.999, 1.0, 5.0)] == [0, 0, 1, 1]


def test_latency_percentiles_match_numpy(rng):
    """p50/p99 agree with NumPy's to HdrHistogram's 0.1 % and max is exact."""
    values = rng.lognormal(5.0, 1.0, 20000)
    stats = LatencyStats()
    for v in values:
        stats.record_us(v)
    s = stats.summary()
    assert s["count"] == 20000 and s["max"] == pytest.approx(values.max(), abs=0.05)
    for p in (50, 99):
        assert s[f"p{p}"] == pytest.approx(np.percentile(values, p), rel=0.01, abs=1.0)


def test_latency_histogram_equals_hdrhistogram(rng):
    """The buffered, vectorised histogram gives HdrHistogram's own percentiles and mean (the hdrh package, 3
    significant digits, 1 us .. 60 s) on fresh random values of every scale, folded early or only at the end, with
    the exact max."""
    from hdrh.histogram import HdrHistogram

    for trial in range(12):
        n = int(rng.integers(1, 20000))
        values = np.concatenate([rng.lognormal(rng.uniform(0, 14), rng.uniform(0.1, 3.0), n), [0.2, 0.5, 7e7]])
        ref, stats = HdrHistogram(1, 60_000_000, 3), LatencyStats()
        for i, v in enumerate(values):
            ref.record_value(min(60_000_000, max(1, int(round(v)))))
            stats.record_us(v)
            if trial % 2 and i % 1000 == 999:
                stats.fold()
        for p in (0, 1, 50, 90, 99, 99.9, 100):
            assert stats.percentile_us(p) == ref.get_value_at_percentile(p), (trial, p)
        s = stats.summary()
        assert s["count"] == ref.get_total_count() and s["mean"] == round(ref.get_mean_value(), 1)
        assert s["max"] == round(values.max(), 1)


def test_latency_record_never_grows_memory():
    """A million values fill no more than the fixed buffer and bucket array."""
    stats = LatencyStats()
    for v in range(1_000_000):
        stats.record_us(v % 5000)
    assert stats.pending < 4096 and stats.count == 1_000_000
    assert stats.summary()["p50"] == pytest.approx(2500, rel=1e-3)


def _ess_reference(values) -> dict:
    """EffectiveSampleStats as it was, one value at a time (a histogram update per value)."""
    hist, none, low, below = LogHistogram(EffectiveSampleStats._MAX), 0, float("inf"), 0
    for ess in values:
        if not ess >= 1.0:
            none += 1
            continue
        low = min(low, ess)
        below += ess < 1.5
        hist.add(np.array([min(EffectiveSampleStats._MAX, int(round(ess * 1000)))]))
    n = hist.total

    def pct(p: float) -> float:
        return float(hist.percentile(p)) / 1000 if n else 0.0

    return {"count": n, "p5": pct(5), "p50": pct(50), "min": round(low, 3) if n else 0.0,
            "below_1_5": round(below / n, 4) if n else 0.0, "none_finite": none}


@pytest.mark.parametrize("n", [0, 1, 777, 4096, 10_001])
def test_effective_sample_stats_buffered_equal_one_at_a_time(rng, n):
    """The buffered ESS statistics equal the one-value-at-a-time ones on random values with NaN, 0, values below
    1.5, halves of a thousandth (rounded to even) and values past the histogram's top, folded or not."""
    v = np.exp(rng.uniform(-1.0, 12.0, n))
    if n:
        picks = rng.integers(0, n, size=max(1, n // 20))
        v[picks[0::4]] = np.nan
        v[picks[1::4]] = 0.0
        v[picks[2::4]] = 1.0 + rng.uniform(0, 0.5, len(picks[2::4]))
        v[picks[3::4]] = np.round(rng.uniform(1, 100, len(picks[3::4])) * 1000) / 1000 + 0.0005
        v[0] = 1e9
    stats = EffectiveSampleStats()
    for x in v:
        stats.record(float(x))
    assert stats.summary() == _ess_reference(v)
    stats.record(2.0)  # after a summary, recording goes on
    assert stats.summary() == _ess_reference([*v, 2.0])


def test_run_length_counts_the_longest_run():
    """RunLength tracks totals and the longest streak."""
    r = RunLength()
    for hit in (1, 1, 0, 1, 1, 1, 0, 1):
        r.hit() if hit else r.clear()
    assert (r.total, r.longest, r.current) == (6, 3, 1)


def test_convergence_needs_to_stay_in_the_band():
    """A goal converges at its last entry into the band; leaving the band resets it."""
    t = ConvergenceTracker()
    goals = [Goal(0.0, (0, 0, 0.5), (1, 0, 0, 0))]
    for time_s, pos, ori in [(0.0, 0.1, 0.1), (1.0, 5e-4, 0.005), (1.5, 2e-3, 0.005), (2.0, 5e-4, 0.001),
                             (3.0, 4e-4, 0.001)]:
        t.update(time_s, 0, pos, ori)
    result = t.results(goals)[0]
    assert result["converged"] and result["convergence_time_s"] == 2.0 and result["final_pos_err_m"] == 4e-4
    t.update(3.5, 0, 1e-3, 0.0)  # exactly on the band edge is outside
    assert not t.results(goals)[0]["converged"]


def _run_1khz(tracker: ConvergenceTracker, goal_s: float, in_band) -> dict:
    """One goal of ``goal_s`` s at 1 kHz (ticks k * 1 ms); ``in_band(t)`` says whether tick t is inside the band."""
    for k in range(int(round(goal_s * 1000))):
        t = k * 1e-3
        tracker.update(t, 0, 5e-4 if in_band(t) else 2e-3, 0.005)
    return tracker.results([Goal(0.0, (0, 0, 0.5), (1, 0, 0, 0))])[0]


def test_a_goal_in_band_only_for_its_last_ms_is_not_reached():
    """2 s at 1 kHz, in the band from 1.996 s only: in the band at the end, 3 ms of it, not reached (settled)."""
    r = _run_1khz(ConvergenceTracker(), 2.0, lambda t: t >= 1.996 - 1e-9)
    assert not r["converged"] and r["convergence_time_s"] is None
    assert r["in_band_at_end"] and r["settled_for_s"] == pytest.approx(0.003)
    never = _run_1khz(ConvergenceTracker(), 2.0, lambda t: False)  # never close: no stay at all
    assert not never["converged"] and not never["in_band_at_end"] and never["settled_for_s"] is None


def test_a_goal_settled_for_the_dwell_is_reached_from_the_start_of_its_stay():
    """In the band from 1.2 s of a 2 s goal (a 0.799 s stay, first to last tick) is reached at 1.2 s; from 1.5 s
    (0.499 s) is not, from 1.499 s (0.5 s) is: the dwell is measured from the stay's first tick to the goal's last."""
    r = _run_1khz(ConvergenceTracker(), 2.0, lambda t: t >= 1.2 - 1e-9)
    assert r["converged"] and r["convergence_time_s"] == 1.2 and r["settled_for_s"] == 0.799
    short = _run_1khz(ConvergenceTracker(), 2.0, lambda t: t >= 1.5 - 1e-9)
    assert not short["converged"] and short["in_band_at_end"] and short["settled_for_s"] == 0.499
    edge = _run_1khz(ConvergenceTracker(), 2.0, lambda t: t >= 1.499 - 1e-9)
    assert edge["converged"] and edge["convergence_time_s"] == 1.499 and edge["settled_for_s"] == 0.5
    lenient = _run_1khz(ConvergenceTracker(dwell_s=0.1), 2.0, lambda t: t >= 1.5 - 1e-9)  # a tracker parameter
    assert lenient["converged"] and lenient["convergence_time_s"] == 1.5


def test_a_goal_that_leaves_the_band_is_timed_from_its_last_entry():
    """In 0.3-1.0 s (long enough to settle, but it leaves), out, back in from 1.4 s to the end: reached at 1.4 s;
    the trace form (final_entry) gives the same entry."""
    inside = lambda t: 0.3 - 1e-9 <= t < 1.0 - 1e-9 or t >= 1.4 - 1e-9  # noqa: E731
    r = _run_1khz(ConvergenceTracker(), 2.0, inside)
    assert r["converged"] and r["convergence_time_s"] == 1.4 and r["settled_for_s"] == 0.599
    t = np.arange(2000) * 1e-3
    assert final_entry(t, np.array([inside(v) for v in t])) == pytest.approx(1.4)
    assert final_entry(t, t < 1.0) is None and final_entry(t, np.ones(2000, dtype=bool)) == 0.0
    out_again = _run_1khz(ConvergenceTracker(), 2.0, lambda t: inside(t) and t < 1.9)  # left 0.1 s before the end
    assert not out_again["converged"] and not out_again["in_band_at_end"]


def test_pose_errors_distance_and_angle(model, rng):
    """Position error is Euclidean; orientation error is the rotation angle of R_goal^T R."""
    kin = FrameKinematics(model)
    q = rng.uniform(model.limits.lower_rad, model.limits.upper_rad)
    rot, pos = kin.pose(q)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    turn = rotation_from_quat_wxyz(np.concatenate([[np.cos(0.15)], np.sin(0.15) * axis]))  # 0.3 rad
    pos_err, ori_err = pose_errors(rot, pos, rot @ turn, pos + np.array([0.003, 0.0, 0.004]))
    assert pos_err == pytest.approx(0.005) and ori_err == pytest.approx(0.3)
    assert rotation_angle(np.eye(3), np.eye(3)) == 0.0


def test_latency_summary_us_is_the_summary_under_the_benchmarks_keys():
    """LatencyStats.summary_us: the benchmarks' {"p50_us", "p99_us", "max_us", "mean_us"}, the values summary()
    gives (one place for the dict the benchmark scripts wrote by hand three times)."""
    from shared.stats import LatencyStats

    st = LatencyStats()
    for v in (120.0, 80.0, 100.0, 950.5):
        st.record_us(v)
    s, us = st.summary(), st.summary_us()
    assert us == {"p50_us": s["p50"], "p99_us": s["p99"], "max_us": s["max"], "mean_us": s["mean"]}
    assert us["max_us"] == 950.5 and us["p50_us"] < us["p99_us"]
