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

    def stop_speed(self, distance):
        a, lag = self.cfg.guard_decel, self.cfg.guard_lag_s
        s = np.maximum(distance, 0.0)
        return a * (np.sqrt(lag * lag + 2.0 * s / a) - lag)

    def bounds(self, q, dq):
        a_max = self.cfg.ddq_max
        v_hi = np.minimum(self.stop_speed(self.upper - q), self.v_max)
        v_lo = -np.minimum(self.stop_speed(q - self.lower), self.v_max)
        return np.clip((v_lo - dq) / self.dt, -a_max, a_max), np.clip((v_hi - dq) / self.dt, -a_max, a_max)

    def reference(self, q, dq, ddq):
        a_max = self.cfg.ddq_max
        out = np.clip(ddq, -a_max, a_max)
        if np.any(out != ddq):
            self.counts["accel_clamps"] += 1
        lo, hi = self.bounds(q, dq)
        guarded = np.minimum(np.maximum(out, lo), hi)
        if np.any(guarded != out):
            self.counts["guard_ticks"] += 1
        return guarded

    def law_torque(self, law, q, dq, ddq):
        accel = law.accel(q, dq, self.reference(q, dq, ddq))
        lo, hi = self.bounds(q, dq)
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
