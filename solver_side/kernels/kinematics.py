"""Forward kinematics of a serial revolute chain, as Warp functions (float64).

The chain's numbers come from :meth:`shared.robot_model.RobotModel.kinematic_chain` (read from Pinocchio).
T_base_tip(q) = prod_j [placement_j * Rot(axis_j, q_j)] * tip.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from shared.robot_model import KinematicChain


f8 = wp.float64
ZERO = wp.constant(wp.float64(0.0))
ONE = wp.constant(wp.float64(1.0))
HALF = wp.constant(wp.float64(0.5))


@wp.struct
class Chain:
    """Device copy of a :class:`~shared.robot_model.KinematicChain`."""

    placement_rot: wp.array(dtype=wp.mat33d)
    placement_pos: wp.array(dtype=wp.vec3d)
    axis: wp.array(dtype=wp.vec3d)  # all (0, 0, 1): make_chain aligns the joints with z
    tip_rot: wp.mat33d
    tip_pos: wp.vec3d
    lower: wp.array(dtype=wp.float64)
    upper: wp.array(dtype=wp.float64)
    dq_max: wp.array(dtype=wp.float64)
    dof: int


def make_chain(chain: KinematicChain, device) -> Chain:
    """Copy a kinematic chain to ``device``, every joint axis turned onto z (KinematicChain.z_aligned)."""
    chain = chain.z_aligned()
    c = Chain()
    c.placement_rot = wp.array(chain.placement_rot, dtype=wp.mat33d, device=device)
    c.placement_pos = wp.array(chain.placement_pos_m, dtype=wp.vec3d, device=device)
    c.axis = wp.array(chain.axis, dtype=wp.vec3d, device=device)
    c.tip_rot = wp.mat33d(*np.asarray(chain.tip_rot, dtype=np.float64).reshape(9))
    c.tip_pos = wp.vec3d(*np.asarray(chain.tip_pos_m, dtype=np.float64))
    c.lower = wp.array(chain.lower_rad, dtype=wp.float64, device=device)
    c.upper = wp.array(chain.upper_rad, dtype=wp.float64, device=device)
    c.dq_max = wp.array(chain.dq_max_rad_s, dtype=wp.float64, device=device)
    c.dof = chain.dof
    return c


@wp.func
def link_rotation(rot: wp.mat33d, chain: Chain, j: int, angle: wp.float64) -> wp.mat33d:
    """World rotation of joint j's frame past its joint, given the world rotation ``rot`` of joint j-1.

    M = rot * placement_j, then M * Rz(angle) mixes M's first two columns (the joint axis is z)."""
    m = rot * chain.placement_rot[j]
    s = wp.sin(angle)
    c = wp.cos(angle)
    return wp.mat33d(
        c * m[0, 0] + s * m[0, 1], c * m[0, 1] - s * m[0, 0], m[0, 2],
        c * m[1, 0] + s * m[1, 1], c * m[1, 1] - s * m[1, 0], m[1, 2],
        c * m[2, 0] + s * m[2, 1], c * m[2, 1] - s * m[2, 0], m[2, 2],
    )


@wp.func
def joint_axis(rot: wp.mat33d) -> wp.vec3d:
    """World axis of a joint from its frame's world rotation (the frame's z column)."""
    return wp.vec3d(rot[0, 2], rot[1, 2], rot[2, 2])


@wp.func
def link_position(rot: wp.mat33d, pos: wp.vec3d, chain: Chain, j: int) -> wp.vec3d:
    """World position of joint j's frame, given the world pose (rot, pos) of joint j-1."""
    return pos + rot * chain.placement_pos[j]


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def fk_kernel(chain: Chain, q: wp.array2d(dtype=wp.float64), out_rot: wp.array(dtype=wp.mat33d),
              out_pos: wp.array(dtype=wp.vec3d)):
    """Pose of the controlled frame for each row of ``q`` (used by tests and diagnostics)."""
    i = wp.tid()
    rot = wp.identity(n=3, dtype=wp.float64)
    pos = wp.vec3d(ZERO, ZERO, ZERO)
    for j in range(chain.dof):
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, q[i, j])
    out_pos[i] = pos + rot * chain.tip_pos
    out_rot[i] = rot * chain.tip_rot


def forward_kinematics(chain: Chain, q: np.ndarray, device) -> tuple[np.ndarray, np.ndarray]:
    """Run :func:`fk_kernel` on host rows ``q`` (n, dof); returns rotations (n, 3, 3) and positions (n, 3)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    q_dev = wp.array(q, dtype=wp.float64, device=device)
    rot = wp.empty(q.shape[0], dtype=wp.mat33d, device=device)
    pos = wp.empty(q.shape[0], dtype=wp.vec3d, device=device)
    wp.launch(fk_kernel, dim=q.shape[0], inputs=[chain, q_dev, rot, pos], device=device)
    return rot.numpy(), pos.numpy()
