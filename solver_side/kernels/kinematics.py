"""Forward kinematics of a serial revolute chain, as Warp functions (in the kernel set's scalar type).

The chain's numbers come from :meth:`shared.arms.fr3.FR3.kinematic_chain` (read from Pinocchio).
T_base_tip(q) = prod_j [placement_j * Rot(axis_j, q_j)] * tip.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from shared.arms.base import KinematicChain
from .dtypes import mat33, np_scalar, scalar, vec3


ZERO = wp.constant(scalar(0.0))
ONE = wp.constant(scalar(1.0))
HALF = wp.constant(scalar(0.5))


@wp.struct
class Chain:
    """Device copy of a :class:`~shared.arms.base.KinematicChain`."""

    placement_rot: wp.array(dtype=mat33)
    placement_pos: wp.array(dtype=vec3)
    axis: wp.array(dtype=vec3)  # all (0, 0, 1): make_chain aligns the joints with z
    tip_rot: mat33
    tip_pos: vec3
    lower: wp.array(dtype=scalar)
    upper: wp.array(dtype=scalar)
    dq_max: wp.array(dtype=scalar)
    dof: int


def make_chain(chain: KinematicChain, device) -> Chain:
    """Copy a kinematic chain to ``device``, every joint axis turned onto z (KinematicChain.z_aligned)."""
    chain = chain.z_aligned()
    c = Chain()
    c.placement_rot = wp.array(chain.placement_rot, dtype=mat33, device=device)
    c.placement_pos = wp.array(chain.placement_pos_m, dtype=vec3, device=device)
    c.axis = wp.array(chain.axis, dtype=vec3, device=device)
    c.tip_rot = mat33(*np.asarray(chain.tip_rot, dtype=np_scalar).reshape(9))
    c.tip_pos = vec3(*np.asarray(chain.tip_pos_m, dtype=np_scalar))
    c.lower = wp.array(chain.lower_rad, dtype=scalar, device=device)
    c.upper = wp.array(chain.upper_rad, dtype=scalar, device=device)
    c.dq_max = wp.array(chain.dq_max_rad_s, dtype=scalar, device=device)
    c.dof = chain.dof
    return c


@wp.func
def link_rotation(rot: mat33, chain: Chain, j: int, angle: scalar) -> mat33:
    """World rotation of joint j's frame past its joint, given the world rotation ``rot`` of joint j-1.

    M = rot * placement_j, then M * Rz(angle) mixes M's first two columns (the joint axis is z)."""
    m = rot * chain.placement_rot[j]
    s = wp.sin(angle)
    c = wp.cos(angle)
    return mat33(
        c * m[0, 0] + s * m[0, 1], c * m[0, 1] - s * m[0, 0], m[0, 2],
        c * m[1, 0] + s * m[1, 1], c * m[1, 1] - s * m[1, 0], m[1, 2],
        c * m[2, 0] + s * m[2, 1], c * m[2, 1] - s * m[2, 0], m[2, 2],
    )


@wp.func
def joint_axis(rot: mat33) -> vec3:
    """World axis of a joint from its frame's world rotation (the frame's z column)."""
    return vec3(rot[0, 2], rot[1, 2], rot[2, 2])


@wp.func
def link_position(rot: mat33, pos: vec3, chain: Chain, j: int) -> vec3:
    """World position of joint j's frame, given the world pose (rot, pos) of joint j-1."""
    return pos + rot * chain.placement_pos[j]


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def fk_kernel(chain: Chain, q: wp.array2d(dtype=scalar), out_rot: wp.array(dtype=mat33),
              out_pos: wp.array(dtype=vec3)):
    """Pose of the controlled frame for each row of ``q`` (used by tests and diagnostics)."""
    i = wp.tid()
    rot = wp.identity(n=3, dtype=scalar)
    pos = vec3(ZERO, ZERO, ZERO)
    for j in range(chain.dof):
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, q[i, j])
    out_pos[i] = pos + rot * chain.tip_pos
    out_rot[i] = rot * chain.tip_rot


def forward_kinematics(chain: Chain, q: np.ndarray, device) -> tuple[np.ndarray, np.ndarray]:
    """Run :func:`fk_kernel` on host rows ``q`` (n, dof); returns rotations (n, 3, 3) and positions (n, 3)
    (float64)."""
    q = np.atleast_2d(np.asarray(q, dtype=np_scalar))
    q_dev = wp.array(q, dtype=scalar, device=device)
    rot = wp.empty(q.shape[0], dtype=mat33, device=device)
    pos = wp.empty(q.shape[0], dtype=vec3, device=device)
    wp.launch(fk_kernel, dim=q.shape[0], inputs=[chain, q_dev, rot, pos], device=device)
    return rot.numpy().astype(np.float64), pos.numpy().astype(np.float64)  # float64 out, whatever the set
