"""The robot's self-distance brake (issue 24): how close the arm would come to itself if it braked now.

The arm is its link spheres (shared/link_spheres.py): the plant file, which covers each moving link's mesh and the
shapes the MuJoCo plant collides, and the base file, which covers the fixed base the same way (a link folding back
onto the base is a self-collision too). The clearance of two spheres (centres c_a, c_b, radii r_a, r_b) is

    d_ab = |c_a - c_b| - r_a - r_b                                                       [m], < 0 where they overlap

and the arm's clearance is the smallest d_ab over the sphere pairs of links that can meet. Left out, all derived at
start from the model: two spheres of one link or of links on one joint (one rigid body), of links on adjacent
joints (the joint between them keeps their spheres at a fixed overlap: what MuJoCo's parent filter leaves out), of
a link pair the arm's SRDF disables (``Arm.ignored_collision_pairs``; the MuJoCo plant excludes the same pairs),
and of a link pair whose clearance stays below the margin at every one of SAMPLES seeded random configurations
inside the joint limits (links whose spheres overlap by construction: the pair would brake everywhere and tells
nothing). The spheres, the pairs and the forward kinematics that places them are shared/self_spheres.py's, which
the solver's self-distance term reads too (cost.self_distance), so that both sides check the same pairs.

**Predictive**: the clearance is taken at the configuration where the arm comes to rest if it follows the
acceleration u for T [s] and then brakes. Per joint, with v = dq + u T:

    q_rest = q + dq T + u T^2 / 2 + v (T_lag + 1 / k_d) + v |v| / (2 a)               clipped to the joint limits

a = safety.guard_decel and T_lag = safety.guard_lag_s are the joint guard's (the deceleration the brake can count on
once its torque has ramped in through the torque-rate limit); k_d = brake.kd. The brake's acceleration is -k_d v
clamped to ddq_max >= a (robot_side/control_law.py: damping to rest), so its magnitude is at least min(k_d |v|, a):
from a speed v that covers (v^2 - v_1^2) / (2 a) down to v_1 = a / k_d, then v_1 / k_d of exponential tail, together
at most v^2 / (2 a) + v / k_d. The joint guard's v T_lag + v^2 / (2 a) alone leaves out that tail (0.05 v at
k_d = 20 / s: 5 mrad at 0.1 rad/s), which matters most for a slow arm close to itself. The joint guard keeps every
joint inside its limits, so the rest configuration is clipped to them.

One check is one compiled call (:func:`rest_clearance`): q_rest, the forward kinematics of the chain read from the
Pinocchio model (shared.arms.base.chain_from_pinocchio: the solver's chain; the placements are Pinocchio's, the
product is taken here because reading Pinocchio's own results back, one binding call per joint, costs about 20 us a
check against the 1 kHz tick's ~150 us), the spheres placed and the smallest pair clearance; nothing is allocated.
tests/test_self_guard.py checks the placement against Pinocchio and the clearance against NumPy. robot_side/loop.py
calls it after each tick's torque is out, for the next tick.
"""

from __future__ import annotations

import logging

import numpy as np
from numba import njit

from shared.self_spheres import arm_self_spheres, chain_frames, pair_clearance

log = logging.getLogger(__name__)


@njit(cache=True)
def rest_configuration(q, dq, u, follow_s, stop_s, inv_2a, a_max, lower, upper, out):
    """q_rest of the module docstring into ``out``: follow ``u`` (clamped to +-a_max) for follow_s, then stop within
    v stop_s + v |v| inv_2a (stop_s = T_lag + 1 / k_d, inv_2a = 1 / (2 a)), clipped to [lower, upper]."""
    t = follow_s
    for i in range(q.shape[0]):
        ui = min(max(u[i], -a_max), a_max)
        v = dq[i] + ui * t
        s = q[i] + dq[i] * t + 0.5 * ui * t * t + v * stop_s + v * abs(v) * inv_2a
        out[i] = min(max(s, lower[i]), upper[i])


@njit(cache=True)
def rest_clearance(q, dq, u, follow_s, stop_s, inv_2a, a_max, lower, upper, q_rest, rot, pos, axis, frames, joint,
                   centre, radius, pair_a, pair_b, world):
    """One check in one call: q_rest (:func:`rest_configuration`, into ``q_rest``), the joint frames there
    (:func:`chain_frames`) and the smallest pair clearance (:func:`pair_clearance`): (clearance [m], pair)."""
    rest_configuration(q, dq, u, follow_s, stop_s, inv_2a, a_max, lower, upper, q_rest)
    chain_frames(q_rest, rot, pos, axis, frames)
    return pair_clearance(frames, joint, centre, radius, pair_a, pair_b, world)


