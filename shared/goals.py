"""End-effector goals: a single pose or a timed sequence read from a TOML file.

The file form::

    [[goal]]
    t = 0.0                              # s after start when this goal becomes active
    position = [0.65, 0.1, 0.65]         # m, base frame
    quaternion = [0.0, 1.0, 0.0, 0.0]    # w, x, y, z
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from shared.config import check_vector, read_toml
from shared.errors import ConfigError
from shared.protocol import goal_velocity_excess

# The paper's Fig. 11 target: position [0.65, 0.1, 0.65] m, quaternion (w, x, y, z) = (0, 1, 0, 0).
FIG11_POSITION = (0.65, 0.1, 0.65)
FIG11_QUATERNION = (0.0, 1.0, 0.0, 0.0)
QUAT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Goal:
    """One goal pose, active from ``t_s`` (seconds after start) until the next goal's ``t_s``."""

    t_s: float
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]  # (w, x, y, z), normalised here

    def __post_init__(self) -> None:
        where = "goal"
        if isinstance(self.t_s, bool) or not isinstance(self.t_s, (int, float)) or not math.isfinite(self.t_s) \
                or self.t_s < 0:
            raise ConfigError(f"{where}.t", self.t_s, "a finite time >= 0 [s]")
        object.__setattr__(self, "t_s", float(self.t_s))
        object.__setattr__(self, "position", check_vector(f"{where}.position", self.position, 3))
        quat = check_vector(f"{where}.quaternion", self.quaternion, 4)
        norm = math.sqrt(sum(v * v for v in quat))
        if abs(norm - 1.0) > QUAT_TOLERANCE:
            raise ConfigError(f"{where}.quaternion", self.quaternion,
                              f"a unit quaternion (w, x, y, z), norm within {QUAT_TOLERANCE} of 1 (got {norm:.6g})")
        object.__setattr__(self, "quaternion", tuple(v / norm for v in quat))


def fig11_goal() -> Goal:
    return Goal(0.0, FIG11_POSITION, FIG11_QUATERNION)


def load_goals(path: str | Path) -> tuple[Goal, ...]:
    """Read a TOML goal file; the goals must start at t = 0 and their times strictly increase."""
    data = read_toml(path, "--goals")
    entries = data.get("goal")
    if not isinstance(entries, list) or not entries:
        raise ConfigError("--goals", str(path), "a file with one or more [[goal]] tables")
    unknown_keys = sorted(set(data) - {"goal"})
    if unknown_keys:
        raise ConfigError("--goals", str(path), f"only [[goal]] tables (found {unknown_keys[0]!r})")
    goals = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise ConfigError(f"goal[{i}]", entry, "a [[goal]] table with the keys t, position, quaternion")
        unknown = sorted(set(entry) - {"t", "position", "quaternion"})
        missing = sorted({"t", "position", "quaternion"} - set(entry))
        if unknown or missing:
            raise ConfigError(f"goal[{i}]", entry, "a table with exactly the keys t, position, quaternion")
        try:
            goals.append(Goal(entry["t"], entry["position"], entry["quaternion"]))
        except ConfigError as exc:
            raise ConfigError(f"goal[{i}].{exc.field.split('.')[-1]}", exc.value, exc.valid) from None
    return GoalSchedule(goals).goals


LIVE_HISTORY = 8  # live goals kept (their poses, records and summary lines); older ones are counted only


class GoalTable:
    """Goal poses by goal id (one row of ``width`` numbers each): the scheduled goals, then a ring of the last
    ``history`` live ones, so a new live goal costs O(1) and the table never grows."""

    def __init__(self, fixed: np.ndarray, history: int) -> None:
        self.n_fixed = len(fixed)
        self.history = history
        self.data = np.zeros((self.n_fixed + history, fixed.shape[1]))
        self.data[:self.n_fixed] = fixed
        self.next_id = self.n_fixed  # the id the next live goal gets

    def slot(self, goal_id: int) -> int:
        if 0 <= goal_id < self.n_fixed:
            return goal_id
        if not max(self.n_fixed, self.next_id - self.history) <= goal_id < self.next_id:
            raise IndexError(f"goal {goal_id} is not kept (the last {self.history} live goals are)")
        return self.n_fixed + (goal_id - self.n_fixed) % self.history

    def __getitem__(self, goal_id) -> np.ndarray:
        return self.data[self.slot(int(goal_id))]

    def __setitem__(self, goal_id, value) -> None:
        self.data[self.slot(int(goal_id))] = value


