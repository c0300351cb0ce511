"""The robot's own safety envelope, independent of the solver: applied on every tick after the control law.

Two stages, each counted when it acts (``SafetyCounters``):

* :meth:`SafetyEnvelope.reference` bounds the joint acceleration the law will realise (the solver's ddq, or the
  brake's): a clamp to the FR3's ddq_max, then the **joint guard**. Per joint the guard allows only velocities
  from which the joint can still stop ``guard_margin_rad`` inside its position limit, decelerating at
  ``guard_decel`` after ``guard_lag_s`` of reaction time, and no faster than ``dq_fraction`` of the FR3 dq_max:

      s    = distance left to the (margin-shrunk) limit,   s >= 0
      v(s) = a (sqrt(T^2 + 2 s / a) - T)                    (v T + v^2 / (2 a) = s: react for T, then stop)
      dq_next = dq + ddq dt  is kept in  [-min(v(s_lower), v_max), min(v(s_upper), v_max)]

  so the acceleration bound is ``(v_bound - dq) / dt``, itself within +-ddq_max. With the law realising the
  acceleration (eq. 39-40 with kv = 1/dt) the joint brakes before its limit instead of passing it.

* :meth:`SafetyEnvelope.law_torque` applies the law to that reference and bounds the acceleration the law
  itself commands (its eq. 39 term kp (theta_d - theta) + kv (dtheta_d - dtheta), what the arm realises) by the
  same velocity bounds: the **realised-velocity guard**. Whatever ``law.kp``, ``law.kv`` or ``law.form`` (a kp in
  the as-written form feeds dq back positively), no joint is driven past its speed or stop bound
  (``velocity_guard_ticks`` counts the ticks it acted).

* :meth:`SafetyEnvelope.torque` checks the torque finite, then applies the libfranka real-time contract
  (docs/fr3.md): the commanded torque tau_d = tau - g(q) (a real FR3 adds gravity itself) changes by at
  most ``torque_rate_nm`` per tick (1000 Nm/s), starting from tau_d = 0. A larger step is scaled as a whole, so the
  torque, and with it the acceleration, keeps its direction (clipping joint by joint lets the coupled arm run off:
  under a full-acceleration command joints reached twice their dq_max that way). The total joint torque stays within
  tau_max (87 Nm joints 1-4, 12 Nm joints 5-7). A non-finite torque is replaced by the last safe tau_d and
  reported, so the loop brakes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_side.control_law import Dynamics
from shared.config import SafetyConfig
from shared.robot_model import RobotModel


@dataclass
class SafetyCounters:
    """Interventions of the envelope: ticks on which each stage changed something."""

    accel_clamps: int = 0  # some |reference acceleration| above ddq_max
    guard_ticks: int = 0  # the joint position/velocity guard limited some joint
    torque_clamps: int = 0  # some joint torque hit tau_max
    rate_limited: int = 0  # some joint torque change limited to torque_rate_nm
    non_finite: int = 0  # a non-finite torque (or state) was replaced
    velocity_guard_ticks: int = 0  # the law's own acceleration was bounded (realised-velocity guard)

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def limit_step(last: np.ndarray, target: np.ndarray, rate: float) -> tuple[np.ndarray, bool]:
    """``target`` moved toward from ``last`` by at most ``rate`` per joint: the whole step is scaled, so the torque
    (hence the acceleration) keeps its direction (libfranka's 1 Nm per tick). Returns (value, whether it was cut)."""
    step = target - last
    largest = float(np.max(np.abs(step)))
    if largest > rate:
        return last + step * (rate / largest), True
    return target, False


def reach_bound(model: RobotModel) -> tuple[np.ndarray, float]:
    """(shoulder position [m], an upper bound of the controlled frame's distance from it [m]): the second joint's
    origin, and the sum of the link offsets from there to the frame (every joint after it only turns them). A goal
    farther than that from the shoulder cannot be reached in any configuration. About 0.986 m for the FR3 flange."""
    import pinocchio as pin

    pm = model.pinocchio_model()
    data = pm.createData()
    pin.forwardKinematics(pm, data, pin.neutral(pm))
    frame = pm.frames[model.frame_id()]
    parent = frame.parentJoint if hasattr(frame, "parentJoint") else frame.parent
    shoulder = np.array(data.oMi[min(2, pm.njoints - 1)].translation)
    reach = float(np.linalg.norm(frame.placement.translation))
    j = parent
    while j > 2:
        reach += float(np.linalg.norm(pm.jointPlacements[j].translation))
        j = pm.parents[j]
    return shoulder, reach


class SafetyEnvelope:
    """Acceleration guard and torque limits for one robot model and control period ``dt_s``."""

    def __init__(self, model: RobotModel, cfg: SafetyConfig, dt_s: float, dynamics: Dynamics | None = None) -> None:
        lim = model.limits
        self.cfg = cfg
        self.dt = dt_s
        self.dynamics = dynamics or Dynamics(model)
        self.upper = lim.upper_rad - cfg.guard_margin_rad
        self.lower = lim.lower_rad + cfg.guard_margin_rad
        self.v_max = cfg.dq_fraction * lim.dq_max_rad_s
        self.tau_max = lim.tau_max_nm
        self.counters = SafetyCounters()
        self._tau_d = np.zeros(model.dof)  # last commanded torque, gravity excluded (libfranka: start from 0)
        self._tau = np.zeros(model.dof)

    def reset(self) -> None:
        """Back to tau_d = 0 (a new motion)."""
        self._tau_d[:] = 0.0

    def rollback(self, tau_d: np.ndarray) -> None:
        """Rate-limit the next torque from ``tau_d``: the last one the plant did take (after a failed apply)."""
        self._tau_d[:] = tau_d

    @property
    def last_tau_d(self) -> np.ndarray:
        """The last commanded torque without gravity (what a real FR3 would receive) [Nm]."""
        return self._tau_d

    def stop_speed(self, distance: np.ndarray) -> np.ndarray:
        """v(s) = a (sqrt(T^2 + 2 s / a) - T): the largest speed that can still stop within ``distance``."""
        a, lag = self.cfg.guard_decel, self.cfg.guard_lag_s
        s = np.maximum(distance, 0.0)
        return a * (np.sqrt(lag * lag + 2.0 * s / a) - lag)

    def bounds(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi): the accelerations that keep dq + ddq dt within the joint guard's speed bounds, in +-ddq_max."""
        a_max = self.cfg.ddq_max
        v_hi = np.minimum(self.stop_speed(self.upper - q), self.v_max)
        v_lo = -np.minimum(self.stop_speed(q - self.lower), self.v_max)
        return (np.clip((v_lo - dq) / self.dt, -a_max, a_max), np.clip((v_hi - dq) / self.dt, -a_max, a_max))

    def reference(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The acceleration to realise: ``ddq`` clamped to ddq_max, then bounded by the joint guard."""
        c, a_max = self.counters, self.cfg.ddq_max
        out = np.clip(ddq, -a_max, a_max)
        if np.any(out != ddq):
            c.accel_clamps += 1
        lo, hi = self.bounds(q, dq)
        guarded = np.minimum(np.maximum(out, lo), hi)  # hi wins where the bounds cross (past a limit: stop it)
        if np.any(guarded != out):
            c.guard_ticks += 1
        return guarded

    def law_torque(self, law, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The torque of ``law`` (robot_side.control_law.ControlLaw, eq. 39-40) for the reference ``ddq``, with
        the reference guarded (:meth:`reference`) and the law's own acceleration bounded the same way (the
        realised-velocity guard). Gravity included; :meth:`torque` applies the torque limits after it."""
        accel = law.accel(q, dq, self.reference(q, dq, ddq))
        lo, hi = self.bounds(q, dq)
        # Only a joint beyond its bound by more than the rounding of the law's sums is bounded: with kv = 1/dt the
        # law returns the (already guarded) reference to within ~1e-13, and clipping that rounding would change
        # the trajectory, to no safety effect, on every tick where the joint guard acts.
        tol = 1e-9 * (1.0 + np.abs(accel))
        over = (accel > hi + tol) | (accel < lo - tol)
        if np.any(over):
            accel = np.where(over, np.minimum(np.maximum(accel, lo), hi), accel)  # hi wins where the bounds cross
            self.counters.velocity_guard_ticks += 1
        return self.dynamics.inverse_dynamics(q, dq, accel)

    def torque(self, q: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        """(torque to apply, finite). Rate limit on tau_d = tau - g(q), then the tau_max clamp on the total."""
        c, rate = self.counters, self.cfg.torque_rate_nm
        gravity = self.dynamics.gravity(q) if np.all(np.isfinite(q)) else np.zeros_like(tau)
        finite = bool(np.all(np.isfinite(tau)) and np.all(np.isfinite(gravity)))
        if not finite:
            c.non_finite += 1
            tau_d = self._tau_d.copy()
        else:
            tau_d = tau - gravity
        limited, cut = limit_step(self._tau_d, tau_d, rate)
        if cut:
            c.rate_limited += 1
        total = limited + gravity
        clamped = np.clip(total, -self.tau_max, self.tau_max)
        if np.any(clamped != total):
            c.torque_clamps += 1
        self._tau_d[:] = clamped - gravity
        self._tau[:] = clamped
        return self._tau.copy(), finite
