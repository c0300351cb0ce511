"""The goal-time joint target q* of the current goal (mppi.goal_ik.mode; kernels/goal_ik.py), solved into the solve's
guide target once per goal: restarts x iterations of damped least squares, the best restart chosen by the kernels.

A goal change seen when the state is staged (:meth:`GoalIk.note_goal`) is solved at the next optimize, as plain
launches outside the solve's graph (on the CPU some ms, once per goal)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import warp as wp

from shared.config import Config
from shared.arms.base import KinematicChain
from solver_side.buffers import SolveBuffers


class GoalTarget(NamedTuple):
    """The goal-time joint target q* of the current goal (mppi.goal_ik.mode) and how it was chosen."""

    q: np.ndarray  # (dof,) q* [rad]
    best: int  # the chosen restart
    converged: bool  # False: no restart converged free of collision; q* is the smallest-error restart
    pos_err_m: float  # q*'s final position error [m]
    rot_err_rad: float  # ... and rotation angle error [rad]
    score: float  # its score (0 for the fallback)
    path_hits: int  # network-colliding points on the straight joint line from the measured q to q*
    candidates: int  # restarts that converged and are free by the network
    solves: int  # how many times q* was solved in this planner's life


def goal_ik_seeds(chain: KinematicChain, cfg: Config) -> np.ndarray:
    """(R, nj) start configurations of the restarts: row 0 is replaced by the measured q; rows 1.. uniform inside
    the limits less mppi.goal_ik.limit_margin_rad, from np.random.default_rng(mppi.goal_ik.seed) (the same
    every goal)."""
    m = cfg.mppi
    lo, hi = chain.lower_rad + m.goal_ik.limit_margin_rad, chain.upper_rad - m.goal_ik.limit_margin_rad
    lo, hi = np.where(lo < hi, lo, chain.lower_rad), np.where(lo < hi, hi, chain.upper_rad)
    seeds = np.random.default_rng(m.goal_ik.seed).uniform(lo, hi, (m.goal_ik.restarts, chain.dof))
    seeds[0] = 0.0
    return seeds


class GoalIk:
    """q* for one planner: its restarts' device arrays, the goal it was solved for, and the solve into
    ``buffers.guide``. ``on``: mppi.goal_ik.mode = "on" (off: one restart's arrays, never solved)."""

    def __init__(self, cfg: Config, chain: KinematicChain, buffers: SolveBuffers) -> None:
        m, ks, dof = cfg.mppi, buffers.kernels, chain.dof
        self.cfg, self.buffers = cfg, buffers
        self.on = m.goal_ik.mode == "on"
        scalar = ks.dtypes.scalar
        restarts = m.goal_ik.restarts if self.on else 1
        with wp.ScopedDevice(buffers.device):
            self.params = ks.goal_ik.make_goal_ik_params(cfg)
            self.seeds = wp.array(goal_ik_seeds(chain, cfg) if self.on else np.zeros((1, dof)), dtype=scalar)
            self.q = wp.zeros((restarts, dof), dtype=scalar)
            self.err = wp.zeros((restarts, 2), dtype=scalar)
            self.scores = wp.zeros(restarts, dtype=scalar)
            self.hits = wp.zeros(restarts, dtype=wp.int32)
            self.info = wp.zeros(ks.goal_ik.INFO_SIZE, dtype=scalar)
        self._goal: tuple[np.ndarray, np.ndarray] | None = None  # the goal q* was solved for
        self.pending = False  # a goal change seen by note_goal, solved at the next optimize
        self.solves = 0  # how many times q* was solved

    def reset(self) -> None:
        """A new session solves q* again from its own first state."""
        self._goal = None

    def note_goal(self, goal_pos, goal_rot, moving: bool) -> None:
        """The staged state's goal: pending when it changed (a moving goal gets no q*, unless
        mppi.goal_ik.moving_goal_guide)."""
        if self.on and (not moving or self.cfg.mppi.goal_ik.moving_goal_guide) and self._changed(goal_pos, goal_rot):
            self._goal = (np.array(goal_pos, dtype=np.float64), np.array(goal_rot, dtype=np.float64))
            self.pending = True

    def _changed(self, goal_pos, goal_rot) -> bool:
        """A new goal for q*: none solved yet, or moved by more than mppi.goal_ik.replan_m / turned by more
        than mppi.goal_ik.replan_rad since."""
        if self._goal is None:
            return True
        pos, rot = self._goal
        goal_pos, goal_rot = np.asarray(goal_pos, dtype=np.float64), np.asarray(goal_rot, dtype=np.float64)
        if np.array_equal(pos, goal_pos) and np.array_equal(rot, goal_rot):
            return False
        m = self.cfg.mppi
        cos = np.clip(0.5 * (np.trace(rot.T @ goal_rot) - 1.0), -1.0, 1.0)
        return bool(np.linalg.norm(goal_pos - pos) > m.goal_ik.replan_m or np.arccos(cos) > m.goal_ik.replan_rad)

    def solve(self) -> None:
        """q* for the staged state's goal from its measured q into the guide target (two plain launches)."""
        b = self.buffers
        ks, dev = b.kernels, b.device
        b.staging.copy_in()  # (nothing fused on the CPU: the kernels read the staged state itself)
        wp.launch(ks.goal_ik.goal_ik_kernel, dim=self.q.shape[0],
                  inputs=[b.chain, self.params, b.net_params, b.state, self.seeds, self.q, self.err, self.scores,
                          self.hits], device=dev)
        wp.launch(ks.goal_ik.goal_ik_select_kernel, dim=1,
                  inputs=[b.chain, self.q, self.err, self.scores, self.hits, b.guide, self.info], device=dev)
        self.pending = False
        self.solves += 1

    def target(self) -> GoalTarget | None:
        """q* and how it was chosen (None when off)."""
        if not self.on:
            return None
        gi = self.buffers.kernels.goal_ik
        info = self.info.numpy().astype(np.float64)
        return GoalTarget(q=self.buffers.guide.numpy().astype(np.float64), best=int(info[gi.INFO_BEST]),
                          converged=bool(info[gi.INFO_CONVERGED] > 0.5), pos_err_m=float(info[gi.INFO_POS_ERR]),
                          rot_err_rad=float(info[gi.INFO_ROT_ERR]), score=float(info[gi.INFO_SCORE]),
                          path_hits=int(info[gi.INFO_PATH_HITS]), candidates=int(info[gi.INFO_CANDIDATES]),
                          solves=self.solves)

    def restarts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every restart of the last solve: configurations (R, dof), errors (R, 2) [m, rad], scores (R,)."""
        return tuple(a.numpy().astype(np.float64) for a in (self.q, self.err, self.scores))
