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
    """Acceleration guard and torque limits for one robot model and control period ``dt_s``.

    One tick's work is a fixed sequence of NumPy operations into buffers allocated here (``out=``): the joint
    guard's bounds are formed once per tick, for both stops of every joint at once (one square root over a 2 x n
    array), and shared by the reference guard and the realised-velocity guard. The arithmetic is the one written in
    the module docstring, operation for operation, so the results are bit-for-bit those of the plain formulas
    (tests/test_safety.py checks this against a direct transcription on random and hostile inputs)."""

    def __init__(self, model: RobotModel, cfg: SafetyConfig, dt_s: float, dynamics: Dynamics | None = None) -> None:
        lim = model.limits
        n = model.dof
        self.cfg = cfg
        self.dt = dt_s
        self.dynamics = dynamics or Dynamics(model)
        self.upper = lim.upper_rad - cfg.guard_margin_rad
        self.lower = lim.lower_rad + cfg.guard_margin_rad
        self.v_max = cfg.dq_fraction * lim.dq_max_rad_s
        self.tau_max = lim.tau_max_nm
        self.counters = SafetyCounters()
        self._tau_d = np.zeros(n)  # last commanded torque, gravity excluded (libfranka: start from 0)
        self._tau = np.zeros(n)
        # per-tick buffers (never reallocated)
        self._a, self._lag = float(cfg.guard_decel), float(cfg.guard_lag_s)
        self._a_max = float(cfg.ddq_max)
        self._s = np.zeros((2, n))  # distances to the upper and the lower stop, then the stop speeds
        self._v_max2 = np.stack([self.v_max, self.v_max])
        self._lo = np.zeros(n)
        self._hi = np.zeros(n)
        self._ref = np.zeros(n)
        self._guarded = np.zeros(n)
        self._tmp = np.zeros(n)
        self._tol = np.zeros(n)
        self._over = np.zeros(n, dtype=bool)
        self._over2 = np.zeros(n, dtype=bool)
        self._zeros = np.zeros(n)
        self._tau_new = np.zeros(n)
        self._clamped = np.zeros(n)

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
        a, lag = self._a, self._lag
        s = np.maximum(distance, 0.0)
        return a * (np.sqrt(lag * lag + 2.0 * s / a) - lag)

    def _stop_speeds(self, q: np.ndarray) -> np.ndarray:
        """v(s) of both stops of every joint (row 0: towards the upper limit, row 1: the lower), each within v_max:
        :meth:`stop_speed`'s arithmetic into a preallocated 2 x n buffer."""
        a, lag, s = self._a, self._lag, self._s
        np.subtract(self.upper, q, out=s[0])
        np.subtract(q, self.lower, out=s[1])
        np.maximum(s, 0.0, out=s)
        np.multiply(s, 2.0, out=s)
        np.divide(s, a, out=s)
        np.add(s, lag * lag, out=s)
        np.sqrt(s, out=s)
        np.subtract(s, lag, out=s)
        np.multiply(s, a, out=s)
        return np.minimum(s, self._v_max2, out=s)

    def bounds(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi): the accelerations that keep dq + ddq dt within the joint guard's speed bounds, in +-ddq_max.
        Returns internal buffers, valid until the next call."""
        a_max, lo, hi = self._a_max, self._lo, self._hi
        v = self._stop_speeds(q)
        np.negative(v[1], out=lo)  # v_lo = -min(v(s_lower), v_max)
        np.subtract(lo, dq, out=lo)
        np.divide(lo, self.dt, out=lo)
        np.subtract(v[0], dq, out=hi)  # v_hi = min(v(s_upper), v_max)
        np.divide(hi, self.dt, out=hi)
        np.clip(lo, -a_max, a_max, out=lo)
        np.clip(hi, -a_max, a_max, out=hi)
        return lo, hi

    def _guard(self, ddq: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """:meth:`reference` with the tick's bounds given."""
        c, a_max, out, guarded = self.counters, self._a_max, self._ref, self._guarded
        np.clip(ddq, -a_max, a_max, out=out)
        if not np.array_equal(out, ddq):  # NaN never equals: counted as a clamp, as "out != ddq" did
            c.accel_clamps += 1
        np.maximum(out, lo, out=guarded)
        np.minimum(guarded, hi, out=guarded)  # hi wins where the bounds cross (past a limit: stop it)
        if not np.array_equal(guarded, out):
            c.guard_ticks += 1
        return guarded

    def reference(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The acceleration to realise: ``ddq`` clamped to ddq_max, then bounded by the joint guard. Returns an
        internal buffer, valid until the next call."""
        lo, hi = self.bounds(q, dq)
        return self._guard(ddq, lo, hi)

    def law_torque(self, law, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The torque of ``law`` (robot_side.control_law.ControlLaw, eq. 39-40) for the reference ``ddq``, with
        the reference guarded (:meth:`reference`) and the law's own acceleration bounded the same way (the
        realised-velocity guard). Gravity included; :meth:`torque` applies the torque limits after it."""
        lo, hi = self.bounds(q, dq)  # once per tick, for both guards
        accel = law.accel(q, dq, self._guard(ddq, lo, hi))
        # Only a joint beyond its bound by more than the rounding of the law's sums is bounded: with kv = 1/dt the
        # law returns the (already guarded) reference to within ~1e-13, and clipping that rounding would change
        # the trajectory, to no safety effect, on every tick where the joint guard acts.
        tol, tmp, over, over2 = self._tol, self._tmp, self._over, self._over2
        np.abs(accel, out=tol)
        np.add(tol, 1.0, out=tol)
        np.multiply(tol, 1e-9, out=tol)  # 1e-9 (1 + |accel|)
        np.add(hi, tol, out=tmp)
        np.greater(accel, tmp, out=over)
        np.subtract(lo, tol, out=tmp)
        np.less(accel, tmp, out=over2)
        np.logical_or(over, over2, out=over)
        if over.any():
            bounded = np.minimum(np.maximum(accel, lo), hi)  # hi wins where the bounds cross
            accel = np.where(over, bounded, accel)
            self.counters.velocity_guard_ticks += 1
        return self.dynamics.inverse_dynamics(q, dq, accel)

    def torque(self, q: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        """(torque to apply, finite). Rate limit on tau_d = tau - g(q), then the tau_max clamp on the total."""
        c, rate, tau_d, step = self.counters, self.cfg.torque_rate_nm, self._tau_new, self._tmp
        q_finite = bool(np.isfinite(q).all())
        gravity = self.dynamics.gravity(q) if q_finite else self._zeros
        finite = bool(np.isfinite(tau).all()) and (not q_finite or bool(np.isfinite(gravity).all()))
        if not finite:
            c.non_finite += 1
            np.copyto(tau_d, self._tau_d)  # the last safe tau_d again
        else:
            np.subtract(tau, gravity, out=tau_d)
        np.subtract(tau_d, self._tau_d, out=step)  # limit_step, into the buffers
        largest = float(np.abs(step).max())
        if largest > rate:  # the whole step scaled: the torque keeps its direction
            np.multiply(step, rate / largest, out=step)
            np.add(self._tau_d, step, out=tau_d)
            c.rate_limited += 1
        total = self._tau
        np.add(tau_d, gravity, out=total)
        np.clip(total, -self.tau_max, self.tau_max, out=self._clamped)
        if not np.array_equal(self._clamped, total):
            c.torque_clamps += 1
            np.copyto(total, self._clamped)
        np.subtract(total, gravity, out=self._tau_d)
        return total.copy(), finite
