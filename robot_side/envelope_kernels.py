"""The 1 kHz tick's arithmetic compiled (numba, ``nopython``): the joint guard, eq. 39-40's acceleration, the
realised-velocity guard and the torque limits, each one call over all joints.

A 7-element NumPy operation costs about 1 us of call overhead whatever it computes, and the envelope is some forty
of them; compiled, the whole of it is a few microseconds. The arithmetic is that of robot_side/safety.py's and
robot_side/control_law.py's formulas, operation for operation and in the same order (IEEE double, no fast-math,
no fused multiply-add), so every result is bit-for-bit what the NumPy formulas give; NaN propagates through the
minima and maxima as ``np.minimum`` / ``np.maximum`` propagate it. tests/test_safety.py checks both against a plain
transcription on random, limit and hostile inputs.

:func:`tracking` is the tick's bookkeeping after the torque is out (goal errors, eq. 35's manipulability, the joint
limits): reporting, not safety, so it is equal to the NumPy formulas (robot_side/tracking.py) up to rounding only
(tests/test_tick_kernels.py), at about a tenth of their 30 us.

Each safety function returns a bit mask of what acted (the envelope's counters). Compiled once per machine and cached
(numba's ``cache=True``: next to this file, or numba's user cache when that folder is read-only);
:func:`warm_up` compiles the safety functions before the loop starts; the loop compiles :func:`tracking` for its
plant's arrays with the first state it reads (robot_side.loop.RobotLoop.run), before anything moves.
"""

from __future__ import annotations

import numpy as np
from numba import njit

ACCEL_CLAMP = 1
GUARD = 2
VELOCITY_GUARD = 4
NON_FINITE = 8
RATE_LIMITED = 16
TORQUE_CLAMP = 32


@njit(cache=True, inline="always")
def _maximum(a, b):
    """np.maximum: NaN if either is NaN."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@njit(cache=True, inline="always")
def _minimum(a, b):
    """np.minimum: NaN if either is NaN."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


@njit(cache=True)
def guard_reference(q, dq, dq_prev, ddq, tau_d, upper, lower, v_max, decel, lag, rate, a_max, dt, lo, hi, ref):
    """The joint guard's bounds (lo, hi) and the guarded reference (ref): SafetyEnvelope.bounds and reference, with
    the torque state (robot_side/safety.py, "The torque state"): ``dq_prev`` the last tick's measured velocities,
    ``tau_d`` the last commanded torque without gravity, ``decel`` per joint. Returns ACCEL_CLAMP | GUARD as they
    acted."""
    flags = 0
    largest = 0.0
    for i in range(q.shape[0]):
        largest = _maximum(largest, abs(tau_d[i]))
    t_r = largest / rate * dt  # ticks to unwind the held torque, as seconds
    t = lag + t_r
    t2 = t * t
    for i in range(q.shape[0]):
        a_m = (dq[i] - dq_prev[i]) / dt  # the acceleration the arm has now
        a_up = _maximum(a_m, 0.0)
        a_dn = _maximum(-a_m, 0.0)
        d = decel[i]
        s_up = _maximum(upper[i] - q[i] - a_up * t_r * t_r / 6.0, 0.0)  # stop_speed(upper - q)
        v_up = d * (np.sqrt(t2 + 2.0 * s_up / d) - t)
        s_lo = _maximum(q[i] - lower[i] - a_dn * t_r * t_r / 6.0, 0.0)  # stop_speed(q - lower)
        v_lo = d * (np.sqrt(t2 + 2.0 * s_lo / d) - t)
        v_hi = _minimum(v_up, v_max[i]) - a_up * t_r / 2.0
        v_low = a_dn * t_r / 2.0 - _minimum(v_lo, v_max[i])
        lo_i = _minimum(_maximum((v_low - dq[i]) / dt, -a_max), a_max)
        hi_i = _minimum(_maximum((v_hi - dq[i]) / dt, -a_max), a_max)
        lo[i] = lo_i
        hi[i] = hi_i
        out = _minimum(_maximum(ddq[i], -a_max), a_max)
        if out != ddq[i]:
            flags |= ACCEL_CLAMP
        guarded = _minimum(_maximum(out, lo_i), hi_i)  # hi wins where the bounds cross
        if guarded != out:
            flags |= GUARD
        ref[i] = guarded
    return flags


@njit(cache=True)
def law_accel(q, dq, ddq_d, kp, kv, dt, integrated, q_ref, dq_ref, accel):
    """Eq. 39's acceleration kp (theta_d - theta) + kv (dtheta_d - dtheta) with eq. 40's desired state: from the
    measured state (as written), or integrated from its own previous value (q_ref, dq_ref updated in place)."""
    for i in range(q.shape[0]):
        if integrated:
            dq_ref[i] += ddq_d[i] * dt
            q_ref[i] += dq_ref[i] * dt
            q_d, dq_d = q_ref[i], dq_ref[i]
        else:
            q_d = q[i] + dq[i] * dt + 0.5 * ddq_d[i] * dt * dt
            dq_d = dq[i] + ddq_d[i] * dt
        accel[i] = kp * (q_d - q[i]) + kv * (dq_d - dq[i])


