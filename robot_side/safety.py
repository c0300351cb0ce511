"""The robot's own safety envelope, independent of the solver: applied on every tick after the control law.

Two stages, each counted when it acts (``SafetyCounters``):

* :meth:`SafetyEnvelope.reference` bounds the joint acceleration the law will realise (the solver's ddq, or the
  brake's): a clamp to the FR3's ddq_max, then the **joint guard**. Per joint the guard allows only velocities
  from which the joint can still stop ``guard_margin_rad`` inside its position limit, decelerating at its
  deceleration a after a reaction time T, and no faster than ``dq_fraction`` of the FR3 dq_max:

      s    = distance left to the (margin-shrunk) limit,   s >= 0
      v(s) = a (sqrt(T^2 + 2 s / a) - T)                    (v T + v^2 / (2 a) = s: react for T, then stop)
      dq_next = dq + ddq dt  is kept in  [-min(v(s_lower), v_max), min(v(s_upper), v_max)]

  so the acceleration bound is ``(v_bound - dq) / dt``, itself within +-ddq_max. With the law realising the
  acceleration (eq. 39-40 with kv = 1/dt) the joint brakes before its limit instead of passing it.

  **The torque state.** A braking torque cannot appear at once: the torque-rate limit below moves the commanded
  torque tau_d by at most ``torque_rate_nm`` per tick, the whole step scaled by its largest joint. So the guard
  plans with what the arm holds now, not only with ``guard_lag_s``:

  - the deceleration a of each joint is ``guard_decel``, or less where the torques cannot give it: 0.9 x the
    smallest, over the seeded sample configurations of :func:`torque_capability`, of (tau_max - |g(q)|) /
    sum_j |M_ij(q)| (every joint braking at once, against gravity);
  - T = t_r + max(``guard_lag_s``, t_b / 2). t_b is the longest time, over those configurations, for the rate limit
    to build the braking torque from zero (max_i sum_j |M_ij| a_j / torque_rate_nm ticks; a torque ramped in
    linearly over t_b stops the joint within the distance of a constant-speed lag of t_b / 2). t_r =
    max_i |tau_d_i| / torque_rate_nm ticks is the time to unwind the torque held now (a hostile command leaves up
    to tens of Nm);
  - while that torque unwinds, a joint keeps at most the acceleration it has now, a_m = (dq - dq_prev) / dt
    measured, decaying to zero: toward a limit it gains up to a_m t_r / 2 of speed and a_m t_r^2 / 6 of distance,
    both taken off its bounds.

  Against the hostile solver (harness/hostile_solver.py: full accelerations toward the limits, at the speed limit,
  oscillating, 1e308) this keeps every joint inside its limits and under dq_max on both arms
  (tests/test_hostile_solver.py). It is a bound built from the model's worst case over sampled configurations, the
  present torque and the measured acceleration, checked by that suite; not a proof over the coupled dynamics (a
  joint's acceleration can grow while another's torque unwinds: joint 3 of the FR3 reached 43 rad/s^2 that way).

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

from robot_side import envelope_kernels as kernels
from robot_side.control_law import Dynamics
from shared.config import SafetyConfig
from shared.arms.fr3 import FR3
from shared.stop_bound import guard_parameters, torque_capability  # noqa: F401  (re-exported)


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


def reach_bound(model: FR3) -> tuple[np.ndarray, float]:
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


def base_core(arm_name: str, model: FR3) -> np.ndarray | None:
    """The first link's spheres (shared/link_spheres.py) as (n, 3) rows (distance of the centre from the base's z
    axis, its height, the radius) [m], at q = 0; None for an arm without spheres. The first joint turns that link
    about the base's z axis, so a point is inside it at every angle of joint 1 when it is inside one of its spheres
    turned half a turn away (:func:`unreachable_reason`)."""
    import pinocchio as pin

    from shared.arms.base import frame_index
    from shared.link_spheres import ARMS, load_link_spheres, world_spheres

    if arm_name not in ARMS:
        return None
    pm = model.pinocchio_model()
    spheres = load_link_spheres(arm_name, model=pm)
    centres, radii = world_spheres(spheres, pm, pm.createData(), pin.neutral(pm))
    names = spheres.flat()[0]
    first = np.array([pm.frames[frame_index(pm, name)].parentJoint == 1 for name in names], dtype=bool)
    if not first.any():
        return None
    c = centres[first]
    return np.column_stack([np.hypot(c[:, 0], c[:, 1]), c[:, 2], radii[first]])


def unreachable_reason(position, reach: tuple[np.ndarray, float], core: np.ndarray | None) -> str | None:
    """Why the controlled frame can never be at ``position`` (base frame, [m]), or None: farther from the shoulder
    than the reach bound (:func:`reach_bound`); for an arm with link spheres, below the plane z = 0 it stands on
    (the models have no floor: a table, a stand or the ground is there on a real arm) or inside its first link
    whatever joint 1's angle
    (``core``: :func:`base_core`; a sphere at distance rho from the axis contains, at every angle, the points within
    r of it when turned half a turn: (rho_p + rho)^2 + (z_p - z)^2 <= r^2)."""
    p = np.asarray(position, dtype=np.float64)
    shoulder, bound = reach
    d = float(np.linalg.norm(p - shoulder))
    if d > bound:
        return f"{d:.3f} m from the shoulder, beyond the arm's reach ({bound:.3f} m)"
    if core is None:  # an arm without collision geometry (planar2): no base, no floor
        return None
    if p[2] < 0.0:
        return f"{-p[2]:.3f} m below the plane z = 0 the arm stands on"
    if len(core):
        rho = float(np.hypot(p[0], p[1]))
        if np.any((rho + core[:, 0]) ** 2 + (p[2] - core[:, 1]) ** 2 <= core[:, 2] ** 2):
            return "inside the arm's first link (its column about the base's z axis)"
    return None


class SafetyEnvelope:
    """Acceleration guard and torque limits for one robot model and control period ``dt_s``.

    One tick is a handful of calls into robot_side/envelope_kernels.py (compiled: the joint guard's bounds and the
    guarded reference, the law's acceleration, the realised-velocity guard, the torque limits), two Pinocchio calls
    (RNEA, gravity) and no NumPy temporaries: every buffer is allocated here. The arithmetic is the one written in the
    module docstring, operation for operation, so the results are bit-for-bit those of the plain formulas
    (tests/test_safety.py checks this against a direct transcription on random and hostile inputs)."""

    def __init__(self, model: FR3, cfg: SafetyConfig, dt_s: float, dynamics: Dynamics | None = None) -> None:
        lim = model.limits
        n = model.dof
        self.cfg = cfg
        self.dt = float(dt_s)
        self.dynamics = dynamics or Dynamics(model)
        self.upper = np.ascontiguousarray(lim.upper_rad - cfg.guard_margin_rad, dtype=np.float64)
        self.lower = np.ascontiguousarray(lim.lower_rad + cfg.guard_margin_rad, dtype=np.float64)
        self.v_max = np.ascontiguousarray(cfg.dq_fraction * lim.dq_max_rad_s, dtype=np.float64)
        self.tau_max = np.ascontiguousarray(lim.tau_max_nm, dtype=np.float64)
        self.counters = SafetyCounters()
        self._tau_d = np.zeros(n)  # last commanded torque, gravity excluded (libfranka: start from 0)
        self._a_max, self._rate = float(cfg.ddq_max), float(cfg.torque_rate_nm)
        guard = guard_parameters(model, cfg, self.dt)  # shared with the solver's stop bound (mppi.stop_bound)
        self.decel = guard.decel
        if not np.all(self.decel > 0.0):
            from shared.errors import ConfigError

            raise ConfigError("safety.guard_decel", cfg.guard_decel, "a deceleration the arm's torques can give: "
                              f"joints {np.flatnonzero(self.decel <= 0.0) + 1} cannot hold against gravity at "
                              "tau_max in some configuration")
        self.build_lag_s = guard.build_lag_s  # the braking torque from zero
        self.lag_s = guard.lag_s  # T without the held torque's t_r
        self._dq_prev = np.zeros(n)
        self._primed = False  # dq_prev holds a measured velocity (not on the first tick after reset)
        self._lo, self._hi = np.zeros(n), np.zeros(n)
        self._ref, self._accel, self._tau = np.zeros(n), np.zeros(n), np.zeros(n)
        self._zeros = np.zeros(n)
        kernels.warm_up(n)

    def reset(self) -> None:
        """Back to tau_d = 0 (a new motion); the next tick measures no acceleration (it has no previous one)."""
        self._tau_d[:] = 0.0
        self._primed = False

    def rollback(self, tau_d: np.ndarray) -> None:
        """Rate-limit the next torque from ``tau_d``: the last one the plant did take (after a failed apply)."""
        self._tau_d[:] = tau_d

    @property
    def last_tau_d(self) -> np.ndarray:
        """The last commanded torque without gravity (what a real FR3 would receive) [Nm]."""
        return self._tau_d

    def stop_speed(self, distance: np.ndarray) -> np.ndarray:
        """v(s) = a (sqrt(T^2 + 2 s / a) - T) per joint: the largest speed that can still stop within ``distance``,
        with the arm holding no torque (t_r = 0: T = ``lag_s``) and at rest in acceleration."""
        a, lag = self.decel, self.lag_s
        s = np.maximum(distance, 0.0)
        return a * (np.sqrt(lag * lag + 2.0 * s / a) - lag)

    def _guard(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The tick's bounds into (_lo, _hi) and the guarded reference into _ref (counted); the velocity kept as the
        next tick's dq_prev."""
        if not self._primed:
            self._dq_prev[:] = dq
            self._primed = True
        flags = kernels.guard_reference(q, dq, self._dq_prev, ddq, self._tau_d, self.upper, self.lower, self.v_max,
                                        self.decel, self.lag_s, self._rate, self._a_max, self.dt, self._lo, self._hi,
                                        self._ref)
        self._dq_prev[:] = dq
        if flags:
            c = self.counters
            c.accel_clamps += bool(flags & kernels.ACCEL_CLAMP)
            c.guard_ticks += bool(flags & kernels.GUARD)
        return self._ref

    def bounds(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi): the accelerations that keep dq + ddq dt within the joint guard's speed bounds, in +-ddq_max,
        for the torque held now and no measured acceleration (nothing is counted, dq_prev is not moved). Internal
        buffers, valid until the next call."""
        q, dq = _f64(q), _f64(dq)
        kernels.guard_reference(q, dq, dq, self._zeros, self._tau_d, self.upper, self.lower, self.v_max, self.decel,
                                self.lag_s, self._rate, self._a_max, self.dt, self._lo, self._hi, self._ref)
        return self._lo, self._hi

    def reference(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The acceleration to realise: ``ddq`` clamped to ddq_max, then bounded by the joint guard. Returns an
        internal buffer, valid until the next call."""
        return self._guard(_f64(q), _f64(dq), _f64(ddq))

    def law_torque(self, law, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The torque of ``law`` (robot_side.control_law.ControlLaw, eq. 39-40) for the reference ``ddq``, with
        the reference guarded (:meth:`reference`) and the law's own acceleration bounded the same way (the
        realised-velocity guard: only a joint beyond its bound by more than the rounding of the law's sums, 1e-9
        (1 + |accel|), is bounded; with kv = 1/dt the law returns the already guarded reference to within ~1e-13,
        and clipping that rounding would change the trajectory, to no safety effect, on every tick where the joint
        guard acts). Gravity included; :meth:`torque` applies the torque limits after it."""
        q, dq = _f64(q), _f64(dq)
        ref = self._guard(q, dq, _f64(ddq))  # the bounds once per tick, for both guards
        accel = law.accel_into(q, dq, ref, self._accel)
        if kernels.velocity_guard(accel, self._lo, self._hi):
            self.counters.velocity_guard_ticks += 1
        return self.dynamics.inverse_dynamics(q, dq, accel)

    def torque(self, q: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        """(torque to apply, finite). Rate limit on tau_d = tau - g(q), then the tau_max clamp on the total."""
        c = self.counters
        q, tau = _f64(q), _f64(tau)
        q_finite = kernels.all_finite(q)
        gravity = self.dynamics.gravity(q) if q_finite else self._zeros
        finite = kernels.all_finite(tau) and (not q_finite or kernels.all_finite(gravity))
        if not finite:
            c.non_finite += 1
        flags = kernels.torque_limits(tau, gravity, finite, self._tau_d, self._rate, self.tau_max, self._tau)
        if flags:
            c.rate_limited += bool(flags & kernels.RATE_LIMITED)
            c.torque_clamps += bool(flags & kernels.TORQUE_CLAMP)
        return self._tau.copy(), finite


def _f64(x) -> np.ndarray:
    """``x`` as a contiguous float64 array (no copy when it is one already, as on the tick's path)."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(x, dtype=np.float64)
