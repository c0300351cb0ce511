"""Goal files, latency statistics and convergence bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from robot_side.tracking import ConvergenceTracker, FrameKinematics, pose_errors
from shared.errors import ConfigError
from shared.geometry import rotation_angle, rotation_from_quat_wxyz
from shared.goals import Goal, GoalSchedule, load_goals
from shared.stats import LatencyStats, RunLength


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