@njit(cache=True)
def velocity_guard(accel, lo, hi):
    """The realised-velocity guard on the law's acceleration, in place: a joint beyond its bound by more than
    1e-9 (1 + |accel|) is bounded. Returns VELOCITY_GUARD if it acted."""
    n = accel.shape[0]
    over = False
    for i in range(n):
        tol = 1e-9 * (1.0 + abs(accel[i]))
        if accel[i] > hi[i] + tol or accel[i] < lo[i] - tol:
            over = True
    if not over:
        return 0
    for i in range(n):
        tol = 1e-9 * (1.0 + abs(accel[i]))
        if accel[i] > hi[i] + tol or accel[i] < lo[i] - tol:
            accel[i] = _minimum(_maximum(accel[i], lo[i]), hi[i])
    return VELOCITY_GUARD


@njit(cache=True)
def all_finite(x):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def torque_limits(tau, gravity, finite, tau_d_last, rate, tau_max, total):
    """SafetyEnvelope.torque's arithmetic: tau_d = tau - g (the last safe tau_d if not ``finite``), its step from
    tau_d_last scaled as a whole to at most ``rate``, the total tau_d + g clamped to tau_max; tau_d_last becomes the
    new tau_d. Returns RATE_LIMITED | TORQUE_CLAMP as they acted."""
    n = tau.shape[0]
    flags = 0
    largest = 0.0
    for i in range(n):
        step = (tau[i] - gravity[i] if finite else tau_d_last[i]) - tau_d_last[i]
        a = abs(step)
        if a > largest or a != a:
            largest = a
    cut = largest > rate
    if cut:
        flags |= RATE_LIMITED
    for i in range(n):
        tau_d = tau[i] - gravity[i] if finite else tau_d_last[i]
        if cut:
            tau_d = tau_d_last[i] + (tau_d - tau_d_last[i]) * (rate / largest)
        t = tau_d + gravity[i]
        c = _minimum(_maximum(t, -tau_max[i]), tau_max[i])
        if c != t:
            flags |= TORQUE_CLAMP
        total[i] = c
    for i in range(n):
        tau_d_last[i] = total[i] - gravity[i]
    return flags


@njit(cache=True)
def det(a):
    """Determinant of a small square matrix (LU with partial pivoting, as LAPACK's getrf that np.linalg.det uses);
    ``a`` is not changed."""
    n = a.shape[0]
    m = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            m[i, j] = a[i, j]
    d = 1.0
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[p, c]):
                p = r
        if m[p, c] == 0.0:
            return 0.0
        if p != c:
            for j in range(n):
                m[c, j], m[p, j] = m[p, j], m[c, j]
            d = -d
        d *= m[c, c]
        for r in range(c + 1, n):
            f = m[r, c] / m[c, c]
            for j in range(c + 1, n):
                m[r, j] -= f * m[c, j]
    return d


@njit(cache=True)
def manipulability(jac):
    """sqrt(max(det(J J^T), 0)) of a 6 x n Jacobian (eq. 35's measure)."""
    rows, cols = jac.shape
    jjt = np.empty((rows, rows))
    for i in range(rows):
        for j in range(rows):
            s = 0.0
            for k in range(cols):
                s += jac[i, k] * jac[j, k]
            jjt[i, j] = s
    return np.sqrt(max(det(jjt), 0.0))


@njit(cache=True)
def tracking(jac, rot, pos, goal_rot, goal_pos, q, lower, upper):
    """The tick's tracking in one call: (|p - p_goal| [m], angle of R_goal^T R [rad], manipulability, whether a
    joint is outside [lower, upper]) -- robot_side.tracking.pose_errors, FrameKinematics's manipulability and the
    loop's limit check. A NaN joint counts as inside, as ``np.any(q < lower)`` counts it."""
    d2 = 0.0
    for i in range(3):
        e = pos[i] - goal_pos[i]
        d2 += e * e
    tr = 0.0  # trace(R_goal^T R)
    for i in range(3):
        for j in range(3):
            tr += goal_rot[i, j] * rot[i, j]
    cos = (tr - 1.0) / 2.0
    angle = np.arccos(min(1.0, max(-1.0, cos)))
    outside = False
    for i in range(q.shape[0]):
        if q[i] < lower[i] or q[i] > upper[i]:
            outside = True
    return np.sqrt(d2), angle, manipulability(jac), outside


def warm_up(n: int) -> None:
    """Compile (or load from the cache) every function for ``n`` joints, before anything moves."""
    z = np.zeros(n)
    guard_reference(z, z, z, z, z, z + 1, z - 1, z + 1, z + 1, 0.0, 1.0, 1.0, 1e-3, z.copy(), z.copy(), z.copy())
    law_accel(z, z, z, 1.0, 1.0, 1e-3, False, z.copy(), z.copy(), z.copy())
    velocity_guard(z.copy(), z, z)
    all_finite(z)
    torque_limits(z, z, True, z.copy(), 1.0, z + 1, z.copy())
