"""The law's own model as a plant: no mismatch at all between what eq. 39-40 assumes and what moves.

``IdealPlant`` steps the Pinocchio model the control law uses (robot_side.control_law.Dynamics): the acceleration
a = ABA(q, dq, tau) (Pinocchio's forward dynamics) at the start of the period, held over the period and integrated
exactly (q += dq dt + a dt^2 / 2, dq += a dt). With eq. 40 as written and kv = 1 / dt, the law's torque
M(q) ddq_d + h(q, dq) then realises ddq_d to rounding. A closed loop on it (harness.closed_loop's ``plant``
argument) separates what the planner does from what the MuJoCo plant adds (its joint damping, armature and
friction loss, cfg.plant; its 1 ms semi-implicit Euler substeps under a torque held for the period).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from robot_side.plants.base import PlantState


class IdealPlant:
    """The robot model (FR3 or PlanarArm) stepped by its own Pinocchio dynamics, ``period_s`` per apply."""

    def __init__(self, model, period_s: float) -> None:
        self.model = model.pinocchio_model()
        self.data = self.model.createData()
        self.dt = period_s
        self.dof = model.dof
        self.q = np.zeros(self.dof)
        self.dq = np.zeros(self.dof)
        self.t = 0.0

    def reset(self, q0: np.ndarray) -> None:
        self.q, self.dq, self.t = np.array(q0, dtype=np.float64), np.zeros(self.dof), 0.0

    def read(self) -> PlantState:
        return PlantState(self.q.copy(), self.dq.copy(), self.t)

    def apply(self, tau_nm: np.ndarray) -> None:
        a = pin.aba(self.model, self.data, self.q, self.dq, np.asarray(tau_nm, dtype=np.float64))
        dt = self.dt
        self.q = self.q + self.dq * dt + 0.5 * a * dt * dt
        self.dq = self.dq + a * dt
        self.t += dt

    def set_world(self, world) -> None:
        pass

    def contact_counts(self) -> tuple[int, int]:
        return 0, 0

    def contact_count(self) -> int:
        return 0

    def summary(self) -> dict:
        return {"ideal": True}
