"""The interface between the robot loop and whatever moves: read the state, write a torque, one tick each."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from shared.world import World


class PlantState(NamedTuple):
    q: np.ndarray  # [rad]
    dq: np.ndarray  # [rad/s]
    t_s: float  # plant time [s]


@runtime_checkable
class Plant(Protocol):
    """One control tick = ``read()`` then ``apply(tau)``; a simulated plant advances one period in ``apply``.

    What robot_side.loop.RobotLoop uses of every plant; ``dof`` is the arm's (shared.arms.Arm.dof: the loop's
    vectors, the recording's and the trace's widths follow it). The optional capabilities below
    (:class:`PacedPlant`, :class:`WorldPlant`, :class:`ContactPlant`, :class:`StoppablePlant`) are looked up once,
    at the loop's construction."""

    dof: int

    def reset(self, q0: np.ndarray) -> None:
        """Start at rest in ``q0``."""

    def read(self) -> PlantState:
        """The measured state (copies)."""

    def apply(self, tau_nm: np.ndarray) -> None:
        """Command joint torques [Nm] for one period (gravity included: the plant adds none)."""

    def summary(self) -> dict:
        """The plant's own counters, for the run summary."""


@runtime_checkable
class PacedPlant(Protocol):
    """A plant whose ``read()`` waits for its own tick (a real FR3): with ``paced`` true the loop schedules none."""

    paced: bool


@runtime_checkable
class WorldPlant(Protocol):
    """A plant that simulates the world's obstacles (the MuJoCo plant's mocap bodies)."""

    def set_world(self, world: World) -> None:
        """Put the world's obstacles where it has them now (before the step)."""


@runtime_checkable
class ContactPlant(Protocol):
    """A plant that reports contacts of its last step (the MuJoCo plant)."""

    def contact_counts(self) -> tuple[int, int]:
        """(self-contacts, arm-obstacle contacts) of the last step."""

    def contact_count(self) -> int:
        """Self-contacts of the last step."""


@runtime_checkable
class StoppablePlant(Protocol):
    """A plant the robot process stops at exit whatever happened (a real FR3: libfranka's stop)."""

    def stop(self) -> None:
        """Stop the arm; safe to call twice."""
