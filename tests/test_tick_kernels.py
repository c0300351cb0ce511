"""The tick's compiled tracking (robot_side.envelope_kernels.tracking, det, manipulability) against NumPy and
Pinocchio on fresh random inputs: goal errors, eq. 35's manipulability and the joint-limit check the loop counts."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from robot_side import envelope_kernels as kernels
from robot_side.tracking import FrameKinematics, pose_errors
from shared.geometry import rotation_from_quat_wxyz
from shared.arms.fr3 import FR3
from shared.arms.ur5 import UR5


def random_rotation(rng) -> np.ndarray:
    quat = rng.normal(size=4)
    return rotation_from_quat_wxyz(quat)


def test_det_matches_numpy(rng):
    """LU with partial pivoting: np.linalg.det on random, ill-conditioned, singular and permuted matrices."""
    for n in range(1, 9):
        for _ in range(40):
            a = rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-3, 3)
            assert kernels.det(a) == pytest.approx(np.linalg.det(a), rel=1e-9, abs=1e-300)
        singular = rng.normal(size=(n, n))
        singular[:, -1] = 0.0
        assert kernels.det(singular) == 0.0
        perm = np.eye(n)[rng.permutation(n)]  # a permutation: +-1, the sign of the permutation
        assert kernels.det(perm) == pytest.approx(np.linalg.det(perm))
    a = rng.normal(size=(6, 6))
    before = a.copy()
    kernels.det(a)
    np.testing.assert_array_equal(a, before)  # not changed


def test_manipulability_matches_numpy_on_random_jacobians(rng):
    for cols in (6, 7, 9):
        for _ in range(50):
            jac = rng.normal(size=(6, cols))
            jjt = jac @ jac.T
            want = np.sqrt(max(np.linalg.det(jjt), 0.0))
            # det(J J^T) to the rounding its conditioning allows: a relative error of ~1e-15 times the Hadamard bound
            # (the product of J J^T's row norms) over det itself (a random J can be near singular: 5.6e-9 seen)
            bound = float(np.prod(np.linalg.norm(jjt, axis=1)))
            assert abs(kernels.manipulability(jac) ** 2 - want ** 2) <= 1e-12 * bound, (cols, want, bound)
            if want ** 2 > 1e-3 * bound:  # well conditioned: the measure itself to 1e-9
                assert kernels.manipulability(jac) == pytest.approx(want, rel=1e-9)
    rank5 = rng.normal(size=(6, 7))
    rank5[5] = rank5[4]  # two equal rows: J J^T singular, the measure 0 (or rounding's tiny, never NaN)
    assert 0.0 <= kernels.manipulability(rank5) < 1e-6


@pytest.mark.parametrize("arm", [FR3, UR5])
def test_frame_tracking_matches_numpy_and_pinocchio(arm, rng):
    """FrameKinematics.track (one Pinocchio pass + the compiled call) against Pinocchio's own placement and
    Jacobian with NumPy's formulas, on random configurations (some outside the limits) and random goals, including
    goals a hair from the pose (the angle near 0, where acos is steep) and half a turn away."""
    model = arm()
    kin = FrameKinematics(model)
    ref_model = model.pinocchio_model()
    ref_data = ref_model.createData()
    lo, hi = model.limits.lower_rad, model.limits.upper_rad
    span = hi - lo
    outside_seen = inside_seen = 0
    for i in range(300):
        q = rng.uniform(lo - 0.05 * span, hi + 0.05 * span)
        pin.forwardKinematics(ref_model, ref_data, q)
        placement = pin.updateFramePlacement(ref_model, ref_data, model.frame_id())
        jac = pin.computeFrameJacobian(ref_model, ref_data, q, model.frame_id(), pin.LOCAL_WORLD_ALIGNED)
        if i % 3 == 0:  # a goal near the pose
            goal_rot = placement.rotation @ rotation_from_quat_wxyz([1.0, *(rng.normal(size=3) * 1e-4)])
            goal_pos = placement.translation + rng.normal(size=3) * 1e-4
        elif i % 3 == 1:  # half a turn away
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            goal_rot = placement.rotation @ rotation_from_quat_wxyz([1e-3, *axis])
            goal_pos = rng.uniform(-1, 1, size=3)
        else:
            goal_rot, goal_pos = random_rotation(rng), rng.uniform(-1, 1, size=3)
        rot, pos, pos_err, ori_err, mani, outside = kin.track(q, goal_rot, goal_pos, lo, hi)
        np.testing.assert_allclose(rot, placement.rotation, rtol=0, atol=1e-12)
        np.testing.assert_allclose(pos, placement.translation, rtol=0, atol=1e-12)
        want_pos, want_ori = pose_errors(placement.rotation, placement.translation, goal_rot, goal_pos)
        assert pos_err == pytest.approx(want_pos, rel=1e-12, abs=1e-15)
        # acos amplifies the trace's last-bit rounding near 0 and pi: sqrt(2 eps) there, else 1e-12
        assert ori_err == pytest.approx(want_ori, abs=5e-8)
        if 1e-3 < want_ori < np.pi - 1e-3:
            assert ori_err == pytest.approx(want_ori, rel=1e-10)
        # both determinants are LU's, backward stable: they agree to about n eps |J J^T|^n, which near a singularity
        # (the UR5's wrist) is more than a relative 1e-9 of the measure; compared as det, within that bound
        jjt = jac @ jac.T
        want_det = np.linalg.det(jjt)
        assert mani ** 2 == pytest.approx(max(want_det, 0.0), rel=1e-9, abs=1e-13 * np.linalg.norm(jjt, 2) ** 6)
        want_outside = bool(np.any(q < lo) or np.any(q > hi))
        assert outside == want_outside
        outside_seen += want_outside
        inside_seen += not want_outside
        rot_m, pos_m, mani_m = kin.pose_and_manipulability(q)
        assert mani_m == mani
    assert outside_seen > 20 and inside_seen > 20  # both sides of the limit check were exercised


def test_limit_check_edges_and_nan():
    """On a limit is inside; a hair past it is outside; a NaN joint counts as inside (as np.any(q < lower) does:
    the envelope, not the tracking, handles non-finite states)."""
    lo, hi = -np.ones(7), np.ones(7)
    eye, zero = np.eye(3), np.zeros(3)
    jac = np.ones((6, 7))
    for q, want in ((hi.copy(), False), (lo.copy(), False), (np.r_[np.zeros(6), np.nextafter(1.0, 2.0)], True),
                    (np.r_[np.nextafter(-1.0, -2.0), np.zeros(6)], True), (np.r_[np.nan, np.zeros(6)], False)):
        assert kernels.tracking(jac, eye, zero, eye, zero, q, lo, hi)[3] == want
    pos_err, ori_err, _, _ = kernels.tracking(jac, eye, np.array([3.0, 4.0, 0.0]), eye, zero, np.zeros(7), lo, hi)
    assert (pos_err, ori_err) == (5.0, 0.0)
