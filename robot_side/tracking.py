"""Goal errors and convergence, as the loopback summary reports them.

Position error = distance from the controlled frame to the goal [m]; orientation error = rotation angle of
R_goal^T R [rad]. A goal is reached (settled; the summaries' "converged") when both errors are under the band (1 mm,
0.01 rad) at its last tick and have been without a break for at least the dwell (0.5 s): from the first tick of that
final stay to the goal's last tick. Its convergence time (time to band) is from the goal's start to the first tick of
that stay. A goal in the band at its end for less than the dwell is not reached: its summary says ``in_band_at_end``
and for how long (``settled_for_s``), so "in the band, not settled yet" reads apart from "never close".
docs/glossary.md, "reached (settled)".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from robot_side import envelope_kernels as kernels
from shared.geometry import rotation_angle
from shared.arms.fr3 import FR3

POS_BAND_M = 1e-3  # the band: position error below this [m] ...
ORI_BAND_RAD = 0.01  # ... and orientation error below this [rad]
DWELL_S = 0.5  # reached (settled): in the band without a break for at least this long up to the goal's end [s]
_DWELL_ROUNDING_S = 1e-9  # tick times are sums of float periods: a stay of 500 ms of ticks may read 0.49999999...


def settled(entered_s: float | None, end_s: float, dwell_s: float = DWELL_S) -> bool:
    """Whether a goal is reached (settled): its final stay in the band, begun at ``entered_s`` (None: out of the
    band at the end), lasted at least ``dwell_s`` up to ``end_s``, the goal's last tick [s]."""
    return entered_s is not None and end_s - entered_s >= dwell_s - _DWELL_ROUNDING_S


def final_entry(t_s: np.ndarray, inside: np.ndarray) -> float | None:
    """The time of the first tick of the final unbroken stay in the band (``inside`` per tick, through the last
    tick), None when the last tick is outside: the trace form of ConvergenceTracker's ``in_band_since``."""
    out = np.flatnonzero(~np.asarray(inside, dtype=bool))
    if len(out) == 0:
        return float(t_s[0]) if len(t_s) else None
    return None if out[-1] + 1 >= len(t_s) else float(t_s[out[-1] + 1])


class FrameKinematics:
    """Pose of the controlled frame from Pinocchio (the robot side's own model)."""

    def __init__(self, model: FR3) -> None:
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
    in_band_since: float | None = None  # first tick of the current unbroken stay in the band [s]
    last_s: float = float("nan")  # the goal's latest tick [s]
    last_pos_err: float = float("nan")
    last_ori_err: float = float("nan")
    samples: int = 0


@dataclass
class ConvergenceTracker:
    """Per-goal convergence bookkeeping, fed once per tick. Per tick only the entry into the band is kept; whether
    the final stay lasted ``dwell_s`` is judged when the results are asked for."""

    pos_band_m: float = POS_BAND_M
    ori_band_rad: float = ORI_BAND_RAD
    dwell_s: float = DWELL_S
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
        rec.last_s, rec.last_pos_err, rec.last_ori_err = t_s, pos_err, ori_err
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
            since = rec.in_band_since if rec is not None else None
            converged = rec is not None and settled(since, rec.last_s, self.dwell_s)  # reached (settled)
            out.append({
                "id": i,
                "position": list(goal.position),
                "quaternion": list(goal.quaternion),
                "converged": bool(converged),
                "convergence_time_s": round(since - rec.start_s, 4) if converged else None,
                "in_band_at_end": since is not None,
                "settled_for_s": round(rec.last_s - since, 4) if since is not None else None,  # the final stay
                "final_pos_err_m": float(rec.last_pos_err) if rec else None,
                "final_ori_err_rad": float(rec.last_ori_err) if rec else None,
            })
        return out


def pose_errors(rot: np.ndarray, pos: np.ndarray, goal_rot: np.ndarray, goal_pos: np.ndarray) -> tuple[float, float]:
    """(|p - p_goal| [m], angle of R_goal^T R [rad])."""
    return float(np.linalg.norm(pos - goal_pos)), rotation_angle(goal_rot, rot)
