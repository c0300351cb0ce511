"""Manipulability sqrt(det(J J^T)) of the controlled frame (paper eq. 35), J the 6 x dof geometric Jacobian
(linear rows first, world-aligned axes at the frame's origin: Pinocchio's LOCAL_WORLD_ALIGNED).

Column j of J is c_j = (z_j x (t - o_j), z_j) for joint axis z_j, joint origin o_j and frame position t. The tip t
is known only at the end of the chain, so the FK loop accumulates three 3 x 3 sums instead of storing the joints:
with a_j = z_j, b_j = z_j x o_j and T = -[t]x (so z x t = T z),

    J J^T = [[T A T^T - T B - B^T T^T + C,  T A - B^T],      A = sum a a^T, B = sum a b^T, C = sum b b^T
             [A T^T - B,                    A        ]]
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .dtypes import mat33, np_scalar, scalar, vec3
from .kinematics import ZERO, Chain, joint_axis, link_position, link_rotation


mat66 = wp.types.matrix(shape=(6, 6), dtype=scalar)


@wp.struct
class JacobianSums:
    a: mat33  # sum z z^T
    b: mat33  # sum z (z x o)^T
    c: mat33  # sum (z x o)(z x o)^T


@wp.func
def jacobian_sums_zero() -> JacobianSums:
    s = JacobianSums()
    s.a = mat33()
    s.b = mat33()
    s.c = mat33()
    return s


@wp.func
def jacobian_sums_add(s: JacobianSums, axis: vec3, origin: vec3) -> JacobianSums:
    """Add joint (axis z, origin o) to the sums."""
    b = wp.cross(axis, origin)
    s.a = s.a + wp.outer(axis, axis)
    s.b = s.b + wp.outer(axis, b)
    s.c = s.c + wp.outer(b, b)
    return s


@wp.func
def skew(v: vec3) -> mat33:
    return mat33(ZERO, -v[2], v[1], v[2], ZERO, -v[0], -v[1], v[0], ZERO)


@wp.func
def manipulability(s: JacobianSums, tip: vec3) -> scalar:
    """sqrt(det(J J^T)) by Cholesky of the 6 x 6 J J^T; a non-positive pivot (rank < 6) gives 0."""
    t = -skew(tip)
    top_right = t * s.a - wp.transpose(s.b)
    top_left = t * s.a * wp.transpose(t) - t * s.b - wp.transpose(s.b) * wp.transpose(t) + s.c
    m = mat66()
    for r in range(3):
        for c in range(3):
            m[r, c] = top_left[r, c]
            m[r, c + 3] = top_right[r, c]
            m[r + 3, c] = top_right[c, r]
            m[r + 3, c + 3] = s.a[r, c]
    det = scalar(1.0)
    for c in range(6):  # in-place Cholesky: m = L L^T, det = prod L_cc^2
        piv = m[c, c]
        for k in range(c):
            piv -= m[c, k] * m[c, k]
        if piv <= ZERO:
            return ZERO
        d = wp.sqrt(piv)
        det = det * piv
        for r in range(c + 1, 6):
            v = m[r, c]
            for k in range(c):
                v -= m[r, k] * m[c, k]
            m[r, c] = v / d
    return wp.sqrt(det)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def manipulability_kernel(chain: Chain, q: wp.array2d(dtype=scalar), out: wp.array(dtype=scalar)):
    """Manipulability per row of q (tests and diagnostics)."""
    i = wp.tid()
    rot = wp.identity(n=3, dtype=scalar)
    pos = vec3(ZERO, ZERO, ZERO)
    sums = jacobian_sums_zero()
    for j in range(chain.dof):
        pos = link_position(rot, pos, chain, j)
        rot = link_rotation(rot, chain, j, q[i, j])
        sums = jacobian_sums_add(sums, joint_axis(rot), pos)
    out[i] = manipulability(sums, pos + rot * chain.tip_pos)


def manipulability_of(chain: Chain, q: np.ndarray, device) -> np.ndarray:
    q = np.atleast_2d(np.asarray(q, dtype=np_scalar))
    out = wp.empty(len(q), dtype=scalar, device=device)
    wp.launch(manipulability_kernel, dim=len(q), inputs=[chain, wp.array(q, dtype=scalar, device=device), out],
              device=device)
    return out.numpy().astype(np.float64)
