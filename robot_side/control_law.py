"""The paper's joint-space control law (eq. 39-40) and the braking law, with Pinocchio dynamics.

eq. 39:  tau_d = M(q) {kp (theta_d - theta) + kv (dtheta_d - dtheta)} + h(q, dq)
eq. 40:  dtheta_d = dtheta + ddtheta_d dt,   theta_d = theta + dtheta dt + ddtheta_d dt^2 / 2

``form = "as_written"`` integrates eq. 40 from the measured state (the default, docs/paper_readings.md);
``form = "integrated_reference"`` integrates (theta_d, dtheta_d) from their own previous values, reset to the
measured state by :meth:`ControlLaw.reset` (at start and after a brake).
The torque returned includes gravity (h); a real FR3 adds gravity itself, so its adapter subtracts it.

M(q) a + h(q, dq) is exactly the inverse dynamics of the acceleration a, so the torque is computed by one
recursive Newton-Euler pass (Pinocchio ``rnea``), about 1 us, instead of forming M and h (tests check that both
agree).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from robot_side.envelope_kernels import law_accel
from shared.config import BrakeConfig, LawConfig
from shared.arms.fr3 import FR3


class Dynamics:
    """M(q) and h(q, dq) of the robot model (Pinocchio ``crba`` and ``nonLinearEffects``)."""

    def __init__(self, model: FR3) -> None:
        self.model = model.pinocchio_model()
        self.data = self.model.createData()
        self._mass = np.zeros((self.model.nv, self.model.nv))

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q), symmetric (crba fills the upper triangle only). Returns an internal buffer."""
        upper = pin.crba(self.model, self.data, q)
        np.copyto(self._mass, upper)
        lower = np.tril_indices_from(self._mass, -1)
        self._mass[lower] = self._mass.T[lower]
        return self._mass

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """h(q, dq): gravity, Coriolis and centrifugal torques."""
        return pin.nonLinearEffects(self.model, self.data, q, dq)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, q)

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, accel: np.ndarray) -> np.ndarray:
        """M(q) accel + h(q, dq) by RNEA."""
        return pin.rnea(self.model, self.data, q, dq, accel)


class ControlLaw:
    """Eq. 39-40 plus the brake, for one control period ``dt_s``."""

    def __init__(self, model: FR3, law: LawConfig, brake: BrakeConfig, dt_s: float) -> None:
        self.law = law
        self.brake = brake
        self.dt = dt_s
        # eq. 39's kv; unset: 1 / dt, with which eq. 40 as written realises ddq_d (Config fills it from its period)
        self.kv = law.kv if law.kv is not None else 1.0 / dt_s
        self.dynamics = Dynamics(model)
        self._q_ref = np.zeros(model.dof)
        self._dq_ref = np.zeros(model.dof)

    def reset(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Restart the integrated reference from the measured state."""
        self._q_ref[:] = q
        self._dq_ref[:] = dq

    def desired_state(self, q: np.ndarray, dq: np.ndarray, ddq_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(theta_d, dtheta_d) of eq. 40 for the configured form."""
        dt = self.dt
        if self.law.form == "as_written":
            return q + dq * dt + 0.5 * ddq_d * dt * dt, dq + ddq_d * dt
        # integrated reference: velocity first, then position with the new velocity (the prose of section IV-A)
        self._dq_ref += ddq_d * dt
        self._q_ref += self._dq_ref * dt
        return self._q_ref.copy(), self._dq_ref.copy()

    def accel(self, q: np.ndarray, dq: np.ndarray, ddq_d: np.ndarray) -> np.ndarray:
        """The joint acceleration eq. 39 commands, kp (theta_d - theta) + kv (dtheta_d - dtheta): what the arm
        realises with an exact model (the safety envelope bounds it before the torque is formed)."""
        q_d, dq_d = self.desired_state(q, dq, ddq_d)
        return self.law.kp * (q_d - q) + self.kv * (dq_d - dq)

    def accel_into(self, q: np.ndarray, dq: np.ndarray, ddq_d: np.ndarray, out: np.ndarray) -> np.ndarray:
        """:meth:`accel` into ``out`` (float64 arrays), compiled (robot_side.envelope_kernels.law_accel: the same
        arithmetic, bit for bit); the tick's path. Returns ``out``."""
        law_accel(q, dq, ddq_d, float(self.law.kp), float(self.kv), float(self.dt),
                  self.law.form != "as_written", self._q_ref, self._dq_ref, out)
        return out

    def torque(self, q: np.ndarray, dq: np.ndarray, ddq_d: np.ndarray) -> np.ndarray:
        """tau_d of eq. 39 (gravity included) for the reference acceleration ``ddq_d``."""
        return self.dynamics.inverse_dynamics(q, dq, self.accel(q, dq, ddq_d))

    def brake_accel(self, q: np.ndarray, dq: np.ndarray, q_hold: np.ndarray | None) -> np.ndarray:
        """Joint damping to rest (acceleration -kd dq), then a PD hold on ``q_hold`` once given."""
        b = self.brake
        if q_hold is None:
            return -b.kd * dq
        return b.hold_kp * (q_hold - q) - b.hold_kv * dq

    def brake_torque(self, q: np.ndarray, dq: np.ndarray, q_hold: np.ndarray | None) -> np.ndarray:
        """The torque of :meth:`brake_accel` (gravity included)."""
        return self.dynamics.inverse_dynamics(q, dq, self.brake_accel(q, dq, q_hold))
