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
    goals = []
    for i, entry in enumerate(entries):
        unknown = sorted(set(entry) - {"t", "position", "quaternion"})
        missing = sorted({"t", "position", "quaternion"} - set(entry))
        if unknown or missing:
            raise ConfigError(f"goal[{i}]", entry, "a table with exactly the keys t, position, quaternion")
        try:
            goals.append(Goal(entry["t"], entry["position"], entry["quaternion"]))
        except ConfigError as exc:
            raise ConfigError(f"goal[{i}].{exc.field.split('.')[-1]}", exc.value, exc.valid) from None
    return GoalSchedule(goals).goals


class GoalSchedule:
    """The goal active at each time; goal ids are the indices in the sequence."""

    def __init__(self, goals: Sequence[Goal]) -> None:
        goals = tuple(goals)
        if not goals:
            raise ConfigError("goals", goals, "at least one goal")
        if goals[0].t_s != 0.0:
            raise ConfigError("goal[0].t", goals[0].t_s, "0.0: the first goal is active from the start")
        for i in range(1, len(goals)):
            if goals[i].t_s <= goals[i - 1].t_s:
                raise ConfigError(f"goal[{i}].t", goals[i].t_s, f"a time after goal[{i - 1}].t = {goals[i - 1].t_s}")
        self.goals = goals
        self._times = [g.t_s for g in goals]
        self.positions = np.array([g.position for g in goals])
        self.quaternions = np.array([g.quaternion for g in goals])

    def index_at(self, t_s: float) -> int:
        """Index of the goal active at time ``t_s``."""
        return max(0, bisect.bisect_right(self._times, t_s) - 1)

    def add_live(self, goal: Goal) -> int:
        """A goal that arrived at run time (``goal.t_s`` = now): it is active from now on, and the scheduled goals
        that were still to come are dropped (whoever sends goals live has taken over). Returns its id."""
        keep = bisect.bisect_right(self._times, goal.t_s)
        if keep and self._times[keep - 1] == goal.t_s:  # two goals in one tick: the newer one wins
            keep -= 1
        self.goals = self.goals[:keep] + (goal,)
        self._times = self._times[:keep] + [goal.t_s]
        self.positions = np.vstack([self.positions[:keep], goal.position])
        self.quaternions = np.vstack([self.quaternions[:keep], goal.quaternion])
        return keep

    def move(self, index: int, goal: Goal) -> None:
        """Move goal ``index`` to a new pose in place (a streamed reference point: no new goal id)."""
        self.goals = self.goals[:index] + (Goal(self.goals[index].t_s, goal.position, goal.quaternion),) + \
            self.goals[index + 1:]
        self.positions[index] = goal.position
        self.quaternions[index] = goal.quaternion

    def __len__(self) -> int:
        return len(self.goals)
