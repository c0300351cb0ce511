"""The self-collision network (paper section III-D.3) as a Warp function: joint angles -> Linear -> ReLU ->
Linear -> softmax, evaluated per predicted state. Weights: shared.self_collision.SelfCollisionNet."""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from shared.self_collision import SelfCollisionNet
from .dtypes import np_scalar, scalar
from .kinematics import HALF, ONE, ZERO
from .robots import RobotArrays


MAX_DOF = 8
vec8 = wp.types.vector(length=MAX_DOF, dtype=scalar)


@wp.struct
class NetParams:
    w1: wp.array2d(dtype=scalar)  # (dof, hidden)
    b1: wp.array(dtype=scalar)
    w2d: wp.array(dtype=scalar)  # (hidden,): w2[:, 1] - w2[:, 0]
    b2: wp.array(dtype=scalar)  # (1,): b2[1] - b2[0]
    q_mid: wp.array(dtype=scalar)
    q_half: wp.array(dtype=scalar)
    logit_threshold: scalar  # colliding when logit(colliding) - logit(free) >= this


def make_net_params(net: SelfCollisionNet | None, dof: int, device) -> NetParams:
    """Device copy of the network; ``None`` gives a one-unit placeholder (the term is then disabled)."""
    p = NetParams()
    if net is None:
        w1, b1, w2, b2 = np.zeros((dof, 1)), np.zeros(1), np.zeros((1, 2)), np.zeros(2)
        mid, half, threshold = np.zeros(dof), np.ones(dof), 0.5
    else:
        w1, b1, w2, b2, mid, half, threshold = net.w1, net.b1, net.w2, net.b2, net.q_mid, net.q_half, net.threshold
    p.w1 = wp.array(np.ascontiguousarray(w1), dtype=scalar, device=device)
    p.b1 = wp.array(b1, dtype=scalar, device=device)
    p.w2d = wp.array(w2[:, 1] - w2[:, 0], dtype=scalar, device=device)
    p.b2 = wp.array(np.array([b2[1] - b2[0]]), dtype=scalar, device=device)
    p.q_mid = wp.array(mid, dtype=scalar, device=device)
    p.q_half = wp.array(half, dtype=scalar, device=device)
    p.logit_threshold = math.log(threshold / (1.0 - threshold))
    return p


@wp.func
def collision_logit(net: NetParams, theta: vec8, dof: int) -> scalar:
    """logit(colliding) - logit(free) of the network for joint angles ``theta``.

    Only the difference of the two output logits matters, so the second layer is one column w2[:, 1] - w2[:, 0]
    (the device copy stores it that way, see make_net_params)."""
    x = vec8()
    for j in range(dof):
        x[j] = (theta[j] - net.q_mid[j]) / net.q_half[j]
    out = net.b2[0]
    for i in range(net.b1.shape[0]):
        a = net.b1[i]
        for j in range(dof):
            a += x[j] * net.w1[j, i]
        if a > ZERO:
            out += a * net.w2d[i]
    return out


@wp.func
def preactivation_unit(net: NetParams, state: wp.array(dtype=scalar), u: wp.array(dtype=scalar),
                       du: wp.array2d(dtype=scalar), shared: wp.array2d(dtype=scalar),
                       per_sample: wp.array2d(dtype=scalar), n: int, i: int):
    """The first layer along single-instance rollouts, thread (n, i).

    theta_{n,k} = theta_0 + t_k dtheta_0 + t_k^2/2 a_n (eq. 16) is affine in (t_k, t_k^2/2), and so is hidden unit
    i's pre-activation: z_i(n, k) = shared[0, i] + t_k shared[1, i] + t_k^2/2 per_sample[n, i], with
    shared[0] = b1 + W1^T (theta_0 - mid)/half, shared[1] = W1^T dtheta_0/half, per_sample[n] = W1^T a_n/half.
    The rollout then spends 2 multiply-adds per unit and step instead of dof.
    """
    dof = du.shape[1]
    g = ZERO
    for j in range(dof):
        g += (u[j] + du[n, j]) / net.q_half[j] * net.w1[j, i]
    per_sample[n, i] = g
    if n == 0:
        a = net.b1[i]
        b = ZERO
        for j in range(dof):
            a += (state[j] - net.q_mid[j]) / net.q_half[j] * net.w1[j, i]
            b += state[dof + j] / net.q_half[j] * net.w1[j, i]
        shared[0, i] = a
        shared[1, i] = b


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def rollout_preactivation_kernel(net: NetParams, state: wp.array(dtype=scalar), u: wp.array(dtype=scalar),
                                 du: wp.array2d(dtype=scalar), shared: wp.array2d(dtype=scalar),
                                 per_sample: wp.array2d(dtype=scalar)):
    """preactivation_unit of thread (n, i): its docstring."""
    n, i = wp.tid()
    preactivation_unit(net, state, u, du, shared, per_sample, n, i)


@wp.func
def rollout_collision_logit(net: NetParams, shared: wp.array2d(dtype=scalar),
                            per_sample: wp.array2d(dtype=scalar), n: int, t: scalar) -> scalar:
    """collision_logit at step time t of rollout n, from rollout_preactivation_kernel's terms."""
    half_t2 = HALF * t * t
    out = net.b2[0]
    for i in range(net.b1.shape[0]):
        a = shared[0, i] + t * shared[1, i] + half_t2 * per_sample[n, i]
        if a > ZERO:
            out += a * net.w2d[i]
    return out


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def collision_probability_kernel(net: NetParams, q: wp.array2d(dtype=scalar),
                                 out: wp.array(dtype=scalar)):
    """p(colliding) per row of q (tests and diagnostics)."""
    i = wp.tid()
    theta = vec8()
    for j in range(q.shape[1]):
        theta[j] = q[i, j]
    out[i] = ONE / (ONE + wp.exp(-collision_logit(net, theta, q.shape[1])))


def collision_probability(net: NetParams, q: np.ndarray, device) -> np.ndarray:
    q = np.atleast_2d(np.asarray(q, dtype=np_scalar))
    out = wp.empty(len(q), dtype=scalar, device=device)
    wp.launch(collision_probability_kernel, dim=len(q), inputs=[net, wp.array(q, dtype=scalar, device=device),
                                                                 out], device=device)
    return out.numpy().astype(np.float64)


@wp.kernel(enable_backward=False)  # no gradients: smaller, faster builds
def rollout_preactivation_batch_kernel(net: NetParams, robots: wp.array(dtype=RobotArrays),
                                       active: wp.array(dtype=wp.int32)):
    """rollout_preactivation_kernel with a robot index (solver_side/fleet.py): thread (r, n, i) on robot r's
    arrays (inactive: nothing)."""
    r, n, i = wp.tid()
    if active[r] == 0:
        return
    a = robots[r]
    preactivation_unit(net, a.state, a.u, a.du, a.net_shared, a.net_per_sample, n, i)
