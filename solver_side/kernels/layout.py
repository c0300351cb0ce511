"""Layout of the two packed buffers that cross between host and device each solve (one copy each way).

state  = [q (dof), dq (dof), goal position (3), goal rotation (9, row-major), goal velocity (6: linear [m/s], then
          angular [rad/s], base frame)]
result = [u* (dof), e_cur, dt2, horizon t_K, min S~, finite flag, ESS of eq. 25's weights, lambda used]
"""

from __future__ import annotations

import warp as wp

from .dtypes import mat33, scalar, vec3
from .kinematics import ONE, ZERO


STATE_EXTRA = 18  # goal position + rotation + velocity
RESULT_E_CUR = wp.constant(0)
RESULT_DT2 = wp.constant(1)
RESULT_HORIZON = wp.constant(2)
RESULT_MIN_COST = wp.constant(3)
RESULT_FINITE = wp.constant(4)
RESULT_ESS = wp.constant(5)  # (sum w)^2 / sum w^2 of eq. 25's weights (1: one sample carries u*)
RESULT_LAMBDA = wp.constant(6)  # the temperature eq. 25 used (mppi.temperature_mode)
RESULT_EXTRA = wp.constant(7)


GOAL_VEL_AT = 12  # the goal velocity's offset past q and dq (goal position 3 + rotation 9), as the funcs below read it


def state_size(dof: int) -> int:
    return 2 * dof + STATE_EXTRA


def goal_velocity_slice(dof: int) -> slice:
    """Where the host writes the goal velocity in the state (goal_linear_velocity, goal_angular_velocity and
    goal_moving read it there)."""
    return slice(2 * dof + GOAL_VEL_AT, state_size(dof))


def result_size(dof: int) -> int:
    return dof + RESULT_EXTRA


@wp.func
def measured_q(state: wp.array(dtype=scalar), j: int) -> scalar:
    return state[j]


@wp.func
def measured_dq(state: wp.array(dtype=scalar), dof: int, j: int) -> scalar:
    return state[dof + j]


@wp.func
def goal_position(state: wp.array(dtype=scalar), dof: int) -> vec3:
    b = 2 * dof
    return vec3(state[b], state[b + 1], state[b + 2])


@wp.func
def goal_rotation(state: wp.array(dtype=scalar), dof: int) -> mat33:
    b = 2 * dof + 3
    return mat33(state[b], state[b + 1], state[b + 2], state[b + 3], state[b + 4], state[b + 5],
                     state[b + 6], state[b + 7], state[b + 8])


@wp.func
def goal_linear_velocity(state: wp.array(dtype=scalar), dof: int) -> vec3:
    b = 2 * dof + 12
    return vec3(state[b], state[b + 1], state[b + 2])


@wp.func
def goal_angular_velocity(state: wp.array(dtype=scalar), dof: int) -> vec3:
    b = 2 * dof + 15
    return vec3(state[b], state[b + 1], state[b + 2])


@wp.func
def goal_moving(state: wp.array(dtype=scalar), dof: int) -> int:
    """1 if the goal moves (some entry of its velocity goal_vel is not zero), else 0
    (mppi.goal_ik.moving_goal_guide)."""
    moving = int(0)
    for i in range(6):
        if state[2 * dof + 12 + i] != scalar(0.0):
            moving = 1
    return moving


@wp.func
def goal_position_at(state: wp.array(dtype=scalar), dof: int, tau: scalar) -> vec3:
    """The goal position ``tau`` [s] ahead along the goal's velocity: p + v tau (a moving reference, Fig. 10;
    tau = 0 or v = 0: the goal itself)."""
    return goal_position(state, dof) + tau * goal_linear_velocity(state, dof)


@wp.func
def goal_rotation_at(state: wp.array(dtype=scalar), dof: int, tau: scalar) -> mat33:
    """The goal rotation ``tau`` [s] ahead along the goal's angular velocity w (base frame, dR/dt = [w]x R):
    Exp(w tau) R by Rodrigues' formula (the goal itself for w tau = 0)."""
    rot = goal_rotation(state, dof)
    r = tau * goal_angular_velocity(state, dof)
    angle = wp.length(r)
    if angle <= ZERO:
        return rot
    k = mat33(ZERO, -r[2], r[1], r[2], ZERO, -r[0], -r[1], r[0], ZERO)
    a = wp.sin(angle) / angle
    c = (ONE - wp.cos(angle)) / (angle * angle)
    return (wp.identity(n=3, dtype=scalar) + a * k + c * (k * k)) * rot
