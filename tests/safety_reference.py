"""A direct transcription of robot_side/safety.py's formulas (its module docstring), one NumPy expression per line,
as the envelope was first written: the reference the buffered envelope must equal bit for bit."""

from __future__ import annotations

import numpy as np


class ReferenceEnvelope:
    def __init__(self, model, cfg, dt_s: float, dynamics) -> None:
        lim = model.limits
        self.cfg, self.dt, self.dynamics = cfg, dt_s, dynamics
        self.upper = lim.upper_rad - cfg.guard_margin_rad
        self.lower = lim.lower_rad + cfg.guard_margin_rad
        self.v_max = cfg.dq_fraction * lim.dq_max_rad_s
        self.tau_max = lim.tau_max_nm
        self.counts = dict(accel_clamps=0, guard_ticks=0, torque_clamps=0, rate_limited=0, non_finite=0,
                           velocity_guard_ticks=0)
        self.tau_d = np.zeros(model.dof)
        capability, rows = _capability(model)
        self.decel = np.minimum(cfg.guard_decel, 0.9 * capability)
        self.lag = max(cfg.guard_lag_s, 0.5 * (float(np.max(rows @ self.decel)) / cfg.torque_rate_nm * dt_s))
        self.dq_prev = None

    def stop_speed(self, distance, lag):
        a = self.decel
        s = np.maximum(distance, 0.0)
        return a * (np.sqrt(lag * lag + 2.0 * s / a) - lag)

    def bounds(self, q, dq, dq_prev=None):
        a_max = self.cfg.ddq_max
        t_r = float(np.max(np.abs(self.tau_d))) / self.cfg.torque_rate_nm * self.dt
        a_m = (dq - (dq if dq_prev is None else dq_prev)) / self.dt
        a_up, a_dn = np.maximum(a_m, 0.0), np.maximum(-a_m, 0.0)
        lag = self.lag + t_r
        v_hi = np.minimum(self.stop_speed(self.upper - q - a_up * t_r * t_r / 6.0, lag), self.v_max) - a_up * t_r / 2
        v_lo = a_dn * t_r / 2 - np.minimum(self.stop_speed(q - self.lower - a_dn * t_r * t_r / 6.0, lag), self.v_max)
        return np.clip((v_lo - dq) / self.dt, -a_max, a_max), np.clip((v_hi - dq) / self.dt, -a_max, a_max)

    def reference(self, q, dq, ddq):
        a_max = self.cfg.ddq_max
        out = np.clip(ddq, -a_max, a_max)
        if np.any(out != ddq):
            self.counts["accel_clamps"] += 1
        lo, hi = self.bounds(q, dq, dq if self.dq_prev is None else self.dq_prev)
        self.dq_prev = dq.copy()
        self._lo, self._hi = lo, hi
        guarded = np.minimum(np.maximum(out, lo), hi)
        if np.any(guarded != out):
            self.counts["guard_ticks"] += 1
        return guarded

    def law_torque(self, law, q, dq, ddq):
        accel = law.accel(q, dq, self.reference(q, dq, ddq))
        lo, hi = self._lo, self._hi
        tol = 1e-9 * (1.0 + np.abs(accel))
        over = (accel > hi + tol) | (accel < lo - tol)
        if np.any(over):
            accel = np.where(over, np.minimum(np.maximum(accel, lo), hi), accel)
            self.counts["velocity_guard_ticks"] += 1
        return self.dynamics.inverse_dynamics(q, dq, accel)

    def torque(self, q, tau):
        rate = self.cfg.torque_rate_nm
        gravity = self.dynamics.gravity(q) if np.all(np.isfinite(q)) else np.zeros_like(tau)
        finite = bool(np.all(np.isfinite(tau)) and np.all(np.isfinite(gravity)))
        if not finite:
            self.counts["non_finite"] += 1
            tau_d = self.tau_d.copy()
        else:
            tau_d = tau - gravity
        step = tau_d - self.tau_d
        largest = float(np.max(np.abs(step)))
        if largest > rate:
            tau_d = self.tau_d + step * (rate / largest)
            self.counts["rate_limited"] += 1
        total = tau_d + gravity
        clamped = np.clip(total, -self.tau_max, self.tau_max)
        if np.any(clamped != total):
            self.counts["torque_clamps"] += 1
        self.tau_d = clamped - gravity
        return clamped, finite


def _capability(model, samples: int = 512, seed: int = 0):
    """robot_side.safety.torque_capability written out again: the smallest (tau_max - |g|) / sum_j |M_ij| and the
    per-row maxima of |M| over seeded configurations."""
    import pinocchio as pin

    pm = model.pinocchio_model()
    data = pm.createData()
    lim = model.limits
    rng = np.random.default_rng(seed)
    capability, rows = np.full(model.dof, np.inf), np.zeros((model.dof, model.dof))
    for _ in range(samples):
        q = rng.uniform(lim.lower_rad, lim.upper_rad)
        m = np.array(pin.crba(pm, data, q))
        m = np.triu(m) + np.triu(m, 1).T
        headroom = lim.tau_max_nm - np.abs(pin.computeGeneralizedGravity(pm, data, q))
        capability = np.minimum(capability, headroom / np.abs(m).sum(1))
        rows = np.maximum(rows, np.abs(m))
    return np.maximum(capability, 0.0), rows
