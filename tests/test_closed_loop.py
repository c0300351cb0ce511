"""The in-process closed loop, the cubic pose reference and the convergence helper."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from harness.closed_loop import first_time_below_for_good, run_closed_loop
from harness.reference_trajectory import CubicPoseReference
from shared.errors import ConfigError
from shared.geometry import rotation_angle
from shared.arms.planar import TABLE2_GOAL, PlanarArm, forward_kinematics_xy
from shared.config import planar_config


def test_first_time_below_for_good():
    """The settling time is after the last sample at or above the threshold; None if the end is above."""
    t = np.arange(6) * 0.1
    assert first_time_below_for_good(t, np.array([5, 1, 0.5, 2, 0.1, 0.1]), 1.0) == pytest.approx(0.4)
    assert first_time_below_for_good(t, np.zeros(6), 1.0) == 0.0
    assert first_time_below_for_good(t, np.array([0, 0, 0, 0, 0, 3.0]), 1.0) is None


def test_cubic_reference_ends_and_velocities(rng):
    """The reference starts and ends at its poses with zero velocity, and turns along one axis."""
    r0 = pin.exp3(rng.normal(size=3))
    r1 = pin.exp3(rng.normal(size=3))
    ref = CubicPoseReference(np.zeros(3), r0, np.array([0.3, -0.2, 0.1]), r1, 2.0)
    for t in (0.0, 2.0):
        pos, rot = ref(t)
        np.testing.assert_allclose(pos, np.zeros(3) if t == 0 else [0.3, -0.2, 0.1], atol=1e-15)
        assert rotation_angle(rot, r0 if t == 0 else r1) < 1e-7  # acos resolves angles near 0 to about 1.5e-8
    h = 1e-6
    for t in (h, 2.0 - h):
        assert np.linalg.norm(ref(t + h)[0] - ref(t - h)[0]) / (2 * h) < 1e-5
    mid_pos, mid_rot = ref(1.0)
    np.testing.assert_allclose(mid_pos, [0.15, -0.1, 0.05], atol=1e-12)  # s(T/2) = 1/2
    assert rotation_angle(r0, mid_rot) == pytest.approx(0.5 * rotation_angle(r0, r1), abs=1e-9)
    with pytest.raises(ConfigError):
        CubicPoseReference(np.zeros(3), r0, np.zeros(3), r1, 0.0)


def test_planar_closed_loop_approaches_the_goal():
    """Single-instance MPPI with eq. 41-42 drives the MuJoCo planar arm most of the way to its goal in 2 s."""
    arm = PlanarArm()
    cfg = planar_config(["mppi.samples=64", "mppi.steps=10"])
    goal = np.asarray(TABLE2_GOAL)
    trace = run_closed_loop(cfg, arm, lambda t: (goal, np.eye(3)), 2.0)
    assert len(trace.t_s) == 200 and trace.finite.all()
    start = np.linalg.norm(forward_kinematics_xy(cfg.robot.start_q) - goal)
    assert trace.pos_err[0] == pytest.approx(start, abs=1e-9)
    assert trace.pos_err[-1] < 0.1 * start
    np.testing.assert_allclose(trace.pos[-1], forward_kinematics_xy(trace.q[-1]), atol=1e-12)