class SelfClearance:
    """The self-distance of one arm: its sphere pairs that can meet, and the clearance at the predicted rest.

    Args:
        arm: the arm's name (shared.link_spheres.ARMS: the FR3 and the UR5 ship spheres).
        arm_model: the arm (shared.arms): its Pinocchio model (whose frames name the links), the kinematic chain
            read from it, its joint limits [rad] and the link pairs it declares never in contact (its SRDF's).
        margin_m: safety.self_margin_m [m]: the pairs never this clear are left out (module docstring).
        decel, lag_s: safety.guard_decel [rad/s^2], safety.guard_lag_s [s]; kd: brake.kd [1/s];
        a_max: safety.ddq_max [rad/s^2] (a command's acceleration is clamped to it, as the envelope does).
    """

    def __init__(self, arm: str, arm_model, margin_m: float, decel: float, lag_s: float, kd: float,
                 a_max: float) -> None:
        made = arm_self_spheres(arm, arm_model, margin_m)  # the spheres and the pairs that can meet
        if made.left_out:
            log.info("self-distance brake: link pairs never %g m clear, left out: %s", float(margin_m), made.left_out)
        self.margin_m = float(margin_m)
        self.link = made.link
        self.joint, self.centre, self.radius, self.pairs = made.spheres  # (0: the base), in that joint's frame [m]
        model = arm_model.pinocchio_model()
        chain = arm_model.kinematic_chain()
        self._rot, self._pos = chain.placement_rot, chain.placement_pos_m
        self._axis = np.ascontiguousarray(chain.axis)
        self.lower = np.ascontiguousarray(arm_model.limits.lower_rad, dtype=np.float64)
        self.upper = np.ascontiguousarray(arm_model.limits.upper_rad, dtype=np.float64)
        self._stop_s, self._inv_2a, self._a_max = float(lag_s) + 1.0 / float(kd), 0.5 / float(decel), float(a_max)
        self._frames = np.zeros((model.njoints, 3, 4))
        self._frames[0, :, :3] = np.eye(3)  # the base's spheres sit in the base frame (joint 0, the universe)
        self._world = np.zeros_like(self.centre)
        self._q = np.zeros(model.nq)  # the rest configuration of the last check
        self._zeros = np.zeros(model.nv)
        self.nearest = -1  # the pair of the last check's smallest clearance (index into pairs)
        self._none = np.zeros(0, dtype=np.int64)  # no pairs: spheres_at only places the spheres
        self._pa = np.ascontiguousarray(self.pairs[:, 0])
        self._pb = np.ascontiguousarray(self.pairs[:, 1])
        # compiled (or loaded from numba's cache) here, before anything moves: on a machine with a cold cache the
        # first check inside the loop stalled one tick by 832 ms (H200 host, bench_tick, a watchdog brake)
        self.at_rest(0.5 * (self.lower + self.upper), self._zeros.copy(), self._zeros.copy(), 0.001)

    @classmethod
    def from_config(cls, cfg, arm_model) -> SelfClearance | None:
        """The guard of ``cfg.model.robot`` (``arm_model``: its shared.arms model), or None: switched off
        (safety.self_brake = false) or an arm without link spheres (said once in the log)."""
        from shared.link_spheres import ARMS

        if not cfg.safety.self_brake:
            return None
        if cfg.model.robot not in ARMS:
            log.info("self-distance brake off: the arm %r has no link spheres (shared/link_spheres.py)",
                     cfg.model.robot)
            return None
        s = cfg.safety
        return cls(cfg.model.robot, arm_model, s.self_margin_m, s.guard_decel, s.guard_lag_s, cfg.brake.kd,
                   s.ddq_max)

    def at_rest(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray | None = None, follow_s: float = 0.0) -> float:
        """The self-clearance [m] where the arm comes to rest if it follows ``ddq`` [rad/s^2] (None: none) for
        ``follow_s`` [s] and then brakes (q_rest of the module docstring); :attr:`nearest` names its pair, and
        :attr:`rest_q` is that configuration. ``q``, ``dq``: float64 arrays [rad], [rad/s]."""
        d, self.nearest = rest_clearance(q, dq, self._zeros if ddq is None else ddq, follow_s, self._stop_s,
                                         self._inv_2a, self._a_max, self.lower, self.upper, self._q, self._rot,
                                         self._pos, self._axis, self._frames, self.joint, self.centre, self.radius,
                                         self._pa, self._pb, self._world)
        return d

    def clearance(self, q) -> float:
        """The self-clearance [m] at ``q`` [rad] itself (:attr:`nearest` names its pair)."""
        chain_frames(np.ascontiguousarray(q, dtype=np.float64), self._rot, self._pos, self._axis, self._frames)
        d, self.nearest = pair_clearance(self._frames, self.joint, self.centre, self.radius, self._pa, self._pb,
                                         self._world)
        return d

    @property
    def rest_q(self) -> np.ndarray:
        """The rest configuration of the last :meth:`at_rest` [rad] (an internal buffer)."""
        return self._q

    def spheres_at(self, q: np.ndarray) -> np.ndarray:
        """The spheres' centres in the base frame at ``q`` [m] (N, 3): an internal buffer."""
        chain_frames(np.ascontiguousarray(q, dtype=np.float64), self._rot, self._pos, self._axis, self._frames)
        pair_clearance(self._frames, self.joint, self.centre, self.radius, self._none, self._none, self._world)
        return self._world

    def pair_names(self, index: int) -> tuple[str, str]:
        """The links of pair ``index`` (e.g. :attr:`nearest`)."""
        a, b = self.pairs[index]
        return self.link[a], self.link[b]