def check_goal_velocity(velocity) -> tuple[float, ...]:
    """A goal's velocity (6: linear [m/s], angular [rad/s]) as the wire accepts it: 6 finite numbers, the linear
    part's norm at most GOAL_VEL_MAX_LINEAR and the angular part's at most GOAL_VEL_MAX_ANGULAR; else ConfigError
    naming goal.velocity. (A reference that jumps, differentiated numerically, gives the jump over the step.)"""
    vel = check_vector("goal.velocity", [float(v) for v in np.asarray(velocity, dtype=np.float64).reshape(-1)], 6)
    too_fast = goal_velocity_excess(vel)  # the wire's own rule (shared.protocol)
    if too_fast is not None:
        part, _, cap, unit = too_fast
        raise ConfigError("goal.velocity", velocity, f"a {part} part of norm at most {cap:g} {unit}")
    return vel


class GoalSchedule:
    """The goal active at each time. Goal ids: the scheduled goals are 0..n-1 (their order in the sequence); live
    goals (``add_live``) get n, n+1, ... in arrival order. Only the last ``history`` live goals are kept."""

    def __init__(self, goals: Sequence[Goal], history: int = LIVE_HISTORY) -> None:
        goals = tuple(goals)
        if not goals:
            raise ConfigError("goals", goals, "at least one goal")
        if goals[0].t_s != 0.0:
            raise ConfigError("goal[0].t", goals[0].t_s, "0.0: the first goal is active from the start")
        for i in range(1, len(goals)):
            if goals[i].t_s <= goals[i - 1].t_s:
                raise ConfigError(f"goal[{i}].t", goals[i].t_s, f"a time after goal[{i - 1}].t = {goals[i - 1].t_s}")
        self.scheduled = goals
        self.n_fixed = len(goals)
        self.history = int(history)
        self._times = [g.t_s for g in goals]
        self.positions = GoalTable(np.array([g.position for g in goals]), self.history)
        self.quaternions = GoalTable(np.array([g.quaternion for g in goals]), self.history)
        # each goal's velocity (linear [m/s], angular [rad/s], base frame): zeros but for a streamed reference (move)
        self.velocities = GoalTable(np.zeros((len(goals), 6)), self.history)
        self._live: list[Goal | None] = [None] * self.history
        self.live_count = 0  # live goals received in all
        self.live_id: int | None = None  # the newest live goal, in force from its time on
        self._cut = self.n_fixed  # scheduled goals from this index on were dropped by a live goal

    def index_at(self, t_s: float) -> int:
        """Index of the goal active at time ``t_s`` (the newest live goal once there is one)."""
        if self.live_id is not None:
            return self.live_id
        return max(0, bisect.bisect_right(self._times, t_s) - 1)

    def add_live(self, goal: Goal) -> int:
        """A goal that arrived at run time (``goal.t_s`` = now): it is active from now on, and the scheduled goals
        that were still to come are dropped (whoever sends goals live has taken over). O(1). Returns its id."""
        if self.live_id is None:
            self._cut = bisect.bisect_right(self._times, goal.t_s)
        goal_id = self.positions.next_id
        self.positions.next_id = self.quaternions.next_id = self.velocities.next_id = goal_id + 1
        self.positions[goal_id] = goal.position
        self.quaternions[goal_id] = goal.quaternion
        self.velocities[goal_id] = 0.0
        self._live[(goal_id - self.n_fixed) % self.history] = goal
        self.live_count += 1
        self.live_id = goal_id
        return goal_id

    def move(self, index: int, goal: Goal, velocity=None) -> None:
        """Move goal ``index`` to a new pose in place (a streamed reference point: no new goal id), moving on at
        ``velocity`` (6: linear [m/s], angular [rad/s], base frame; None: at rest). A velocity that is not 6 finite
        numbers, or beyond the wire's limits (shared.protocol.GOAL_VEL_MAX_LINEAR / _ANGULAR), raises ConfigError
        and moves nothing."""
        vel = 0.0 if velocity is None else check_goal_velocity(velocity)
        old = self.goal(index)
        moved = Goal(old.t_s, goal.position, goal.quaternion)
        if index < self.n_fixed:
            self.scheduled = self.scheduled[:index] + (moved,) + self.scheduled[index + 1:]
        else:
            self._live[(index - self.n_fixed) % self.history] = moved
        self.positions[index] = goal.position
        self.quaternions[index] = goal.quaternion
        self.velocities[index] = vel

    def goal(self, goal_id: int) -> Goal:
        self.positions.slot(goal_id)  # IndexError if not kept
        return self.scheduled[goal_id] if goal_id < self.n_fixed else \
            self._live[(goal_id - self.n_fixed) % self.history]

    def kept(self) -> dict[int, Goal]:
        """Goal id -> goal for every goal still in the schedule: the scheduled ones not dropped, the kept live ones."""
        out = {i: g for i, g in enumerate(self.scheduled[:self._cut])}
        for goal_id in range(max(self.n_fixed, self.positions.next_id - self.history), self.positions.next_id):
            out[goal_id] = self.goal(goal_id)
        return out

    @property
    def goals(self) -> tuple[Goal, ...]:
        return tuple(self.kept().values())

    def __len__(self) -> int:
        return len(self.kept())
