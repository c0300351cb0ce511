"""A start pose for an arm file that has none: the best-conditioned collision-free configuration of a seeded draw
(``simppi-arm``'s search; docs/arms.md)."""

from __future__ import annotations

import math

import numpy as np

from shared.arms.arm_file import ArmFile
from shared.arms.urdf_arm import UrdfArm
from shared.errors import ModelError


def search_start_pose(af: ArmFile, samples: int = 2000, seed: int = 0, margin: float = 0.1,
                      min_clearance_m: float = 0.01, min_radius_m: float = 0.2, min_height_m: float = 0.1,
                      decimals: int = 3) -> tuple[tuple[float, ...], dict[str, float]]:
    """A start pose for ``af``: of ``samples`` configurations drawn uniformly (seed ``seed``) inside the default
    limits shrunk by ``margin`` of each joint's range at either end (a joint of more than a turn: within +-pi),
    rounded to ``decimals``, those collision-free by the exact self-distance (shared.self_collision
    .CollisionChecker, >= ``min_clearance_m``) with the controlled frame ``min_radius_m`` from the base's z axis and
    ``min_height_m`` above the floor, the best conditioned: the largest smallest singular value of the frame's
    6 x dof Jacobian (far from every singularity). Returns the pose and its figures; ModelError if none qualifies."""
    import pinocchio as pin

    from shared.self_collision import CollisionChecker

    arm = UrdfArm(arm_file=af)
    lim = arm.limits
    lo, hi = lim.lower_rad.copy(), lim.upper_rad.copy()
    wide = hi - lo > 2 * math.pi
    lo[wide], hi[wide] = np.maximum(lo[wide], -math.pi), np.minimum(hi[wide], math.pi)
    span = hi - lo
    lo, hi = lo + margin * span, hi - margin * span
    qs = np.round(np.random.default_rng(seed).uniform(lo, hi, size=(samples, arm.dof)), decimals)
    qs = np.clip(qs, lo, hi)
    pm = arm.pinocchio_model()
    data, fid = pm.createData(), arm.frame_id()
    scored = []
    for q in qs:
        pin.computeJointJacobians(pm, data, q)
        pin.framesForwardKinematics(pm, data, q)
        p = data.oMf[fid].translation
        if p[2] < min_height_m or math.hypot(p[0], p[1]) < min_radius_m:
            continue
        jac = pin.getFrameJacobian(pm, data, fid, pin.LOCAL_WORLD_ALIGNED)
        scored.append((float(np.linalg.svd(jac, compute_uv=False)[-1]), q))
    scored.sort(key=lambda s: -s[0])
    try:
        checker = CollisionChecker(arm)
    except ModelError:
        checker = None  # no pair of collision shapes: nothing to collide
    for sigma, q in scored:
        clearance = checker.distance(q) if checker is not None else math.inf
        if clearance >= min_clearance_m:
            pin.framesForwardKinematics(pm, data, q)
            p = data.oMf[fid].translation
            return tuple(float(v) for v in q), {"sigma_min": sigma, "clearance_m": float(clearance),
                                                "x_m": float(p[0]), "y_m": float(p[1]), "z_m": float(p[2]),
                                                "candidates": len(scored), "samples": samples}
    raise ModelError(f"arm file {af.source}: no start pose among {samples} samples (seed {seed}) is collision-free "
                     f"by {min_clearance_m} m with the frame {min_radius_m} m from the base axis and {min_height_m} m "
                     "above the floor: try more samples or smaller bounds")
