"""Goal errors and convergence, as the loopback summary reports them.

Position error = distance from the controlled frame to the goal [m]; orientation error = rotation angle of
R_goal^T R [rad]. A goal is converged when both errors are under the band (1 mm, 0.01 rad) and stay there until the
goal changes; its convergence time is from the goal's start to entering the band for good.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from robot_side import envelope_kernels as kernels
from shared.geometry import rotation_angle
from shared.robot_model import RobotModel

POS_BAND_M = 1e-3
ORI_BAND_RAD = 0.01


class FrameKinematics:
    """Pose of the controlled frame from Pinocchio (the robot side's own model)."""

    def __init__(self, model: RobotModel) -> None:
        self.model = model.pinocchio_model()
        self.data = self.model.createData()
        self.frame_id = model.frame_id()

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pin.forwardKinematics(self.model, self.data, q)
        placement = pin.updateFramePlacement(self.model, self.data, self.frame_id)
        return placement.rotation, placement.translation

    def pose_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frame rotation, position and world-aligned Jacobian (6 x nv) at q, from one pass."""
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        placement = pin.updateFramePlacement(self.model, self.data, self.frame_id)
        return placement.rotation, placement.translation, jac

    def pose_and_manipulability(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Frame pose and sqrt(det(J J^T)) of its world-aligned Jacobian (eq. 35's measure), from one pass."""
        rot, pos, jac = self.pose_and_jacobian(q)
        return rot, pos, float(kernels.manipulability(jac))

    def track(self, q: np.ndarray, goal_rot: np.ndarray, goal_pos: np.ndarray, lower: np.ndarray,
              upper: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float, float, bool]:
        """The loop's tracking of one tick, one Pinocchio pass and one compiled call: (rotation, position,
        position error [m], orientation error [rad], manipulability, whether a joint is outside [lower, upper])."""
        rot, pos, jac = self.pose_and_jacobian(q)
        pos_err, ori_err, mani, outside = kernels.tracking(jac, rot, pos, goal_rot, goal_pos, q, lower, upper)
        return rot, pos, pos_err, ori_err, mani, outside

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """The frame's 6 x nv Jacobian at q, world-aligned at the frame's origin (linear rows, then angular)."""
        return np.array(pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, pin.LOCAL_WORLD_ALIGNED))


@dataclass
class GoalRecord:
    start_s: float
    in_band_since: float | None = None
    last_pos_err: float = float("nan")
    last_ori_err: float = float("nan")
    samples: int = 0


@dataclass
class ConvergenceTracker:
    """Per-goal convergence bookkeeping, fed once per tick."""

    pos_band_m: float = POS_BAND_M
    ori_band_rad: float = ORI_BAND_RAD
    records: dict[int, GoalRecord] = field(default_factory=dict)  # by goal id
    # Bounded memory with live goals: ids below ``protected`` (the scheduled goals) are always kept, of the others
    # only the newest ``max_others`` (None = all).
    protected: int = 0
    max_others: int | None = None

    def update(self, t_s: float, goal_index: int, pos_err: float, ori_err: float) -> None:
        rec = self.records.get(goal_index)
        if rec is None:
            rec = self.records[goal_index] = GoalRecord(start_s=t_s)
            if self.max_others is not None and goal_index >= self.protected:
                others = [i for i in self.records if i >= self.protected]
                if len(others) > self.max_others:  # at most max_others + 1 entries to look at: O(1)
                    del self.records[min(others)]
        rec.samples += 1
        rec.last_pos_err, rec.last_ori_err = pos_err, ori_err
        if pos_err < self.pos_band_m and ori_err < self.ori_band_rad:
            if rec.in_band_since is None:
                rec.in_band_since = t_s
        else:
            rec.in_band_since = None

    def results(self, goals) -> list[dict]:
        out = []
        items = goals.items() if hasattr(goals, "items") else enumerate(goals)  # {id: goal} or a sequence
        for i, goal in items:
            rec = self.records.get(i)
            converged = rec is not None and rec.in_band_since is not None
            out.append({
                "id": i,
                "position": list(goal.position),
                "quaternion": list(goal.quaternion),
                "converged": bool(converged),
                "convergence_time_s": round(rec.in_band_since - rec.start_s, 4) if converged else None,
                "final_pos_err_m": float(rec.last_pos_err) if rec else None,
                "final_ori_err_rad": float(rec.last_ori_err) if rec else None,
            })
        return out


def pose_errors(rot: np.ndarray, pos: np.ndarray, goal_rot: np.ndarray, goal_pos: np.ndarray) -> tuple[float, float]:
    """(|p - p_goal| [m], angle of R_goal^T R [rad])."""
    return float(np.linalg.norm(pos - goal_pos)), rotation_angle(goal_rot, rot)
